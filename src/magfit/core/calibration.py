r"""The calibration result type shared by every method.

Model (docs/theory.md eq. 0.1 inverted):

.. math:: m = W\,(y - o)

with ``y`` the raw sample, ``o`` = :attr:`Calibration.hard_iron_offset` (raw units) and
``W`` = :attr:`Calibration.soft_iron_matrix`. ``|m|`` is close to
:attr:`Calibration.field_strength` (1.0 when normalised).

Magnitude data determine ``W`` only up to a left rotation ``R W`` (docs/theory.md §2),
so every result records its :attr:`Calibration.frame`:

``"spd"``
    symmetric positive definite (the minimal-rotation representative),
``"sensor"``
    lower triangular with a positive diagonal (sensor x axis kept, y in the x–y plane),
``"full"``
    as a solver returned it (also the default: a label that claims nothing about ``W``),
``"aligned"``
    rotated into the accelerometer/gyro frame using inertial data.

A :class:`Calibration` checks itself when it is built (:meth:`Calibration.validate`):
every problem raises :class:`~magfit.core.errors.InputError` with a one-line message that
names the field.

The JSON form (``format_version`` 1) is a stable contract, see docs/contracts.md. It is read
strictly by :meth:`Calibration.from_dict`, :meth:`Calibration.from_json` (a path) and
:meth:`Calibration.from_json_text` (a JSON document as a string).
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magfit.core.errors import FormatVersionError, InputError, UnitMismatchError
from magfit.core.files import STDIO, atomic_write_text, message_text
from magfit.core.interference import Interference, check_terms, remove_interference
from magfit.core.recording import masked_rows
from magfit.core.rotations import nearest_rotation

__all__ = [
    "FORMAT_VERSION",
    "FRAMES",
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_JSON_MAGNITUDE",
    "Calibration",
    "InvalidCalibrationError",
    "lower_triangular_part",
    "spd_part",
]

FORMAT_VERSION = 1
FRAMES = ("spd", "sensor", "full", "aligned")

#: Largest calibration JSON document accepted, in bytes (UTF-8) of the text.
MAX_JSON_BYTES = 2**20
#: Deepest nesting of arrays/objects accepted in a calibration JSON document.
MAX_JSON_DEPTH = 32
#: Largest magnitude accepted for a number in the calibration fields of a JSON document.
MAX_JSON_MAGNITUDE = 1e100

_EXCHANGE = np.eye(3)[::-1]


def spd_part(matrix: np.ndarray) -> np.ndarray:
    r"""Symmetric positive definite factor of the polar decomposition ``W = R P``.

    Parameters
    ----------
    matrix : ndarray, shape (3, 3)
        Any non-singular matrix ``W``.

    Returns
    -------
    ndarray, shape (3, 3)
        ``P = V Σ Vᵀ`` from the SVD ``W = U Σ Vᵀ``; ``PᵀP = WᵀW``.
    """
    _, s, vt = np.linalg.svd(matrix)
    p = (vt.T * s) @ vt
    return 0.5 * (p + p.T)


def lower_triangular_part(matrix: np.ndarray) -> np.ndarray:
    r"""Lower-triangular ``L`` with positive diagonal and ``LᵀL = WᵀW``.

    ``L = J R J`` with ``J`` the exchange matrix and ``R`` the upper Cholesky factor of
    ``J WᵀW J`` (docs/theory.md §2.1, "sensor-axis aligned"). ``matrix`` (shape (3, 3))
    is any non-singular ``W``, as for :func:`spd_part`; the result has shape (3, 3).
    """
    m = matrix.T @ matrix
    upper = np.linalg.cholesky(_EXCHANGE @ m @ _EXCHANGE).T
    return np.tril(_EXCHANGE @ upper @ _EXCHANGE)


def _jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats into plain JSON values."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


# ---------------------------------------------------------------------- checks
def _is_real(value: Any) -> bool:
    """``True`` for an int/float (Python or numpy scalar) that is not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _type_name(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _check_other(other: Any) -> None:
    """Raise InputError unless ``other`` is a :class:`Calibration` (for comparisons)."""
    if not isinstance(other, Calibration):
        raise InputError(f"`other` must be a Calibration, got {_type_name(other)}")


def _float_array(value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float ndarray of ``shape``; refuses bool, text and complex entries."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raise InputError(f"`{name}` must be numeric with shape {shape}") from None
    if raw.dtype.kind not in "iufO":
        raise InputError(f"`{name}` must be numeric, got an array of dtype {raw.dtype}")
    if raw.dtype.kind == "O" and not all(_is_real(v) for v in raw.ravel()):
        raise InputError(f"`{name}` must hold real numbers only")
    if raw.shape != shape:
        raise InputError(f"Expected `{name}` to have shape {shape}, got {raw.shape}.")
    return np.asarray(raw, dtype=float)


def _text(value: Any, name: str, *, optional: bool = False) -> str | None:
    if value is None and optional:
        return None
    if not isinstance(value, str):
        kind = "a string or null" if optional else "a string"
        raise InputError(f"`{name}` must be {kind}, got {_type_name(value)}")
    return value


def _mapping(value: Any, name: str) -> dict:
    if not isinstance(value, dict):
        raise InputError(f"`{name}` must be a dict (JSON object), got {_type_name(value)}")
    return value


def _check_depth(value: Any, limit: int = MAX_JSON_DEPTH) -> None:
    """Refuse containers nested deeper than ``limit`` (iterative: no recursion, no cycles)."""
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children: Any = item.values()
        elif isinstance(item, (list, tuple)):
            children = item
        else:
            continue
        if depth > limit:
            raise InputError(f"calibration data are nested deeper than {limit} levels")
        stack.extend((child, depth + 1) for child in children)


def _same(a: Any, b: Any) -> bool:
    """Exact equality that treats NaN as equal to NaN and compares arrays elementwise."""
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        x, y = np.asarray(a), np.asarray(b)
        if x.shape != y.shape:
            return False
        if x.dtype.kind in "biuf" and y.dtype.kind in "biuf":
            return bool(np.array_equal(x, y, equal_nan=True))
        return _same(x.tolist(), y.tolist())
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if _is_real(a) and _is_real(b) and math.isnan(a) and math.isnan(b):
        return True
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return False


def _close(a: np.ndarray, b: np.ndarray, scale: float, rtol: float, atol: float) -> bool:
    """``‖a − b‖ ≤ atol + rtol·scale`` with NaN allowed only where both have it."""
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    if not np.array_equal(nan_a, nan_b):
        return False
    diff = np.where(nan_a, 0.0, a - b)
    return bool(np.linalg.norm(diff) <= atol + rtol * scale)


def _nan_norm(a: np.ndarray) -> float:
    return float(np.linalg.norm(np.where(np.isnan(a), 0.0, a)))


def _pair_norm(a: np.ndarray, b: np.ndarray) -> float:
    return max(_nan_norm(a), _nan_norm(b))


# ---------------------------------------------------------------------- JSON readers
def _json_number(value: Any, name: str, *, nullable: bool = False) -> float:
    """A JSON number (not a bool, not a string) of magnitude ≤ 1e100; ``null`` → NaN."""
    if value is None and nullable:
        return math.nan
    if not _is_real(value):
        kind = "a number or null" if nullable else "a number"
        raise InputError(f"`{name}` must be {kind}, got {_type_name(value)} {value!r:.40}")
    if isinstance(value, numbers.Integral):
        if abs(int(value)) > MAX_JSON_MAGNITUDE:
            raise InputError(f"`{name}` is out of range (magnitude > {MAX_JSON_MAGNITUDE:g})")
        return float(value)
    number = float(value)
    if not math.isfinite(number):
        raise InputError(f"`{name}` must be finite, got {number!r}")
    if abs(number) > MAX_JSON_MAGNITUDE:
        raise InputError(f"`{name}` is out of range: {number:.3g} (limit {MAX_JSON_MAGNITUDE:g})")
    return number


def _json_list(value: Any, name: str, length: int, shape: str) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        got = f"length {len(value)}" if isinstance(value, (list, tuple)) else _type_name(value)
        raise InputError(f"`{name}` must be a list of shape {shape}, got {got}")
    return list(value)


def _json_vector(value: Any, name: str) -> np.ndarray:
    items = _json_list(value, name, 3, "(3,)")
    return np.array([_json_number(v, f"{name}[{i}]", nullable=True) for i, v in enumerate(items)])


def _json_matrix(value: Any, name: str) -> np.ndarray:
    rows = _json_list(value, name, 3, "(3, 3)")
    out = np.empty((3, 3))
    for i, row in enumerate(rows):
        items = _json_list(row, f"{name}[{i}]", 3, "(3,) (a matrix of shape (3, 3))")
        for j, v in enumerate(items):
            out[i, j] = _json_number(v, f"{name}[{i}][{j}]", nullable=True)
    return out


def _json_count(value: Any, name: str) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise InputError(f"`{name}` must be an integer, got {_type_name(value)} {value!r:.40}")
    if not 0 <= int(value) <= MAX_JSON_MAGNITUDE:
        raise InputError(f"`{name}` must be between 0 and {MAX_JSON_MAGNITUDE:g}, got {value}")
    return int(value)


def _json_bool(value: Any, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise InputError(f"`{name}` must be true or false, got {_type_name(value)} {value!r:.40}")
    return bool(value)


def _json_interference(value: Any, name: str) -> tuple[Interference, ...]:
    if not isinstance(value, list) or len(value) > 64:
        raise InputError(f"`{name}` must be a list of at most 64 terms, got {_type_name(value)}")
    terms = [Interference.from_dict(v, f"{name}[{i}]") for i, v in enumerate(value)]
    for i, term in enumerate(terms):
        for j, v in enumerate(term.vector):
            _json_number(float(v), f"{name}[{i}].vector[{j}]")
    return check_terms(terms)


#: How :meth:`Calibration.from_dict` reads each optional key (missing → the class default).
_JSON_FIELDS: dict[str, Callable[[Any, str], Any]] = {
    "method": _text,
    "options": _mapping,
    "field_strength": _json_number,
    "unit": lambda v, name: _text(v, name, optional=True),
    "frame": _text,
    "n_samples": _json_count,
    "residual_rms": lambda v, name: _json_number(v, name, nullable=True),
    "success": _json_bool,
    "message": _text,
    "diagnostics": _mapping,
    "interference": _json_interference,
}

_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")


def _json_depth(text: str) -> int:
    """Deepest ``[``/``{`` nesting of JSON ``text`` (strings skipped), without parsing it."""
    brackets = _NOT_BRACKET.sub("", _STRING.sub("", text))
    depth = deepest = 0
    for char in brackets:
        if char in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > MAX_JSON_DEPTH:
                    break
        else:
            depth -= 1
    return deepest


def _refuse_constant(name: str) -> float:
    raise InputError(f"calibration JSON contains {name}, which is not valid JSON (use null)")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise InputError(f"calibration JSON has the key {key!r} twice")
        out[key] = value
    return out


def _parse_json_text(text: str, what: str) -> Any:
    """Parse a calibration document with size, depth and strict-syntax limits."""
    if len(text) > MAX_JSON_BYTES or len(text.encode("utf-8")) > MAX_JSON_BYTES:
        raise InputError(f"{what} is larger than {MAX_JSON_BYTES} bytes: not a calibration")
    if _json_depth(text) > MAX_JSON_DEPTH:
        raise InputError(f"{what} is nested deeper than {MAX_JSON_DEPTH} levels")
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_refuse_constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
    except RecursionError:  # cannot happen after the depth check; kept as a guard
        raise InputError(f"{what} is nested too deeply") from None


class InvalidCalibrationError(InputError):
    r"""A result flagged ``success=True`` whose values are not a calibration.

    Raised by :meth:`Calibration.validate` when the offset or matrix is not finite, the
    residual is infinite or ``det W <= 0``, the values being otherwise well-formed: the
    same values make a valid *failed* result, see :meth:`failed`. The fit entry
    (:func:`magfit.fit`) catches it from a method and returns that failed result, so a fit
    reports a reflection or NaN in the result rather than raising.

    Attributes
    ----------
    calibration : Calibration
        The offending result, its fields normalised, still flagged ``success=True``.
    reason : str
        Why it is not a calibration, phrased for a fit's ``message``.
    """

    def __init__(self, message: str, calibration: Calibration, reason: str) -> None:
        super().__init__(message)
        self.calibration = calibration
        self.reason = reason

    def failed(self) -> Calibration:
        r"""The same values as a failed result.

        Returns
        -------
        Calibration
            ``success=False``; ``message`` is :attr:`reason`, followed by the original
            message when there was one.
        """
        cal = self.calibration
        cal.success = False
        cal.message = f"{self.reason}; {cal.message}" if cal.message else self.reason
        cal.validate()
        return cal


@dataclass(eq=False)
class Calibration:
    r"""A magnetometer calibration ``m = W (y − o)``.

    The constructor checks every field (:meth:`validate`) and raises
    :class:`~magfit.core.errors.InputError` naming the field on the first problem.

    Parameters
    ----------
    hard_iron_offset : array_like, shape (3,)
        ``o``, raw units (the ``unit`` label). Stored as a float ndarray.
    soft_iron_matrix : array_like, shape (3, 3)
        ``W``; maps raw units to the units of ``field_strength``. Stored as a float ndarray.
    field_strength : float
        Target ``|m|``, finite and > 0: 1.0 when normalised, or a physical value (e.g. 50.8
        for µT).
    unit : str or None
        Unit label of the raw data the calibration was fitted on (``"uT"``, ``"mG"``,
        ``"G"``, ``"nT"``, ``"LSB"``); ``None`` when unknown.
    frame : {"full", "spd", "sensor", "aligned"}
        Which representative of the rotation family ``{R W}`` this is. The default
        ``"full"`` makes no claim about ``W`` (every method states its own frame).
    method : str
        Registry key of the method that produced the result.
    options : dict
        The options the fit ran with.
    n_samples : int
        Samples used by the fit, ≥ 0.
    residual_rms : float
        RMS of ``|m_k| − field_strength`` over the fitted samples, units of
        ``field_strength``; ≥ 0, or NaN when not computed. ``None`` is read as NaN.
    success : bool
        ``False`` when the solver ran but the result is not a valid calibration.
    message : str
        Why a fit failed, or notes on a successful one.
    diagnostics : dict
        Method- and data-specific numbers (condition number, iterations, coverage, ...).
    interference : tuple of Interference
        Terms ``k_j x_j(t − Δt_j)`` subtracted from the raw sample before the offset:
        ``m = W (y − o − Σ_j k_j x_j(t − Δt_j))`` (:mod:`magfit.core.interference`).
        Empty (the default) for a calibration without them.

    Raises
    ------
    InputError
        A wrong shape or type, ``field_strength`` not finite and > 0, an unknown frame,
        a negative count or RMS; and, when ``success`` is true, a non-finite offset or
        matrix or ``det W <= 0`` (a reflection or a singular matrix is not a calibration).
        A failed result (``success=False``) may carry NaN parameters; the success-only
        checks raise the subclass :class:`InvalidCalibrationError`.

    Notes
    -----
    *Mutable, compared by value, not frozen.* The fit entry and several methods annotate
    results after building them (``cal.method``, ``cal.n_samples``, ``cal.success``,
    ``cal.message``, ``cal.diagnostics[...]``: some 25 assignments in ``methods``,
    ``attitude.align``, ``studies.compare`` and ``cli``). Freezing the class would turn
    each into a :func:`dataclasses.replace` in another module, so it stays a plain
    dataclass with ``eq=False``: assignments are not re-checked, call :meth:`validate`
    after changing fields. ``==`` is exact (arrays elementwise, NaN equal to NaN, every
    field including ``options`` and ``diagnostics``); :meth:`allclose` compares the model
    within a tolerance. Instances are not hashable.

    Defaults are written once, in the field declarations below; :meth:`from_dict` leaves
    a missing key to them. The default frame is ``"full"`` (in magfit 0.1.0 the class said
    ``"spd"`` and :meth:`from_dict` ``"full"``; files written by magfit always carry
    ``frame``).

    Examples
    --------
    >>> cal = Calibration([10.0, -5.0, 2.0], np.eye(3) * 0.02, unit="uT")
    >>> cal.apply([60.0, -5.0, 2.0])
    array([1., 0., 0.])
    >>> float(cal.residuals([10.0, 45.0, 2.0]))
    0.0
    >>> cal == Calibration.from_json_text(cal.to_json())
    True
    """

    hard_iron_offset: np.ndarray
    soft_iron_matrix: np.ndarray
    field_strength: float = 1.0
    unit: str | None = None
    frame: str = "full"
    method: str = ""
    options: dict = field(default_factory=dict)
    n_samples: int = 0
    residual_rms: float = math.nan
    success: bool = True
    message: str = ""
    diagnostics: dict = field(default_factory=dict)
    interference: tuple[Interference, ...] = ()

    def __post_init__(self) -> None:
        self.validate()

    @property
    def model(self) -> str:
        r"""Registry key of the model behind the result: ``auto``'s chosen model,
        ``aligned``'s base method, else :attr:`method` (``""`` when not known)."""
        if self.method == "auto":
            return self.diagnostics.get("auto", {}).get("choice", {}).get("model", "")
        if self.method == "aligned":
            return self.diagnostics.get("base_method", self.method)
        return self.method

    def validate(self) -> None:
        r"""Check every field and normalise its type in place.

        Arrays become float ndarrays, ``field_strength`` and ``residual_rms`` floats,
        ``n_samples`` an int, ``success`` a bool. Called by the constructor (and so by
        :meth:`from_dict`); call it again after assigning fields.

        Raises
        ------
        InputError
            On the first invalid field, with a one-line message naming it (see the class
            docstring for the rules).
        """
        offset = _float_array(self.hard_iron_offset, "hard_iron_offset", (3,))
        matrix = _float_array(self.soft_iron_matrix, "soft_iron_matrix", (3, 3))
        strength = self.field_strength
        if not _is_real(strength) or not (math.isfinite(strength) and strength > 0):
            raise InputError(
                f"`field_strength` must be a finite number > 0, got {_type_name(strength)} "
                f"{strength!r:.40}"
            )
        _text(self.unit, "unit", optional=True)
        if not isinstance(self.frame, str) or self.frame not in FRAMES:
            raise InputError(
                f"Unknown frame {self.frame!r:.40} (`frame`); expected one of {', '.join(FRAMES)}."
            )
        _text(self.method, "method")
        _text(self.message, "message")
        _mapping(self.options, "options")
        _mapping(self.diagnostics, "diagnostics")
        count = self.n_samples
        if not isinstance(count, numbers.Integral) or isinstance(count, (bool, np.bool_)):
            raise InputError(f"`n_samples` must be an integer, got {_type_name(count)}")
        if count < 0:
            raise InputError(f"`n_samples` must be >= 0, got {count}")
        rms = math.nan if self.residual_rms is None else self.residual_rms
        if not _is_real(rms) or rms < 0:
            raise InputError(
                f"`residual_rms` must be a number >= 0 or NaN, got {_type_name(rms)} {rms!r:.40}"
            )
        if not isinstance(self.success, (bool, np.bool_)):
            raise InputError(f"`success` must be a bool, got {_type_name(self.success)}")
        self.interference = check_terms(self.interference)
        self.hard_iron_offset = offset
        self.soft_iron_matrix = matrix
        self.field_strength = float(strength)
        self.n_samples = int(count)
        self.residual_rms = float(rms)
        self.success = bool(self.success)
        if self.success:
            self._check_success()

    def _check_success(self) -> None:
        """The checks only a successful calibration must pass (fields already normalised)."""
        for name in ("hard_iron_offset", "soft_iron_matrix"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise InvalidCalibrationError(
                    f"`{name}` has non-finite values; only a failed result (success=False) "
                    "may carry them",
                    self,
                    f"solver returned non-finite parameters (`{name}`)",
                )
        if math.isinf(self.residual_rms):
            raise InvalidCalibrationError(
                "`residual_rms` is infinite for a successful calibration",
                self,
                "infinite residual_rms",
            )
        det = float(np.linalg.det(self.soft_iron_matrix))
        if not det > 0:
            raise InvalidCalibrationError(
                f"`soft_iron_matrix` has det W = {det:.3g} <= 0: a reflection or singular "
                "matrix is not a calibration (pass success=False for a failed fit)",
                self,
                f"soft-iron matrix is a reflection or singular (det W = {det:.3g} <= 0); check "
                "the axis order of the magnetometer columns",
            )

    # ------------------------------------------------------------------ equality
    def __eq__(self, other: object) -> bool:
        """Exact equality of every field (arrays elementwise, NaN equal to NaN)."""
        if not isinstance(other, Calibration):
            return NotImplemented
        return all(
            _same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable: not hashable

    def allclose(self, other: Calibration, *, rtol: float = 1e-9, atol: float = 0.0) -> bool:
        r"""Whether ``other`` is the same calibration model within a tolerance.

        Compares the model only: ``frame``, ``unit`` and ``success`` exactly, and
        ``field_strength``, ``soft_iron_matrix`` and ``hard_iron_offset`` with
        ``‖a − b‖ ≤ atol + rtol·s`` (Frobenius/Euclidean norm of the difference; NaN
        entries must coincide). The scale ``s`` is the larger norm of the two values, and
        for the offset at least the smallest semi-axis ``field_strength / ‖W‖₂`` of the
        ellipsoid (raw units), so an offset near zero is compared on the data's scale.
        Interference terms must name the same sources and columns in the same order; their
        vectors are compared like the offset's (scale: the larger vector norm) and their
        delays with ``atol + rtol·max(Δt)``. Metadata (``method``, ``options``,
        ``n_samples``, ``residual_rms``, ``message``, ``diagnostics``) are ignored.
        Matrices in different frames are not close: convert with :meth:`as_frame` first.

        Parameters
        ----------
        other : Calibration
            The calibration to compare with.
        rtol : float
            Relative tolerance, ≥ 0 (dimensionless).
        atol : float
            Absolute tolerance, ≥ 0, in each quantity's own units (raw units for the
            offset, units of ``field_strength`` per raw unit for ``W``).

        Returns
        -------
        bool

        Raises
        ------
        InputError
            ``other`` is not a :class:`Calibration`, or a tolerance is negative or not finite.
        """
        _check_other(other)
        for name, tol in (("rtol", rtol), ("atol", atol)):
            if not _is_real(tol) or not (math.isfinite(tol) and tol >= 0):
                raise InputError(f"`{name}` must be a finite number >= 0, got {tol!r:.40}")
        if (self.frame, self.unit, self.success) != (other.frame, other.unit, other.success):
            return False
        fa, fb = np.array([self.field_strength]), np.array([other.field_strength])
        wa, wb = self.soft_iron_matrix, other.soft_iron_matrix
        oa, ob = self.hard_iron_offset, other.hard_iron_offset
        w_scale = max(_nan_norm(wa), _nan_norm(wb))
        spectral = max(np.linalg.norm(np.nan_to_num(w), 2) for w in (wa, wb))
        semi_axis = self.field_strength / spectral if spectral > 0 else 0.0
        o_scale = max(_nan_norm(oa), _nan_norm(ob), semi_axis)
        ka, kb = self.interference, other.interference
        if [(k.source, k.column) for k in ka] != [(k.source, k.column) for k in kb]:
            return False
        return (
            _close(fa, fb, max(float(fa[0]), float(fb[0])), rtol, atol)
            and _close(wa, wb, w_scale, rtol, atol)
            and _close(oa, ob, o_scale, rtol, atol)
            and all(
                _close(a.vector, b.vector, _pair_norm(a.vector, b.vector), rtol, atol)
                and abs(a.delay_s - b.delay_s) <= atol + rtol * max(a.delay_s, b.delay_s)
                for a, b in zip(ka, kb, strict=True)
            )
        )

    # ------------------------------------------------------------------ applying
    def apply(self, mag: Any, unit: str | None = None) -> np.ndarray:
        r"""Calibrate raw samples: ``m = W (y − o − Σ_j k_j x_j(t − Δt_j))``.

        Without :attr:`interference` terms this is ``m = W (y − o)``. With them, ``mag``
        must be a :class:`~magfit.Recording` whose ``extra`` holds every column the terms
        multiply (and ``t`` for a delayed term); a bare array is refused.

        Parameters
        ----------
        mag : array_like, shape (N, 3) or (3,), or a :class:`~magfit.Recording`
            Raw magnetometer samples in the calibration's raw unit.
        unit : str, optional
            Unit label of ``mag``. When both it and :attr:`unit` are known and differ,
            :class:`~magfit.core.errors.UnitMismatchError` is raised. A recording's own unit
            label is used when ``unit`` is not given.

        Returns
        -------
        ndarray, shape (N, 3) or (3,)
            Calibrated field in the units of :attr:`field_strength`; one row per sample,
            or a single vector for a single sample of shape (3,). A
            :class:`numpy.ma.MaskedArray` input gives a masked output, a row with any
            masked entry masked whole (its hidden values are never used).

        Raises
        ------
        UnitMismatchError
            ``unit`` and :attr:`unit` are both known and differ.
        InputError
            ``mag`` is not numeric or not of shape (N, 3) or (3,); with interference
            terms, ``mag`` is not a recording or lacks a column they need.
        """
        if hasattr(mag, "mag") and hasattr(mag, "unit"):
            unit = unit if unit is not None else mag.unit
            mag = remove_interference(self.interference, mag).mag
        elif self.interference:
            columns = ", ".join(k.column for k in self.interference)
            raise InputError(
                f"the calibration corrects interference from the column(s) {columns}: apply it "
                "to a recording that has them, not to bare samples"
            )
        if unit is not None and self.unit is not None and unit != self.unit:
            raise UnitMismatchError(
                f"calibration was fitted on data in {self.unit!r} but the data are in {unit!r}"
            )
        hidden = masked_rows(mag)
        try:
            if hidden is not None:
                arr = np.ma.filled(np.ma.asarray(mag).astype(float), np.nan)
            else:
                arr = np.asarray(mag, dtype=float)
        except (TypeError, ValueError):
            raise InputError("`mag` must be numeric, shape (N, 3) or (3,)") from None
        if arr.shape == (3,):
            out = self.soft_iron_matrix @ (arr - self.hard_iron_offset)
        elif arr.ndim != 2 or arr.shape[1] != 3:
            raise InputError(f"Expected `mag` to have shape (N, 3) or (3,), got {arr.shape}.")
        else:
            out = (arr - self.hard_iron_offset) @ self.soft_iron_matrix.T
        if hidden is None:
            return out
        # a masked input gives a masked output: a row with any masked entry is masked whole
        mask = (
            np.broadcast_to(np.asarray(hidden)[..., None], out.shape)
            if out.ndim == 2
            else (np.broadcast_to(np.asarray(hidden), out.shape))
        )
        return np.ma.masked_array(out, mask=mask)

    def residuals(self, mag: Any, unit: str | None = None) -> np.ndarray:
        r"""Magnitude residuals ``|m_k| − field_strength`` of raw samples.

        Parameters
        ----------
        mag : array_like, shape (N, 3) or (3,), or a :class:`~magfit.Recording`
            Raw magnetometer samples, as for :meth:`apply`.
        unit : str, optional
            Unit label of ``mag``, checked as in :meth:`apply`.

        Returns
        -------
        ndarray, shape (N,) or ()
            Units of :attr:`field_strength`; a 0-d value for a single sample of shape (3,).

        Raises
        ------
        UnitMismatchError, InputError
            As :meth:`apply`.
        """
        return np.linalg.norm(self.apply(mag, unit), axis=-1) - self.field_strength

    def require_usable(self, purpose: str, *, force: bool = False) -> None:
        r"""Refuse a calibration that cannot serve ``purpose`` (apply, evaluate, export ...).

        Parameters
        ----------
        purpose : str
            What the caller is about to do, for the message (``"apply"``, ``"export"``).
        force : bool
            Accept a failed fit (``success=False``) whose parameters are still a valid
            model. Non-finite parameters or ``det W <= 0`` are refused even then.

        Raises
        ------
        InputError
            A failed fit (unless ``force``), or an offset/matrix that is not finite, or a
            singular or reflecting matrix; the message gives the reason.
        """
        o, w = self.hard_iron_offset, self.soft_iron_matrix
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(w))):
            raise InputError(f"cannot {purpose}: the calibration's parameters are not finite")
        det = float(np.linalg.det(w))
        if not det > 0:
            raise InputError(
                f"cannot {purpose}: the soft-iron matrix is singular or a reflection "
                f"(det W = {det:.3g})"
            )
        if not self.success and not force:
            why = message_text(self.message or "no reason recorded", 160)
            raise InputError(
                f"cannot {purpose}: the calibration is a failed fit ({why}); "
                "pass --force (force=True) to use it anyway"
            )

    # ------------------------------------------------------------------ frames
    def as_frame(self, frame: str) -> Calibration:
        r"""The same ellipsoid in another gauge frame.

        Parameters
        ----------
        frame : {"spd", "sensor", "full"}
            ``"spd"``: polar decomposition ``W = R P`` → ``P``. ``"sensor"``: the
            lower-triangular representative. ``"full"``: unchanged matrix, relabelled.
            ``"aligned"`` needs inertial data and cannot be produced here.

        Returns
        -------
        Calibration
            A copy with the new matrix and frame; the ellipsoid (``WᵀW``) and offset are
            unchanged, so ``residual_rms`` is too.

        Raises
        ------
        InputError
            An unknown frame, ``"aligned"``, or a matrix that cannot be converted
            (non-finite or singular, as a failed result may have).
        """
        if frame == "aligned":
            raise InputError(
                "frame 'aligned' needs accelerometer or gyro data; fit with an alignment "
                "method instead of converting"
            )
        if not isinstance(frame, str) or frame not in FRAMES:
            raise InputError(f"Unknown frame {frame!r:.40}; expected one of {', '.join(FRAMES)}.")
        if frame != "full" and not np.all(np.isfinite(self.soft_iron_matrix)):
            raise InputError(f"`soft_iron_matrix` is not finite: cannot convert it to {frame!r}")
        try:
            if frame == "spd":
                matrix = spd_part(self.soft_iron_matrix)
            elif frame == "sensor":
                matrix = lower_triangular_part(self.soft_iron_matrix)
            else:
                matrix = self.soft_iron_matrix.copy()
        except np.linalg.LinAlgError:
            raise InputError(
                f"`soft_iron_matrix` is singular: cannot convert it to {frame!r}"
            ) from None
        return self.replace(soft_iron_matrix=matrix, frame=frame)

    def rotation_to(self, other: Calibration) -> np.ndarray:
        r"""Rotation ``R`` with ``W_other ≈ R W_self`` (orthogonal Procrustes).

        Parameters
        ----------
        other : Calibration
            A calibration of the same ellipsoid in another frame.

        Returns
        -------
        ndarray, shape (3, 3)
            A proper rotation (``det R = +1``), dimensionless.

        Raises
        ------
        InputError
            ``other`` is not a :class:`Calibration`, or a matrix is singular or not finite.
        """
        _check_other(other)
        try:
            return nearest_rotation(other.soft_iron_matrix @ np.linalg.inv(self.soft_iron_matrix))
        except np.linalg.LinAlgError:
            raise InputError("`soft_iron_matrix` is singular or not finite") from None

    def scaled(self, field_strength: float) -> Calibration:
        r"""Copy with ``W``, :attr:`field_strength` and ``residual_rms`` scaled.

        Parameters
        ----------
        field_strength : float
            New target ``|m|``, finite and > 0, in the new output units.

        Returns
        -------
        Calibration
            ``W`` and ``residual_rms`` multiplied by ``field_strength / self.field_strength``.

        Raises
        ------
        InputError
            ``field_strength`` is not a finite number > 0.
        """
        if not _is_real(field_strength) or not (
            math.isfinite(field_strength) and field_strength > 0
        ):
            raise InputError(
                f"`field_strength` must be a finite number > 0, got {field_strength!r:.40}"
            )
        factor = float(field_strength) / self.field_strength  # > 0: validated on construction
        return self.replace(
            soft_iron_matrix=self.soft_iron_matrix * factor,
            field_strength=float(field_strength),
            residual_rms=self.residual_rms * factor,
        )

    def without_interference(self) -> Calibration:
        r"""A copy without :attr:`interference` terms: the bare model ``m = W (y − o)``."""
        return self.replace(interference=())

    def replace(self, **changes: Any) -> Calibration:
        r"""A new, validated calibration with ``changes`` applied (options, diagnostics copied).

        Parameters
        ----------
        **changes
            Field values to replace, e.g. ``success=False, message="…"``.

        Returns
        -------
        Calibration
        """
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values["options"] = dict(self.options)
        values["diagnostics"] = dict(self.diagnostics)
        values.update(changes)
        return Calibration(**values)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        r"""Plain-JSON dictionary in the ``format_version`` 1 layout.

        Returns
        -------
        dict
            Keys ``format_version``, every field name; arrays as nested lists, NaN and
            infinities as ``None``. ``interference`` only when there are terms (so a
            calibration without them is written as before).
        """
        out = {
            "format_version": FORMAT_VERSION,
            "method": self.method,
            "options": _jsonable(self.options),
            "hard_iron_offset": _jsonable(self.hard_iron_offset),
            "soft_iron_matrix": _jsonable(self.soft_iron_matrix),
            "field_strength": self.field_strength,
            "unit": self.unit,
            "frame": self.frame,
            "n_samples": self.n_samples,
            "residual_rms": _jsonable(self.residual_rms),
            "success": bool(self.success),
            "message": self.message,
            "diagnostics": _jsonable(self.diagnostics),
        }
        if self.interference:
            out["interference"] = [term.to_dict() for term in self.interference]
        return out

    def to_json(self, path: str | os.PathLike | None = None, *, indent: int | None = 2) -> str:
        r"""Serialise to JSON text; also write it atomically to ``path`` when given.

        Parameters
        ----------
        path : str or os.PathLike, optional
            File to write (atomically: whole or not at all).
        indent : int or None
            Passed to :func:`json.dumps`.

        Returns
        -------
        str
            The JSON document (:meth:`to_dict`), ending with a newline.
        """
        text = json.dumps(self.to_dict(), indent=indent, allow_nan=False) + "\n"
        if path is not None:
            atomic_write_text(path, text)
        return text

    @classmethod
    def from_dict(cls, data: dict) -> Calibration:
        r"""Build from a ``format_version`` 1 dictionary, strictly.

        ``format_version``, ``hard_iron_offset`` and ``soft_iron_matrix`` are required;
        any other field that is missing takes the class default (the dataclass field
        declarations are the only place defaults are written). Unknown keys are refused,
        so a misspelt optional key cannot silently become a default.

        Parameters
        ----------
        data : dict
            As written by :meth:`to_dict`. Numbers must be JSON numbers (not bools, not
            strings) of magnitude ≤ ``MAX_JSON_MAGNITUDE`` (1e100); ``null`` stands for NaN
            in the offset, matrix and ``residual_rms``; ``success`` must be a real bool;
            ``n_samples`` an integer; nesting at most ``MAX_JSON_DEPTH`` (32) levels.

        Returns
        -------
        Calibration
            Validated as by the constructor.

        Raises
        ------
        FormatVersionError
            ``format_version`` is newer than this magfit reads.
        InputError
            Any other problem, with a message naming the key.
        """
        if not isinstance(data, dict):
            raise InputError(f"calibration JSON must be an object, got {_type_name(data)}")
        version = data.get("format_version")
        if not isinstance(version, int) or isinstance(version, bool):
            raise InputError("calibration JSON lacks an integer `format_version`")
        if version > FORMAT_VERSION:
            raise FormatVersionError(
                f"calibration has format_version {version}, this magfit reads up to "
                f"{FORMAT_VERSION}; upgrade magfit"
            )
        if version < 1:
            raise InputError(f"calibration JSON has an invalid `format_version` {version}")
        known = {"format_version", "hard_iron_offset", "soft_iron_matrix", *_JSON_FIELDS}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise InputError(f"calibration JSON has unknown key(s) {', '.join(map(repr, unknown))}")
        for key in ("hard_iron_offset", "soft_iron_matrix"):
            if key not in data:
                raise InputError(f"calibration JSON lacks `{key}`")
        _check_depth(data)
        values: dict[str, Any] = {
            "hard_iron_offset": _json_vector(data["hard_iron_offset"], "hard_iron_offset"),
            "soft_iron_matrix": _json_matrix(data["soft_iron_matrix"], "soft_iron_matrix"),
        }
        for key, read in _JSON_FIELDS.items():
            if key in data:
                values[key] = read(data[key], key)
        for key in ("options", "diagnostics"):
            if key in values:
                values[key] = dict(values[key])
        return cls(**values)

    @classmethod
    def from_json_text(cls, text: str) -> Calibration:
        r"""Load from a JSON document given as a string.

        Parameters
        ----------
        text : str
            The document, at most ``MAX_JSON_BYTES`` (1 MiB) of UTF-8 and nested at most
            ``MAX_JSON_DEPTH`` (32) levels; ``NaN``/``Infinity`` literals and duplicate keys
            are refused.

        Returns
        -------
        Calibration

        Raises
        ------
        InputError, FormatVersionError
            As :meth:`from_dict`, or text that is not a string or not valid JSON.
        """
        if not isinstance(text, str):
            raise InputError(
                f"`text` must be a str, got {_type_name(text)}; use Calibration.from_json "
                "for a path"
            )
        return cls.from_dict(_parse_json_text(text, "calibration JSON text"))

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> Calibration:
        r"""Load from a JSON file (a path only; see :meth:`from_json_text` for text).

        Parameters
        ----------
        path : str or os.PathLike
            File written by :meth:`to_json` (UTF-8, at most ``MAX_JSON_BYTES``); ``"-"``
            reads standard input.

        Returns
        -------
        Calibration
            As :meth:`from_json_text` returns it for the file's text.

        Raises
        ------
        InputError, FormatVersionError
            A missing, unreadable, oversized or invalid file, or as :meth:`from_dict`.
        """
        if not isinstance(path, (str, os.PathLike)):
            raise InputError(f"`path` must be a str or os.PathLike, got {_type_name(path)}")
        hint = ""
        if isinstance(path, str) and path.lstrip().startswith(("{", "[")):
            hint = " (this looks like JSON text: use Calibration.from_json_text)"
            path_text = repr(path.lstrip()[:30]) + "..."
        else:
            path_text = message_text(os.fspath(path), 200)
        try:
            if os.fspath(path) == STDIO:  # "-": standard input
                path_text = "<stdin>"
                raw = sys.stdin.buffer.read(MAX_JSON_BYTES + 1)
            else:
                with open(path, "rb") as handle:
                    raw = handle.read(MAX_JSON_BYTES + 1)
        except FileNotFoundError:
            raise InputError(f"calibration file not found: {path_text}{hint}") from None
        except OSError as exc:
            reason = exc.strerror or exc
            raise InputError(f"cannot read calibration file {path_text}: {reason}{hint}") from None
        if len(raw) > MAX_JSON_BYTES:
            raise InputError(f"calibration file {path_text} is larger than {MAX_JSON_BYTES} bytes")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputError(f"calibration file {path_text} is not UTF-8: {exc.reason}") from None
        return cls.from_dict(_parse_json_text(text, f"calibration file {path_text}"))
