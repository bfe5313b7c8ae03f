r"""The in-memory form of a recording: magnetometer samples plus optional companions.

A :class:`Recording` is what :func:`magfit.read_csv` returns and what every fit,
evaluation and export accepts. Arrays are float64 rows of x, y, z (shape ``(N, 3)``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from magfit.core.errors import InputError, MagfitWarning
from magfit.core.numeric import all_finite

__all__ = ["Recording", "as_mag_array", "as_row_mask", "masked_rows", "parse_range"]


def masked_rows(value: object) -> np.ndarray | None:
    """Rows of a :class:`numpy.ma.MaskedArray` with any masked entry; ``None`` if not masked."""
    if not np.ma.isMaskedArray(value):
        return None
    mask = np.ma.getmaskarray(value)
    return mask.any(axis=-1) if mask.ndim > 1 else mask


def as_row_mask(value: object, n: int, name: str = "exclude") -> np.ndarray | None:
    """``value`` as a boolean array of shape (n,): one flag per sample; ``None`` stays ``None``.

    Raises
    ------
    InputError
        When it is not boolean or has another shape.
    """
    if value is None:
        return None
    mask = np.asarray(value)
    if mask.dtype != bool or mask.shape != (n,):
        raise InputError(f"`{name}` must be a boolean array of {n} values")
    return mask


def as_rows(value: object, name: str) -> np.ndarray:
    """Convert ``value`` to a float64 array of shape (N, 3); non-finite values are kept.

    A masked array's masked entries become NaN (never their hidden data values).

    Raises
    ------
    InputError
        On a wrong shape or a non-numeric value.
    """
    try:
        if np.ma.isMaskedArray(value):
            arr = np.ma.filled(np.ma.asarray(value).astype(float), np.nan)
        else:
            arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"Expected `{name}` to be numeric with shape (N, 3).") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"Expected `{name}` to have shape (N, 3), got {arr.shape}.")
    return arr


def as_mag_array(mag: object, name: str = "mag") -> np.ndarray:
    """Validate and convert ``mag`` to a float64 array of shape (N, 3).

    The rows of a :class:`numpy.ma.MaskedArray` with a masked entry are dropped, with a
    :class:`~magfit.core.errors.MagfitWarning` counting them.

    Raises
    ------
    InputError
        On a wrong shape, a non-numeric value or a non-finite value (in an unmasked row).
    """
    arr = as_rows(mag, name)
    hidden = masked_rows(mag)
    if hidden is not None and hidden.any():
        n = int(np.count_nonzero(hidden))
        warnings.warn(
            f"`{name}`: dropped {n} of {len(arr)} masked rows", MagfitWarning, stacklevel=3
        )
        arr = arr[~hidden]
        if len(arr) == 0:
            raise InputError(f"`{name}` has no unmasked rows")
    if not all_finite(arr):
        bad = int(np.count_nonzero(~np.all(np.isfinite(arr), axis=1)))
        raise InputError(f"`{name}` has {bad} row(s) with NaN or infinite values.")
    return arr


def parse_range(text: str | tuple | None) -> tuple[float, float] | None:
    """Parse ``"A:B"`` (seconds; either side may be empty) into ``(A, B)``."""
    if text is None:
        return None
    if isinstance(text, tuple):
        start, stop = text
        return float(start), float(stop)
    parts = str(text).split(":")
    if len(parts) != 2:
        raise InputError(f"time range must look like START:END, got {text!r}")
    try:
        start = float(parts[0]) if parts[0].strip() else -np.inf
        stop = float(parts[1]) if parts[1].strip() else np.inf
    except ValueError:
        raise InputError(f"time range must be numbers START:END, got {text!r}") from None
    if not start < stop:
        raise InputError(f"time range {text!r} is empty: START must be below END")
    return start, stop


@dataclass
class Recording:
    r"""Samples of one recording.

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
        Raw magnetometer samples, unit ``unit``.
    t : ndarray, shape (N,), optional
        Time in seconds.
    acc : ndarray, shape (N, 3), optional
        Accelerometer, specific force (a level device at rest reads +g on its up axis).
    gyr : ndarray, shape (N, 3), optional
        Angular rate (rad/s unless the source says otherwise).
    quat : ndarray, shape (N, 4), optional
        Reference orientation, Hamilton, scalar first, body → world.
    ref_valid : ndarray of bool, shape (N,), optional
        Where the reference is usable.
    unit : str, optional
        Unit label of ``mag``.
    extra : dict of str to ndarray
        Further numeric columns (e.g. a device's own offset estimate, ``current``,
        ``throttle``), each shape (N,); or numbers of shape () that describe the whole
        recording (a log reader's ``device_id`` and ``instance``), kept by :meth:`select`.
    source : str
        Where the data came from (a path), for messages.
    stream : str
        The log stream the magnetometer rows came from (a ULog topic such as
        ``"sensor_mag"``, a DataFlash message such as ``"MAG"``); empty for tables.
    """

    mag: np.ndarray
    t: np.ndarray | None = None
    acc: np.ndarray | None = None
    gyr: np.ndarray | None = None
    quat: np.ndarray | None = None
    ref_valid: np.ndarray | None = None
    unit: str | None = None
    extra: dict = field(default_factory=dict)
    source: str = ""
    stream: str = ""

    def __post_init__(self) -> None:
        self.mag = np.asarray(self.mag, dtype=float)
        if self.mag.ndim != 2 or self.mag.shape[1] != 3:
            raise InputError(f"Expected `mag` to have shape (N, 3), got {self.mag.shape}.")
        n = len(self.mag)
        for name, width in (("t", None), ("acc", 3), ("gyr", 3), ("quat", 4), ("ref_valid", None)):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.asarray(value, dtype=bool if name == "ref_valid" else float)
            expected = (n,) if width is None else (n, width)
            if arr.shape != expected:
                raise InputError(f"Expected `{name}` to have shape {expected}, got {arr.shape}.")
            setattr(self, name, arr)
        self.extra = {k: np.asarray(v, dtype=float) for k, v in self.extra.items()}

    def __len__(self) -> int:
        return len(self.mag)

    def select(self, mask: np.ndarray) -> Recording:
        """Rows where ``mask`` is true (boolean array, shape (N,)) or at given indices."""
        idx = np.asarray(mask)

        def pick(a):
            return None if a is None else a[idx]

        return replace(
            self,
            mag=self.mag[idx],
            t=pick(self.t),
            acc=pick(self.acc),
            gyr=pick(self.gyr),
            quat=pick(self.quat),
            ref_valid=pick(self.ref_valid),
            extra={k: v if v.ndim == 0 else v[idx] for k, v in self.extra.items()},
        )

    def time_slice(self, time_range: str | tuple | None) -> Recording:
        """Rows with ``START <= t < END`` (seconds); ``None`` keeps everything."""
        bounds = parse_range(time_range)
        if bounds is None:
            return self
        if self.t is None:
            raise InputError(f"{self.source or 'data'}: a time range needs a `t` column")
        start, stop = bounds
        mask = (self.t >= start) & (self.t < stop)
        if not np.any(mask):
            raise InputError(
                f"{self.source or 'data'}: no samples in time range {start:g}:{stop:g} "
                f"(t spans {self.t.min():g} to {self.t.max():g} s)"
            )
        return self.select(mask)
