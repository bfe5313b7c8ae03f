r"""Interference terms of a calibration: a field proportional to a logged quantity.

On a vehicle the motors and the battery current add a field that follows the throttle
or the current, slightly late. The calibration model with interference terms is
(docs/theory.md §13)

.. math:: m = W\,\Bigl(y - o - \sum_j k_j\, x_j(t - \Delta t_j)\Bigr)

with ``y`` the raw sample (raw units), ``x_j`` a data column (amperes, or throttle in
0–1), ``k_j`` = :attr:`Interference.vector` (raw units per ampere or per unit throttle,
in the sensor frame of the raw data) and ``Δt_j`` = :attr:`Interference.delay_s`.

:func:`interference_field` evaluates the sum ``Σ k_j x_j(t − Δt_j)`` for a recording;
:func:`remove_interference` returns the recording with it subtracted, so any code that
applies ``m = W (y − o)`` applies the full model to the result.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from magfit.core.errors import InputError
from magfit.core.recording import Recording

__all__ = [
    "MAX_DELAY_S",
    "SOURCES",
    "Interference",
    "check_terms",
    "delayed",
    "interference_field",
    "missing_columns",
    "remove_interference",
    "unit_of",
]

#: The quantities an interference term may follow.
SOURCES = ("current", "throttle")
#: Largest delay accepted in a calibration, seconds (a fit searches ±0.1 s).
MAX_DELAY_S = 1.0
#: The column names allowed: a letter, then letters, digits, ``_``, ``.``, ``-`` (≤ 64).
_COLUMN_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.-")


def unit_of(source: str, raw_unit: str | None) -> str:
    r"""The unit label of an interference vector: ``"<raw>/A"`` or ``"<raw>/throttle"``.

    Parameters
    ----------
    source : {"current", "throttle"}
    raw_unit : str or None
        The raw unit of the calibration (``None`` → ``"raw"``).

    Returns
    -------
    str
    """
    per = "A" if source == "current" else "throttle"
    return f"{raw_unit or 'raw'}/{per}"


def _column_name(value: Any, name: str) -> str:
    if not isinstance(value, str) or not value or len(value) > 64:
        raise InputError(f"`{name}` must be a column name of 1 to 64 characters, got {value!r:.40}")
    if not value[0].isascii() or not value[0].isalpha() or not set(value) <= _COLUMN_CHARS:
        raise InputError(
            f"`{name}` {value!r:.40} is not a column name (a letter, then letters, digits, "
            "'_', '.' or '-')"
        )
    return value


@dataclass(frozen=True, eq=False)
class Interference:
    r"""One interference term ``k x(t − Δt)`` of a calibration.

    Parameters
    ----------
    source : {"current", "throttle"}
        What the column measures.
    column : str
        The data column it multiplies (``"current"``, ``"throttle"``, ``"motor1"`` …).
    vector : array_like, shape (3,)
        ``k``: raw units per ampere (``source="current"``) or per unit throttle (0–1),
        in the sensor frame of the raw data.
    unit : str
        Label of ``vector``, e.g. ``"uT/A"`` or ``"uT/throttle"``.
    delay_s : float
        ``Δt`` in seconds, ``|Δt| <= MAX_DELAY_S``: the field at ``t`` follows
        ``x(t − Δt)`` (negative: the logged column lags the field).

    Raises
    ------
    InputError
        An unknown source, a column that is not a plain name, a vector that is not three
        finite numbers, a delay out of range.

    Notes
    -----
    Frozen, compared by value (``==`` is exact on every field); not hashable.
    """

    source: str
    column: str
    vector: np.ndarray
    unit: str
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.source, str) or self.source not in SOURCES:
            raise InputError(
                f"interference `source` must be one of {', '.join(SOURCES)}, got "
                f"{self.source!r:.40}"
            )
        _column_name(self.column, "interference column")
        try:
            vector = np.array(self.vector, dtype=float)
        except (TypeError, ValueError):
            raise InputError("interference `vector` must be three numbers") from None
        if vector.shape != (3,) or not np.all(np.isfinite(vector)):
            raise InputError(
                f"interference `vector` must be three finite numbers, got shape {vector.shape}"
            )
        vector.setflags(write=False)
        if not isinstance(self.unit, str) or not 0 < len(self.unit) <= 32:
            raise InputError(f"interference `unit` must be a short string, got {self.unit!r:.40}")
        delay = self.delay_s
        if (
            not isinstance(delay, numbers.Real)
            or isinstance(delay, bool)
            or not (math.isfinite(delay) and -MAX_DELAY_S <= delay <= MAX_DELAY_S)
        ):
            raise InputError(
                f"interference `delay_s` must be a number in [-{MAX_DELAY_S:g}, "
                f"{MAX_DELAY_S:g}] s, got {delay!r:.40}"
            )
        object.__setattr__(self, "vector", vector)
        object.__setattr__(self, "delay_s", float(delay))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Interference):
            return NotImplemented
        return (
            (self.source, self.column, self.unit, self.delay_s)
            == (other.source, other.column, other.unit, other.delay_s)
        ) and bool(np.array_equal(self.vector, other.vector))

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict:
        r"""The JSON form ``{source, column, vector, unit, delay_s}`` (docs/contracts.md)."""
        return {
            "source": self.source,
            "column": self.column,
            "vector": [float(v) for v in self.vector],
            "unit": self.unit,
            "delay_s": self.delay_s,
        }

    @classmethod
    def from_dict(cls, data: Any, name: str = "interference") -> Interference:
        r"""Read one term strictly (every key required, no other key, JSON numbers only).

        Raises
        ------
        InputError
            A missing or unknown key, or a value :class:`Interference` refuses.
        """
        if not isinstance(data, dict):
            raise InputError(f"`{name}` must be a JSON object, got {type(data).__name__}")
        keys = {"source", "column", "vector", "unit", "delay_s"}
        if set(data) != keys:
            missing = sorted(keys - set(data))
            extra = sorted(str(k) for k in set(data) - keys)
            what = f"lacks {', '.join(missing)}" if missing else f"has unknown {', '.join(extra)}"
            raise InputError(f"`{name}` {what}")
        vector = data["vector"]
        if (
            not isinstance(vector, list)
            or len(vector) != 3
            or not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in vector)
        ):
            raise InputError(f"`{name}.vector` must be a list of three numbers")
        delay = data["delay_s"]
        if isinstance(delay, bool) or not isinstance(delay, numbers.Real):
            raise InputError(f"`{name}.delay_s` must be a number")
        return cls(data["source"], data["column"], np.array(vector, float), data["unit"], delay)


def check_terms(terms: Any) -> tuple[Interference, ...]:
    r"""``terms`` as a tuple of :class:`Interference`, each column at most once.

    Raises
    ------
    InputError
        Not a sequence of :class:`Interference`, or a column used twice.
    """
    if terms is None:
        return ()
    if isinstance(terms, (str, bytes, Interference)) or not isinstance(terms, Iterable):
        raise InputError("`interference` must be a sequence of Interference terms")
    out = tuple(terms)
    seen: set[str] = set()
    for term in out:
        if not isinstance(term, Interference):
            raise InputError(
                f"`interference` must hold Interference terms, got {type(term).__name__}"
            )
        if term.column in seen:
            raise InputError(f"`interference` uses column {term.column!r} twice")
        seen.add(term.column)
    return out


def missing_columns(terms: Sequence[Interference], columns: Iterable[str]) -> list[str]:
    r"""The columns ``terms`` need that are not among ``columns``."""
    have = set(columns)
    return [t.column for t in terms if t.column not in have]


def delayed(x: np.ndarray, t: np.ndarray | None, delay_s: float) -> np.ndarray:
    r"""``x(t − Δt)`` by linear interpolation, held at the first value before the start and
    at the last after the end.

    Parameters
    ----------
    x : ndarray, shape (N,)
        The column's values at the times ``t``.
    t : ndarray, shape (N,) or None
        Non-decreasing times, seconds; needed only when ``delay_s != 0``.
    delay_s : float
        ``Δt``, seconds (negative: ``x`` lags the field).

    Returns
    -------
    ndarray, shape (N,)

    Raises
    ------
    InputError
        A delay without times, or times that are not finite and non-decreasing.
    """
    x = np.asarray(x, dtype=float)
    if delay_s == 0:
        return x
    if t is None:
        raise InputError(f"an interference delay of {delay_s * 1e3:.1f} ms needs a time column `t`")
    t = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise InputError("an interference delay needs finite, non-decreasing times `t`")
    return np.interp(t - delay_s, t, x)


def interference_field(
    terms: Sequence[Interference],
    columns: Mapping[str, np.ndarray],
    t: np.ndarray | None,
    n: int,
    what: str = "data",
) -> np.ndarray:
    r"""``Σ_j k_j x_j(t − Δt_j)`` in raw units, shape (N, 3).

    Parameters
    ----------
    terms : sequence of Interference
    columns : mapping of str to ndarray, shape (N,)
        The data columns (a recording's ``extra``).
    t : ndarray, shape (N,) or None
        Times, seconds (needed for a non-zero delay).
    n : int
        Number of samples.
    what : str
        Name of the data, for messages.

    Raises
    ------
    InputError
        A column the terms need is missing, not of length N, or not finite.
    """
    out = np.zeros((n, 3))
    lacking = missing_columns(terms, columns)
    if lacking:
        raise InputError(
            f"{what} lack the column(s) {', '.join(lacking)} that the calibration's interference "
            "terms multiply; log them or apply a calibration fitted without --compensate"
        )
    for term in terms:
        x = np.asarray(columns[term.column], dtype=float)
        if x.shape != (n,):
            raise InputError(f"{what}: column {term.column!r} has shape {x.shape}, expected ({n},)")
        if not np.all(np.isfinite(x)):
            bad = int(np.count_nonzero(~np.isfinite(x)))
            raise InputError(f"{what}: column {term.column!r} has {bad} non-finite value(s)")
        out += np.outer(delayed(x, t, term.delay_s), term.vector)
    return out


def remove_interference(terms: Sequence[Interference], recording: Recording) -> Recording:
    r"""The recording with ``Σ k_j x_j(t − Δt_j)`` subtracted from its magnetometer samples.

    Parameters
    ----------
    terms : sequence of Interference
        An empty sequence returns ``recording`` itself.
    recording : Recording

    Returns
    -------
    Recording
        Same columns; ``mag`` corrected (raw units).

    Raises
    ------
    InputError
        As :func:`interference_field`.
    """
    if not terms:
        return recording
    what = recording.source or "the data"
    field = interference_field(terms, recording.extra, recording.t, len(recording), what)
    return replace(recording, mag=recording.mag - field, extra=dict(recording.extra))
