"""io.csvfast: pandas' parser on line-aligned blocks in threads gives pandas' values or
gives up (NotFast), and read_csv gives the same result (or message) by the fast path,
pandas' chunks and the csv module.

The block sizes are made tiny so that rows straddle the blocks, and the pool has three
threads whatever the machine, so that blocks finish out of order; pandas' own read_csv of
the same bytes is the independent oracle."""

from __future__ import annotations

import gzip
import io
import random
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import magfit.io.csvfast as csvfast
import magfit.io.csvread as csvread
from helpers import assert_same_outcome, read_outcome
from magfit.core.errors import InputError
from magfit.io.csvread import Limits
from magfit.io.tables import read_csv

pd = pytest.importorskip("pandas")
_WORKERS = csvfast.workers  # before the fixture below replaces it


@pytest.fixture(autouse=True)
def three_threads(monkeypatch):
    """The pool has three threads on any machine (blocks finish out of order)."""
    monkeypatch.setattr(csvfast, "workers", lambda: 3)


@pytest.fixture()
def tiny_blocks(monkeypatch):
    """Blocks of 37 bytes: rows cross the reads, and a block holds a few rows."""
    monkeypatch.setattr(csvfast, "BLOCK_BYTES", 37)


def _fast(data: bytes, names: list[str], threads: int = 3) -> list[np.ndarray]:
    """float_columns over ``data`` in reads of 5 bytes, the batches joined."""
    source = io.BytesIO(data)
    batches = list(csvfast.float_columns(lambda size: source.read(5), names, threads))
    return [np.concatenate([b[i] for b in batches]) for i in range(len(names))]


def test_float_columns_equal_pandas_on_numbers_of_many_formats(monkeypatch):
    monkeypatch.setattr(csvfast, "BLOCK_BYTES", 512)
    rng = np.random.default_rng(5)
    for fmt in ("%.17g", "%.6f", "%.3e", "%.25g", "%.12g", "%d"):
        values = rng.normal(size=(500, 3)) * 10.0 ** rng.integers(-20, 15, size=(500, 3))
        if fmt == "%d":
            values = np.round(rng.normal(size=(500, 3)) * 1e9)
        lines = [",".join(fmt % v for v in row) for row in values]
        lines[7] = ",".join(["", "nan", "NA"])  # pandas' missing-value words
        lines[9] = "inf,-Infinity,1e400"
        data = ("\n".join(lines) + "\n").encode()
        mine = _fast(data, ["a", "b", "c"])
        oracle = pd.read_csv(io.BytesIO(data), header=None, names=["a", "b", "c"])
        for i, name in enumerate("abc"):
            np.testing.assert_array_equal(mine[i], oracle[name].to_numpy(dtype=float))


@pytest.mark.parametrize(
    "text",
    [
        "1,2\n3,NAN\n",  # a nan pandas reads as text
        "1,2\n3,nan(1)\n",
        '1,2\n"3",4\n',  # a quote
        "1,2\n3,4,5\n",  # a long row (pandas stops)
        "3,4,5\n1,2\n",  # a long first row (pandas warns and drops a cell)
        " \t\r\n3,4,5\n1,2\n",  # the same after a blank line
        "1,2\nTrue,4\n",  # a boolean (pandas reads 1.0)
        "True,2\nFalse,4\n",  # booleans only (typed per chunk by pandas)
        "1,2\n18446744073709551616,4\n",  # pandas reads it as text
        "1,2\n9223372036854775808,4\n",  # beyond int64: uint64
        "1,2\n3,0x10\n",
        "1,2\n3,\xe9\n",
    ],
)
def test_float_columns_give_up_where_pandas_reads_otherwise(text):
    data = text.encode("latin-1") if "\xe9" in text else text.encode()
    with pytest.raises(csvfast.NotFast):
        _fast(data, ["a", "b"])


@pytest.mark.parametrize(
    "text",
    [
        "1,2\n3\n",  # a short row (pandas pads it)
        "1,2\n   \n3,4\n",  # a line of blanks (pandas skips it)
        "1,2\n\r\n3,4\r\n",  # a blank CRLF line
        "1,2\n3,4",  # no line end at the end
        "7,-0\n1,2.5\n",  # -0 in an integer column
    ],
)
@pytest.mark.parametrize("threads", [1, 3])
def test_float_columns_read_what_pandas_reads(text, threads, monkeypatch):
    monkeypatch.setattr(csvfast, "BLOCK_BYTES", 3)
    data = text.encode()
    mine = _fast(data, ["a", "b"], threads)
    oracle = pd.read_csv(io.BytesIO(data), header=None, names=["a", "b"], index_col=False)
    for i, name in enumerate("ab"):
        np.testing.assert_array_equal(mine[i], oracle[name].to_numpy(dtype=float))


