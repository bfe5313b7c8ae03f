"""The fleet table: typed columns, Parquet and CSV parts, no overwrite, crash-safe parts."""

from __future__ import annotations

import math
import time

import pandas as pd
import pytest

import magfit
from magfit.batch.table import (
    COLUMNS,
    PartitionWriter,
    done_hashes,
    frame,
    read_table,
    table_format,
)


def _rows(n, start=0):
    return [
        {
            "path": f'odd, "name"\n{i}.csv',
            "sha256": f"{i:064x}",
            "instance": i % 2 if i % 3 else None,
            "success": bool(i % 2),
            "offset_x": float(i),
            "predicted_heading_error_deg": math.inf if i == 1 else 0.5,
            "error": None if i % 2 else f"bad; file {i}",
        }
        for i in range(start, start + n)
    ]


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_parts_read_back_as_the_same_typed_table(tmp_path, suffix):
    out = tmp_path / f"fleet{suffix}"
    writer = PartitionWriter(out, rows=3)
    for row in _rows(7):
        writer.add([row])
    writer.flush()
    assert [p.name for p in writer.written] == [f"part-0000{k}{suffix}" for k in range(3)]
    back = read_table(out)
    pd.testing.assert_frame_equal(back, frame(_rows(7)))
    assert list(back.columns) == list(COLUMNS)
    assert back.loc[1, "predicted_heading_error_deg"] == math.inf
    assert pd.isna(back.loc[0, "instance"]) and back.loc[1, "instance"] == 1


def test_a_crash_loses_at_most_the_part_being_filled(tmp_path):
    out = tmp_path / "fleet.parquet"
    writer = PartitionWriter(out, rows=3)
    writer.add(_rows(7))  # no flush: the process "dies" here
    assert len(read_table(out)) == 6
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary left


def test_an_old_part_is_written_on_tick(tmp_path):
    out = tmp_path / "fleet.csv"
    writer = PartitionWriter(out, rows=1000, seconds=0.05)
    writer.add(_rows(2))
    assert writer.written == []
    time.sleep(0.06)
    writer.tick()
    assert len(read_table(out)) == 2


def test_an_existing_output_needs_resume_or_force(tmp_path):
    out = tmp_path / "fleet.parquet"
    first = PartitionWriter(out, rows=2)
    first.add(_rows(4))
    with pytest.raises(magfit.InputError, match="--resume"):
        PartitionWriter(out)
    again = PartitionWriter(out, rows=2, resume=True)
    again.add(_rows(2, start=4))
    assert [p.name for p in again.written] == ["part-00002.parquet"]
    assert len(read_table(out)) == 6
    assert done_hashes(out) == frozenset(f"{i:064x}" for i in range(6))
    PartitionWriter(out, force=True)
    assert len(read_table(out)) == 0
    with pytest.raises(magfit.InputError, match="exclude"):
        PartitionWriter(out, resume=True, force=True)


def test_a_folder_with_other_files_or_a_plain_file_is_never_touched(tmp_path):
    out = tmp_path / "fleet.csv"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(magfit.InputError, match="not parts"):
        PartitionWriter(out, force=True)
    assert (out / "notes.txt").read_text() == "mine"
    plain = tmp_path / "plain.csv"
    plain.write_text("t,mx\n")
    with pytest.raises(magfit.InputError, match="not a dataset folder"):
        PartitionWriter(plain, force=True)
    assert plain.read_text() == "t,mx\n"


def test_parts_of_the_other_format_are_refused(tmp_path):
    out = tmp_path / "fleet.parquet"
    out.mkdir()
    (out / "part-00000.csv").write_text("path\n")
    with pytest.raises(magfit.InputError, match="another format"):
        PartitionWriter(out, resume=True)


def test_only_parquet_and_csv_names(tmp_path):
    assert table_format("a/b.PARQUET") == ".parquet"
    with pytest.raises(magfit.InputError, match=r"\.parquet or \.csv"):
        table_format(tmp_path / "fleet.json")


def test_unknown_columns_are_a_programming_error():
    with pytest.raises(KeyError):
        frame([{"path": "a", "nope": 1}])
