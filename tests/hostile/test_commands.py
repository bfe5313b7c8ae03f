"""The command line under hostile and careless use: exit 2 with one line, nothing lost."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from magfit.cli.main import main
from magfit.core.calibration import Calibration
from magfit.core.errors import MagfitError


def _run(capsys, argv) -> tuple[int, str]:
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    return code, capsys.readouterr().err


def _exit_2_one_line(capsys, argv) -> str:
    code, err = _run(capsys, argv)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "internal error" not in err, err
    return err


@pytest.mark.parametrize(
    "option",
    [
        ["--inclination", "500"],
        ["--inclination", "nan"],
        ["--field-strength", "0"],
        ["--field-strength", "inf"],
        ["--alt", "nan"],
        ["--mag-instance", "-1"],
    ],
)
def test_numeric_options_are_range_checked(capsys, log_csv, option):
    _exit_2_one_line(capsys, ["fit", log_csv, *option])


@pytest.mark.parametrize("option", [["--instance", "-1"], ["--field-strength", "-3"]])
def test_export_numeric_options_are_range_checked(capsys, tmp_path, option):
    cal = tmp_path / "cal.json"
    Calibration(np.zeros(3), np.eye(3), unit="uT").to_json(cal)
    _exit_2_one_line(capsys, ["export", cal, "--format", "px4", *option])


@pytest.mark.parametrize("matrix", [np.zeros((3, 3)), np.diag([1.0, 1.0, 0.0])])
def test_singular_failed_calibration_refused_everywhere(capsys, tmp_path, log_csv, matrix):
    cal = tmp_path / "cal.json"
    Calibration(np.zeros(3), matrix, success=False, message="did not converge").to_json(cal)
    out = tmp_path / "out"
    for argv in (
        ["apply", cal, log_csv, "-o", out],
        ["apply", cal, log_csv, "-o", out, "--force"],
        ["evaluate", cal, log_csv],
        ["report", cal, log_csv, "-o", out],
        ["export", cal, "--format", "ardupilot", "--force"],
        ["export", cal, "--format", "c-header"],
    ):
        err = _exit_2_one_line(capsys, argv)
        assert "singular" in err
    assert not out.exists()


def test_failed_calibration_refused_with_its_reason(capsys, tmp_path, log_csv):
    cal = tmp_path / "cal.json"
    Calibration(np.zeros(3), np.eye(3), success=False, message="did not\nconverge").to_json(cal)
    for argv in (
        ["apply", cal, log_csv, "-o", tmp_path / "o.csv"],
        ["evaluate", cal, log_csv],
        ["export", cal, "--format", "matlab"],
    ):
        err = _exit_2_one_line(capsys, argv)
        assert "failed fit (did not\\nconverge)" in err and "--force" in err


def test_evaluate_without_reference_exits_2(capsys, tmp_path, log_csv):
    cal = tmp_path / "cal.json"
    assert main(["fit", str(log_csv), "-o", str(cal)]) == 0
    capsys.readouterr()
    err = _exit_2_one_line(capsys, ["evaluate", cal, log_csv])
    assert "no reference" in err and "qw,qx,qy,qz" in err


def test_quiet_on_sigpipe():
    proc = subprocess.Popen(
        [sys.executable, "-m", "magfit", "methods", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()
    with proc.stderr:
        err = proc.stderr.read().decode()
    assert proc.wait() == 141 and err == ""


def test_ctrl_c_stops_quickly_without_partial_file(tmp_path):
    out = tmp_path / "repro.json"
    with (
        open(out, "wb") as sink,
        subprocess.Popen(
            [sys.executable, "-m", "magfit", "reproduce", "--runs", "40", "--json"],
            stdout=sink,
            stderr=subprocess.PIPE,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        ) as proc,
    ):
        time.sleep(4)
        start = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    assert time.perf_counter() - start < 5  # target 2 s; slack for a loaded CI machine
    assert proc.returncode == 130
    assert out.read_bytes() == b""


@pytest.mark.parametrize("method", ["robust-quadric", "auto"])
def test_calibration_json_is_byte_identical_across_runs(capsys, tmp_path, log_csv, method):
    """The whole `fit -o` pipeline (fit, quality assessment, JSON); de: tests/methods."""
    texts = []
    for i in range(2):
        path = tmp_path / f"cal{i}.json"
        assert main(["fit", str(log_csv), "--method", method, "-o", str(path)]) == 0
        texts.append(path.read_bytes())
    assert texts[0] == texts[1]


_JSON = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=20,
)
_KEYS = ["format_version", "hard_iron_offset", "soft_iron_matrix", "success", "unit", "frame"]


@settings(max_examples=200, deadline=None)
@given(
    doc=st.fixed_dictionaries(
        {"format_version": st.sampled_from([1, 1, 0, 2, "1", True])},
        optional={k: _JSON for k in _KEYS[1:]},
    )
)
def test_fuzz_calibration_json_reader(doc):
    """Any document is a Calibration or an InputError, never another exception."""
    try:
        cal = Calibration.from_json_text(json.dumps(doc))
    except MagfitError as exc:  # InputError or FormatVersionError: a message, no crash
        assert str(exc)
        return
    assert cal.soft_iron_matrix.shape == (3, 3)


@settings(max_examples=100, deadline=None)
@given(text=st.text(max_size=200))
def test_fuzz_calibration_json_text(text):
    try:
        Calibration.from_json_text(text)
    except MagfitError as exc:
        assert str(exc)


@pytest.mark.parametrize(
    "doc",
    [
        '{"format_version": 1, "hard_iron_offset": [0,0,0], "soft_iron_matrix": '
        '[[1,0,0],[0,1,0],[0,0,1]], "success": "false"}',
        "[" * 100_000 + "]" * 100_000,
        '{"format_version": 1, "hard_iron_offset": [1e300,0,0], "soft_iron_matrix": '
        "[[1,0,0],[0,1,0],[0,0,1]]}",
        '{"format_version": 1, "hard_iron_offset": [0,0,0], "soft_iron_matrix": '
        "[[-1,0,0],[0,1,0],[0,0,1]]}",
    ],
)
def test_hostile_calibration_files(capsys, tmp_path, log_csv, doc):
    cal = tmp_path / "cal.json"
    cal.write_text(doc)
    _exit_2_one_line(capsys, ["apply", cal, log_csv, "-o", tmp_path / "o.csv"])
    assert not (tmp_path / "o.csv").exists()