def test_blocks_end_at_line_ends_and_keep_the_order(monkeypatch):
    monkeypatch.setattr(csvfast, "BLOCK_BYTES", 64)
    data = b"".join(b"%d,%d\n" % (i, -i) for i in range(2000))
    source = io.BytesIO(data)
    blocks = list(csvfast._blocks(lambda size: source.read(size), 64))
    texts = [bytes(b) for b in blocks]
    assert b"".join(texts) == data and all(t.endswith(b"\n") for t in texts)
    mine = _fast(data, ["a", "b"], threads=3)
    np.testing.assert_array_equal(mine[0], np.arange(2000.0))
    np.testing.assert_array_equal(mine[1], -np.arange(2000.0))


def test_a_failing_block_stops_the_pool(monkeypatch):
    monkeypatch.setattr(csvfast, "BLOCK_BYTES", 16)
    data = b"".join(b"%d,1\n" % i for i in range(500)) + b"x,1\n" + b"1,1\n" * 500
    calls = []
    real = csvfast._parse
    monkeypatch.setattr(csvfast, "_parse", lambda b, n: calls.append(1) or real(b, n))
    source = io.BytesIO(data)
    with pytest.raises(csvfast.NotFast):
        for _ in csvfast.float_columns(lambda size: source.read(size), ["a", "b"], 2):
            pass
    assert len(calls) < len(data) // 16  # the blocks after the bad one are not all parsed


def test_workers_follow_the_cpus_of_the_process(monkeypatch):
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0}, raising=False)
    assert _WORKERS() == 1
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: set(range(64)), raising=False)
    assert _WORKERS() == csvfast.MAX_WORKERS


# --------------------------------------------- read_csv: the three paths give one result
def _outcome(path, *, small_bytes: int, fast: bool, monkeypatch):
    """read_csv's arrays or message and its warnings, by the fast path or as without it."""
    monkeypatch.setattr(csvread, "available", (lambda: True) if fast else (lambda: False))
    return read_outcome(path, Limits(small_bytes=small_bytes))


_same = assert_same_outcome


def _three_ways(path, monkeypatch):
    fast = _outcome(path, small_bytes=0, fast=True, monkeypatch=monkeypatch)
    _same(fast, _outcome(path, small_bytes=0, fast=False, monkeypatch=monkeypatch))
    _same(fast, _outcome(path, small_bytes=1 << 20, fast=True, monkeypatch=monkeypatch))
    return fast


def _table(rows: int, seed: int, end: str = "\n") -> str:
    rng = np.random.default_rng(seed)
    mag = rng.normal(scale=50.0, size=(rows, 3))
    lines = ["t,mx,my,mz,temp"] + [
        f"{i * 0.01:.2f},{float(a)!r},{b:.6f},{c:.4e},{20 + i % 7}"
        for i, (a, b, c) in enumerate(mag)
    ]
    return end.join(lines) + end


@pytest.mark.usefixtures("tiny_blocks")
@pytest.mark.parametrize("end", ["\n", "\r\n"])
def test_fast_path_is_taken_and_equals_pandas(tmp_path, monkeypatch, end):
    path = tmp_path / "f.csv"
    text = _table(300, 1, end)
    path.write_bytes(text.encode())

    def refuse(*args, **kwargs):
        raise AssertionError("pandas' chunks used for a plain numeric file")

    with monkeypatch.context() as m:
        m.setattr(csvread.CsvStream, "chunks", refuse)
        rec = read_csv(path, limits=Limits(small_bytes=0))
    oracle = pd.read_csv(io.StringIO(text))  # independent: pandas on the same text
    np.testing.assert_array_equal(rec.mag, oracle[["mx", "my", "mz"]].to_numpy())
    np.testing.assert_array_equal(rec.t, oracle["t"].to_numpy())
    np.testing.assert_array_equal(rec.extra["temp"], oracle["temp"].to_numpy(dtype=float))
    _three_ways(path, monkeypatch)


@pytest.mark.usefixtures("tiny_blocks")
def test_bad_cell_in_the_last_block_is_named_with_its_row(tmp_path, monkeypatch):
    lines = _table(400, 2).splitlines()
    lines[-1] = lines[-1].replace(lines[-1].split(",")[2], "1.5x", 1)
    path = tmp_path / "b.csv"
    path.write_text("\n".join(lines) + "\n")
    result, _ = _three_ways(path, monkeypatch)
    assert result[0] == "error"
    assert "'1.5x'" in result[1] and "(data row 400)" in result[1], result[1]


