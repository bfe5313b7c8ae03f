"""``magfit batch``: exit codes, one-line errors, --resume/--force, --report, same fit as fit."""

from __future__ import annotations

import json

import numpy as np
import pytest

import magfit.batch
from helpers import ellipsoid_data
from magfit.cli.main import main
from magfit.core.calibration import Calibration
from magfit.core.recording import Recording
from magfit.io.tables import write_csv


@pytest.fixture
def logs(tmp_path):
    folder = tmp_path / "logs"
    for i in range(6):
        rec = Recording(mag=ellipsoid_data(300, noise=1.0, seed=i), unit="mG")
        path = folder / f"unit{i}" / "cal.csv"
        path.parent.mkdir(parents=True)
        write_csv(rec, path)
    (folder / "unit0" / "broken.csv").write_text("mx,my,mz\n1,2\n")
    return folder


def test_batch_writes_the_table_and_resume_adds_nothing(logs, tmp_path, capsys):
    out = tmp_path / "fleet.csv"
    args = ["batch", str(logs / "**" / "*.csv"), "-o", str(out), "--workers", "1"]
    assert main([*args, "--unit", "mG", "--device-pattern", r"unit(\d)"]) == 0
    text = capsys.readouterr().out
    assert "7 files" in text and "1 errors" in text
    table = magfit.batch.read_table(out)
    assert len(table) == 7 and sorted(table["device_id"].dropna()) == [*"012345"]
    assert main([*args, "--resume"]) == 0
    assert "0 files (7 already in the output)" in capsys.readouterr().out
    assert len(magfit.batch.read_table(out)) == 7


def test_an_existing_output_is_a_usage_error_unless_forced(logs, tmp_path, capsys):
    out = tmp_path / "fleet.parquet"
    args = ["batch", str(logs / "**" / "*.csv"), "-o", str(out), "--workers", "1"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("magfit: error: ") and err.count("\n") == 1 and "--force" in err
    assert main([*args, "--force"]) == 0


def test_usage_errors_are_one_line_exit_2(logs, tmp_path, capsys):
    cases = [
        ["batch", str(logs / "**" / "*.bag"), "-o", str(tmp_path / "a.csv")],
        ["batch", str(logs / "**" / "*.csv"), "-o", str(tmp_path / "a.json")],
        ["batch", str(logs), "-o", str(tmp_path / "b.csv"), "--scheduler", "local:0"],
    ]
    for argv in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("magfit: error: ") and err.count("\n") == 1
    with pytest.raises(SystemExit) as exc:
        main(["batch", "x.csv", "-o", "y.csv", "--workers", "2", "--scheduler", "local:2"])
    assert exc.value.code == 2


def test_every_file_failing_is_exit_1(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("mx\n1\n")
    assert main(["batch", str(bad), "-o", str(tmp_path / "f.csv"), "--workers", "1"]) == 1
    assert "1 errors" in capsys.readouterr().out


def test_batch_fits_as_fit_does(logs, tmp_path, capsys):
    path = logs / "unit3" / "cal.csv"
    cal_path = tmp_path / "cal.json"
    opts = ["--unit", "mG", "--method", "auto", "--target-deg", "2"]
    assert main(["fit", str(path), "-o", str(cal_path), *opts]) == 0
    out = tmp_path / "one.parquet"
    assert main(["batch", str(path), "-o", str(out), "--workers", "1", *opts]) == 0
    capsys.readouterr()
    cal = Calibration.from_dict(json.loads(cal_path.read_text()))
    row = magfit.batch.read_table(out).iloc[0]
    assert (
        row["method"] == cal.method and row["model"] == cal.diagnostics["auto"]["choice"]["model"]
    )
    np.testing.assert_array_equal(row[["offset_x", "offset_y", "offset_z"]], cal.hard_iron_offset)
    assert row["verdict"] == cal.diagnostics["quality"]["verdict"]


def test_report_is_written(logs, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out, report = tmp_path / "fleet.parquet", tmp_path / "fleet.html"
    argv = ["batch", str(logs / "**" / "*.csv"), "-o", str(out), "--report", str(report)]
    assert main([*argv, "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "verdicts:" in text and "flagged units" in text
    assert "<h2>Flagged units" in report.read_text(encoding="utf-8")


def test_the_output_is_never_an_input(logs, tmp_path, capsys):
    target = logs / "unit1" / "cal.csv"
    before = target.read_bytes()
    assert main(["batch", str(target), "-o", str(target), "--force", "--workers", "1"]) == 2
    assert "not a dataset folder" in capsys.readouterr().err
    assert target.read_bytes() == before
