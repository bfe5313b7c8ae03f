r"""The calibration result type shared by every method.

Model (``ALGORITHMS.md`` eq. 0.1 inverted):

.. math:: m = W\,(y - o)

with ``y`` the raw sample, ``o`` = :attr:`Calibration.hard_iron_offset` (raw units) and
``W`` = :attr:`Calibration.soft_iron_matrix`. ``|m|`` is close to
:attr:`Calibration.field_strength` (1.0 when normalised).

Magnitude data determine ``W`` only up to a left rotation ``R W`` (``ALGORITHMS.md`` §2),
so every result records its :attr:`Calibration.frame`:

``"spd"``
    symmetric positive definite (the minimal-rotation representative),
``"sensor"``
    lower triangular with a positive diagonal (sensor x axis kept, y in the x–y plane),
``"full"``
    as a solver returned it,
``"aligned"``
    rotated into the accelerometer/gyro frame using inertial data.

The JSON form (``format_version`` 1) is a stable contract, see ``DESIGN.md``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from magfit.core.errors import FormatVersionError, InputError, UnitMismatchError
from magfit.core.files import atomic_write_text

__all__ = ["FORMAT_VERSION", "FRAMES", "Calibration", "lower_triangular_part", "spd_part"]

FORMAT_VERSION = 1
FRAMES = ("spd", "sensor", "full", "aligned")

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
    ``J WᵀW J`` (``ALGORITHMS.md`` §2.1, "sensor-axis aligned").

    Parameters
    ----------
    matrix : ndarray, shape (3, 3)
        Any non-singular matrix ``W``.

    Returns
    -------
    ndarray, shape (3, 3)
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


@dataclass
class Calibration:
    r"""A magnetometer calibration ``m = W (y − o)``.

    Parameters
    ----------
    hard_iron_offset : ndarray, shape (3,)
        ``o``, raw units (the ``unit`` label).
    soft_iron_matrix : ndarray, shape (3, 3)
        ``W``; maps raw units to the units of ``field_strength``.
    field_strength : float
        Target ``|m|``: 1.0 when normalised, or a physical value (e.g. 50.8 for µT).
    unit : str or None
        Unit label of the raw data the calibration was fitted on (``"uT"``, ``"mG"``,
        ``"G"``, ``"nT"``, ``"LSB"``); ``None`` when unknown.
    frame : {"spd", "sensor", "full", "aligned"}
        Which representative of the rotation family ``{R W}`` this is.
    method, options
        Registry key and the options the fit ran with.
    n_samples : int
        Samples used by the fit.
    residual_rms : float
        RMS of ``|m_k| − field_strength`` over the fitted samples, units of ``field_strength``.
    success : bool
        ``False`` when the solver ran but the result is not a valid calibration.
    message : str
        Why a fit failed, or notes on a successful one.
    diagnostics : dict
        Method- and data-specific numbers (condition number, iterations, coverage, ...).
    """

    hard_iron_offset: np.ndarray
    soft_iron_matrix: np.ndarray
    field_strength: float = 1.0
    unit: str | None = None
    frame: str = "spd"
    method: str = ""
    options: dict = field(default_factory=dict)
    n_samples: int = 0
    residual_rms: float = float("nan")
    success: bool = True
    message: str = ""
    diagnostics: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        offset = np.asarray(self.hard_iron_offset, dtype=float)
        matrix = np.asarray(self.soft_iron_matrix, dtype=float)
        if offset.shape != (3,):
            raise InputError(f"Expected `hard_iron_offset` to have shape (3,), got {offset.shape}.")
        if matrix.shape != (3, 3):
            raise InputError(
                f"Expected `soft_iron_matrix` to have shape (3, 3), got {matrix.shape}."
            )
        if self.frame not in FRAMES:
            raise InputError(f"Unknown frame {self.frame!r}; expected one of {', '.join(FRAMES)}.")
        self.hard_iron_offset = offset
        self.soft_iron_matrix = matrix
        self.field_strength = float(self.field_strength)
        self.n_samples = int(self.n_samples)
        self.residual_rms = float(self.residual_rms) if self.residual_rms is not None else math.nan

    # ------------------------------------------------------------------ applying
    def apply(self, mag: Any, unit: str | None = None) -> np.ndarray:
        r"""Calibrate raw samples: ``m = W (y − o)``.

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
            Calibrated field in the units of :attr:`field_strength`.
        """
        if hasattr(mag, "mag") and hasattr(mag, "unit"):
            unit = unit if unit is not None else mag.unit
            mag = mag.mag
        if unit is not None and self.unit is not None and unit != self.unit:
            raise UnitMismatchError(
                f"calibration was fitted on data in {self.unit!r} but the data are in {unit!r}"
            )
        arr = np.asarray(mag, dtype=float)
        if arr.shape == (3,):
            return self.soft_iron_matrix @ (arr - self.hard_iron_offset)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise InputError(f"Expected `mag` to have shape (N, 3), got {arr.shape}.")
        return (arr - self.hard_iron_offset) @ self.soft_iron_matrix.T

    def residuals(self, mag: Any) -> np.ndarray:
        """``|m_k| − field_strength`` for raw samples ``mag`` (shape (N, 3)); shape (N,)."""
        return np.linalg.norm(self.apply(mag), axis=1) - self.field_strength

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
        """
        if frame == "spd":
            matrix = spd_part(self.soft_iron_matrix)
        elif frame == "sensor":
            matrix = lower_triangular_part(self.soft_iron_matrix)
        elif frame == "full":
            matrix = self.soft_iron_matrix.copy()
        elif frame == "aligned":
            raise InputError(
                "frame 'aligned' needs accelerometer or gyro data; fit with an alignment "
                "method instead of converting"
            )
        else:
            raise InputError(f"Unknown frame {frame!r}; expected one of {', '.join(FRAMES)}.")
        return self._replace(soft_iron_matrix=matrix, frame=frame)

    def rotation_to(self, other: Calibration) -> np.ndarray:
        """Rotation ``R`` with ``W_other ≈ R W_self`` (orthogonal Procrustes); shape (3, 3)."""
        u, _, vt = np.linalg.svd(other.soft_iron_matrix @ np.linalg.inv(self.soft_iron_matrix))
        d = np.sign(np.linalg.det(u @ vt))
        return u @ np.diag([1.0, 1.0, d]) @ vt

    def scaled(self, field_strength: float) -> Calibration:
        """Copy with ``W`` and :attr:`field_strength` scaled to a new target magnitude."""
        factor = float(field_strength) / self.field_strength
        return self._replace(
            soft_iron_matrix=self.soft_iron_matrix * factor,
            field_strength=float(field_strength),
            residual_rms=self.residual_rms * factor,
        )

    def _replace(self, **changes: Any) -> Calibration:
        values = {name: getattr(self, name) for name in self.__dataclass_fields__}
        values["options"] = dict(self.options)
        values["diagnostics"] = dict(self.diagnostics)
        values.update(changes)
        return Calibration(**values)

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        """Plain-JSON dictionary in the ``format_version`` 1 layout."""
        return {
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

    def to_json(self, path: str | os.PathLike | None = None, *, indent: int | None = 2) -> str:
        """Serialise to JSON text; also write it atomically to ``path`` when given."""
        text = json.dumps(self.to_dict(), indent=indent, allow_nan=False) + "\n"
        if path is not None:
            atomic_write_text(path, text)
        return text

    @classmethod
    def from_dict(cls, data: dict) -> Calibration:
        """Build from a ``format_version`` ≤ 1 dictionary, validating shapes and types."""
        if not isinstance(data, dict):
            raise InputError("calibration JSON must be an object")
        version = data.get("format_version")
        if not isinstance(version, int) or isinstance(version, bool):
            raise InputError("calibration JSON lacks an integer `format_version`")
        if version > FORMAT_VERSION:
            raise FormatVersionError(
                f"calibration has format_version {version}, this magfit reads up to "
                f"{FORMAT_VERSION}; upgrade magfit"
            )
        for key in ("hard_iron_offset", "soft_iron_matrix"):
            if key not in data:
                raise InputError(f"calibration JSON lacks `{key}`")
        try:
            offset = np.array(data["hard_iron_offset"], dtype=float)
            matrix = np.array(data["soft_iron_matrix"], dtype=float)
        except (TypeError, ValueError):
            raise InputError("calibration JSON has non-numeric offset or matrix") from None
        if not (np.all(np.isfinite(offset)) and np.all(np.isfinite(matrix))):
            if offset.shape == (3,) and matrix.shape == (3, 3):
                raise InputError("calibration JSON has non-finite offset or matrix")
        residual = data.get("residual_rms")
        return cls(
            hard_iron_offset=offset,
            soft_iron_matrix=matrix,
            field_strength=float(data.get("field_strength", 1.0)),
            unit=data.get("unit"),
            frame=data.get("frame", "full"),
            method=str(data.get("method", "")),
            options=dict(data.get("options") or {}),
            n_samples=int(data.get("n_samples", 0)),
            residual_rms=math.nan if residual is None else float(residual),
            success=bool(data.get("success", True)),
            message=str(data.get("message", "")),
            diagnostics=dict(data.get("diagnostics") or {}),
        )

    @classmethod
    def from_json(cls, source: str | os.PathLike) -> Calibration:
        """Load from JSON text or from a path to a JSON file."""
        text = str(source)
        if isinstance(source, os.PathLike) or not text.lstrip().startswith("{"):
            path = Path(source)
            try:
                text = path.read_text(encoding="utf-8")
            except FileNotFoundError:
                raise InputError(f"calibration file not found: {path}") from None
            except (OSError, UnicodeDecodeError) as exc:
                raise InputError(f"cannot read calibration file {path}: {exc}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(
                f"calibration file is not valid JSON: {exc.msg} (line {exc.lineno})"
            ) from None
        return cls.from_dict(data)
