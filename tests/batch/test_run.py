"""magfit.batch.run and write: the Python API, --resume, the real recordings."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import pandas as pd
import pytest

import magfit
import magfit.batch
from magfit.attitude.field import choose_field
from magfit.batch.table import COLUMNS
from magfit.io.tables import read_any
from magfit.methods.calibrate import calibrate


def test_the_facade_and_the_table_schema(serial_table):
    code = "import magfit; print(callable(magfit.batch.run), 'batch' in dir(magfit))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "True"]
    assert list(serial_table.columns) == list(COLUMNS)
    assert len(serial_table) == 200


def test_resume_adds_nothing_on_a_second_run(fleet_inputs, fleet_options, tmp_path):
    out = tmp_path / "fleet.parquet"
    first = magfit.batch.write(fleet_inputs, out, workers=2, partition_rows=64, **fleet_options)
    assert first.n_files == 200 and first.n_parts == 4 and first.n_skipped == 0
    again = magfit.batch.write(fleet_inputs, out, workers=2, resume=True, **fleet_options)
    assert (again.n_files, again.n_rows, again.n_parts, again.n_skipped) == (0, 0, 0, 200)
    table = magfit.batch.read_table(out)
    assert len(table) == 200 and table["path"].is_unique


def test_resume_on_a_local_cluster_adds_nothing(fleet, fleet_options, tmp_path):
    pytest.importorskip("distributed")
    folder, _ = fleet
    inputs = [str(folder / "dev01*" / "*.csv")]
    out = tmp_path / "fleet.parquet"
    first = magfit.batch.write(inputs, out, scheduler="local:2", **fleet_options)
    again = magfit.batch.write(inputs, out, scheduler="local:2", resume=True, **fleet_options)
    assert first.n_files == 30 and (again.n_files, again.n_skipped) == (0, 30)


def test_resume_adds_only_new_files(fleet, fleet_options, tmp_path):
    folder, _ = fleet
    out = tmp_path / "fleet.csv"
    magfit.batch.write([str(folder / "dev00*" / "*.csv")], out, workers=1, **fleet_options)
    before = magfit.batch.read_table(out)
    summary = magfit.batch.write(
        [str(folder / "dev0[01]*" / "*.csv")], out, workers=1, resume=True, **fleet_options
    )
    after = magfit.batch.read_table(out)
    assert summary.n_files == len(after) - len(before) == 30
    pd.testing.assert_frame_equal(after.iloc[: len(before)], before)


def test_an_existing_output_is_not_replaced_unless_forced(fleet, fleet_options, tmp_path):
    folder, _ = fleet
    out = tmp_path / "fleet.parquet"
    inputs = [str(folder / "dev000" / "*.csv")]
    magfit.batch.write(inputs, out, workers=1, **fleet_options)
    with pytest.raises(magfit.InputError, match="--resume"):
        magfit.batch.write(inputs, out, workers=1, **fleet_options)
    summary = magfit.batch.write(inputs, out, workers=1, force=True, **fleet_options)
    assert summary.n_rows == 3 and len(magfit.batch.read_table(out)) == 3


def test_unknown_options_are_refused():
    with pytest.raises(magfit.InputError, match="unknown batch option"):
        magfit.batch.run(["x.csv"], metod="quadric")


def test_the_real_recordings_through_batch(data_dir):
    files = sorted(p for p in data_dir.rglob("*") if p.name.endswith((".csv.gz", ".ulg")))
    table = magfit.batch.run([str(data_dir / "**" / "*.csv.gz"), str(data_dir / "**" / "*.ulg")])
    assert sorted(table["path"]) == sorted(map(str, files))
    for path, digest in zip(table["path"], table["sha256"], strict=True):
        with open(path, "rb") as handle:
            assert digest == hashlib.sha256(handle.read()).hexdigest()
    errors = table[table["error"].notna()]
    # the IMU-only halves of the sunsided recordings have no magnetometer columns
    imu_only = errors["path"].str.endswith("__imu_native.csv.gz")
    assert errors.loc[imu_only, "error"].str.contains("missing magnetometer").all()
    done = table[table["error"].isna()]
    assert len(done) >= 20 and done["verdict"].notna().all()
    by_name = done.set_index(done["path"].str.rsplit("/", n=1).str[-1])
    # each row is what `magfit fit` gives on that file (the same read, fit and judge)
    sphere = next(p for p in files if p.name == "full-sphere.csv.gz")
    rec_unit = read_any(sphere).unit
    cal, quality = calibrate(read_any(sphere), "quadric", choose_field(unit=rec_unit))
    row = by_name.loc["full-sphere.csv.gz"]
    assert row["verdict"] == quality.verdict
    assert row["predicted_heading_error_deg"] == pytest.approx(
        quality.predicted_heading_error_deg, rel=1e-9
    )
    assert row["offset_x"] == pytest.approx(cal.hard_iron_offset[0], rel=1e-9)
    # a magnet attached 1 cm from the sensor is never a good calibration
    assert by_name.loc["32_disturbed_attached_magnet_1cm.csv.gz", "verdict"] != "good"


def test_a_progress_bar_when_asked(fleet, fleet_options, tmp_path, capsys):
    pytest.importorskip("tqdm")
    folder, _ = fleet
    inputs = [str(folder / "dev000" / "*.csv")]
    magfit.batch.write(inputs, tmp_path / "a.csv", workers=1, show_progress=True, **fleet_options)
    assert "batch" in capsys.readouterr().err
    magfit.batch.write(inputs, tmp_path / "b.csv", workers=1, show_progress=False, **fleet_options)
    assert capsys.readouterr().err == ""
