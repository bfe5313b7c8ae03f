r"""Bounded reading of CSV text (plain, gzip or standard input), per docs/inputs.md "Limits".

:func:`open_csv` opens a file (``"-"``: standard input; gzip is recognised by its magic
bytes, not the name) behind a reader that counts what it hands on and stops with one
:class:`~magfit.core.errors.InputError` as soon as a limit of :class:`Limits` is
exceeded: decompressed bytes, line length (which bounds a cell), the gzip expansion
ratio past a first allowance, or a NUL byte (binary data is not CSV). So a gzip bomb is
refused after its first decompressed chunk, not after it has filled the memory.

:meth:`CsvStream.header` reads the raw header line (the names exactly as written: a
duplicate is caught here, before pandas would rename it ``mx.1``); :meth:`CsvStream.chunks`
parses the rest in chunks of :attr:`Limits.chunk_rows` rows through pandas' C parser and
enforces :attr:`Limits.max_rows`.

:meth:`CsvStream.columns` gives the rows as :class:`Columns` (one array per column: float
where every cell is a number, else the cells' text). A text of at most
:attr:`Limits.small_bytes` is parsed by the :mod:`csv` module without importing pandas
(its import costs more than parsing a few thousand rows); the typing rules are pandas'
own (the number syntax of its C parser, its default missing-value words and booleans), so
both parsers give the same columns, values and messages (tested on the same files).
With ``fast=True``, a larger text of a regular file is parsed in line-aligned blocks by
pandas' parser in threads (:mod:`magfit.io.csvfast`), which gives up (:class:`NotFast`)
wherever its result could differ from the chunks': the caller then calls
:meth:`CsvStream.rewind` and reads the chunks.
"""

from __future__ import annotations

import csv
import gzip
import io
import os
import re
import stat
import sys
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from magfit.core.errors import InputError
from magfit.core.files import STDIO, message_text
from magfit.io.csvfast import NotFast, available, float_columns

__all__ = [
    "DEFAULT_LIMITS",
    "MISSING_WORDS",
    "Columns",
    "CsvStream",
    "Limits",
    "NotFast",
    "frame_columns",
    "number_syntax",
    "open_csv",
    "typed_column",
]

_MIB = 1 << 20
_BLOCK = 4 << 20  # bytes read from the source at a time
_GZIP_MAGIC = b"\x1f\x8b"


