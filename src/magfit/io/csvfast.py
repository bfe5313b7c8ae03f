r"""The fast path of the CSV reader: pandas' parser on line-aligned blocks, in threads.

A large table of numbers is cut into blocks of about :data:`BLOCK_BYTES` (8 MiB) that end
at a line end, and each block is parsed by :func:`pandas.read_csv` (its C parser, which
releases the GIL while it tokenises and converts) in a pool of :func:`workers` threads;
the blocks' columns come back in file order. The bytes come from the bounded reader of
:mod:`magfit.io.csvread`, so its limits hold as on the other paths, and at most
``workers + 1`` blocks are in flight (bounded memory). Its time against a plain
:func:`pandas.read_csv` is in docs/performance.md "Large CSV files".

The parser is the one of the chunk reader, called the same way, so the values are its
values; what a cut into blocks could change is refused with :class:`NotFast`, and the
caller then reads the file again by the chunk reader (pandas' chunks on one stream),
whose result and messages are the ones given. It gives up on:

* a quote (a quoted cell may hold a line end, which the cut would split);
* a row with more cells than the header (pandas warns, or stops, by the row's place);
* a column that is not numeric in a block, including booleans and integers beyond
  int64 (pandas types a column per chunk, and the blocks are not the chunks);
* anything pandas' parser refuses (text that is not UTF-8, a malformed row).

One difference remains, as between any two chunkings by pandas: a column read as
integers in one block and as floats in the chunk reader's chunk turns ``-0`` into
``0.0`` in the first and ``-0.0`` in the second (equal as numbers).
"""

from __future__ import annotations

import io
import os
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

__all__ = ["BLOCK_BYTES", "MAX_WORKERS", "NotFast", "available", "float_columns", "workers"]

#: Bytes per block (8 MiB: on 5,000,000 rows 2 MiB blocks took 1.4× the wall time, 16 MiB
#: the same as 8; see docs/performance.md).
BLOCK_BYTES = 8 << 20
#: Threads at most: the parse is memory bound past a few cores.
MAX_WORKERS = 4
#: pandas' dtype kinds kept: floats and int64 (read as float64, as the chunk reader does).
_NUMERIC_KINDS = "fi"


class NotFast(Exception):
    r"""The fast path cannot promise the chunk reader's result for this text.

    Internal: the caller reads the file again by the chunk reader. Not an error of the
    input (the chunk reader decides that).
    """


def available() -> bool:
    r"""Whether the fast path may run: pandas is a dependency, so always (kept as the
    one switch that tests and benchmarks turn off to time the chunk reader alone)."""
    return True


def workers() -> int:
    r"""Threads of the pool: the CPUs this process may run on, at most :data:`MAX_WORKERS`."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        cpus = os.cpu_count() or 1
    return max(1, min(MAX_WORKERS, cpus))


class _Block(io.RawIOBase):
    r"""One block of text as a binary file for pandas, read without joining its parts.

    The block is the partial line ``head`` carried from the read before (no line end in
    it) followed by ``data[:end]`` (``end`` just after a line end, or the end of the
    text). pandas' parser reads it a few hundred KiB at a time, so the block is never
    copied whole (a join of 8 MiB per block cost the reading thread 0.05 s on
    5,000,000 rows).
    """

    def __init__(self, head: bytes, data: bytes, end: int) -> None:
        super().__init__()
        self._head, self._data, self._end = head, data, end
        self._pos = 0  # in the concatenation head + data[:end]

    def readable(self) -> bool:
        return True

    def read(self, size: int | None = -1) -> bytes:
        n_head, total = len(self._head), len(self._head) + self._end
        stop = total if size is None or size < 0 else min(total, self._pos + size)
        start, self._pos = self._pos, stop
        if start >= n_head:
            return self._data[start - n_head : stop - n_head]
        return self._head[start:stop] + self._data[: max(stop - n_head, 0)]

    def readinto(self, buffer: Any) -> int:
        data = self.read(len(buffer))
        buffer[: len(data)] = data
        return len(data)

    def __bytes__(self) -> bytes:
        return self._head + self._data[: self._end]

    def first_row(self) -> bytes | None:
        """The first line that is not blank (``None``: blank lines only).

        A line of blanks, tabs and a CR is blank: pandas skips it.
        """
        data, end = self._data, self._end
        start, head = 0, self._head  # the carried part belongs to the first line only
        while start < end or head:
            stop = data.find(b"\n", start, end)
            stop = end if stop == -1 else stop
            line = head + data[start:stop]
            if line.strip(b" \t\r"):
                return line
            start, head = stop + 1, b""
        return None


def _parse(block: _Block, names: list[str]) -> list[np.ndarray]:
    """One block's float64 columns, or :class:`NotFast`."""
    import pandas as pd

    first = block.first_row()
    if first is None:  # blank lines only: pandas skips them
        return [np.empty(0) for _ in names]
    # pandas warns (and drops cells) for a long first row of a parse and stops at a later
    # one; the blocks are not the chunk reader's parses, so both are refused (no quotes
    # are in a block: every comma separates cells)
    if first.count(b",") >= len(names):
        raise NotFast("a row longer than the header")
    try:
        frame = pd.read_csv(block, header=None, names=names, index_col=False, encoding="utf-8")
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise NotFast(type(exc).__name__) from None
    out = []
    for name in names:
        column = frame[name]
        if column.dtype.kind not in _NUMERIC_KINDS:
            raise NotFast("a column that is not numeric in a block")
        out.append(column.to_numpy(dtype=float))
    return out


def _blocks(read: Callable[[int], bytes], size: int) -> Iterator[_Block]:
    """The text ``read`` returns, cut after a line end about every ``size`` bytes."""
    rest = b""
    while True:
        data = read(size)
        if b'"' in data:
            raise NotFast("a quote")
        if not data:
            if rest.strip(b" \t\r\n"):
                yield _Block(b"", rest, len(rest))
            return
        cut = data.rfind(b"\n") + 1
        if not cut:  # no line end: a long line, bounded by the reader's line limit
            rest += data
            continue
        yield _Block(rest, data, cut)
        rest = data[cut:]


def float_columns(
    read: Callable[[int], bytes], names: list[str], threads: int | None = None
) -> Iterator[list[np.ndarray]]:
    r"""The rows of the text ``read()`` returns, in batches of float64 columns.

    Parameters
    ----------
    read : callable
        ``read(size)`` returns about ``size`` next bytes of the text after the header
        (``b""`` at the end); it enforces the reader's limits (its errors are raised as
        they are).
    names : list of str
        The header's names.
    threads : int, optional
        Threads of the pool (default :func:`workers`); 1 parses in the calling thread.

    Yields
    ------
    list of ndarray, shape (n,)
        float64, one per name, in file order; one batch per block.

    Raises
    ------
    NotFast
        See the module docstring.
    """
    threads = workers() if threads is None else threads
    blocks = _blocks(read, BLOCK_BYTES)
    if threads <= 1:
        for block in blocks:
            yield _parse(block, names)
        return
    pool = ThreadPoolExecutor(threads, thread_name_prefix="magfit-csv")
    pending: deque[Future] = deque()
    try:
        for block in blocks:
            pending.append(pool.submit(_parse, block, names))
            del block
            if len(pending) > threads:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        for future in pending:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)
