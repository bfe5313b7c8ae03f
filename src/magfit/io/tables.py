r"""Reading and writing recordings as CSV (plain or gzip), per docs/contracts.md "Data files".

One header row. Default columns: ``t``, ``mx,my,mz``, ``ax,ay,az``, ``gx,gy,gz``,
``qw,qx,qy,qz``, ``ref_valid``; other names are mapped with the ``*_columns`` arguments,
other columns are kept in :attr:`Recording.extra` when numeric. Rows with a non-finite
magnetometer value are dropped with a :class:`~magfit.core.errors.MagfitWarning` that says how
many. Files are read through :mod:`magfit.io.csvread` (bounded by its
:class:`~magfit.io.csvread.Limits`; ``"-"`` is standard input): a small file by the
:mod:`csv` module, a large one in line-aligned blocks by pandas' parser in threads
(:mod:`magfit.io.csvfast`, when the file is a plain table of numbers) or else in chunks parsed by
:func:`pandas.read_csv`, with the same result. :func:`read_csv` copies each chunk into
arrays allocated once for the rows the file's size predicts (grown by half when it holds
more), before the next chunk is parsed, so a large file is never held as text, as a
whole DataFrame or twice.
"""

from __future__ import annotations

import gzip
import os
import warnings
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from magfit.core.errors import InputError, MagfitWarning
from magfit.core.files import atomic_write_bytes, message_text
from magfit.core.recording import Recording
from magfit.io.csvread import (
    Columns,
    CsvStream,
    Limits,
    NotFast,
    frame_columns,
    number_syntax,
    open_csv,
)
from magfit.io.dataflash import read_dataflash, read_dataflash_instances
from magfit.io.ros import is_rosbag, read_rosbag
from magfit.io.ulog import read_ulog, read_ulog_instances

__all__ = [
    "DEFAULT_COLUMNS",
    "Limits",
    "apply_to_csv",
    "parse_columns",
    "read_any",
    "read_csv",
    "read_instances",
    "read_table",
    "recording_from_frame",
    "write_csv",
]

DEFAULT_COLUMNS = {
    "t": ("t",),
    "mag": ("mx", "my", "mz"),
    "acc": ("ax", "ay", "az"),
    "gyr": ("gx", "gy", "gz"),
    "quat": ("qw", "qx", "qy", "qz"),
    "ref_valid": ("ref_valid",),
}


def parse_columns(
    text: str | Sequence[str] | None, count: int, what: str
) -> tuple[str, ...] | None:
    """Parse ``"X,Y,Z"`` (or a sequence) into ``count`` column names."""
    if text is None:
        return None
    names = tuple(p.strip() for p in text.split(",")) if isinstance(text, str) else tuple(text)
    if len(names) != count or not all(names):
        raise InputError(f"{what} needs {count} comma-separated column names, got {text!r}")
    return names


def read_table(path: str | os.PathLike, *, as_text: bool = False, limits: Limits | None = None):
    r"""Read a CSV (``.gz`` by content, ``"-"`` standard input) into a DataFrame.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    as_text : bool
        Keep every cell as written (strings).
    limits : Limits, optional
        Caps of the reader (:class:`magfit.io.csvread.Limits`).

    Raises
    ------
    InputError
        A missing, unreadable, empty or header-less file, a duplicate column name in the
        header, or a limit exceeded.
    """
    import pandas as pd

    with open_csv(path, limits) as stream:
        names = stream.header()
        parts = list(stream.chunks(as_text=as_text))
    if not parts:
        return pd.DataFrame(columns=names)
    return parts[0] if len(parts) == 1 else pd.concat(parts)


#: Text cells read as a missing value (nan) in a numeric column, lower case and stripped.
_MISSING_TEXT = frozenset({"", "nan", "inf", "-inf", "+inf", "infinity", "-infinity", "na", "null"})


def _numeric(columns: Columns, names: Sequence[str], source: str) -> tuple[np.ndarray, ...]:
    """The named columns as float arrays (numeric ones not copied); a non-numeric cell is
    an error."""
    out = []
    for name in names:
        col = columns.values[name]
        if col.dtype.kind == "f":
            out.append(col)
            continue
        values = np.empty(len(col))
        for row, cell in enumerate(col):
            text = cell.strip()
            if number_syntax(text):
                values[row] = float(text)
            elif text.lower() in _MISSING_TEXT:
                values[row] = np.nan
            else:
                raise InputError(
                    f"{source}: non-numeric value '{message_text(cell)}' in column "
                    f"'{message_text(name, 40)}' (data row {columns.first_row + row})"
                )
        out.append(values)
    return tuple(out)


