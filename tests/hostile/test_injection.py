"""Hostile text reaching generated files: every export format parses and holds exactly its
intended symbols and parameters, whatever the unit, method, message or quality reasons."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.outputs.escape import UNIT_LABELS, c_comment, matlab_comment
from magfit.outputs.export import export_calibration

PAYLOADS = [
    "mG */\nint injected_symbol;\n/* ",
    "x\r\nCOMPASS_OFS_X,9999\nCOMPASS_USE,0",
    "\n1\t1\tCAL_MAG0_XOFF\t9999\t9",
    '#include "/etc/passwd"',
    "'); system('rm -rf /'); %",
    "\n%{\nsystem('id')\n%}",
    'a"b\\c\\\nd',
    "key: value\ninjected: 1",
    "caf\u00e9 \u2028 \u202e \x00 \x1b[31m",
    "*/ /* ??/ \\",
]
GATED = ["c-header", "fusion", "ardupilot", "px4", "matlab", "ros"]


def _cal(method: str = "quadric", message: str = "", reasons: list | None = None) -> Calibration:
    cal = Calibration(
        np.array([10.0, -5.0, 2.0]),
        np.array([[0.02, 0.001, 0.0], [0.001, 0.021, 0.0005], [0.0, 0.0005, 0.019]]),
        unit="uT",
        method=method,
        message=message,
    )
    cal.diagnostics["quality"] = {"verdict": "poor", "reasons": reasons or [method]}
    return cal


def _c_symbols(text: str) -> set[str]:
    """Identifiers declared outside comments (a crude C tokeniser, enough for the header)."""
    code = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    assert "/*" not in code and "*/" not in code
    return set(re.findall(r"#define\s+(\w+)", code)) | set(
        re.findall(r"\b(?:typedef\s+\w+|const\s+Fusion\w+|void)\s+(\w+)", code)
    )


MARKERS = ("injected", "COMPASS_USE", "system", "include", "passwd", "value")


def _code(fmt: str, text: str) -> str:
    """The text outside comments."""
    if fmt in ("c-header", "fusion"):
        return re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    mark = "%" if fmt == "matlab" else "#"
    return "\n".join(line for line in text.splitlines() if not line.startswith(mark))


def _check(fmt: str, text: str) -> None:
    """The output parses and holds exactly the intended names (the hostile text is inert)."""
    assert text.isascii(), "generated files are ASCII"
    code = _code(fmt, text)
    assert not [m for m in MARKERS if m in code], code
    if fmt == "c-header":
        assert _c_symbols(text) == {
            "MAGFIT_CAL_H",
            "MAGFIT_CAL_R",
            "MAGFIT_CAL_HARD_IRON_OFFSET",
            "MAGFIT_CAL_SOFT_IRON_MATRIX",
            "MAGFIT_CAL_FIELD_STRENGTH",
            "magfit_cal_real",
            "magfit_cal_apply",
        }
        assert not re.search(r"^\s*#\s*include", text, flags=re.M)
    elif fmt == "fusion":
        assert _c_symbols(text) == {"softIronMatrix", "hardIronOffset"}
    elif fmt == "ardupilot":
        params = [line.split(",")[0] for line in text.splitlines() if not line.startswith("#")]
        assert params == [
            f"COMPASS_{p}" for p in ("OFS_X", "OFS_Y", "OFS_Z", "DIA_X", "DIA_Y", "DIA_Z")
        ] + ["COMPASS_ODI_X", "COMPASS_ODI_Y", "COMPASS_ODI_Z", "COMPASS_SCALE"]
        for line in text.splitlines():
            if not line.startswith("#"):
                _name, value = line.split(",")
                float(value)
    elif fmt == "px4":
        rows = [line.split("\t") for line in text.splitlines() if not line.startswith("#")]
        names = "XOFF YOFF ZOFF XSCALE YSCALE ZSCALE XODIAG YODIAG ZODIAG".split()
        assert [r[2] for r in rows] == [f"CAL_MAG0_{p}" for p in names]
        assert all(len(r) == 5 for r in rows)
    elif fmt == "matlab":
        code = [line for line in text.splitlines() if not line.startswith("%")]
        assert [line.split(" = ")[0] for line in code] == ["A", "b", "expmfs"]
        assert not any(line.strip() in ("%{", "%}") for line in text.splitlines())
    elif fmt == "ros":
        doc = yaml.safe_load(text)
        params = doc["/**"]["ros__parameters"]
        assert set(doc) == {"/**"}
        assert set(params) == {
            "initial_mag_bias_x",
            "initial_mag_bias_y",
            "initial_mag_bias_z",
            "initial_mag_scaling_matrix",
        }


@pytest.mark.parametrize("payload", PAYLOADS)
@pytest.mark.parametrize("fmt", GATED)
def test_hostile_method_and_message(fmt, payload):
    text = export_calibration(_cal(method=payload, message=payload, reasons=[payload]), fmt)
    _check(fmt, text)


@pytest.mark.parametrize("payload", PAYLOADS)
@pytest.mark.parametrize("fmt", GATED)
def test_hostile_unit_is_refused(fmt, payload):
    cal = _cal()
    cal.unit = payload
    with pytest.raises(InputError, match="unit"):
        export_calibration(cal, fmt)


@pytest.mark.parametrize("name", ["x;int y", "a b", "1abc", "mag\n#include", ""])
def test_hostile_c_name_is_refused(name):
    with pytest.raises(InputError, match="C identifier"):
        export_calibration(_cal(), "c-header", name=name)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc")
@pytest.mark.parametrize("fmt", ["c-header", "fusion"])
def test_hostile_header_compiles(tmp_path, fmt):
    payload = "\n".join(PAYLOADS)
    text = export_calibration(_cal(method=payload, message=payload, reasons=PAYLOADS), fmt)
    path = tmp_path / "cal.h"
    prelude = (  # the unions of Fusion/FusionMath.h
        "typedef union { float array[9]; struct { float xx, xy, xz, yx, yy, yz, zx, zy, zz; }"
        " element; } FusionMatrix;\n"
        "typedef union { float array[3]; struct { float x, y, z; } axis; } FusionVector;\n"
    )
    path.write_text((prelude if fmt == "fusion" else "") + text)
    res = subprocess.run(
        ["gcc", "-std=c99", "-Wall", "-Werror", "-fsyntax-only", "-x", "c", str(path)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr


def test_comment_escapers_cannot_close_comments():
    assert "*/" not in c_comment("**/*/ /*/")
    assert "\n" not in matlab_comment("a\nb") and "%{" not in matlab_comment("%{")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    fmt=st.sampled_from(GATED),
    method=st.text(max_size=40),
    message=st.text(max_size=40),
    unit=st.sampled_from(UNIT_LABELS),
    offset=st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3),
)
def test_fuzz_every_format(fmt, method, message, unit, offset):
    cal = _cal(method=method, message=message, reasons=[message])
    cal.hard_iron_offset = np.array(offset)
    cal.unit = unit
    try:
        text = export_calibration(cal, fmt)
    except InputError as exc:  # LSB to a flight stack: refused with a reason, one line
        assert fmt in ("ardupilot", "px4") and unit == "LSB" and "\n" not in str(exc)
        return
    _check(fmt, text)
