"""Hostile and careless inputs: bombs, caps, duplicate names, bad cells, masked arrays."""

from __future__ import annotations

import gzip
import time
import warnings

import numpy as np
import pytest

import magfit
from helpers import ellipsoid_data
from magfit.cli.main import main
from magfit.core.errors import InputError, MagfitWarning
from magfit.io.csvread import Limits
from magfit.io.tables import read_csv, read_table


def _exit_2_one_line(capsys, argv) -> str:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "internal error" not in err, err
    assert len(err) < 600, err
    return err


def test_nul_bomb_refused_fast(capsys, tmp_path):
    path = tmp_path / "bomb.csv.gz"
    path.write_bytes(gzip.compress(b"\0" * (64 << 20), 9))
    start = time.perf_counter()
    err = _exit_2_one_line(capsys, ["fit", path])
    assert "NUL" in err and time.perf_counter() - start < 10


def test_valid_rows_bomb_refused_by_ratio(capsys, tmp_path):
    path = tmp_path / "rows.csv.gz"
    path.write_bytes(gzip.compress(b"t,mx,my,mz\n" + b"0.1,1.5,2.5,3.5\n" * (4 << 20), 9))
    err = _exit_2_one_line(capsys, ["fit", path])
    assert "expand more than" in err


@pytest.mark.parametrize(
    "limits, match",
    [
        (Limits(max_rows=10), "more than 10 data rows"),
        (Limits(max_bytes=1000), "more than 1000 bytes"),
        (Limits(max_line_bytes=20), "line longer than 20 bytes"),
    ],
)
def test_limits_are_configurable(tmp_path, limits, match):
    path = tmp_path / "x.csv"
    path.write_text("t,mx,my,mz\n" + "0.123456,1.123456,2.123456,3.123456\n" * 200)
    with pytest.raises(InputError, match=match):
        read_csv(path, limits=limits)


def test_huge_cell_is_quoted_short(capsys, tmp_path):
    path = tmp_path / "cell.csv"
    path.write_text("t,mx,my,mz\n0," + "7" * 5_000_000 + ",1,2\n")
    _exit_2_one_line(capsys, ["fit", path])


def test_bad_cell_is_escaped_and_cut(capsys, tmp_path):
    path = tmp_path / "bad.csv"
    cell = "\x1b[31mred\r" + "y" * 500
    path.write_text(f't,mx,my,mz\n0,1,2,3\n1,"{cell}",2,3\n')
    err = _exit_2_one_line(capsys, ["fit", path])
    assert "\x1b" not in err and "\\x1b" in err and "data row 2" in err
    assert "y" * 100 not in err


@pytest.mark.parametrize(
    "header", ["mx,t,mx,my,mz", "t,mx,my,mz,mx", "t, mx ,my,mz,mx", "t,mx,my,mz,mx.1,mx"]
)
def test_duplicate_names_found_on_the_raw_header(tmp_path, header):
    path = tmp_path / "dup.csv"
    n = header.count(",") + 1
    path.write_text(header + "\n" + ",".join(["1"] * n) + "\n")
    with pytest.raises(InputError, match="duplicate column name"):
        read_csv(path)
    with pytest.raises(InputError, match="duplicate column name"):
        read_table(path, as_text=True)


def test_file_name_with_control_characters(capsys, tmp_path):
    err = _exit_2_one_line(capsys, ["fit", tmp_path / "a\nb\x1b.csv"])
    assert "a\\nb\\x1b.csv" in err


def test_chunks_give_the_same_recording(tmp_path):
    mag = ellipsoid_data(2500, noise=0.3)
    path = tmp_path / "x.csv"
    body = "\n".join(
        f"{i},{float(x)!r},{float(y)!r},{float(z)!r}" for i, (x, y, z) in enumerate(mag)
    )
    path.write_text("t,mx,my,mz\n" + body + "\n1e9,nan,1,2\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        small = read_csv(path, limits=Limits(chunk_rows=7))
    assert sum("dropped 1 of 2501" in str(w.message) for w in caught) == 1
    np.testing.assert_array_equal(small.mag, mag)
    np.testing.assert_array_equal(small.t, np.arange(2500.0))


def test_masked_rows_are_dropped_and_counted():
    clean = ellipsoid_data(400, noise=0.2)
    mag = np.ma.masked_array(clean.copy(), mask=np.zeros_like(clean, dtype=bool))
    mag.data[:100] += 5000.0  # disturbed rows, hidden by the mask
    mag.mask[:100, 0] = True
    with pytest.warns(MagfitWarning, match="dropped 100 of 400 masked rows"):
        cal = magfit.fit(mag, "quadric", field_strength=507.7)
    ref = magfit.fit(clean[100:], "quadric", field_strength=507.7)
    assert cal.n_samples == 300
    assert cal.allclose(ref, rtol=1e-9)
    out = cal.apply(mag)
    assert np.ma.isMaskedArray(out) and out.mask[:100].all() and not out.mask[100:].any()