def _stacked(arrays: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments of :class:`Recording` from :func:`_arrays` (columns stacked)."""
    return {k: np.column_stack(v) if isinstance(v, tuple) else v for k, v in arrays.items()}


def recording_from_frame(
    frame,
    *,
    unit: str | None = None,
    source: str = "data",
    drop_nonfinite: bool = True,
    **columns: Sequence[str] | str | None,
) -> Recording:
    r"""Build a :class:`Recording` from a :class:`pandas.DataFrame`.

    Parameters
    ----------
    frame : pandas.DataFrame
        One row per sample.
    unit : str, optional
        Unit label of the magnetometer values.
    source : str
        Name used in messages.
    drop_nonfinite : bool
        Drop rows whose magnetometer values are not finite (with a warning).
    **columns
        ``mag_columns``, ``acc_columns``, ``gyr_columns``, ``quat_columns`` and
        ``time_column``, as :func:`read_csv` takes them (each defaults to its standard
        names).
    """
    index = frame.index
    first = int(index[0]) + 1 if len(index) and isinstance(index[0], (int, np.integer)) else 1
    found = _arrays(
        Columns(frame_columns(frame), first), source=source, **_column_keywords(columns)
    )
    rec = Recording(**_stacked(found), unit=unit, source=source)
    return _drop_nonfinite(rec, source) if drop_nonfinite else rec


#: The column keywords of the readers (``None``: the standard names).
COLUMN_KEYWORDS = ("mag_columns", "acc_columns", "gyr_columns", "quat_columns", "time_column")


def _column_keywords(given: dict[str, Any]) -> dict[str, Any]:
    """Every column keyword, ``None`` where not given; TypeError names an unknown one."""
    unknown = sorted(set(given) - set(COLUMN_KEYWORDS))
    if unknown:
        raise TypeError(f"unexpected keyword argument(s): {', '.join(unknown)}")
    return {k: given.get(k) for k in COLUMN_KEYWORDS}


def _arrays(
    columns: Columns,
    *,
    mag_columns: Sequence[str] | str | None,
    acc_columns: Sequence[str] | str | None,
    gyr_columns: Sequence[str] | str | None,
    quat_columns: Sequence[str] | str | None,
    time_column: str | None,
    source: str,
) -> dict[str, Any]:
    """The arrays of a :class:`Recording` (keyword names) from parsed columns; ``mag``,
    ``acc``, ``gyr`` and ``quat`` as tuples of their columns (see :func:`_stacked`)."""
    values = columns.values
    names = list(values)
    mag_cols = parse_columns(mag_columns, 3, "mag columns") or DEFAULT_COLUMNS["mag"]
    missing = [c for c in mag_cols if c not in values]
    if missing:
        raise InputError(
            f"{source}: missing magnetometer column(s) {', '.join(missing)}; found columns: "
            f"{', '.join(names[:20])}{' ...' if len(names) > 20 else ''} "
            "(map others with --mag-columns X,Y,Z)"
        )
    if len(columns) == 0:
        raise InputError(f"{source} has a header but no data rows")
    mag = _numeric(columns, mag_cols, source)
    optional: dict[str, Any] = {}
    used = set(mag_cols)
    for name, given, count in (
        ("acc", acc_columns, 3),
        ("gyr", gyr_columns, 3),
        ("quat", quat_columns, 4),
    ):
        cols = parse_columns(given, count, f"{name} columns")
        if cols is not None:
            absent = [c for c in cols if c not in values]
            if absent:
                raise InputError(f"{source}: missing {name} column(s) {', '.join(absent)}")
        else:
            cols = DEFAULT_COLUMNS[name]
            if not all(c in values for c in cols):
                continue
        used |= set(cols)
        optional[name] = _numeric(columns, cols, source)
    tcol = time_column or "t"
    if time_column is not None and tcol not in values:
        raise InputError(f"{source}: missing time column {tcol!r}")
    t = _numeric(columns, [tcol], source)[0] if tcol in values else None
    ref_valid = None
    if "ref_valid" in values:
        ref_valid = _numeric(columns, ["ref_valid"], source)[0]
        ref_valid = np.nan_to_num(ref_valid, nan=0.0) > 0.5
    used |= {tcol, "ref_valid"}
    extra = {c: col for c, col in values.items() if c not in used and col.dtype.kind == "f"}
    return {
        "mag": mag,
        "t": t,
        "acc": optional.get("acc"),
        "gyr": optional.get("gyr"),
        "quat": optional.get("quat"),
        "ref_valid": ref_valid,
        "extra": extra,
    }


def _drop_nonfinite(rec: Recording, source: str) -> Recording:
    """Rows with finite magnetometer values, with a warning counting the others."""
    finite = np.all(np.isfinite(rec.mag), axis=1)
    n_bad = int(np.count_nonzero(~finite))
    if not n_bad:
        return rec
    warnings.warn(
        f"{source}: dropped {n_bad} of {len(rec)} rows with non-finite magnetometer values",
        MagfitWarning,
        stacklevel=4,
    )
    rec = rec.select(finite)
    if len(rec) == 0:
        raise InputError(f"{source}: no rows with finite magnetometer values")
    return rec


class _Rows:
    """The arrays of :func:`_arrays` for a whole file, filled chunk by chunk.

    Allocated once for ``expected`` rows (grown by half, or to what is needed, when a
    chunk does not fit) and cut to the rows read at the end, in place. Counts the rows
    with a non-finite magnetometer value on the way (:attr:`nonfinite`).
    """

    def __init__(self, first: dict[str, Any], expected: int | None) -> None:
        self._n = 0
        self.nonfinite = 0
        self._store: dict[str, np.ndarray] = {}
        self._extra = list(first["extra"])
        capacity = max(len(first["mag"][0]), expected or 0)
        for key, arr in self._flat(first).items():
            shape = (capacity, len(arr)) if isinstance(arr, tuple) else (capacity,)
            self._store[key] = np.empty(shape, dtype=float if isinstance(arr, tuple) else arr.dtype)
        self.add(first)

    @staticmethod
    def _flat(arrays: dict[str, Any]) -> dict[str, np.ndarray]:
        out = {k: v for k, v in arrays.items() if k != "extra" and v is not None}
        out.update({("extra", k): v for k, v in arrays["extra"].items()})
        return out

    def add(self, arrays: dict[str, Any]) -> None:
        flat = self._flat(arrays)
        for name in [k for k in self._extra if ("extra", k) not in flat]:
            self._extra.remove(name)  # not numeric in every chunk: not kept
            del self._store[("extra", name)]
        m = len(arrays["mag"][0])
        capacity = len(self._store["mag"])
        if self._n + m > capacity:
            grown = max(self._n + m, capacity + capacity // 2)
            for arr in self._store.values():
                arr.resize((grown, *arr.shape[1:]), refcheck=False)
        x, y, z = arrays["mag"]  # contiguous columns: cheaper than rows of the (N, 3) array
        # a nan or an inf makes the sum non-finite (so may an overflow: then counted)
        with np.errstate(over="ignore", invalid="ignore"):
            total = x.sum() + y.sum() + z.sum()
        if not np.isfinite(total):
            finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
            self.nonfinite += m - int(np.count_nonzero(finite))
        rows = slice(self._n, self._n + m)
        for key, arr in self._store.items():
            if isinstance(flat[key], tuple):
                for i, col in enumerate(flat[key]):
                    arr[rows, i] = col
            else:
                arr[rows] = flat[key]
        self._n += m

    def result(self) -> dict[str, Any]:
        """The arrays, cut to the rows added (keyword names of :class:`Recording`)."""
        out: dict[str, Any] = {"extra": {}}
        for key, arr in self._store.items():
            arr.resize((self._n, *arr.shape[1:]), refcheck=False)
            if isinstance(key, tuple):
                out["extra"][key[1]] = arr
            else:
                out[key] = arr
        return out


def _filled(stream: CsvStream, keywords: dict[str, Any], *, fast: bool) -> _Rows | None:
    """The rows of ``stream.columns(fast=fast)`` in one :class:`_Rows` (``None``: no rows)."""
    rows = None
    try:
        for chunk in stream.columns(fast=fast):
            found = _arrays(chunk, **keywords)
            if rows is None:
                rows = _Rows(found, stream.rows_expected)
            else:
                rows.add(found)
    except NotFast:
        rows = None  # free the arrays now, not with the traceback
        raise
    return rows


def read_csv(
    path: str | os.PathLike,
    *,
    mag_columns: Sequence[str] | str | None = None,
    acc_columns: Sequence[str] | str | None = None,
    gyr_columns: Sequence[str] | str | None = None,
    quat_columns: Sequence[str] | str | None = None,
    time_column: str | None = None,
    unit: str | None = None,
    time_range: str | tuple | None = None,
    limits: Limits | None = None,
) -> Recording:
    r"""Read a recording from a CSV file (plain or gzip-compressed), in bounded memory.

    Parameters
    ----------
    path : str or path-like
        CSV file with one header row; ``.gz`` is detected from the content.
    mag_columns, acc_columns, gyr_columns, quat_columns, time_column
        Column names when they differ from the defaults (``mx,my,mz`` …).
    unit : str, optional
        Unit label of the magnetometer values (``"uT"``, ``"mG"``, ``"G"``, ``"nT"``,
        ``"LSB"``).
    time_range : "A:B" or (A, B), optional
        Keep rows with ``A <= t < B`` (seconds).
    limits : Limits, optional
        Caps on size, rows and line length (:class:`magfit.io.csvread.Limits`; defaults
        in docs/inputs.md).

    Returns
    -------
    Recording

    Raises
    ------
    InputError
        Missing/empty/header-less file, duplicate or missing columns, non-numeric cells,
        no usable rows, a limit exceeded.

    Examples
    --------
    >>> import magfit, pathlib, tempfile, warnings
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "log.csv"
    >>> _ = path.write_text("t,mx,my,mz\n0,1,2,3\n0.1,4,5,nan\n")
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")  # the row with a nan is dropped, with a warning
    ...     rec = magfit.read_csv(path, unit="uT")
    >>> rec.mag.shape, rec.unit
    ((1, 3), 'uT')
    """
    source = "<stdin>" if os.fspath(path) == "-" else message_text(os.fspath(path), 200)
    keywords = {
        "mag_columns": mag_columns,
        "acc_columns": acc_columns,
        "gyr_columns": gyr_columns,
        "quat_columns": quat_columns,
        "time_column": time_column,
        "source": source,
    }
    with open_csv(path, limits) as stream:
        names = stream.header()
        try:
            rows = _filled(stream, keywords, fast=True)
        except NotFast:  # not a plain table of numbers: read again, by pandas
            stream.rewind()
            rows = _filled(stream, keywords, fast=False)
    if rows is None:  # header only: the checks of _arrays give the message
        _arrays(Columns({n: np.empty(0, dtype=object) for n in names}, 1), **keywords)
    rec = Recording(**rows.result(), unit=unit, source=source)
    if rows.nonfinite:
        rec = _drop_nonfinite(rec, source)
    return rec.time_slice(time_range)


def _frame_to_bytes(frame, path: str | os.PathLike) -> bytes:
    text = frame.to_csv(index=False, lineterminator="\n")
    data = text.encode("utf-8")
    if str(path).endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    return data


def write_csv(recording: Recording, path: str | os.PathLike, *, precision: int = 9) -> None:
    """Write a recording in the schema of docs/contracts.md (atomic; ``.gz`` suffix compresses)."""
    import pandas as pd

    cols: dict[str, np.ndarray] = {}
    if recording.t is not None:
        cols["t"] = recording.t
    for name, arr in (("mag", recording.mag), ("acc", recording.acc), ("gyr", recording.gyr)):
        if arr is not None:
            for c, values in zip(DEFAULT_COLUMNS[name], arr.T, strict=False):
                cols[c] = values
    if recording.quat is not None:
        for c, values in zip(DEFAULT_COLUMNS["quat"], recording.quat.T, strict=False):
            cols[c] = values
    if recording.ref_valid is not None:
        cols["ref_valid"] = recording.ref_valid.astype(int)
    n = len(recording)
    cols.update({k: np.full(n, v) if v.ndim == 0 else v for k, v in recording.extra.items()})
    frame = pd.DataFrame(cols)
    fmt = f"%.{precision}g"
    text = frame.to_csv(index=False, float_format=fmt, lineterminator="\n")
    data = text.encode("utf-8")
    if str(path).endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    atomic_write_bytes(path, data)


def apply_to_csv(
    calibration,
    src: str | os.PathLike,
    dst: str | os.PathLike,
    *,
    mag_columns: Sequence[str] | str | None = None,
    unit: str | None = None,
) -> int:
    """Calibrate the magnetometer columns of ``src`` into ``dst``; other columns unchanged.

    A calibration with interference terms needs their columns (and ``t`` for a delay) in
    ``src``; without them it is refused with the reason.

    Every other cell is copied as text, so values keep their exact spelling. Rows with
    non-finite magnetometer values stay, calibrated to ``nan``. The output is written
    atomically. Returns the number of rows.
    """
    frame = read_table(src, as_text=True)
    cols = parse_columns(mag_columns, 3, "mag columns") or DEFAULT_COLUMNS["mag"]
    rec = recording_from_frame(frame, mag_columns=cols, source=str(src), drop_nonfinite=False)
    needed = [k.column for k in calibration.interference]
    if needed:  # the cells were read as text: convert the columns the terms multiply
        lacking = [c for c in needed if c not in frame.columns]
        if lacking:
            raise InputError(
                f"{message_text(os.fspath(src))} lacks the column(s) {', '.join(lacking)} that "
                "the calibration's interference terms multiply"
            )
        columns = _numeric(Columns(frame_columns(frame), 1), needed, message_text(os.fspath(src)))
        rec = replace(rec, extra=dict(zip(needed, columns, strict=True)))
    calibrated = calibration.apply(rec, unit=unit)
    for i, c in enumerate(cols):
        frame[c] = [f"{v:.9g}" for v in calibrated[:, i]]
    atomic_write_bytes(dst, _frame_to_bytes(frame, dst))
    return len(frame)


def read_any(
    path: str | os.PathLike,
    *,
    unit: str | None = None,
    time_range: str | tuple | None = None,
    mag_topic: str | None = None,
    imu_topic: str | None = None,
    instance: int = 0,
    **columns: Any,
) -> Recording:
    r"""Read a recording from any supported file, chosen by its name.

    ``.bag`` (ROS 1), a ROS 2 bag folder (with ``metadata.yaml``), ``.db3`` or ``.mcap``
    → :func:`magfit.io.ros.read_rosbag` (µT); ``.ulg`` → :func:`magfit.io.ulog.read_ulog`
    (gauss); ``.bin`` → :func:`magfit.io.dataflash.read_dataflash` (mG, ArduPilot's
    correction undone); anything else → :func:`read_csv`. The column options apply to CSV
    only, the topic options to bags and ``instance`` (the compass) to ULog and DataFlash.

    Parameters
    ----------
    path : str or path-like
        The file (or a ROS 2 bag folder).
    unit : str, optional
        CSV: the unit label. Bags and ULog carry their own unit; a different label is an
        error.
    time_range : "A:B" or (A, B), optional
        Seconds of ``t`` (for bags and ULog: from the first magnetometer sample).
    mag_topic, imu_topic : str, optional
        Bags: the topics, as :func:`magfit.io.ros.read_rosbag` takes them.
    instance : int
        ULog and DataFlash: the compass, 0 for the first.
    **columns
        CSV: ``mag_columns``, ``acc_columns``, ``gyr_columns``, ``quat_columns`` and
        ``time_column``, as :func:`read_csv` takes them.

    Raises
    ------
    InputError
        As the chosen reader; also a ``unit`` that contradicts a bag's or log's unit.
    """

    _column_keywords(columns)  # an unknown keyword is an error for every format
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in (".ulg", ".bin") or is_rosbag(p):
        if suffix == ".ulg":
            rec = read_ulog(p, instance=instance)
        elif suffix == ".bin":
            rec = read_dataflash(p, instance=instance)
        else:
            rec = read_rosbag(p, mag_topic=mag_topic, imu_topic=imu_topic)
        if unit is not None and unit != rec.unit:
            raise InputError(
                f"{p}: the log's magnetometer data are in {rec.unit!r} (converted from the "
                f"message's own unit); --unit {unit} does not apply"
            )
        return rec.time_slice(time_range)
    return read_csv(path, unit=unit, time_range=time_range, **columns)


def read_instances(path: str | os.PathLike, **kw: Any) -> list[Recording]:
    r"""Every magnetometer of a file, one recording each.

    A DataFlash ``.bin`` gives one per ``MAG`` instance, a ULog one per ``sensor_mag``
    instance (each with ``extra["instance"]`` and ``extra["device_id"]`` when the log
    has it); any other file gives ``[read_any(path, **kw)]``.

    Parameters
    ----------
    path : str or os.PathLike
    **kw
        As :func:`read_any` (``instance`` is ignored: every instance is read).

    Returns
    -------
    list of Recording

    Raises
    ------
    InputError
        As :func:`read_any`.
    """
    suffix = Path(path).suffix.lower()
    if suffix in (".bin", ".ulg"):
        unit, time_range = kw.get("unit"), kw.get("time_range")
        reader = read_dataflash_instances if suffix == ".bin" else read_ulog_instances
        recs = reader(Path(path))
        if unit is not None and any(unit != r.unit for r in recs):
            raise InputError(
                f"{message_text(os.fspath(path))}: the log's magnetometer data are in "
                f"{recs[0].unit!r}; --unit {unit} does not apply"
            )
        return [r.time_slice(time_range) for r in recs]
    kw.pop("instance", None)
    return [read_any(path, **kw)]