@pytest.mark.usefixtures("tiny_blocks")
@pytest.mark.parametrize(
    "change",
    [
        lambda text: "\ufeff" + text,  # a BOM
        lambda text: text.replace("\n", "\n\n", 50),  # blank lines
        lambda text: text.rstrip("\n"),  # no line end at the end
        lambda text: text.replace(",20,", ',"20",', 3),  # quoted numbers
        lambda text: text.replace(",21\n", ",NAN\n", 1),  # a nan pandas keeps as text
        lambda text: text.replace(",22\n", ",True\n"),  # an extra column not numeric
        lambda text: text.replace(",23\n", ",23,1\n", 1),  # a longer row
        lambda text: text.replace(",24\n", "\n", 1),  # a shorter row
        lambda text: text.replace(",25\n", ",-0\n"),  # -0 in a column of integers
        lambda text: text.replace(",26\n", ",9007199254740993\n", 1),  # beyond 2**53
    ],
)
def test_hostile_changes_give_one_result_by_every_path(tmp_path, monkeypatch, change):
    path = tmp_path / "h.csv"
    path.write_bytes(change(_table(300, 3)).encode())
    _three_ways(path, monkeypatch)


@pytest.mark.usefixtures("tiny_blocks")
def test_gzip_and_limits_by_the_fast_path(tmp_path, monkeypatch):
    text = _table(500, 4)
    path = tmp_path / "z.csv.gz"
    path.write_bytes(gzip.compress(text.encode()))
    result, _ = _three_ways(path, monkeypatch)
    assert result[0] == "ok" and len(result[1]["mag"]) == 500
    bad = text.rsplit("\n", 2)[0] + "\n9,1,x,3,4\n"  # the fast path gives up at the end
    path.write_bytes(gzip.compress(bad.encode()))
    result, _ = _three_ways(path, monkeypatch)  # the gzip file rewound and read again
    assert "'x'" in result[1] and "(data row 500)" in result[1], result
    plain = tmp_path / "p.csv"
    plain.write_text(text)
    monkeypatch.setattr(csvread, "available", lambda: True)
    with pytest.raises(InputError, match="more than 100 data rows"):
        read_csv(plain, limits=Limits(small_bytes=0, max_rows=100))
    long = text.replace("\n", "\n" + "1" * 300 + ",1,2,3,4\n", 1)  # a long number
    plain.write_text(long)
    with pytest.raises(InputError, match="a line longer than 200 bytes"):
        read_csv(plain, limits=Limits(small_bytes=0, max_line_bytes=200))


def test_stdin_is_not_read_twice(tmp_path, monkeypatch):
    text = _table(200, 5).replace(",20\n", ",x\n")  # the fast path would give up
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(text.encode())))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = read_csv("-", limits=Limits(small_bytes=0))
    assert len(rec) == 200 and "temp" not in rec.extra


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    rows=st.lists(
        st.lists(
            st.one_of(
                st.floats(allow_nan=False, width=64).map(repr),
                st.integers(-(10**20), 10**20).map(str),
                st.sampled_from(["", "nan", "NA", "inf", "-inf", " 1.5", "1e5", "-0", "x"]),
            ),
            min_size=4,
            max_size=4,
        ),
        min_size=1,
        max_size=40,
    ),
    crlf=st.booleans(),
)
def test_random_tables_give_one_result_by_every_path(tmp_path, monkeypatch, rows, crlf):
    monkeypatch.setattr(csvfast, "BLOCK_BYTES", 41)
    end = "\r\n" if crlf else "\n"
    path = tmp_path / f"r{random.random()}.csv"
    path.write_bytes((end.join(["t,mx,my,mz"] + [",".join(r) for r in rows]) + end).encode())
    _three_ways(path, monkeypatch)


def test_fast_path_grows_the_arrays_past_a_low_estimate(tmp_path, monkeypatch):
    monkeypatch.setattr(csvfast, "BLOCK_BYTES", 512)  # about 12 batches
    monkeypatch.setattr(csvread._Capped, "rows_estimate", lambda self: 10)
    text = _table(150, 6)
    path = tmp_path / "g.csv"
    path.write_text(text)
    batches = []
    real = csvfast.float_columns

    def counted(*args):
        for batch in real(*args):
            batches.append(len(batch[0]))
            yield batch

    monkeypatch.setattr(csvread, "float_columns", counted)
    rec = read_csv(path, limits=Limits(small_bytes=0))
    assert len(batches) > 3 and sum(batches) == 150
    oracle = pd.read_csv(io.StringIO(text))
    np.testing.assert_array_equal(rec.mag, oracle[["mx", "my", "mz"]].to_numpy())
