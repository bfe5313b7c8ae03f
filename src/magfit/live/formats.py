r"""Line formats of a live stream: decoding, automatic detection, skipped-line counts.

Formats (docs/live.md "Line formats")
    ``raw``
        MotionCal's ``Raw:`` line: nine integers separated by commas, accelerometer,
        gyroscope, magnetometer, each x, y, z. The scales are MotionCal's: acceleration
        in counts of ``9.8/8192`` m/s² (so a value is ``a·8192/9.8``), rate in counts of
        1/16 °/s, field in counts of 0.1 µT. Every value is a 16-bit signed integer.
    ``uni``
        The ``Uni:`` line of the same sketches: nine numbers in m/s², rad/s and µT.
    ``csv``
        3, 6 or 9 numbers (mag; acc, mag; acc, gyr, mag — MotionCal's order), or 4, 7, 10
        with a leading time in seconds, separated by commas, semicolons, tabs or spaces;
        an optional header names the columns (``t, mx, my, mz, ax, …``), and ``columns``
        names them for a header-less stream.
    ``kv``
        ``name: value`` or ``name=value`` pairs: ``x: 1.0 y: 2.0 z: 3.0`` (the Adafruit
        examples, with an optional ``uT`` at the end), ``mx=… my=… mz=…``, optionally
        ``ax ay az`` and ``gx gy gz``.
    ``json``
        One JSON object per line: ``{"mx": …, "my": …, "mz": …}``, ``{"x": …}`` or
        ``{"mag": [x, y, z], "acc": […], "gyr": […], "t": …}``.
Detection
    Until a format is chosen, each line that some format can decode is kept; the first
    format that decodes :data:`DETECT_LINES` of them wins (so at most
    ``5·(DETECT_LINES − 1) + 1`` = 21 lines are ever kept), ties going to the order of
    :data:`LINE_FORMATS` (``Raw:`` before ``Uni:`` when a sketch prints both, as
    MotionCal reads ``Raw:``). The kept lines are then decoded with it. ``format=``
    skips the detection.
Skipped lines
    A line that is too long (:data:`MAX_LINE` bytes), not text, not of the chosen format
    (boot messages, ``Cal1:`` echoes, a torn line with too few or too many fields, a
    number out of range) or that changes the layout of the stream (a sample without the
    accelerometer the others have) is skipped and counted, never fatal. The layout is
    the one most of the detection lines share, so a torn CSV line that happens to hold
    three numbers cannot set it.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter, deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from magfit.core.errors import InputError
from magfit.core.files import message_text
from magfit.live.names import LINE_FORMATS

__all__ = [
    "DETECT_LINES",
    "LINE_FORMATS",
    "MAX_LINE",
    "LineDecoder",
    "Row",
    "Samples",
    "decode_line",
    "parse_columns",
]

#: Longest line decoded, bytes (a nine-number line is under 150; a JSON line under 400).
MAX_LINE = 1024
#: Lines a format must decode before detection chooses it.
DETECT_LINES = 5

#: MotionCal's scales (m/s², rad/s and µT per count of a ``Raw:`` line).
RAW_ACC = 9.8 / 8192.0
RAW_GYR = math.pi / 180.0 / 16.0
RAW_MAG = 0.1

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_SPLIT = re.compile(r"[,;\s]+")
_PAIR = re.compile(rf"([A-Za-z_][A-Za-z0-9_.]*)\s*[:=]\s*({_NUMBER})(?=[\s,;]|$)")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*$")
_NOT_MAG_UNITS = ("m/s", "rad/s", "dps", "deg/s", "°/s")


@dataclass(frozen=True)
class Row:
    r"""One decoded sample.

    Attributes
    ----------
    mag : tuple of 3 float
        Raw field (the stream's unit).
    acc, gyr : tuple of 3 float or None
        Accelerometer (specific force) and rate, when the line has them.
    t : float or None
        The device's time stamp, seconds, when the line has one.
    """

    mag: tuple
    acc: tuple | None = None
    gyr: tuple | None = None
    t: float | None = None

    @property
    def layout(self) -> tuple[bool, bool, bool]:
        """Which of (acc, gyr, t) the row has."""
        return (self.acc is not None, self.gyr is not None, self.t is not None)


@dataclass
class Samples:
    r"""A block of decoded samples of one layout.

    Attributes
    ----------
    mag : ndarray, shape (n, 3)
    acc, gyr : ndarray, shape (n, 3), or None
    t : ndarray, shape (n,), or None
        Device time stamps, seconds.
    read_time : float or None
        ``time.time()`` when the newest of them was read from the source.
    """

    mag: np.ndarray
    acc: np.ndarray | None = None
    gyr: np.ndarray | None = None
    t: np.ndarray | None = None
    read_time: float | None = None

    def __len__(self) -> int:
        return len(self.mag)

    def select(self, mask: np.ndarray) -> Samples:
        r"""The samples where ``mask`` (bool, shape (n,)) is true."""
        pick = [None if a is None else a[mask] for a in (self.mag, self.acc, self.gyr, self.t)]
        return Samples(*pick, read_time=self.read_time)

    @classmethod
    def from_rows(cls, rows: Sequence[Row], read_time: float | None = None) -> Samples:
        r"""Stack rows of one layout (the layout of the first row) into arrays."""
        if not rows:
            return cls(np.empty((0, 3)), read_time=read_time)
        has_acc, has_gyr, has_t = rows[0].layout
        return cls(
            np.array([r.mag for r in rows], dtype=float),
            np.array([r.acc for r in rows], dtype=float) if has_acc else None,
            np.array([r.gyr for r in rows], dtype=float) if has_gyr else None,
            np.array([r.t for r in rows], dtype=float) if has_t else None,
            read_time,
        )


# ---------------------------------------------------------------------- column names
_ROLES = {
    "mag": (("x", "y", "z"), ("mx", "my", "mz"), ("magx", "magy", "magz"), ("bx", "by", "bz")),
    "acc": (("ax", "ay", "az"), ("accx", "accy", "accz"), ("accelx", "accely", "accelz")),
    "gyr": (("gx", "gy", "gz"), ("gyrx", "gyry", "gyrz"), ("gyrox", "gyroy", "gyroz")),
}
_ROLE_OF: dict[str, tuple[str, int]] = {
    name: (role, axis)
    for role, spellings in _ROLES.items()
    for names in spellings
    for axis, name in enumerate(names)
}
_TIME_NAMES = ("t", "time")
_ARRAY_KEYS = {"mag": "mag", "m": "mag", "acc": "acc", "a": "acc", "gyr": "gyr", "gyro": "gyr"}


def _role(name: str) -> tuple[str, int] | None:
    key = re.sub(r"[^a-z0-9]", "", name.lower())
    if key in _TIME_NAMES:
        return ("t", 0)
    return _ROLE_OF.get(key)


def _row_from_named(values: dict[str, float]) -> Row | None:
    """A row from ``{name: value}``: needs the three field axes; acc, gyr when complete."""
    parts: dict[str, list] = {"mag": [None] * 3, "acc": [None] * 3, "gyr": [None] * 3}
    t = None
    for name, value in values.items():
        role = _role(name)
        if role is None:
            continue
        if role[0] == "t":
            t = value
        else:
            parts[role[0]][role[1]] = value
    if any(v is None for v in parts["mag"]):
        return None
    triple = {k: tuple(v) if all(x is not None for x in v) else None for k, v in parts.items()}
    return _checked(Row(triple["mag"], triple["acc"], triple["gyr"], t))


def _checked(row: Row) -> Row | None:
    """``row`` when every value is finite, else ``None``."""
    values = [*row.mag, *(row.acc or ()), *(row.gyr or ())]
    if row.t is not None:
        values.append(row.t)
    return row if all(math.isfinite(v) for v in values) else None


def parse_columns(text: str | Sequence[str] | None) -> tuple[str, ...] | None:
    r"""``--columns``: names of the fields of a header-less CSV stream.

    Parameters
    ----------
    text : str or sequence of str or None
        ``"t,mx,my,mz"``; any name of the ``csv`` vocabulary, ``-`` or ``_`` for a
        field to ignore.

    Returns
    -------
    tuple of str or None

    Raises
    ------
    InputError
        Fewer than three names, a name twice, or no complete magnetometer triple.
    """
    if text is None:
        return None
    names = tuple(p.strip() for p in text.split(",")) if isinstance(text, str) else tuple(text)
    if len(names) < 3 or not all(names):
        raise InputError(f"--columns needs at least 3 comma-separated names, got {text!r}")
    roles = [_role(n) for n in names]
    used = [r for r in roles if r is not None]
    if len(set(used)) != len(used):
        raise InputError(f"--columns names a field twice: {message_text(text)}")
    if not all(("mag", axis) in used for axis in range(3)):
        raise InputError(
            f"--columns must name the three field axes (mx,my,mz or x,y,z), got "
            f"{message_text(text)}"
        )
    return names


# ---------------------------------------------------------------------- one line, one format
def _numbers(fields: Sequence[str], kind: type = float) -> list[float] | None:
    """The fields as numbers (``int`` or ``float`` syntax of ASCII digits), else ``None``."""
    try:
        values = [kind(f) for f in fields]
    except ValueError:
        return None
    # int() and float() also take "1_000" and non-ASCII digits: not what a board prints
    if any(not f.isascii() or "_" in f for f in fields):
        return None
    return [float(v) for v in values]


def _prefixed(text: str, prefix: str, kind: type) -> list[float] | None:
    if not text.startswith(prefix):
        return None
    fields = text[len(prefix) :].split(",")
    if len(fields) != 9:
        return None
    return _numbers(fields, kind)


def _parse_raw(text: str, columns: object = None) -> Row | None:
    v = _prefixed(text, "Raw:", int)
    if v is None or not all(-32768 <= x <= 32767 for x in v):
        return None
    return Row(
        tuple(RAW_MAG * x for x in v[6:9]),
        tuple(RAW_ACC * x for x in v[0:3]),
        tuple(RAW_GYR * x for x in v[3:6]),
    )


def _parse_uni(text: str, columns: object = None) -> Row | None:
    v = _prefixed(text, "Uni:", float)
    if v is None:
        return None
    return _checked(Row(tuple(v[6:9]), tuple(v[0:3]), tuple(v[3:6])))


def _parse_json(text: str, columns: object = None) -> Row | None:
    if not text.startswith("{"):
        return None
    try:
        doc = json.loads(text, parse_constant=lambda name: None)
    except (ValueError, RecursionError):
        return None
    if not isinstance(doc, dict):
        return None
    named: dict[str, float] = {}
    for key, value in doc.items():
        if isinstance(value, list) and _ARRAY_KEYS.get(key.lower()) and len(value) == 3:
            role = _ARRAY_KEYS[key.lower()]
            prefix = {"mag": "m", "acc": "a", "gyr": "g"}[role]
            for axis, item in zip("xyz", value, strict=True):
                if not _is_number(item):
                    return None
                named[prefix + axis] = float(item)
        elif _is_number(value):
            named[key] = float(value)
    return _row_from_named(named)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _parse_kv(text: str, columns: object = None) -> Row | None:
    pairs = _PAIR.findall(text)
    if len(pairs) < 3:
        return None
    lowered = text.lower()
    if any(unit in lowered for unit in _NOT_MAG_UNITS) and not any(
        _role(k) and _role(k)[0] != "mag" for k, _ in pairs
    ):
        return None  # an accelerometer or gyro line of x: y: z: values
    return _row_from_named({k: float(v) for k, v in pairs})


def _csv_fields(text: str) -> list[str]:
    return [f for f in _SPLIT.split(text.strip()) if f]


#: Default names of a header-less CSV line by its number of fields.
_CSV_DEFAULTS = {
    3: ("mx", "my", "mz"),
    4: ("t", "mx", "my", "mz"),
    6: ("ax", "ay", "az", "mx", "my", "mz"),
    7: ("t", "ax", "ay", "az", "mx", "my", "mz"),
    9: ("ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz"),
    10: ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz"),
}


def _parse_csv(text: str, columns: Sequence[str] | None = None) -> Row | None:
    v = _numbers(_csv_fields(text))
    if v is None:
        return None
    names = columns if columns is not None else _CSV_DEFAULTS.get(len(v))
    if names is None or len(names) != len(v):
        return None
    return _row_from_named(dict(zip(names, v, strict=True)))


_PARSERS: dict[str, Callable[[str, Sequence[str] | None], Row | None]] = {
    "raw": _parse_raw,
    "uni": _parse_uni,
    "json": _parse_json,
    "kv": _parse_kv,
    "csv": _parse_csv,
}


def _text(line: bytes | str) -> str | None:
    if isinstance(line, str):
        return line.strip() if len(line) <= MAX_LINE else None
    if len(line) > MAX_LINE or b"\x00" in line:
        return None
    try:
        return line.decode("utf-8").strip()
    except UnicodeDecodeError:
        return None


def decode_line(line: bytes | str, fmt: str, columns: Sequence[str] | None = None) -> Row | None:
    r"""Decode one line in format ``fmt``; ``None`` when it is not a sample of it.

    Parameters
    ----------
    line : bytes or str
        One line, with or without its end-of-line characters.
    fmt : {"raw", "uni", "json", "kv", "csv"}
    columns : sequence of str, optional
        ``csv`` only: the names of the fields (a header or ``--columns``).

    Returns
    -------
    Row or None

    Examples
    --------
    >>> decode_line(b"Raw:0,0,8192,16,0,0,100,-50,300\r\n", "raw").mag
    (10.0, -5.0, 30.0)
    >>> decode_line("x: 1.5 y: -2 z: 3 uT", "kv").mag
    (1.5, -2.0, 3.0)
    >>> decode_line("rst:0x1 (POWERON_RESET)", "kv") is None
    True
    """
    if fmt not in _PARSERS:
        raise InputError(f"unknown line format {fmt!r}; expected one of {', '.join(LINE_FORMATS)}")
    text = _text(line)
    if not text:
        return None
    return _PARSERS[fmt](text, columns)


def _header(text: str) -> tuple[str, ...] | None:
    """The names of a CSV header line naming the three field axes, else ``None``."""
    fields = _csv_fields(text)
    if len(fields) < 3 or not all(_NAME.match(f) for f in fields):
        return None
    roles = [_role(f) for f in fields]
    if not all(("mag", axis) in roles for axis in range(3)):
        return None
    return tuple(fields)


# ---------------------------------------------------------------------- the decoder
class LineDecoder:
    r"""Turn the lines of one stream into :class:`Row`\ s, detecting the format first.

    Parameters
    ----------
    fmt : {"raw", "uni", "json", "kv", "csv"}, optional
        Force a format (no detection).
    columns : str or sequence of str, optional
        Field names of a header-less CSV stream (:func:`parse_columns`); forces ``csv``
        when ``fmt`` is not given.

    Attributes
    ----------
    format : str or None
        The chosen format (``None`` while detecting).
    n_lines, n_rows, n_skipped : int
        Lines seen, samples decoded, lines skipped (``n_lines = n_rows + n_skipped +``
        lines still held by the detection).
    layout : tuple of bool or None
        (acc, gyr, t) of the first sample; a sample of another layout is skipped.

    Examples
    --------
    >>> dec = LineDecoder()
    >>> rows = dec.decode([b"booting...", b"Raw:1,2,3,4,5,6,7,8,9"] * 5 + [b"Raw:1,2"])
    >>> dec.format, len(rows), dec.n_skipped
    ('raw', 5, 6)
    """

    def __init__(self, fmt: str | None = None, columns: str | Sequence[str] | None = None):
        if fmt is not None and fmt not in LINE_FORMATS:
            raise InputError(
                f"unknown line format {fmt!r}; expected one of {', '.join(LINE_FORMATS)}"
            )
        self.columns = parse_columns(columns)
        if self.columns is not None and fmt not in (None, "csv"):
            raise InputError(f"--columns applies to the csv format, not {fmt!r}")
        self.format: str | None = "csv" if self.columns is not None and fmt is None else fmt
        self.layout: tuple[bool, bool, bool] | None = None
        self.n_lines = 0
        self.n_rows = 0
        self.n_skipped = 0
        self._held: deque[str] = deque()
        self._votes = dict.fromkeys(LINE_FORMATS, 0)

    def decode(self, lines: Iterable[bytes | str]) -> list[Row]:
        r"""Decode ``lines``; return the samples among them (and among held lines)."""
        out: list[Row] = []
        for line in lines:
            self.n_lines += 1
            text = _text(line)
            if not text:
                self.n_skipped += 1
            elif self.format is None:
                self._detect(text, out)
            else:
                self._accept(self._one(text), out)
        return out

    def finish(self) -> list[Row]:
        r"""At the end of the stream: decide with the lines held so far, return their samples."""
        out: list[Row] = []
        if self.format is None and self._held:
            best = max(LINE_FORMATS, key=lambda f: (self._votes[f], -LINE_FORMATS.index(f)))
            if self._votes[best]:
                self._choose(best, out)
        self.n_skipped += len(self._held)
        self._held.clear()
        return out

    @property
    def unit(self) -> str | None:
        """``"uT"`` for the MotionCal formats, else ``None`` (the stream says nothing)."""
        return "uT" if self.format in ("raw", "uni") else None

    def _one(self, text: str) -> Row | None:
        if self.format == "csv" and self.columns is None:
            header = _header(text)
            if header is not None:
                self.columns = header
                return None
        return _PARSERS[self.format](text, self.columns)

    def _accept(self, row: Row | None, out: list[Row]) -> None:
        if row is None:
            self.n_skipped += 1
            return
        if self.layout is None:
            self.layout = row.layout
        if row.layout != self.layout:
            self.n_skipped += 1
            return
        self.n_rows += 1
        out.append(row)

    def _detect(self, text: str, out: list[Row]) -> None:
        header = _header(text)
        if header is not None and self.columns is None:
            self.columns = header  # a CSV header: held for the csv format
            self.n_skipped += 1
            return
        hits = [f for f in LINE_FORMATS if _PARSERS[f](text, self.columns) is not None]
        if not hits:
            self.n_skipped += 1
            return
        self._held.append(text)
        for f in hits:
            self._votes[f] += 1
        for f in LINE_FORMATS:
            if self._votes[f] >= DETECT_LINES:
                self._choose(f, out)
                return

    def _choose(self, fmt: str, out: list[Row]) -> None:
        self.format = fmt
        held, self._held = list(self._held), deque()
        rows = [_PARSERS[fmt](text, self.columns) for text in held]
        layouts = Counter(r.layout for r in rows if r is not None)
        if layouts:
            # the layout most of them share: a torn line with fewer fields is the odd one
            self.layout = max(layouts, key=lambda lay: (layouts[lay], sum(lay)))
        for row in rows:
            self._accept(row, out)