@dataclass(frozen=True)
class Limits:
    r"""Caps of the CSV reader; an input beyond one is refused with :class:`InputError`.

    Attributes
    ----------
    max_bytes : int
        Decompressed size of the text, bytes (default 4 GiB: ~80 million rows of
        ``t,mx,my,mz``).
    max_rows : int
        Data rows (default 50 million).
    max_line_bytes : int
        Length of one line, bytes; a cell is at most this long (default 64 KiB).
    max_gzip_ratio : float
        Decompressed/compressed size of a gzip file, checked once more than
        ``ratio_allowance`` bytes are decompressed (default 100: numeric logs compress
        3-10 times; a bomb of repeated rows several hundred times).
    ratio_allowance : int
        Decompressed bytes read before the ratio is checked (default 16 MiB).
    chunk_rows : int
        Rows parsed at a time by pandas (default 1,000,000; the fast path parses
        blocks of :data:`magfit.io.csvfast.BLOCK_BYTES`).
    small_bytes : int
        A text of at most this many bytes (after the header, decompressed) is parsed
        without pandas (default 1 MiB, about 20,000 rows of ``t,mx,my,mz``; 0: always
        pandas). It changes the time only, not the result.
    """

    max_bytes: int = 4 << 30
    max_rows: int = 50_000_000
    max_line_bytes: int = 64 << 10
    max_gzip_ratio: float = 100.0
    ratio_allowance: int = 16 * _MIB
    chunk_rows: int = 1_000_000
    small_bytes: int = _MIB

    def __post_init__(self) -> None:
        for name in ("max_bytes", "max_rows", "max_line_bytes", "ratio_allowance", "chunk_rows"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise InputError(f"`Limits.{name}` must be a positive integer, got {value!r}")
        small = self.small_bytes
        if not isinstance(small, int) or isinstance(small, bool) or small < 0:
            raise InputError(f"`Limits.small_bytes` must be an integer >= 0, got {small!r}")
        if not self.max_gzip_ratio >= 1:
            raise InputError(f"`Limits.max_gzip_ratio` must be >= 1, got {self.max_gzip_ratio!r}")


#: The limits used when none are given.
DEFAULT_LIMITS = Limits()


class _Capped(io.RawIOBase):
    """A binary reader over ``source`` that enforces :class:`Limits` on what it returns."""

    def __init__(self, source: BinaryIO, raw: BinaryIO | None, name: str, limits: Limits):
        self._source = source
        self._raw = raw  # the compressed file (for the ratio), or None
        self._name = name
        self._limits = limits
        self._total = 0
        self._run = 0  # bytes since the last newline
        self._pending = b""

    def readable(self) -> bool:
        return True

    def _fail(self, what: str) -> None:
        sep = " " if what.startswith("is ") else ": "
        raise InputError(f"{self._name}{sep}{what}")

    def _check(self, chunk: bytes) -> None:
        lim = self._limits
        self._total += len(chunk)
        if b"\x00" in chunk:
            self._fail("is not a text CSV file (it contains NUL bytes: binary data)")
        if self._total > lim.max_bytes:
            self._fail(
                f"more than {lim.max_bytes} bytes of text (Limits.max_bytes); "
                "split the file or raise the limit"
            )
        if self._raw is not None and self._total > lim.ratio_allowance:
            packed = max(self._raw.tell(), 1)
            if self._total / packed > lim.max_gzip_ratio:
                self._fail(
                    f"gzip data expand more than {lim.max_gzip_ratio:g} times "
                    f"({self._total} bytes from {packed}; Limits.max_gzip_ratio): refused as a "
                    "possible decompression bomb"
                )
        longest, start = self._longest_line(chunk)
        if longest > lim.max_line_bytes:
            shown = chunk[start : start + 80].decode("utf-8", "replace")
            self._fail(
                f"a line longer than {lim.max_line_bytes} bytes (Limits.max_line_bytes), "
                f"starting {message_text(shown)!r}"
            )

    def _longest_line(self, chunk: bytes) -> tuple[int, int]:
        """Length of a line over the limit in ``chunk`` (or of some line) and its start.

        Exact for every line longer than the limit: such a line contains a whole aligned
        window of half the limit with no newline, and only those windows are measured.
        """
        first = chunk.find(b"\n")
        if first == -1:
            self._run += len(chunk)
            return self._run, 0
        longest, start = self._run + first, 0
        last = chunk.rfind(b"\n")
        window = max(self._limits.max_line_bytes // 2, 1)
        for i in range(first + 1, last, window):
            if chunk.find(b"\n", i, min(i + window, last)) == -1:
                begin = chunk.rfind(b"\n", 0, i) + 1
                end = chunk.find(b"\n", i)
                if end - begin > longest:
                    longest, start = end - begin, begin
        self._run = len(chunk) - last - 1
        return longest, start

    def _next_block(self, size: int = _BLOCK) -> bytes:
        try:
            chunk = self._source.read(size)
        except (OSError, EOFError, gzip.BadGzipFile) as exc:
            raise InputError(f"{self._name}: corrupt gzip data ({message_text(exc)})") from None
        if chunk:
            self._check(chunk)
        elif self._run > self._limits.max_line_bytes:  # the last line, without a newline
            self._fail(f"a line longer than {self._limits.max_line_bytes} bytes at the end")
        return chunk

    def readinto(self, buffer: Any) -> int:
        data = self._pending or self._next_block()
        n = min(len(buffer), len(data))
        buffer[:n] = memoryview(data)[:n]
        self._pending = data[n:] if n < len(data) else b""
        return n

    def read_block(self, size: int) -> bytes:
        """The next bytes: those read ahead first (at most ``size`` at a time), then
        ``size`` at a time from the source; ``b""`` at the end."""
        data = self._pending
        if not data:
            return self._next_block(size)
        if len(data) <= size:
            self._pending = b""
            return data
        self._pending = data[size:]
        return data[:size]

    def readline_raw(self) -> bytes:
        """The first line (through ``\\n``), bounded by the line limit."""
        parts = [self._pending]
        self._pending = b""
        while b"\n" not in parts[-1]:
            block = self._next_block()
            if not block:
                break
            parts.append(block)
        data = b"".join(parts)
        line, sep, rest = data.partition(b"\n")
        self._pending = rest
        return line + sep

    def read_rest(self, at_most: int) -> bytes | None:
        """Everything left, if it is at most ``at_most`` bytes; else ``None`` (nothing lost)."""
        parts, size = [self._pending], len(self._pending)
        while size <= at_most:
            block = self._next_block()
            if not block:
                self._pending = b""
                return b"".join(parts)
            parts.append(block)
            size += len(block)
        self._pending = b"".join(parts)
        return None

    def rows_estimate(self) -> int | None:
        """Rows left, from the newlines in the bytes read ahead and the size of the source.

        ``None`` for standard input or a pipe (no size) or when nothing is read ahead.
        """
        sample = self._pending
        lines = sample.count(b"\n")
        if not lines:
            return None
        try:
            size = os.fstat((self._raw or self._source).fileno()).st_size
        except (OSError, AttributeError, ValueError, io.UnsupportedOperation):
            return None
        if not size:
            return None
        if self._raw is not None:  # gzip: the expansion so far
            size = size * self._total / max(self._raw.tell(), 1)
        left = max(size - (self._total - len(sample)), len(sample))
        return int(left * lines / len(sample)) + 1

    def push_back(self, data: bytes) -> None:
        """Hand ``data`` (what :meth:`read_rest` returned) out again, before the rest."""
        self._pending = data + self._pending

    def prefetch(self) -> None:
        """Read ahead past the ratio allowance (gzip only), so a bomb is refused before parsing."""
        if self._raw is None:
            return
        parts, size = [self._pending], len(self._pending)
        while self._total <= self._limits.ratio_allowance:
            block = self._next_block()
            if not block:
                break
            parts.append(block)
            size += len(block)
        self._pending = b"".join(parts)

    def _base(self) -> Any:
        """The file opened (the compressed one for gzip)."""
        return self._raw if self._raw is not None else self._source

    @property
    def rewindable(self) -> bool:
        """Whether :meth:`rewind` can start again: a regular file, not standard input."""
        base = self._base()
        if base is _stdin():
            return False
        try:
            return base.seekable() and stat.S_ISREG(os.fstat(base.fileno()).st_mode)
        except (OSError, AttributeError, ValueError, io.UnsupportedOperation):
            return False

    def rewind(self) -> None:
        """Start again from the first byte of the file (see :attr:`rewindable`)."""
        base = self._base()
        base.seek(0)
        if self._raw is not None:
            self._source = gzip.GzipFile(fileobj=base, mode="rb")
        self._total = self._run = 0
        self._pending = b""

    def close(self) -> None:
        try:
            stdin = _stdin()
            for handle in (self._source, self._raw):
                if handle is not None and handle is not stdin:
                    handle.close()
        finally:
            super().close()


def _stdin() -> BinaryIO | None:
    return sys.stdin.buffer if sys.stdin is not None else None


#: pandas' default missing-value words (``pandas.read_csv``'s ``na_values``; tested equal).
MISSING_WORDS = frozenset(
    {"", "#N/A", "#N/A N/A", "#NA", "-1.#IND", "-1.#QNAN", "-NaN", "-nan", "1.#IND", "1.#QNAN"}
    | {"<NA>", "N/A", "NA", "NULL", "NaN", "None", "n/a", "nan", "null"}
)
#: pandas' boolean words (a column of only these is read as 1.0 / 0.0).
_BOOLEANS = {"True": 1.0, "TRUE": 1.0, "true": 1.0, "False": 0.0, "FALSE": 0.0, "false": 0.0}
#: A number as pandas' C parser reads it: decimal or exponent form, inf or infinity (any
#: case), an optional sign, blanks or tabs around.
_NUMBER = re.compile(
    r"[ \t]*[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|inf|infinity)[ \t]*",
    re.ASCII | re.IGNORECASE,
)
#: Cells made of these characters only are numbers for pandas exactly when ``float`` reads
#: them (no blanks, words, underscores or non-ASCII digits): the fast path (a table that
#: deletes them).
_NUMBER_CHARS = str.maketrans("", "", "0123456789.eE+-")
#: An integer that may not fit int64: pandas types such columns in ways of its own.
_LONG_INTEGER = re.compile(r"[ \t]*[+-]?[0-9]{19,}[ \t]*", re.ASCII)


@dataclass
class Columns:
    r"""Parsed data rows: one array per column.

    Attributes
    ----------
    values : dict of str to ndarray, shape (n,)
        float64 where every cell of the column is a number, a missing-value word (nan)
        or every cell a boolean word; otherwise object: the cells' text, missing ones as
        ``"nan"``.
    first_row : int
        Data row number (1-based, blank lines not counted) of the first row.
    """

    values: dict[str, np.ndarray]
    first_row: int

    def __len__(self) -> int:
        return len(next(iter(self.values.values()))) if self.values else 0


def typed_column(cells: list[str]) -> np.ndarray | None:
    r"""A column of cells as pandas types it (see :class:`Columns`).

    Parameters
    ----------
    cells : list of str
        The cells as written (quotes removed).

    Returns
    -------
    ndarray, shape (n,), or None
        float64 or object; ``None`` for a column with an integer of 19 digits or more,
        which pandas types by rules of its own (unsigned, Python integers or text):
        such a file is left to pandas.
    """
    if not "".join(cells).translate(_NUMBER_CHARS) and len(max(cells, key=len, default="")) < 19:
        try:
            return np.array(cells, dtype=float)
        except ValueError:  # an empty cell, or not a number: cell by cell
            pass
    values = np.empty(len(cells))
    for i, cell in enumerate(cells):
        if cell in MISSING_WORDS:
            values[i] = np.nan
        elif _NUMBER.fullmatch(cell):
            if len(cell) >= 19 and _LONG_INTEGER.fullmatch(cell):
                return None
            values[i] = float(cell)
        else:
            break
    else:
        return values
    if all(cell in _BOOLEANS for cell in cells):
        return np.array([_BOOLEANS[cell] for cell in cells])
    if any(len(c) >= 19 and _LONG_INTEGER.fullmatch(c) for c in cells):
        return None
    return np.array(["nan" if c in MISSING_WORDS else c for c in cells], dtype=object)


def frame_columns(frame) -> dict[str, np.ndarray]:
    r"""The columns of a :class:`pandas.DataFrame` in the form of :attr:`Columns.values`.

    Numeric and boolean columns become float64 (no copy for float64), others their text,
    missing cells ``"nan"``.
    """
    out = {}
    for name in frame.columns:
        col = frame[name]
        if col.dtype.kind in "fiub":
            out[str(name)] = col.to_numpy(dtype=float)
        else:
            out[str(name)] = np.array(
                ["nan" if v is None or v != v else str(v) for v in col.to_numpy(dtype=object)],
                dtype=object,
            )
    return out


def number_syntax(text: str) -> bool:
    r"""Whether ``text`` is a number in the syntax of :data:`_NUMBER` (pandas' C parser)."""
    return _NUMBER.fullmatch(text) is not None


class CsvStream:
    r"""An open CSV input: :meth:`header`, then :meth:`chunks` (see the module docstring).

    Use :func:`open_csv` to make one; it is a context manager.
    """

    def __init__(self, reader: _Capped, name: str, limits: Limits) -> None:
        self._reader = reader
        self.name = name
        self.limits = limits
        self._names: list[str] | None = None
        #: After the first chunk of :meth:`columns`: the number of data rows expected in
        #: all (an estimate from the size; ``None`` when the size is unknown).
        self.rows_expected: int | None = None

    def __enter__(self) -> CsvStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self._reader.close()

    def header(self) -> list[str]:
        r"""The column names of the header line, stripped.

        Raises
        ------
        InputError
            Empty file, a header that is not UTF-8, empty or duplicate names (as written,
            before any renaming), or a header of numbers only (no header row).
        """
        if self._names is not None:
            return self._names
        raw = self._reader.readline_raw()
        if raw.startswith(b"\xef\xbb\xbf"):
            raw = raw[3:]
        while raw.strip() == b"" and raw:
            raw = self._reader.readline_raw()
        if not raw.strip():
            raise InputError(f"{self.name} is empty")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError(f"{self.name} is not a text CSV file (not UTF-8)") from None
        text = text.rstrip("\r\n")
        if "\r" in text:
            raise InputError(
                f"{self.name}: the header line holds a carriage return (CR-only line endings "
                "are not read; convert them to LF or CRLF)"
            )
        try:
            rows = list(csv.reader([text], skipinitialspace=True))
        except csv.Error as exc:
            raise InputError(f"{self.name}: unreadable header line ({exc})") from None
        names = [c.strip() for c in rows[0]] if rows else []
        if text.count('"') % 2:
            raise InputError(f"{self.name}: the header line has an unclosed quote")
        if not names or not all(names):
            raise InputError(
                f"{self.name}: empty column name in the header {message_text(text.strip())!r}"
            )
        seen: set[str] = set()
        dup = sorted({n for n in names if n in seen or seen.add(n)})
        if dup:
            listed = ", ".join(message_text(n, 40) for n in dup)
            raise InputError(f"{self.name}: duplicate column name(s) {listed} in the header")
        if all(_is_number(n) for n in names):
            raise InputError(
                f"{self.name} has no header row (first line is "
                f"{message_text(', '.join(names[:4]))}...); add one with the column names, "
                "e.g. t,mx,my,mz"
            )
        self._names = names
        return names

    def columns(self, *, fast: bool = False) -> Iterator[Columns]:
        r"""The data rows as :class:`Columns`, in chunks of at most :attr:`Limits.chunk_rows`.

        A text of at most :attr:`Limits.small_bytes` that is well formed (UTF-8, no row
        longer than the header, every quote closed) is parsed by the :mod:`csv` module;
        anything else goes to pandas (:meth:`chunks`), whose messages are the ones given.

        Parameters
        ----------
        fast : bool
            A larger text of a regular file (plain or gzip) is parsed in blocks by
            pandas' parser in threads (:mod:`magfit.io.csvfast`; tables of numbers). When that
            cannot give the result of :meth:`chunks`, :class:`NotFast` is raised,
            possibly after some chunks were yielded: the caller drops them, calls
            :meth:`rewind` and reads again with ``fast=False``.

        Raises
        ------
        InputError
            As :meth:`chunks`.
        NotFast
            See ``fast``.
        """
        names = self.header()
        small = self.limits.small_bytes
        rest = None
        if small and self.limits.max_line_bytes <= csv.field_size_limit():
            rest = self._reader.read_rest(small)
        rows = None if rest is None else _plain_rows(rest, len(names))
        typed = None if rows is None else _typed(names, rows)
        if typed is None:
            if rest is not None:
                self._reader.push_back(rest)
            self.rows_expected = self._reader.rows_estimate()
            if fast and self._reader.rewindable and available():
                yield from self._fast(names)
                return
            for frame in self.chunks():
                if len(frame):
                    yield Columns(frame_columns(frame), int(frame.index[0]) + 1)
            return
        if len(rows) > self.limits.max_rows:
            raise self._too_many_rows()
        self.rows_expected = len(rows)
        if rows:
            yield Columns(typed, 1)

    def _fast(self, names: list[str]) -> Iterator[Columns]:
        """The rows parsed by :func:`float_columns`, counted against the row limit."""
        self._reader.prefetch()
        done = 0
        for arrays in float_columns(self._reader.read_block, names):
            n = len(arrays[0])
            if done + n > self.limits.max_rows:
                raise self._too_many_rows()
            if n:
                yield Columns(dict(zip(names, arrays, strict=True)), done + 1)
            done += n

    def rewind(self) -> None:
        r"""Start again at the header (after :class:`NotFast`); a regular file only."""
        self._reader.rewind()
        self._names = None
        self.header()

    def _invalid(self, what: str) -> InputError:
        return InputError(f"{self.name}: not a valid CSV file ({what})")

    def _long_row(self, line: int | None, cells: int | None, width: int) -> InputError:
        if line is None:
            return self._invalid(f"the first data row has more cells than the header's {width}")
        return self._invalid(f"line {line} after the header has {cells} cells, the header {width}")

    def _unclosed_quote(self, record: int) -> InputError:
        return self._invalid(f"a quote opened on line {record + 1} after the header is not closed")

    def _too_many_rows(self) -> InputError:
        return InputError(
            f"{self.name}: more than {self.limits.max_rows} data rows "
            "(Limits.max_rows); split the file or raise the limit"
        )

    def chunks(self, *, as_text: bool = False, usecols: list[str] | None = None) -> Iterator:
        r"""The data rows as :class:`pandas.DataFrame` chunks (index = data row - 1).

        Parameters
        ----------
        as_text : bool
            Keep every cell as the text written (no numeric parsing, no NA guessing).
        usecols : list of str, optional
            Parse only these columns.

        Raises
        ------
        InputError
            A limit of :attr:`limits`, a row with more cells than the header, an unclosed
            quote, text that is not UTF-8.
        """
        import pandas as pd

        names = self.header()
        self._reader.prefetch()
        kwargs: dict[str, Any] = {}
        if as_text:  # cells as written, but without the blanks after a comma
            kwargs = {"dtype": str, "keep_default_na": False, "skipinitialspace": True}
        if usecols is not None:
            kwargs["usecols"] = usecols
        rows = 0
        try:
            with warnings.catch_warnings():
                # a first row longer than the header: pandas would drop its last cells
                warnings.simplefilter("error", pd.errors.ParserWarning)
                reader = pd.read_csv(
                    io.BufferedReader(self._reader, _BLOCK),
                    header=None,
                    names=names,
                    index_col=False,
                    encoding="utf-8",
                    chunksize=self.limits.chunk_rows,
                    **kwargs,
                )
                for chunk in reader:
                    rows += len(chunk)
                    if rows > self.limits.max_rows:
                        raise self._too_many_rows()
                    yield chunk
        except UnicodeDecodeError:
            raise InputError(f"{self.name} is not a text CSV file (not UTF-8)") from None
        except pd.errors.ParserWarning:
            raise self._long_row(None, None, len(names)) from None
        except (pd.errors.ParserError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise self._parser_error(str(exc), len(names)) from None

    def _parser_error(self, text: str, width: int) -> InputError:
        """pandas' tokenizer message in the words of :meth:`_plain_rows`."""
        found = re.search(r"Expected \d+ fields in line (\d+), saw (\d+)", text)
        if found:
            return self._long_row(int(found.group(1)), int(found.group(2)), width)
        found = re.search(r"EOF inside string starting at row (\d+)", text)
        if found:
            return self._unclosed_quote(int(found.group(1)))
        first = text.strip().splitlines()[0] if text.strip() else "parser error"
        return self._invalid(message_text(first, 120))


def _typed(names: list[str], rows: list[list[str]]) -> dict[str, np.ndarray] | None:
    """:func:`typed_column` of every column (``None`` if one is left to pandas)."""
    out: dict[str, np.ndarray] = {}
    if not rows:
        return out
    for name, cells in zip(names, zip(*rows, strict=True), strict=True):
        column = typed_column(list(cells))
        if column is None:
            return None
        out[name] = column
    return out


def _plain_rows(data: bytes, width: int) -> list[list[str]] | None:
    """The records of ``data`` (blank lines skipped), each padded to ``width`` cells.

    ``None`` when the text is not UTF-8 or the :mod:`csv` module (strict) finds it
    malformed, or a row is longer than the header: those go to pandas for its message.
    """
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    rows = []
    try:
        for row in csv.reader(io.StringIO(text, newline=""), strict=True):
            if not row or (len(row) == 1 and not row[0].strip(" \t")):
                continue
            if len(row) > width:
                return None
            if len(row) < width:
                row += [""] * (width - len(row))
            rows.append(row)
    except csv.Error:
        return None
    return rows


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def open_csv(path: str | os.PathLike, limits: Limits | None = None) -> CsvStream:
    r"""Open a CSV input for bounded reading.

    Parameters
    ----------
    path : str or os.PathLike
        A file (gzip-compressed or not, recognised by content) or ``"-"`` for standard
        input.
    limits : Limits, optional
        Default :data:`DEFAULT_LIMITS`.

    Returns
    -------
    CsvStream

    Raises
    ------
    InputError
        Missing or unreadable file, a folder.
    """
    limits = DEFAULT_LIMITS if limits is None else limits
    if not isinstance(limits, Limits):
        raise InputError(f"`limits` must be a Limits, got {type(limits).__name__}")
    if os.fspath(path) == STDIO:
        name = "<stdin>"
        base: BinaryIO = sys.stdin.buffer
        magic = base.peek(2)[:2] if hasattr(base, "peek") else b""
    else:
        p = Path(path)
        name = message_text(os.fspath(p), 200)
        if p.is_dir():
            raise InputError(f"{name} is a folder, not a CSV file")
        try:
            base = open(p, "rb")  # closed by the stream
        except FileNotFoundError:
            raise InputError(f"file not found: {name}") from None
        except OSError as exc:
            raise InputError(f"cannot read {name}: {exc.strerror or exc}") from None
        magic = base.peek(2)[:2]
    if magic == _GZIP_MAGIC:
        reader = _Capped(gzip.GzipFile(fileobj=base, mode="rb"), base, name, limits)
    else:
        reader = _Capped(base, None, name, limits)
    return CsvStream(reader, name, limits)
