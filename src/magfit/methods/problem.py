r"""The validated input of a fit: :class:`FitProblem`, built and checked once.

:func:`build_problem` turns what :func:`magfit.fit` was given (an array, a
:class:`~magfit.Recording` or a DataFrame, plus companion data) into a
:class:`FitProblem`; :func:`check_problem` refuses data that cannot determine a method's
model (too few samples, identical or exactly planar samples, out-of-range values) before
any method runs. The centre and scale of the pre-conditioning (docs/theory.md §2.2) are
computed once here and shared by every method.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magfit.attitude.align import align_calibration
from magfit.core import linear
from magfit.core.calibration import Calibration
from magfit.core.errors import DegenerateDataError, InputError, MagfitWarning
from magfit.core.numeric import PLANAR_EXACT, centre_and_scatter, planarity_index
from magfit.core.recording import Recording, as_mag_array
from magfit.io.tables import recording_from_frame

__all__ = [
    "PLANAR_EXACT",
    "PLANAR_WARN",
    "FitProblem",
    "build_problem",
    "check_problem",
    "planarity_index",
]

#: Planarity index below which a full-matrix fit warns (docs/theory.md §2.4: 0.3 is
#: "warn", 0.1 "refuse 9-parameter fits"; magfit warns at 0.1 and leaves refusing to
#: ``auto`` because the paper's planar experiment must still be able to run every method).
PLANAR_WARN = 0.1


@dataclass
class FitProblem:
    r"""Validated input handed to a method function.

    Attributes
    ----------
    mag : ndarray, shape (N, 3)
        Raw magnetometer samples (finite, float64).
    field_strength : float
        Target magnitude ``F`` of the calibrated field (1.0 = normalised).
    unit : str or None
        Unit label of ``mag``.
    acc, gyr : ndarray, shape (N, 3), optional
        Accelerometer (specific force) and gyro samples on the same rows.
    t : ndarray, shape (N,), optional
        Time in seconds.
    inclination : float, optional
        Magnetic inclination (dip) in radians, positive down, when known.
    reference_magnitude : ndarray, shape (N,), optional
        Per-sample reference field magnitude ``|H_k|`` (spacecraft-style); ``None`` means
        the constant ``field_strength``.
    align : bool, str or None
        The ``align`` argument of :func:`magfit.fit`, for methods that decide on the
        alignment themselves (``handles_align``); ``None`` = the method's default.
    """

    mag: np.ndarray
    field_strength: float = 1.0
    unit: str | None = None
    acc: np.ndarray | None = None
    gyr: np.ndarray | None = None
    t: np.ndarray | None = None
    inclination: float | None = None
    reference_magnitude: np.ndarray | None = None
    align: bool | str | None = None

    _stats: tuple | None = field(default=None, repr=False)

    @property
    def n(self) -> int:
        return len(self.mag)

    def stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Sample mean (3,) and scatter matrix (3, 3) of ``mag``, computed once."""
        if self._stats is None:
            self._stats = centre_and_scatter(self.mag, keep_centred=True)
        return self._stats[0], self._stats[1]

    def centred_t(self) -> np.ndarray | None:
        """``(y − μ)ᵀ``, shape (3, N), when N is small enough to keep it; else ``None``."""
        self.stats()
        return self._stats[2]

    def align_calibration(self, cal: Calibration, source: str, **gates: Any) -> Calibration:
        r"""``cal`` aligned with this problem's attitude data.

        Parameters
        ----------
        cal : Calibration
            A successful fit of ``mag``.
        source : str
            Attitude source (``"auto"``, ``"acc"``, ``"gyr"``, …).
        **gates
            Gates, the gyro lag and the samples to leave out (``min_static``, ``lag_s``
            (s), ``exclude``, …) of :func:`magfit.attitude.align.align_calibration`.

        Returns
        -------
        Calibration
            :func:`magfit.attitude.align.align_calibration` of ``cal`` with this problem's
            ``mag``, ``acc``, ``gyr``, ``t`` and ``inclination``.
        """
        return align_calibration(
            cal,
            self.mag,
            acc=self.acc,
            gyr=self.gyr,
            t=self.t,
            inclination=self.inclination,
            source=source,
            **gates,
        )

    def precondition(self) -> tuple[np.ndarray, float]:
        r"""Centre ``μ`` and scale ``s`` (RMS of ``|y − μ|``) of §2.2, computed once."""
        return linear.precondition(self.mag, self.stats())


