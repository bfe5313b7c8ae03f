"""Firmware exports: every format is re-applied through its target's own equation.

Each ``_apply_*`` helper below is written from the target's documentation/source, not from
magfit.outputs.export: ArduPilot ``AP_Compass_Backend::correct_field``, PX4
``Magnetometer::Correct``, x-io Fusion ``FusionModelMagnetic``, MATLAB ``magcal``
(``C = (D - b) A``), and magfit's C header compiled with a real C compiler.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magfit
from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data
from magfit.cli.main import main
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.outputs.export import FORMATS, export_calibration, write_export

RAW_MG = ellipsoid_data(200, noise=0.0, seed=3)
MG_PER = {"mG": 1.0, "uT": 10.0, "G": 1000.0, "nT": 0.01}


def _fitted(unit: str = "mG", field_strength: float = 1.0) -> Calibration:
    raw = RAW_MG / MG_PER[unit]
    return magfit.fit(raw, "quadric", field_strength=field_strength, unit=unit)


def _aligned() -> Calibration:
    base = _fitted()
    rot = Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix()
    return Calibration(
        base.hard_iron_offset, rot @ base.soft_iron_matrix, unit="mG", frame="aligned"
    )


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)))


# ------------------------------------------------------------------ target equations
def _apply_ardupilot(text: str, raw_mg: np.ndarray, n: str = "") -> np.ndarray:
    p = {}
    for line in text.splitlines():
        if line.strip() and not line.startswith("#"):
            name, value = line.split(",")
            p[name] = float(value)
    ofs = np.array([p[f"COMPASS_OFS{n}_{a}"] for a in "XYZ"])
    dia = [p[f"COMPASS_DIA{n}_{a}"] for a in "XYZ"]
    odi = [p[f"COMPASS_ODI{n}_{a}"] for a in "XYZ"]
    mat = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]], [odi[1], odi[2], dia[2]]])
    mag = raw_mg + ofs  # mag += offsets
    scale = p[f"COMPASS_SCALE{n}"]
    if 1 / 1.5 <= scale <= 1.5:  # have_scale_factor()
        mag = mag * scale
    return mag @ mat.T  # mag = mat * mag


def _apply_px4(text: str, raw_g: np.ndarray, i: int = 0) -> np.ndarray:
    p = {}
    for line in text.splitlines():
        if line.strip() and not line.startswith("#"):
            _, _, name, value, kind = line.split("\t")
            assert kind == "9"  # MAV_PARAM_TYPE_REAL32
            p[name] = float(value)
    c = f"CAL_MAG{i}_"
    off = np.array([p[c + "XOFF"], p[c + "YOFF"], p[c + "ZOFF"]])
    s = np.diag([p[c + "XSCALE"], p[c + "YSCALE"], p[c + "ZSCALE"]])
    s[0, 1] = s[1, 0] = p[c + "XODIAG"]
    s[0, 2] = s[2, 0] = p[c + "YODIAG"]
    s[1, 2] = s[2, 1] = p[c + "ZODIAG"]
    return (raw_g - off) @ s.T  # _scale * (data - _offset); rotation not set


def _floats(text: str) -> np.ndarray:
    return np.array([float(v) for v in re.split(r"[,\s;]+", text.strip()) if v])


def _apply_fusion(text: str, raw: np.ndarray) -> np.ndarray:
    body = re.search(r"FusionMatrix softIronMatrix = \{\.element = \{(.*?)\}\};", text).group(1)
    el = dict(re.findall(r"\.(\w+) = ([-+0-9.e]+)f", body))
    s = np.array([float(el[a + b]) for a in "xyz" for b in "xyz"])
    body = re.search(r"FusionVector hardIronOffset = \{\.axis = \{(.*?)\}\};", text).group(1)
    ax = dict(re.findall(r"\.(\w+) = ([-+0-9.e]+)f", body))
    h = np.array([float(ax[a]) for a in "xyz"])
    # v1.2: FusionModelMagnetic = FusionMatrixMultiply(S, u - h), S row-major
    return (raw - h) @ s.reshape(3, 3).T


def _apply_matlab(text: str, d: np.ndarray) -> np.ndarray:
    a_rows = re.search(r"^A = \[(.*)\];", text, re.M).group(1).split(";")
    a = np.array([_floats(r) for r in a_rows])
    b = _floats(re.search(r"^b = \[(.*)\];", text, re.M).group(1))
    return (d - b) @ a  # C = (D - b) * A, row vectors


def _apply_ros(text: str, y: np.ndarray) -> tuple[np.ndarray, dict]:
    yaml = pytest.importorskip("yaml")
    doc = yaml.safe_load(text)["/**"]["ros__parameters"]
    # magnetometer_pipeline bias_remover.cpp: field = lastScale * (field - lastBias)
    s = np.array(doc["initial_mag_scaling_matrix"]).reshape(3, 3)
    bias = np.array([doc[f"initial_mag_bias_{a}"] for a in "xyz"])
    return (y - bias) @ s.T, doc


# ------------------------------------------------------------------ exactness per format
@pytest.mark.parametrize("unit", ["mG", "uT", "G"])
def test_ardupilot_reproduces_apply_physical(unit):
    cal = _fitted(unit, field_strength=F_MG / MG_PER[unit])
    raw = RAW_MG / MG_PER[unit]
    out = _apply_ardupilot(export_calibration(cal, "ardupilot"), RAW_MG)
    assert _rel(out, cal.apply(raw) * MG_PER[unit]) < 1e-6
    # the fit targeted the true field, so ArduPilot sees 507.7 mG everywhere
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), F_MG, rtol=1e-6)


def test_ardupilot_normalised_is_rescaled_and_scale_range_respected():
    cal = _fitted("mG")
    text = export_calibration(cal, "ardupilot")
    assert "geometric-mean radius" in text
    out = _apply_ardupilot(text, RAW_MG)
    radius = abs(np.linalg.det(cal.soft_iron_matrix)) ** (-1 / 3)
    assert _rel(out, cal.apply(RAW_MG) * radius) < 1e-6
    # radius of T_GEN's ellipsoid, not F: |det(F T)|^(1/3)
    assert radius == pytest.approx(F_MG * abs(np.linalg.det(T_GEN)) ** (1 / 3), rel=1e-6)
    # an explicit field strength gives the physical magnitude
    out = _apply_ardupilot(export_calibration(cal, "ardupilot", field_strength=F_MG), RAW_MG)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), F_MG, rtol=1e-6)
    # a scale ArduPilot would ignore (|W| ~ 2) is folded into DIA/ODI and still exact
    big = Calibration(np.array([1.0, 2.0, 3.0]), np.diag([2.0, 2.1, 1.9]), 50.0, unit="uT")
    text = export_calibration(big, "ardupilot")
    assert "COMPASS_SCALE,1.0" in text
    assert _rel(_apply_ardupilot(text, RAW_MG), big.apply(RAW_MG / 10) * 10) < 1e-6


def test_ardupilot_second_compass_and_offset_sign():
    cal = _fitted("mG", field_strength=F_MG)
    text = export_calibration(cal, "ardupilot", instance=1)
    assert "COMPASS_OFS2_X" in text and "COMPASS_SCALE2" in text
    assert _rel(_apply_ardupilot(text, RAW_MG, "2"), cal.apply(RAW_MG)) < 1e-6
    ofs_x = float(re.search(r"^COMPASS_OFS2_X,(.*)$", text, re.M).group(1))
    assert ofs_x == pytest.approx(-O_GEN[0], rel=1e-6)  # ArduPilot adds OFS: OFS = -o


@pytest.mark.parametrize("unit", ["mG", "uT", "nT"])
def test_px4_reproduces_apply(unit):
    cal = _fitted(unit, field_strength=F_MG / MG_PER[unit])
    raw = RAW_MG / MG_PER[unit]
    out = _apply_px4(export_calibration(cal, "px4", instance=2), RAW_MG * 1e-3, 2)
    assert _rel(out, cal.apply(raw) * MG_PER[unit] * 1e-3) < 1e-6
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), F_MG * 1e-3, rtol=1e-6)  # gauss


def test_px4_normalised():
    cal = _fitted("uT")
    out = _apply_px4(export_calibration(cal, "px4", field_strength=50.77), RAW_MG * 1e-3)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 0.5077, rtol=1e-6)


@pytest.mark.parametrize("frame", ["spd", "sensor", "full", "aligned"])
def test_fusion_and_matlab_are_exact_for_any_matrix(frame):
    cal = _aligned() if frame == "aligned" else _fitted("uT").as_frame(frame)
    raw = RAW_MG / 10 if cal.unit == "uT" else RAW_MG
    expected = cal.apply(raw)
    assert _rel(_apply_fusion(export_calibration(cal, "fusion"), raw), expected) < 1e-6
    assert _rel(_apply_matlab(export_calibration(cal, "matlab"), raw), expected) < 1e-6
    assert re.search(r"^expmfs = 1\.0;", export_calibration(cal, "matlab"), re.M)


@pytest.mark.parametrize(("unit", "fs"), [("uT", 50.77), ("uT", 1.0), ("LSB", 1.0)])
def test_ros_yaml(unit, fs):
    raw = RAW_MG / 10
    cal = magfit.fit(raw, "quadric", field_strength=fs, unit=unit)
    text = export_calibration(cal, "ros")
    y = raw * 1e-6 if unit == "uT" else raw  # MagneticField carries tesla
    out, _ = _apply_ros(text, y)
    factor = 1e-6 if (unit == "uT" and fs != 1.0) else 1.0
    assert _rel(out, cal.apply(raw) * factor) < 1e-6
    assert ("converted from uT to tesla" in text) == (unit == "uT")


def test_json_round_trip():
    cal = _fitted("uT")
    back = Calibration.from_json_text(export_calibration(cal, "json"))
    np.testing.assert_array_equal(back.apply(RAW_MG / 10), cal.apply(RAW_MG / 10))


# ------------------------------------------------------------------ the C header
def _compile_and_run(tmp_path, header: str, raw: np.ndarray, double: bool) -> np.ndarray:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler")
    (tmp_path / "cal.h").write_text(header)
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "cal.h"\n#include "cal.h"\n'  # guard: twice
        "int main(void) {\n"
        "    double x, y, z;\n"
        '    while (scanf("%lf %lf %lf", &x, &y, &z) == 3) {\n'
        "        const my_mag_real raw[3] = {(my_mag_real)x, (my_mag_real)y, (my_mag_real)z};\n"
        "        my_mag_real out[3];\n"
        "        my_mag_apply(raw, out);\n"
        '        printf("%.17g %.17g %.17g\\n", (double)out[0], (double)out[1], (double)out[2]);\n'
        "    }\n    return 0;\n}\n"
    )
    exe = tmp_path / ("cal_d" if double else "cal_f")
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion"]
    flags += ["-Wdouble-promotion", "-Wshadow"]
    flags += ["-DMY_MAG_USE_DOUBLE"] if double else []
    subprocess.run(
        [cc, *flags, "-o", str(exe), str(tmp_path / "main.c")],
        check=True,
        capture_output=True,
        text=True,
    )
    stdin = "\n".join(" ".join(repr(float(v)) for v in row) for row in raw) + "\n"
    run = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True, check=True)
    return np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])


def test_c_header_compiles_and_matches(tmp_path):
    cal = _aligned()  # a non-symmetric matrix: row/column order matters
    header = export_calibration(cal, "c-header", name="my_mag")
    assert "#ifndef MY_MAG_H" in header and "static inline" in header and "[mG]" in header
    raw = RAW_MG[:50]
    expected = cal.apply(raw)
    assert _rel(_compile_and_run(tmp_path, header, raw, double=True), expected) < 1e-12
    assert _rel(_compile_and_run(tmp_path, header, raw, double=False), expected) < 1e-5


# ------------------------------------------------------------------ what cannot be expressed
def test_sensor_frame_exports_its_spd_representative():
    cal = _fitted("mG", field_strength=F_MG).as_frame("sensor")
    text = export_calibration(cal, "ardupilot")
    assert "frame 'sensor' to its symmetric representative" in text
    assert _rel(_apply_ardupilot(text, RAW_MG), cal.as_frame("spd").apply(RAW_MG)) < 1e-6


@pytest.mark.parametrize("unit", [None, "LSB"])
@pytest.mark.parametrize("fmt", ["ardupilot", "px4"])
def test_flight_stacks_need_a_physical_unit(fmt, unit):
    cal = Calibration(np.zeros(3), np.eye(3), unit=unit)
    with pytest.raises(InputError, match="needs a physical unit"):
        export_calibration(cal, fmt)


def test_argument_errors():
    cal = Calibration(np.zeros(3), np.eye(3), 50.0, unit="uT")
    with pytest.raises(InputError, match="Unknown export format 'yaml'"):
        export_calibration(cal, "yaml")
    with pytest.raises(InputError, match="must be a Calibration"):
        export_calibration({"hard_iron_offset": [0, 0, 0]}, "json")
    with pytest.raises(InputError, match="C identifier"):
        export_calibration(cal, "c-header", name="9bad-name")
    with pytest.raises(InputError, match=r"`instance` must be an integer 0\.\.2"):
        export_calibration(cal, "ardupilot", instance=3)
    with pytest.raises(InputError, match=r"`instance` must be an integer 0\.\.3"):
        export_calibration(cal, "px4", instance=True)
    with pytest.raises(InputError, match="positive number"):
        export_calibration(cal, "px4", field_strength=-1.0)
    with pytest.raises(InputError, match="applies to the ardupilot and px4 formats only"):
        export_calibration(cal, "c-header", field_strength=50.0)


def test_failed_fit_is_refused_unless_forced():
    cal = Calibration(np.zeros(3), np.eye(3), unit="uT", success=False, message="no coverage")
    with pytest.raises(InputError, match=r"failed fit .no coverage.*--force"):
        export_calibration(cal, "px4")
    text = export_calibration(cal, "px4", force=True)
    assert "WARNING: the fit did not succeed: no coverage" in text


@pytest.mark.parametrize("fmt", ["c-header", "fusion", "ardupilot", "px4", "matlab", "ros"])
def test_insufficient_verdict_is_refused_unless_forced(fmt):
    cal = _fitted("uT")
    cal.diagnostics["quality"] = {
        "verdict": "insufficient",
        "reasons": ["coverage 0.1 < 0.25"],
        "predicted_heading_error_deg": {"level": 7.25, "random": 9.5},
    }
    with pytest.raises(InputError, match=r"insufficient.*coverage 0\.1"):
        export_calibration(cal, fmt)
    text = export_calibration(cal, fmt, force=True)
    assert "quality verdict insufficient" in text
    assert "level 7.25 deg, random 9.5 deg" in text


@pytest.mark.parametrize("fmt", ["c-header", "fusion", "ardupilot", "px4", "matlab", "ros"])
def test_header_says_not_assessed_without_quality(fmt):
    text = export_calibration(_fitted("uT"), fmt)
    assert "quality verdict not assessed; predicted heading error not assessed" in text


@pytest.mark.parametrize("matrix", [np.zeros((3, 3)), np.diag([1.0, 1.0, 0.0])])
def test_singular_failed_calibration_refused_even_forced(matrix):
    cal = Calibration(np.zeros(3), matrix, unit="uT", success=False, message="x")
    for fmt in ("ardupilot", "c-header"):
        with pytest.raises(InputError, match="singular"):
            export_calibration(cal, fmt, force=True)


# ------------------------------------------------------------------ files and CLI
def test_write_export_atomic(tmp_path):
    cal = _fitted("uT")
    path = tmp_path / "cal.m"
    text = write_export(cal, "matlab", path)
    assert path.read_text() == text
    assert not list(tmp_path.glob(".*tmp"))


def test_cli_export(tmp_path, capsys):
    cal = _fitted("mG", field_strength=F_MG)
    cal_path = tmp_path / "cal.json"
    cal.to_json(cal_path)
    assert main(["export", str(cal_path), "--format", "px4"]) == 0
    out = capsys.readouterr().out
    assert _rel(_apply_px4(out, RAW_MG * 1e-3), cal.apply(RAW_MG) * 1e-3) < 1e-6
    target = tmp_path / "cal.parm"
    assert main(["export", str(cal_path), "--format", "ardupilot", "-o", str(target)]) == 0
    assert capsys.readouterr().out == ""
    assert _rel(_apply_ardupilot(target.read_text(), RAW_MG), cal.apply(RAW_MG)) < 1e-6
    assert main(["export", str(cal_path), "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["format_version"] == 1
    aligned = tmp_path / "aligned.json"
    _aligned().to_json(aligned)  # a 13 deg rotation: custom angles
    assert main(["export", str(aligned), "--format", "px4"]) == 0
    assert "CAL_MAG0_ROT\t100\t6" in capsys.readouterr().out
    assert main(["export", str(aligned), "--format", "px4", "--approximate"]) == 2
    assert "ros-madgwick" in capsys.readouterr().err
    assert main(["export", str(cal_path), "--format", "c-header", "--name", "imu_mag"]) == 0
    assert "imu_mag_apply" in capsys.readouterr().out


def test_every_format_is_covered():
    assert set(FORMATS) == {
        "json",
        "c-header",
        "fusion",
        "ardupilot",
        "px4",
        "matlab",
        "ros",
        "ros-madgwick",
    }


def test_real_recording_through_flight_stack_equations(data_dir):
    """HMC5883L full-sphere recording (gauss, sunsided/SOURCE.md): PX4 and ArduPilot agree."""
    rec = magfit.read_csv(data_dir / "sunsided" / "full-sphere.csv.gz", unit="G")
    cal = magfit.fit(rec, "quadric")
    radius = abs(np.linalg.det(cal.soft_iron_matrix)) ** (-1 / 3)
    assert 0.4 < radius < 0.7  # SOURCE.md: radii ≈ 0.58/0.55/0.47 G
    expected = cal.apply(rec) * radius
    px4 = _apply_px4(export_calibration(cal, "px4"), rec.mag)  # sensor_mag is in gauss
    assert _rel(px4, expected) < 1e-6
    ardu = _apply_ardupilot(export_calibration(cal, "ardupilot"), rec.mag * 1000)  # → mG
    assert _rel(ardu, expected * 1000) < 1e-6
    assert _rel(_apply_fusion(export_calibration(cal, "fusion"), rec.mag), cal.apply(rec)) < 1e-6
