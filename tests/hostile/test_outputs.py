"""Outputs under hostile and careless use: no input lost, special files kept, modes kept."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading

import numpy as np
import pytest

from magfit.cli.main import main
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.files import atomic_write_text, protect_inputs


@pytest.fixture()
def cal_file(tmp_path, log_csv):
    path = tmp_path / "cal.json"
    assert main(["fit", str(log_csv), "-o", str(path)]) == 0
    return path


def _one_line_exit_2(capsys, argv):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "internal error" not in err, err
    return err


@pytest.mark.parametrize("spell", ["same", "dot", "symlink", "hardlink"])
@pytest.mark.parametrize("command", ["apply", "fit", "report", "export"])
def test_output_equal_to_an_input_is_refused(capsys, tmp_path, log_csv, cal_file, command, spell):
    victim = log_csv if command in ("apply", "fit", "report") else cal_file
    target = {
        "same": victim,
        "dot": tmp_path / "." / victim.name,
        "symlink": tmp_path / "link",
        "hardlink": tmp_path / "hard",
    }[spell]
    if spell == "symlink":
        target.symlink_to(victim)
    if spell == "hardlink":
        os.link(victim, target)
    before = victim.read_bytes()
    argv = {
        "apply": ["apply", cal_file, log_csv, "-o", target],
        "fit": ["fit", log_csv, "-o", target],
        "report": ["report", cal_file, log_csv, "-o", target],
        "export": ["export", cal_file, "--format", "json", "-o", target],
    }[command]
    err = _one_line_exit_2(capsys, argv)
    assert "is the input" in err
    assert victim.read_bytes() == before


def test_protect_inputs_guards_the_library_writers(tmp_path):
    path = tmp_path / "keep.json"
    path.write_text("x")
    with protect_inputs([path]), pytest.raises(InputError, match="is the input"):
        Calibration(np.zeros(3), np.eye(3)).to_json(path)
    assert path.read_text() == "x"


def test_fifo_is_written_in_place(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = {}

    def drain():
        with open(fifo, "rb") as handle:
            got["data"] = handle.read()

    reader = threading.Thread(target=drain)
    reader.start()
    atomic_write_text(fifo, "hello\n")
    reader.join(5)
    assert got["data"] == b"hello\n"
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_symlink_to_a_device_stays(tmp_path):
    link = tmp_path / "null"
    link.symlink_to(os.devnull)
    atomic_write_text(link, "x")
    assert link.is_symlink() and stat.S_ISCHR(os.stat(os.devnull).st_mode)


def test_symlink_to_a_file_keeps_the_link_and_mode(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    real.chmod(0o600)
    link = tmp_path / "link.json"
    link.symlink_to(real)
    atomic_write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"
    assert stat.S_IMODE(real.stat().st_mode) == 0o600


def test_existing_mode_is_kept(tmp_path, log_csv):
    out = tmp_path / "cal.json"
    out.write_text("{}")
    out.chmod(0o600)
    assert main(["fit", str(log_csv), "-o", str(out)]) == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    assert Calibration.from_json(out).success


def test_dash_output_is_stdout(tmp_path, cal_file, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = subprocess.run(
        [sys.executable, "-m", "magfit", "export", str(cal_file), "--format", "matlab", "-o", "-"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0 and "expmfs = " in res.stdout
    assert not (tmp_path / "-").exists()


def test_dash_input_is_stdin(log_csv, tmp_path):
    with open(log_csv, "rb") as stdin:
        res = subprocess.run(
            [sys.executable, "-m", "magfit", "fit", "-", "--json"],
            stdin=stdin,
            capture_output=True,
            text=True,
        )
    assert res.returncode == 0, res.stderr
    assert Calibration.from_json_text(res.stdout).n_samples == 300


def test_failed_fit_keeps_an_existing_output(capsys, tmp_path, cal_file):
    line = tmp_path / "line.csv"
    pts = np.outer(np.linspace(-1, 1, 200), [1.0, 2.0, 3.0])
    line.write_text("mx,my,mz\n" + "\n".join(",".join(f"{v:.6f}" for v in p) for p in pts))
    before = cal_file.read_bytes()
    code = main(["fit", str(line), "-o", str(cal_file)])
    err = capsys.readouterr().err
    assert code in (1, 2)
    if code == 1:
        assert "not written" in err
    assert cal_file.read_bytes() == before


def test_interrupted_write_leaves_no_partial_file(tmp_path, monkeypatch):
    target = tmp_path / "out.json"

    def boom(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(target, "x" * 1000)
    assert list(tmp_path.iterdir()) == []


def test_dash_calibration_is_stdin(cal_file):
    with open(cal_file, "rb") as stdin:
        res = subprocess.run(
            [sys.executable, "-m", "magfit", "export", "-", "--format", "matlab"],
            stdin=stdin,
            capture_output=True,
            text=True,
        )
    assert res.returncode == 0 and "expmfs = " in res.stdout, res.stderr