def build_problem(data: Any, field_strength: float, unit: str | None, extras: dict) -> FitProblem:
    if isinstance(data, Recording):
        rec = data
    elif hasattr(data, "columns") and hasattr(data, "to_numpy"):
        rec = recording_from_frame(data, unit=unit)
    else:
        rec = Recording(mag=as_mag_array(data))
    mag = as_mag_array(rec.mag)
    if not (
        isinstance(field_strength, (int, float, np.number)) and not isinstance(field_strength, bool)
    ):
        raise InputError(f"`field_strength` must be a positive number, got {field_strength!r}")
    if not (math.isfinite(float(field_strength)) and float(field_strength) > 0):
        raise InputError(f"`field_strength` must be a positive number, got {field_strength!r}")
    problem = FitProblem(
        mag=mag,
        field_strength=float(field_strength),
        unit=unit if unit is not None else rec.unit,
        acc=rec.acc,
        gyr=rec.gyr,
        t=rec.t,
    )
    for name, value in extras.items():
        if value is None:
            continue
        if name in ("acc", "gyr"):
            value = as_mag_array(value, name)
            if len(value) != len(mag):
                raise InputError(f"`{name}` has {len(value)} rows but `mag` has {len(mag)}")
        elif name == "reference_magnitude":
            value = np.asarray(value, dtype=float)
            if value.shape != (len(mag),) or not np.all(np.isfinite(value)) or np.any(value <= 0):
                raise InputError("`reference_magnitude` must be positive, finite, shape (N,)")
        elif name == "inclination":
            value = float(value)
        setattr(problem, name, value)
    return problem


def check_problem(problem: FitProblem, spec: Any) -> float:
    """Refuse data that cannot determine ``spec``'s model; return the planarity index.

    Parameters
    ----------
    problem : FitProblem
        The validated input.
    spec : MethodSpec
        The method about to run (``needs``, ``min_samples``, ``allow_planar``,
        ``full_matrix``).

    Returns
    -------
    float
        The planarity index of the samples (docs/theory.md §2.4).

    Raises
    ------
    InputError
        Missing companion data, too few samples, values outside 1e-100 … 1e100.
    DegenerateDataError
        Identical samples, or exactly planar data for a method that cannot use them.
    """
    for name in spec.needs:
        if getattr(problem, name) is None:
            raise InputError(f"method {spec.key!r} needs `{name}` data (e.g. --{name}-columns)")
    if problem.n < spec.min_samples:
        raise InputError(
            f"method {spec.key!r} needs at least {spec.min_samples} samples, got {problem.n}"
        )
    with np.errstate(over="ignore", invalid="ignore"):
        mu, scatter = problem.stats()
    peak = float(np.abs(mu).max()) + math.sqrt(abs(float(np.trace(scatter))) / problem.n)
    if not (np.isfinite(scatter).all() and peak < 1e100) or 0 < peak < 1e-100:
        raise InputError(
            f"magnetometer values reach {float(np.abs(problem.mag).max()):.3g}: outside the "
            "range magfit can fit (1e-100 to 1e100); rescale the data, e.g. record them in "
            "another unit"
        )
    kappa = planarity_index(problem.mag, scatter)
    spread = math.sqrt(max(float(np.trace(scatter)), 0.0) / problem.n)
    if spread <= 1e-12 * (float(np.abs(mu).max()) + 1e-300):
        raise DegenerateDataError("all samples are identical: nothing to fit")
    if not spec.allow_planar and kappa < PLANAR_EXACT:
        raise DegenerateDataError(
            f"samples lie on a plane (planarity index {kappa:.2g}): method {spec.key!r} "
            "cannot determine the out-of-plane parameters; rotate the sensor about a "
            "second axis"
        )
    if spec.full_matrix and kappa < PLANAR_WARN:
        warnings.warn(
            f"near-planar data (planarity index {kappa:.3f} < {PLANAR_WARN}): the out-of-plane "
            f"parameters of {spec.key!r} are poorly determined",
            MagfitWarning,
            stacklevel=4,
        )
    return kappa
