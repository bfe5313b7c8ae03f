r"""Reading and writing recordings as CSV (plain or gzip), per docs/contracts.md "Data files".

One header row. Default columns: ``t``, ``mx,my,mz``, ``ax,ay,az``, ``gx,gy,gz``,
``qw,qx,qy,qz``, ``ref_valid``; other names are mapped with the ``*_columns`` arguments,
other columns are kept in :attr:`Recording.extra` when numeric. Rows with a non-finite
magnetometer value are dropped with a :class:`~magfit.core.errors.MagfitWarning` that says how
many. Files are read through :mod:`magfit.io.csvread` (bounded by its
:class:`~magfit.io.csvread.Limits`; ``"-"`` is standard input), in chunks parsed by
:func:`pandas.read_csv`; :func:`read_csv` converts each chunk to arrays before the next is
parsed, so a large file is never held as text or as a whole DataFrame.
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
from magfit.io.csvread import Limits, open_csv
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


def _numeric(frame, names: Sequence[str], source: str) -> np.ndarray:
    import pandas as pd

    out = np.empty((len(frame), len(names)))
    for i, name in enumerate(names):
        col = frame[name]
        if col.dtype.kind in "fiub":
            out[:, i] = col.to_numpy(dtype=float)
            continue
        converted = pd.to_numeric(col.astype(str).str.strip().replace({"": "nan"}), errors="coerce")
        bad = converted.isna() & ~col.astype(str).str.strip().str.lower().isin(
            ["", "nan", "inf", "-inf", "+inf", "infinity", "-infinity", "na", "null"]
        )
        if bad.any():
            row = int(np.argmax(bad.to_numpy()))
            label = frame.index[row]
            number = int(label) + 1 if isinstance(label, (int, np.integer)) else row + 1
            raise InputError(
                f"{source}: non-numeric value '{message_text(col.iloc[row])}' in column "
                f"'{message_text(name, 40)}' (data row {number})"
            )
        out[:, i] = converted.to_numpy(dtype=float)
    return out


def recording_from_frame(
    frame,
    *,
    mag_columns: Sequence[str] | str | None = None,
    acc_columns: Sequence[str] | str | None = None,
    gyr_columns: Sequence[str] | str | None = None,
    quat_columns: Sequence[str] | str | None = None,
    time_column: str | None = None,
    unit: str | None = None,
    source: str = "data",
    drop_nonfinite: bool = True,
) -> Recording:
    r"""Build a :class:`Recording` from a :class:`pandas.DataFrame`.

    Parameters
    ----------
    frame : pandas.DataFrame
        One row per sample.
    mag_columns, acc_columns, gyr_columns : sequence of 3 str or "X,Y,Z", optional
        Column names; defaults ``mx,my,mz``, ``ax,ay,az``, ``gx,gy,gz``. The magnetometer
        columns must exist; the others are used when present.
    quat_columns : sequence of 4 str, optional
        Reference quaternion (default ``qw,qx,qy,qz``).
    time_column : str, optional
        Default ``t``.
    unit : str, optional
        Unit label of the magnetometer values.
    source : str
        Name used in messages.
    drop_nonfinite : bool
        Drop rows whose magnetometer values are not finite (with a warning).
    """
    columns = [str(c) for c in frame.columns]
    mag_cols = parse_columns(mag_columns, 3, "mag columns") or DEFAULT_COLUMNS["mag"]
    missing = [c for c in mag_cols if c not in columns]
    if missing:
        raise InputError(
            f"{source}: missing magnetometer column(s) {', '.join(missing)}; found columns: "
            f"{', '.join(columns[:20])}{' ...' if len(columns) > 20 else ''} "
            "(map others with --mag-columns X,Y,Z)"
        )
    if len(frame) == 0:
        raise InputError(f"{source} has a header but no data rows")
    mag = _numeric(frame, mag_cols, source)
    optional: dict[str, Any] = {}
    used = set(mag_cols)
    for name, given, count in (
        ("acc", acc_columns, 3),
        ("gyr", gyr_columns, 3),
        ("quat", quat_columns, 4),
    ):
        cols = parse_columns(given, count, f"{name} columns")
        if cols is not None:
            absent = [c for c in cols if c not in columns]
            if absent:
                raise InputError(f"{source}: missing {name} column(s) {', '.join(absent)}")
        else:
            cols = DEFAULT_COLUMNS[name]
            if not all(c in columns for c in cols):
                continue
        used |= set(cols)
        optional[name] = _numeric(frame, cols, source)
    tcol = time_column or "t"
    if time_column is not None and tcol not in columns:
        raise InputError(f"{source}: missing time column {tcol!r}")
    t = _numeric(frame, [tcol], source)[:, 0] if tcol in columns else None
    ref_valid = None
    if "ref_valid" in columns:
        ref_valid = _numeric(frame, ["ref_valid"], source)[:, 0]
        ref_valid = np.nan_to_num(ref_valid, nan=0.0) > 0.5
    used |= {tcol, "ref_valid"}
    extra = {}
    for c in columns:
        if c in used:
            continue
        col = frame[c]
        if col.dtype.kind in "fiub":
            extra[c] = col.to_numpy(dtype=float)
    rec = Recording(
        mag=mag,
        t=t,
        acc=optional.get("acc"),
        gyr=optional.get("gyr"),
        quat=optional.get("quat"),
        ref_valid=ref_valid,
        unit=unit,
        extra=extra,
        source=source,
    )
    return _drop_nonfinite(rec, source) if drop_nonfinite else rec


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


def _concat(parts: list[Recording], source: str, unit: str | None) -> Recording:
    """One recording from the chunks' recordings (same columns in each)."""
    if len(parts) == 1:
        return parts[0]

    def join(name: str):
        arrays = [getattr(r, name) for r in parts]
        return None if arrays[0] is None else np.concatenate(arrays)

    keys = [k for k in parts[0].extra if all(k in r.extra for r in parts)]
    return Recording(
        mag=join("mag"),
        t=join("t"),
        acc=join("acc"),
        gyr=join("gyr"),
        quat=join("quat"),
        ref_valid=join("ref_valid"),
        unit=unit,
        extra={k: np.concatenate([r.extra[k] for r in parts]) for k in keys},
        source=source,
    )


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
    >>> import magfit, tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "log.csv")
    >>> _ = open(path, "w").write("t,mx,my,mz\n0,1,2,3\n0.1,4,5,nan\n")
    >>> import warnings; warnings.simplefilter("ignore")
    >>> rec = magfit.read_csv(path, unit="uT")
    >>> rec.mag.shape, rec.unit
    ((1, 3), 'uT')
    """
    import pandas as pd

    source = "<stdin>" if os.fspath(path) == "-" else message_text(os.fspath(path), 200)
    keywords = {
        "mag_columns": mag_columns,
        "acc_columns": acc_columns,
        "gyr_columns": gyr_columns,
        "quat_columns": quat_columns,
        "time_column": time_column,
        "unit": unit,
        "source": source,
    }
    parts = []
    with open_csv(path, limits) as stream:
        names = stream.header()
        for chunk in stream.chunks():
            parts.append(recording_from_frame(chunk, drop_nonfinite=False, **keywords))
    if not parts:  # header only: the frame's own checks give the message
        recording_from_frame(pd.DataFrame(columns=names), **keywords)
    rec = _drop_nonfinite(_concat(parts, source, unit), source)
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
        columns = _numeric(frame, needed, message_text(os.fspath(src)))
        rec = replace(rec, extra={c: columns[:, i] for i, c in enumerate(needed)})
    calibrated = calibration.apply(rec, unit=unit)
    for i, c in enumerate(cols):
        frame[c] = [f"{v:.9g}" for v in calibrated[:, i]]
    atomic_write_bytes(dst, _frame_to_bytes(frame, dst))
    return len(frame)


def read_any(
    path: str | os.PathLike,
    *,
    mag_columns: Sequence[str] | str | None = None,
    acc_columns: Sequence[str] | str | None = None,
    gyr_columns: Sequence[str] | str | None = None,
    quat_columns: Sequence[str] | str | None = None,
    time_column: str | None = None,
    unit: str | None = None,
    time_range: str | tuple | None = None,
    mag_topic: str | None = None,
    imu_topic: str | None = None,
    instance: int = 0,
) -> Recording:
    r"""Read a recording from any supported file, chosen by its name.

    ``.bag`` (ROS 1), a ROS 2 bag folder (with ``metadata.yaml``), ``.db3`` or ``.mcap``
    → :func:`magfit.io.ros.read_rosbag` (µT); ``.ulg`` → :func:`magfit.io.ulog.read_ulog`
    (gauss); ``.bin`` → :func:`magfit.io.dataflash.read_dataflash` (mG, ArduPilot's
    correction undone); anything else → :func:`read_csv`. The column options apply to CSV
    only, the topic options to bags and ``instance`` (the compass) to ULog and DataFlash.

    Parameters
    ----------
    unit : str, optional
        CSV: the unit label. Bags and ULog carry their own unit; a different label is an
        error.
    time_range : "A:B" or (A, B), optional
        Seconds of ``t`` (for bags and ULog: from the first magnetometer sample).

    Raises
    ------
    InputError
        As the chosen reader; also a ``unit`` that contradicts a bag's or log's unit.
    """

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
    return read_csv(
        path,
        mag_columns=mag_columns,
        acc_columns=acc_columns,
        gyr_columns=gyr_columns,
        quat_columns=quat_columns,
        time_column=time_column,
        unit=unit,
        time_range=time_range,
    )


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
