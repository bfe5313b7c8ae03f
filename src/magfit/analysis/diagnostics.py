r"""Coverage and quality diagnostics of a calibration and the data it was fitted on.

Numbers (docs/theory.md §2.4) [proposed]:

``planarity_index``
    ``sqrt(λ_min/λ_max)`` of the covariance of the raw samples: ≈ 1 for full-sphere
    coverage, → 0 for rotation about one axis (§2.4 item 1; warn < 0.3, a 9-parameter fit
    is not determined < 0.1).
``coverage_fraction``
    Occupied fraction of the 12 × 24 cells of :data:`magfit.core.grid.COVERAGE_GRID`
    (bands of equal height in z × longitude sectors, exactly equal in area; NXP's buffer
    layout, docs/theory.md §2.4 item 2; ≥ 0.5 recommended) of the calibrated field
    directions ``m/|m|``. The report's coverage map counts the same cells. It depends on
    N: uniform directions fill ``1 − exp(−N/288)`` of the cells.
``condition_number``
    Of the centred, scaled 9-column quadric design matrix (§2.4 item 3; ≈ 3 full sphere).
``gaps_percent``, ``variance_percent``, ``wobble_percent``, ``fit_error_percent``
    MotionCal's four figures, on the calibrated field: empty share of 100 equal-area
    regions (the same grid at 5 × 20, :data:`magfit.core.grid.REGION_GRID`); relative
    standard deviation of ``|m|``; distance of the
    mean of the region centroids from the origin relative to ``F``; NXP-style fit error
    ``100·sqrt(mean((|m|² − F²)²))/(2F²)`` (§2.4 item 5). MotionCal accepts < 15 %,
    < 4.5 %, < 4 % and < 5 %.
``hemispheres``
    Share of directions within 60° of each sensor half-axis (+x … −z).
``predicted_heading_error_deg``
    Calibration-induced heading RMSE predicted from the Fisher information (eq. F3,
    :func:`magfit.analysis.uncertainty.predicted_heading_error`) on level and on random test
    attitudes (§2.4 item 4: the best single number).

:func:`assess` turns them into a verdict (``"good"``, ``"poor"``, ``"insufficient"``) and
concrete advice. It is not run by :func:`magfit.fit` (which stays cheap); the command line
runs it and stores the numbers under ``diagnostics["quality"]``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np

from magfit.analysis.uncertainty import (
    DEFAULT_INCLINATION,
    attitude_matrices,
    heading_gradient,
    parameter_covariance,
    predicted_heading_error,
    tilt_aided_covariance,
    tilt_aided_residuals,
)
from magfit.attitude.align import (
    MIN_DIVERSITY,
    MIN_STATIC,
    distrusted_samples,
    dot_product_alignment,
    down_vectors,
    gyro_alignment,
    jackknife_covariance,
)
from magfit.attitude.static import static_mask
from magfit.core.calibration import Calibration, _jsonable, spd_part
from magfit.core.errors import InputError
from magfit.core.grid import COVERAGE_GRID, REGION_GRID, EqualAreaGrid
from magfit.core.interference import remove_interference
from magfit.core.linear import algebraic_ellipsoid, precondition, quadric_design, sphere_lstsq
from magfit.core.numeric import PLANAR_EXACT, centre_and_scatter, robust_sigma
from magfit.core.numeric import planarity_index as _planarity
from magfit.core.recording import Recording, as_mag_array, as_row_mask
from magfit.core.rotations import rotvec_matrix

__all__ = [
    "DEFAULT_TARGET_DEG",
    "VERDICTS",
    "Quality",
    "assess",
    "clipped_axes",
    "condition_number",
    "coverage_fraction",
    "dead_axes",
    "difference_noise",
    "disturbance_events",
    "event_exclusion",
    "event_mask",
    "field_mismatch",
    "frame_error",
    "heading_difference_deg",
    "hemisphere_shares",
    "judge",
    "motioncal_metrics",
    "not_rotated",
    "planarity_index",
    "predict_heading_error",
    "predicted_error",
    "reference_ellipsoid",
    "robust_sigma",
    "rotation_heading_error_deg",
    "runs_test_z",
    "tilt_rows",
]

VERDICTS = ("good", "poor", "insufficient")

_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


def planarity_index(mag: np.ndarray) -> float:
    r"""``sqrt(λ_min/λ_max)`` of the covariance of ``mag`` (shape (N, 3)); §2.4 item 1.

    :func:`magfit.core.numeric.planarity_index` after input validation.
    """
    return _planarity(as_mag_array(mag))


def _sphere_directions(mag: np.ndarray) -> np.ndarray | None:
    """Unit directions (N, 3) about a sphere-fit centre; ``None`` when no sphere is determined.

    The fallback of :func:`assess` when the calibration failed: fewer than 4 samples,
    identical samples or exactly planar samples determine no centre.
    """
    if len(mag) < 4:
        return None
    mu, scatter = centre_and_scatter(mag)
    scale = math.sqrt(max(float(np.trace(scatter)), 0.0) / len(mag))
    if scale <= 1e-12 * (float(np.abs(mu).max()) + 1e-300):
        return None
    if _planarity(mag, scatter) < PLANAR_EXACT:
        return None
    centre, _, _ = sphere_lstsq(mag, mu, scale)
    d = mag - (mu + scale * centre)
    norms = np.linalg.norm(d, axis=1, keepdims=True)
    norms[norms == 0] = 1.0
    return d / norms


def _directions(calibration: Calibration, mag: np.ndarray) -> np.ndarray:
    m = calibration.apply(mag)
    norms = np.linalg.norm(m, axis=1, keepdims=True)
    norms[norms == 0] = 1.0
    return m / norms


def coverage_fraction(
    directions: np.ndarray,
    n_lat: int = COVERAGE_GRID.n_bands,
    n_lon: int = COVERAGE_GRID.n_sectors,
) -> float:
    r"""Occupied share of the cells of :class:`~magfit.core.grid.EqualAreaGrid` ``(n_lat, n_lon)``.

    Parameters
    ----------
    directions : ndarray, shape (N, 3)
        Directions (normalised here; zero-length ones are in no cell).
    n_lat, n_lon : int
        Bands of equal height in z and longitude sectors (default NXP's 12 × 24,
        :data:`~magfit.core.grid.COVERAGE_GRID`).

    Returns
    -------
    float
        In [0, 1].
    """
    u = as_mag_array(directions, "directions")
    return EqualAreaGrid(n_lat, n_lon).coverage(u)


def hemisphere_shares(directions: np.ndarray) -> dict:
    """Share of unit ``directions`` within 60° of each sensor half-axis (+x, −x, … −z)."""
    u = as_mag_array(directions, "directions")
    u = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    out = {}
    for i, name in enumerate(_AXES):
        axis, sign = i // 2, 1.0 if i % 2 == 0 else -1.0
        out[name] = float(np.mean(sign * u[:, axis] > 0.5))
    return out


def condition_number(mag: np.ndarray) -> float:
    r"""Condition number of the centred, scaled 9-column quadric design (§2.4 item 3).

    Columns ``[x², y², z², xy, xz, yz, x, y, z]`` of ``u = (y − μ)/s``.
    """
    mag = as_mag_array(mag)
    mu, s = precondition(mag)
    if s == 0:
        return math.inf
    a = quadric_design((mag - mu) / s, columns=range(9))
    sv = np.linalg.svd(a, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf


def motioncal_metrics(calibration: Calibration, mag: np.ndarray) -> dict:
    r"""MotionCal's gaps, variance, wobble and fit error (percent) of calibrated data.

    Parameters
    ----------
    calibration : Calibration
    mag : ndarray, shape (N, 3)
        Raw samples.

    Returns
    -------
    dict
        ``gaps_percent``, ``variance_percent``, ``wobble_percent``, ``fit_error_percent``.
    """
    m = calibration.apply(as_mag_array(mag))
    f = calibration.field_strength
    norms = np.linalg.norm(m, axis=1)
    region = REGION_GRID.cell_index(m)
    inside = region >= 0
    counts = np.bincount(region[inside], minlength=REGION_GRID.n_cells)
    sums = np.zeros((REGION_GRID.n_cells, 3))
    np.add.at(sums, region[inside], m[inside])
    filled = counts > 0
    centroids = sums[filled] / counts[filled, None]
    wobble = float(np.linalg.norm(centroids.mean(axis=0)) / f * 100.0)
    return {
        "gaps_percent": float(100.0 * np.mean(~filled)),
        "variance_percent": float(100.0 * np.std(norms) / np.mean(norms)),
        "wobble_percent": wobble,
        "fit_error_percent": float(
            100.0 * np.sqrt(np.mean((norms * norms - f * f) ** 2)) / (2.0 * f * f)
        ),
    }


def predicted_error(
    calibration: Calibration,
    mag: np.ndarray,
    noise: float | None = None,
    inclination: float | None = None,
    attitudes: str = "random",
    free: str = "full",
    tilt: dict | None = None,
) -> float:
    r"""Predicted heading error (deg), :func:`~magfit.analysis.uncertainty.predicted_heading_error`,
    evaluated on samples rescaled to unit RMS radius.

    Heading is invariant to the scale of the raw data; the rescaling keeps offsets (raw
    units) and matrix entries (inverse raw units) of comparable size, so that the
    information matrix is not judged singular merely because the data are in mG or LSB.
    ``free`` names the parameters the model estimates
    (:data:`~magfit.analysis.uncertainty.FREE_PARAMETERS`), or ``"tilt"`` for a tilt-aided
    fit, whose covariance is :func:`~magfit.analysis.uncertainty.tilt_aided_covariance` on
    ``tilt`` (``mag``, ``down``, ``sigma``, ``kappa``: the rows it was fitted on).
    """

    _, s = precondition(mag)
    if not s > 0:
        return math.inf
    scaled = calibration.replace(
        hard_iron_offset=calibration.hard_iron_offset / s,
        soft_iron_matrix=calibration.soft_iron_matrix * s,
    )
    cov = None
    if free == "tilt":
        if tilt is None:
            raise InputError("a tilt-aided covariance needs its rows (`tilt`)")
        cov = tilt_aided_covariance(
            scaled, tilt["mag"] / s, tilt["down"], tilt["sigma"], tilt["kappa"]
        )
    elif free != "full":
        if noise is None:
            raise InputError("a restricted covariance needs `noise`")
        cov = parameter_covariance(scaled, mag / s, noise / s, free=free)
    return predicted_heading_error(
        scaled,
        mag / s,
        noise=None if noise is None else noise / s,
        inclination=inclination,
        attitudes=attitudes,
        covariance=cov,
    )


#: Models that estimate fewer than the 9 parameters (``FREE_PARAMETERS`` family), or that
#: fit other residuals (``"tilt"``: the accelerometer's vertical and horizontal parts); any
#: other method estimates all 9 from the magnitude.
_MODEL_FREE = {
    "identity": "none",
    "sphere": "sphere",
    "nxp7": "diagonal",
    "minmax": "diagonal",
    "tilt-aided": "tilt",
}


def _free_parameters(calibration: Calibration) -> str:
    """The parameter family of the model behind ``calibration`` (:attr:`Calibration.model`)."""
    return _MODEL_FREE.get(calibration.model, "full")


#: Default ``target_deg`` of :func:`assess` (docs/verdict.md): half the 3° heading error
#: that hand-held and vehicle compass uses tolerate, because the prediction is good to a
#: factor of 2 (benchmarks/bench_verdict.py): a "good" calibration then stays within 3°.
DEFAULT_TARGET_DEG = 1.5

_UNSET: Any = object()  # "compute the reference ellipsoid here"

#: Spread (1σ) of log(raw radius / model intensity) on an undisturbed site (field_mismatch).
FIELD_LOG_SIGMA = 0.15

#: False-alarm probability of each statistical hard-failure test over one recording.
FALSE_ALARM = 1e-6


@dataclass
class Quality:
    r"""Verdict, predicted heading error, hard failures and numbers of :func:`assess`.

    Attributes
    ----------
    verdict : {"good", "poor", "insufficient"}
        From the predicted heading error against the target (docs/verdict.md).
    advice : list of str
        Concrete actions (empty when nothing is to be done); the MotionCal-style figures
        and coverage land here with their numbers.
    reasons : list of str
        Which numbers set the verdict, and every hard failure.
    metrics : dict
        The numbers (see the module docstring).
    failures : list of str
        Hard failures (sensor not rotated, field far from the model, clipping, dead or
        stuck axis, disturbance bursts left in the fit): the calibration must not be used.
        Bursts the fit left out are a warning in ``reasons`` (:func:`event_exclusion`).
    predicted_heading_error_deg : float
        Predicted random-attitude heading RMSE (degrees; ``inf`` when not determined).
    target_deg : float
        The target the verdict was judged against (degrees).
    """

    verdict: str
    advice: list = field(default_factory=list)
    reasons: list = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)
    predicted_heading_error_deg: float = math.inf
    target_deg: float = DEFAULT_TARGET_DEG

    @property
    def success(self) -> bool:
        """``False`` when any hard failure was found."""
        return not self.failures

    def to_dict(self) -> dict:
        """Plain-JSON form (for ``diagnostics["quality"]``)."""

        return {
            "verdict": self.verdict,
            "success": self.success,
            "predicted_heading_error_deg": _jsonable(self.predicted_heading_error_deg),
            "target_deg": self.target_deg,
            "hard_failures": list(self.failures),
            "advice": list(self.advice),
            "reasons": list(self.reasons),
            **_jsonable(self.metrics),
        }


#: Advice thresholds of :func:`assess` (they no longer set the verdict, docs/verdict.md).
THRESHOLDS = {
    "planarity_index": (0.1, 0.3),
    "coverage_fraction": (0.25, 0.5),
    "min_samples": 30,
    "gaps_percent": 15.0,
    "variance_percent": 4.5,
    "wobble_percent": 4.0,
    "fit_error_percent": 5.0,
    "hemisphere_share": 0.01,
}


def _rotation_advice(directions: np.ndarray) -> tuple[str, np.ndarray]:
    c = np.cov(directions.T)
    lam, v = np.linalg.eigh(c)
    normal = v[:, 0]
    if lam[0] > 0.5 * lam[-1]:
        # directions vary about every axis: no axis to name, only gaps to fill
        return (
            "fill the gaps: turn the device through the orientations it has not visited "
            "(the coverage map of `magfit report` shows them)",
            normal,
        )
    names = np.array(["x", "y", "z"])
    axes = names[np.abs(normal) < 0.6]
    if len(axes) == 0:
        axes = names[np.argsort(np.abs(normal))[:2]]
    dominant = names[int(np.argmax(np.abs(normal)))]
    text = (
        f"the field directions hardly vary along the sensor {dominant} axis: rotate the "
        f"device about its {' and '.join(axes)} {'axes' if len(axes) > 1 else 'axis'} too"
    )
    return text, normal


# ---------------------------------------------------------------------- noise and residuals
def difference_noise(mag: np.ndarray) -> float:
    r"""Per-axis noise σ from second differences of successive samples (raw units).

    ``σ̂² = median over axes of mean((y_{k+1} − 2 y_k + y_{k−1})²)/6``: exact for white
    noise on a still or steadily turning sensor, an upper bound while it accelerates.
    Model-free, but needs the samples in time order; ``inf`` for fewer than 4 samples.
    """
    mag = np.asarray(mag, dtype=float)
    if len(mag) < 4:
        return math.inf
    d = np.diff(mag, n=2, axis=0)
    return float(math.sqrt(np.median(np.mean(d * d, axis=0)) / 6.0))


def _distance_residual(offset: np.ndarray, matrix: np.ndarray, mag: np.ndarray) -> np.ndarray:
    """Signed raw-unit distance of each sample from the ellipsoid ``|W (y − o)| = 1``."""
    p = spd_part(matrix)
    m = (mag - offset) @ p
    norm = np.linalg.norm(m, axis=1)
    h = m / np.where(norm > 0, norm, 1.0)[:, None]
    return (norm - 1.0) / np.linalg.norm(h @ p, axis=1)


def reference_ellipsoid(mag: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    r"""A robust 9-parameter ellipsoid fit (docs/theory.md §3.1) as ``(o, W)``, ``|m| = 1``.

    The algebraic fit, refitted twice on the samples within 3.5 robust σ
    (:func:`robust_sigma`) of its distance residual, so that disturbed samples do not pull
    it. The richest model of the magnitude data: a calibration that differs from it is
    missing part of the distortion (:func:`predict_heading_error`). ``None`` when the
    samples make no real ellipsoid.
    """
    fit = algebraic_ellipsoid(mag)
    for _ in range(2):
        if fit is None:
            return None
        r = _distance_residual(fit[0], fit[1], mag)
        sigma = robust_sigma(r)
        keep = np.abs(r - np.median(r)) <= 3.5 * sigma
        if not sigma > 0 or keep.all() or keep.sum() < 20:
            break
        fit = algebraic_ellipsoid(mag[keep])
    return fit


def _inclination(calibration: Calibration, data: Any, mag: np.ndarray) -> tuple[float, str]:
    """Inclination (radians) for the prediction, and where it came from."""
    acc = getattr(data, "acc", None)
    if acc is not None and len(acc) == len(mag):
        m = _directions(calibration, mag)
        a = acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-300)
        # The accelerometer points up at rest; the field's down component is m·(−â).
        dip = float(np.median(-np.einsum("ij,ij->i", m, a)))
        return math.asin(min(1.0, abs(dip))), "estimated"
    return DEFAULT_INCLINATION, "default"


#: Per-axis standard deviation (degrees) of the rotation an SPD calibration leaves
#: uncorrected when the data cannot measure it (:func:`frame_error`): the issue's range of
#: users' sensors, a soft-iron rotation of 0–6° and a mounting misalignment of 0–3°
#: (uniform angles, random axes), has an RMS angle of sqrt(6²/3 + 3²/3) = 3.9°, i.e.
#: 3.9°/√3 = 2.2° per axis (docs/verdict.md).
FRAME_PRIOR_STD_DEG = math.sqrt((6.0**2 + 3.0**2) / 3.0) / math.sqrt(3.0)


#: :func:`frame_error` uses the gyro form's rotation only when its ellipsoid agrees with
#: the calibration's within this relative difference of ``WᵀW``: beyond it the gyro system
#: does not determine ``W`` (rotations about one axis, as in near-planar motion), and its
#: rotation measures nothing. The alignment gate is stricter (1 %, for applying a rotation):
#: a few percent of gyro bias or noise still leave the rotation good to a fraction of a degree.
GYRO_SHAPE_LIMIT = 0.1


def _test_field(inclination: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit Earth field ``h`` and down ``d`` (body frame, shape (500, 3) each) at the
    random attitudes of :func:`~magfit.analysis.uncertainty.attitude_matrices`."""
    rots = attitude_matrices("random")
    m_n = np.array([math.cos(inclination), 0.0, math.sin(inclination)])
    return np.einsum("kji,j->ki", rots, m_n), rots[:, 2, :]  # Rᵀ m_n and Rᵀ [0, 0, 1]


def _azimuth_error(h: np.ndarray, d: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Signed azimuth (rad) of the horizontal part of ``m`` from that of ``h``, shape (K,)."""
    h_h = h - d * np.einsum("ij,ij->i", d, h)[:, None]
    return np.arctan2(np.einsum("ij,ij->i", np.cross(d, h), m), np.einsum("ij,ij->i", h_h, m))


def heading_difference_deg(a: Calibration, b: Calibration, inclination: float) -> float:
    r"""Random-attitude heading RMS difference (degrees) between two calibrations.

    Noise-free raw samples of ``b`` at the 500 attitudes of
    :func:`~magfit.analysis.uncertainty.attitude_matrices` ``("random")``, calibrated by both SPD
    parts (magnitude data determine no rotation).
    """
    pa, pb = spd_part(a.soft_iron_matrix), spd_part(b.soft_iron_matrix)
    h, d = _test_field(inclination)
    y = b.hard_iron_offset + np.linalg.solve(pb, b.field_strength * h.T).T
    err = _azimuth_error(h, d, (y - a.hard_iron_offset) @ pa)
    return float(np.degrees(np.sqrt(np.mean(err * err))))


def rotation_heading_error_deg(
    rotation_vector_deg: np.ndarray,
    inclination: float,
    std_deg: np.ndarray | None = None,
) -> float:
    r"""Random-attitude heading RMSE (degrees) of a frame left rotated by ``R``.

    The calibrated field is ``Rᵀ h`` where the body frame has ``h`` (the calibration's frame
    is off by ``R``, rotation vector ``rotation_vector_deg``). The error is exact for ``R``
    (its mean over the attitudes removed, as a constant declination-like offset would be);
    an uncertainty ``std_deg`` (shape (3,), per rotation-vector component) adds
    ``σᵢ² (m × ∂ψ/∂m)ᵢ²`` to each attitude's variance, to first order.
    """
    h, d = _test_field(inclination)
    rot = rotvec_matrix(np.radians(np.asarray(rotation_vector_deg, dtype=float)))
    err = _azimuth_error(h, d, h @ rot)  # Rᵀ h, row by row
    err = np.angle(np.exp(1j * (err - np.angle(np.mean(np.exp(1j * err))))))
    var = err * err
    if std_deg is not None:
        cross = np.cross(d, h)
        dpsi_dm = -cross / np.einsum("ij,ij->i", cross, cross)[:, None]
        sens = np.cross(h, dpsi_dm)  # ∂ψ/∂ω for m ← m + ω × m
        var = var + np.sum((sens * np.radians(np.asarray(std_deg, dtype=float))) ** 2, axis=1)
    return float(np.degrees(np.sqrt(np.mean(var))))


def _measured_frame(al: Any, inclination: float, source: str, jackknife: bool = False) -> dict:
    r""":func:`frame_error`'s result for a measured rotation (an ``Alignment``).

    The measured rotation vector ``θ̂`` (std ``σ`` per component) is combined with the
    prior of the undetermined case, ``θ ~ N(0, τ²)`` per component with
    ``τ =`` :data:`FRAME_PRIOR_STD_DEG`, as a Gaussian posterior: mean
    ``θ̂ τ²/(τ² + σ²)``, std ``τσ/√(τ² + σ²)``. A well measured component (``σ ≪ τ``)
    keeps its value and std; a component the data hardly determine (``σ ≫ τ``, e.g. a
    rotation about an axis the motion never turned about) falls back to the prior
    instead of adding its whole measurement noise to the prediction.
    """
    std = np.asarray(al.rotation_std_deg, dtype=float)
    jack = (al.extra or {}).get("rotation_jackknife_std_deg") if jackknife else None
    if jack is not None:  # the rotation's own sampling error (frame_error says when)
        std = np.maximum(std, np.asarray(jack, dtype=float))
    std = np.where(np.isfinite(std), std, 180.0)
    theta = np.asarray(al.rotation_vector_deg, dtype=float)
    tau2 = FRAME_PRIOR_STD_DEG**2
    gain = tau2 / (tau2 + std * std)
    mean, post_std = gain * theta, np.sqrt(gain) * std
    return {
        "frame": rotation_heading_error_deg(mean, inclination, post_std),
        "determined": True,
        "source": source,
        "rotation_deg": float(np.linalg.norm(theta)),
        "rotation_std_deg": [float(v) for v in std],
        "posterior_rotation_deg": float(np.linalg.norm(mean)),
        "posterior_std_deg": [float(v) for v in post_std],
    }


def frame_error(
    calibration: Calibration, data: Any, inclination: float, exclude: np.ndarray | None = None
) -> dict:
    r"""Heading error from the rotation between the calibration's frame and the body frame.

    Magnitude data do not determine that rotation (docs/theory.md §2), so the terms of
    :func:`predict_heading_error` cannot see it. It is measured when the data can:

    * **accelerometer** (enough static samples, attitudes about two axes): the dot-product
      rotation of the *calibrated* field onto the down vectors
      (:func:`~magfit.attitude.align.dot_product_alignment`) is the rotation the calibration
      leaves uncorrected, and its heading error, with the rotation's own uncertainty, is the
      term (:func:`rotation_heading_error_deg`). An aligned calibration leaves about its
      alignment's uncertainty; an SPD one leaves its whole soft-iron rotation and mounting
      misalignment;
    * **gyro alignment applied** (no usable accelerometer): the alignment's uncertainty;
    * otherwise the rotation is **not determined** by the data: the term is that of a
      rotation drawn from the prior :data:`FRAME_PRIOR_STD_DEG`, and ``determined`` is
      false (:func:`assess` then never says "good").

    Samples that do not carry the Earth field are left out of the measurement: those in
    ``exclude`` (the disturbance events of :func:`assess`) and, for the gyro form, those
    the fit down-weighted (:func:`~magfit.attitude.align.distrusted_samples`).

    Parameters
    ----------
    calibration : Calibration
    data : array_like, shape (N, 3), or Recording
    inclination : float
        Radians.
    exclude : ndarray of bool, shape (N,), optional
        Samples to leave out.

    Returns
    -------
    dict
        ``frame`` (degrees), ``determined`` (bool), ``source`` and, when measured,
        ``rotation_deg`` and ``rotation_std_deg``.
    """
    mag = as_mag_array(data.mag if isinstance(data, Recording) else data, "data")
    acc = getattr(data, "acc", None)
    gyr, t = getattr(data, "gyr", None), getattr(data, "t", None)
    exclude = as_row_mask(exclude, len(mag))
    if acc is not None and len(acc) == len(mag):
        keep = static_mask(acc, gyr, t)
        if exclude is not None:
            keep &= ~exclude
        if keep.sum() >= MIN_STATIC:
            idx = np.flatnonzero(keep)
            try:
                al = dot_product_alignment(calibration.apply(mag[idx]), down_vectors(acc[idx]))
            except InputError:
                al = None
            if al is not None and al.diversity >= MIN_DIVERSITY:
                return _measured_frame(al, inclination, "accelerometer")
    if gyr is not None and t is not None and len(gyr) == len(mag):
        applied = calibration.diagnostics.get("alignment", {})
        # a calibration the gyro form aligned measures ≈ 0 against the same gyro form by
        # construction: what it leaves is the rotation's own sampling error, its jackknife
        by_gyro = bool(applied.get("applied")) and applied.get("source") == "gyro"
        distrusted = distrusted_samples(calibration, len(mag), exclude)
        try:
            g = gyro_alignment(
                calibration, mag, gyr, t, exclude=distrusted, jackknife_rotation=by_gyro
            )
        except (InputError, np.linalg.LinAlgError):
            g = None
        if (
            g is not None
            and np.all(np.isfinite(g.rotation_vector_deg))
            and g.extra["shape_mismatch"] <= GYRO_SHAPE_LIMIT
        ):
            out = _measured_frame(g, inclination, "gyro", jackknife=by_gyro)
            out["shape_mismatch"] = float(g.extra["shape_mismatch"])
            return out
    al = calibration.diagnostics.get("alignment", {})
    if al.get("applied") and al.get("rotation_std_deg") is not None:
        std = np.asarray(al["rotation_std_deg"], dtype=float)
        return {
            "frame": rotation_heading_error_deg(np.zeros(3), inclination, std),
            "determined": True,
            "source": f"{al.get('source', '')} alignment",
            "rotation_std_deg": std.tolist(),
        }
    prior = np.full(3, FRAME_PRIOR_STD_DEG)
    return {
        "frame": rotation_heading_error_deg(np.zeros(3), inclination, prior),
        "determined": False,
        "source": "not determined: prior",
        "rotation_std_deg": prior.tolist(),
    }


#: Level of the model term's test: the heading difference to the reference ellipsoid counts
#: as model inadequacy only when it exceeds :data:`MODEL_TEST_Z` of its sampling std (a
#: one-sided Hausman-type test of the simpler model against the richer one).
MODEL_TEST_ALPHA = 0.05
MODEL_TEST_Z = NormalDist().inv_cdf(1.0 - MODEL_TEST_ALPHA)
#: Contiguous blocks of the reference's jackknife (:func:`_reference_jackknife_deg`).
REFERENCE_BLOCKS = 20


def _reference_jackknife_deg(
    calibration: Calibration, mag: np.ndarray, inclination: float
) -> float:
    r"""Block-jackknife std (degrees) of the heading difference to :func:`reference_ellipsoid`.

    The reference refitted with each of :data:`REFERENCE_BLOCKS` contiguous blocks of
    samples left out; on near-planar data its out-of-plane terms swing from block to
    block, which the linearised covariance understates. ``0`` when a refit fails.
    """
    edges = np.linspace(0, len(mag), REFERENCE_BLOCKS + 1).astype(int)
    reps = []
    for lo, hi in itertools.pairwise(edges):
        keep = np.ones(len(mag), bool)
        keep[lo:hi] = False
        ref = reference_ellipsoid(mag[keep])
        if ref is None:
            return 0.0
        reps.append(
            heading_difference_deg(calibration, Calibration(ref[0], ref[1], 1.0), inclination)
        )
    return float(math.sqrt(jackknife_covariance(np.asarray(reps)[:, None])[0, 0]))


def predict_heading_error(
    calibration: Calibration,
    mag: np.ndarray,
    *,
    inclination: float,
    noise: float | None = None,
    reference: Any = _UNSET,
    tilt: dict | None = None,
) -> dict:
    r"""Predicted random-attitude heading RMSE and its three terms (degrees).

    ``ψ² = ψ_param² + ψ_noise² + ψ_model²`` (docs/verdict.md):

    * ``ψ_param``: eq. F3 of :mod:`magfit.analysis.uncertainty` with the residual noise
      (heavy-tailed disturbances inflate it as they inflate the parameter scatter);
    * ``ψ_noise``: one sample's noise over the horizontal field,
      ``σ̂ |∂ψ/∂y|`` with ``σ̂`` the smaller of the residual and the successive-difference
      noise (:func:`difference_noise`);
    * ``ψ_model``: model inadequacy, the random-attitude heading difference ``D`` between
      the calibration and the :func:`reference_ellipsoid` (the richest magnitude model)
      less the reference's own parameter error, ``sqrt(max(0, D² − ψ_ref²))``; it sees
      what a too-simple model gets wrong also outside the covered directions. The
      relative systematic residual ``e² = max(0, r_model² − r_ref² (1 + 9/N))`` is
      reported beside it.

    Parameters
    ----------
    calibration : Calibration
    mag : ndarray, shape (N, 3)
        Raw samples the calibration was fitted on.
    inclination : float
        Radians.
    noise : float, optional
        Known per-axis raw noise σ.
    reference : (ndarray, ndarray) or None, optional
        :func:`reference_ellipsoid` of ``mag`` when already computed.
    tilt : dict, optional
        For a tilt-aided fit (:func:`tilt_rows`): its rows, down vectors, residual σ and
        κ. Its parameter term is then that of its own residuals
        (:func:`~magfit.analysis.uncertainty.tilt_aided_covariance`), and its model term
        is not taken against the magnitude reference, which the near-planar data of such
        a fit do not determine (``model_reference`` says so).

    Returns
    -------
    dict
        ``total``, ``parameters``, ``noise_floor``, ``model`` (degrees) and
        ``noise_raw`` (σ̂, raw units), ``systematic_residual_relative`` (``e``).
    """
    o, w = calibration.hard_iron_offset, calibration.soft_iron_matrix
    f = calibration.field_strength
    radius = f / float(np.linalg.det(spd_part(w))) ** (1.0 / 3.0)
    r_model = _distance_residual(o, w / f, mag)
    rms_model = float(np.sqrt(np.mean(r_model * r_model)))
    ref = reference_ellipsoid(mag) if reference is _UNSET else reference
    rms_ref = rms_model
    e2 = 0.0
    if ref is not None:
        r_ref = _distance_residual(ref[0], ref[1], mag)
        rms_ref = min(rms_model, robust_sigma(r_ref))
        ref_radius = 1.0 / float(np.linalg.det(ref[1])) ** (1.0 / 3.0)
        e2 = max(
            0.0, (rms_model / radius) ** 2 - (rms_ref / ref_radius) ** 2 * (1.0 + 9.0 / len(mag))
        )
    sigma = noise
    if sigma is None:
        sigma = max(min(rms_ref, difference_noise(mag)), 1e-9 * radius)
    resid_noise = max(rms_ref, sigma)
    free = _free_parameters(calibration)
    if free == "tilt" and tilt is None:
        free = "full"  # no accelerometer rows: judged as a magnitude fit
    try:
        param = predicted_error(
            calibration, mag, resid_noise, inclination, "random", free, tilt=tilt
        )
    except (InputError, np.linalg.LinAlgError):
        param = math.inf
    try:
        _, s = precondition(mag)
        scaled = calibration.replace(
            hard_iron_offset=calibration.hard_iron_offset / s,
            soft_iron_matrix=calibration.soft_iron_matrix * s,
        )
        g = heading_gradient(scaled, attitude_matrices("random"), inclination)
        floor = float(np.degrees((sigma / s) * np.sqrt(np.mean(np.sum(g[:, :3] ** 2, axis=1)))))
    except (InputError, np.linalg.LinAlgError):
        floor = math.degrees(sigma / (radius * max(math.cos(inclination), 1e-3)))
    e = math.sqrt(e2)
    model = 0.0
    if ref is not None and free != "tilt":
        ref_cal = Calibration(ref[0], ref[1], field_strength=1.0)
        try:
            ref_param = predicted_error(ref_cal, mag, rms_ref, inclination, "random")
        except (InputError, np.linalg.LinAlgError):
            ref_param = math.inf
        if math.isfinite(ref_param):
            diff = heading_difference_deg(calibration, ref_cal, inclination)
            spread = ref_param
            if diff > MODEL_TEST_Z * spread:  # else not significant whatever the jackknife
                spread = max(spread, _reference_jackknife_deg(calibration, mag, inclination))
            if diff > MODEL_TEST_Z * spread:
                model = math.sqrt(max(0.0, diff * diff - spread * spread))
    total = math.sqrt(param**2 + floor**2 + model**2) if math.isfinite(param) else math.inf
    return {
        "total": total,
        "parameters": param,
        "noise_floor": floor,
        "model": model,
        "noise_raw": float(sigma),
        "systematic_residual_relative": e,
        "model_reference": "not determined (tilt-aided fit of near-planar data)"
        if free == "tilt"
        else "reference ellipsoid",
    }


def tilt_rows(calibration: Calibration, data: Any, rows: np.ndarray | None = None) -> dict | None:
    r"""The rows a tilt-aided ``calibration`` was fitted on, for :func:`predict_heading_error`.

    The static rows of ``data`` (at least 30, else all; as the fit in
    :mod:`magfit.methods.auto` takes them), their down vectors, the robust σ of the
    vertical and horizontal residuals
    (:func:`~magfit.analysis.uncertainty.tilt_aided_residuals`) and ``κ = sin I`` when the
    inclination was given (``None`` when it was estimated: then a free parameter).
    ``None`` without an accelerometer or when ``calibration`` is not tilt-aided.

    Parameters
    ----------
    calibration : Calibration
    data : Recording or array_like
    rows : ndarray of bool, shape (N,), optional
        Rows to use (default all; :func:`assess` leaves out disturbance events).
    """
    acc = getattr(data, "acc", None)
    if _free_parameters(calibration) != "tilt" or acc is None:
        return None
    n = len(acc)
    sel = np.ones(n, bool) if rows is None else np.asarray(rows, bool)
    gyr, t = getattr(data, "gyr", None), getattr(data, "t", None)
    sub_gyr = None if gyr is None else gyr[sel]
    sub_t = None if t is None else t[sel]
    keep = static_mask(acc[sel], sub_gyr, sub_t)
    if keep.sum() < 30:
        keep = np.ones(int(sel.sum()), bool)
    mag = as_mag_array(data.mag if isinstance(data, Recording) else data)[sel][keep]
    down = down_vectors(acc[sel][keep])
    auto = calibration.diagnostics.get("auto", {})
    n_params = {c.get("name"): c.get("n_params") for c in auto.get("candidates", [])}
    estimated = calibration.diagnostics.get("inclination_estimated") or (
        n_params.get("tilt-aided") == 13
    )
    kappa = None if estimated else calibration.diagnostics.get("kappa")
    r_v, r_h, _ = tilt_aided_residuals(calibration, mag, down, kappa)
    return {
        "mag": mag,
        "down": down,
        "sigma": (robust_sigma(r_v), robust_sigma(r_h)),
        "kappa": kappa,
    }


# ---------------------------------------------------------------------- hard failures
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges ``[a, b)`` of the runs of true values of ``mask``."""
    m = np.r_[False, np.asarray(mask, dtype=bool), False]
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2].tolist(), d[1::2].tolist(), strict=True))


def _f_quantile(dfn: int, dfd: int) -> float:
    """The ``1 − FALSE_ALARM`` quantile of the F(dfn, dfd) distribution.

    SciPy's special functions are imported here, on the first data that need the F test
    (samples on a surface do not), not at the start of every fit.
    """
    from scipy.special import fdtri  # F quantile; scipy.stats takes ~1 s to import

    return float(fdtri(dfn, dfd, 1.0 - FALSE_ALARM))


def not_rotated(mag: np.ndarray, radius: float | None = None, reference: Any = _UNSET) -> str:
    r"""Reason why ``mag`` shows no rotation of the sensor, or ``""``.

    Two tests: (1) the largest variance of the samples is not significantly above the
    successive-difference noise variance (F test, false-alarm :data:`FALSE_ALARM`) and
    the samples do not lie on a surface (the :func:`reference_ellipsoid` leaves a residual
    above a fifth of their spread; a Gaussian cloud's leaves about half): they are one
    attitude plus noise, or noise alone; (2) with a fitted raw radius,
    the samples span less than 10° of direction.
    """
    n = len(mag)
    sigma = difference_noise(mag)
    lam = float(np.linalg.eigvalsh(np.cov(mag.T))[-1]) if n > 1 else 0.0
    if n >= 3:
        ref = reference_ellipsoid(mag) if reference is _UNSET else reference
        ref = ref if n >= 10 else None
        surface = False
        if ref is not None:
            r = _distance_residual(ref[0], ref[1], mag)
            surface = float(np.mean(r * r)) < lam / 25.0
        if not surface and not lam > _f_quantile(n - 1, n - 2) * sigma * sigma:
            return (
                f"the sensor was not rotated: the samples' largest spread "
                f"{math.sqrt(max(lam, 0.0)):.3g} is noise ({sigma:.3g} per axis between "
                f"successive samples)"
            )
    if radius is not None and math.isfinite(radius) and radius > 0:
        span = math.degrees(4.0 * math.sqrt(lam) / radius)
        if span < 10.0:
            return f"the sensor was hardly rotated: the field direction spans ≈ {span:.1f}°"
    return ""


def clipped_axes(mag: np.ndarray) -> list[str]:
    r"""Reasons for saturated axes: samples piled up at one identical extreme value.

    An axis is clipped at its maximum (minimum) when at least ``max(5, 0.2 % N)`` samples
    share that exact value and they outnumber those at the next distinct value four to
    one: a smooth field passes through its extreme, it does not pile up there.
    """
    out = []
    n = len(mag)
    need = max(5, int(0.002 * n))
    for axis, name in enumerate("xyz"):
        values, counts = np.unique(mag[:, axis], return_counts=True)
        if len(values) < 3:
            continue
        for end, label in ((-1, "maximum"), (0, "minimum")):
            nxt = -2 if end == -1 else 1
            if counts[end] >= need and counts[end] > 4 * counts[nxt]:
                out.append(
                    f"the {name} axis is saturated: {int(counts[end])} samples at its "
                    f"{label} {values[end]:.6g}"
                )
    return out


def dead_axes(mag: np.ndarray) -> list[str]:
    r"""Reasons for dead (constant) or stuck (frozen while the others move) axes.

    Dead: at most two distinct values while another axis has more than 20. Stuck: one
    value repeated over ``max(20, 10 % N)`` successive samples while another axis moves
    by more than 6 σ (successive-difference noise) in that stretch.
    """
    out = []
    n = len(mag)
    distinct = [len(np.unique(mag[:, a])) for a in range(3)]
    sigma = difference_noise(mag)
    for axis, name in enumerate("xyz"):
        others = [a for a in range(3) if a != axis]
        if distinct[axis] <= 2 and max(distinct[a] for a in others) > 20:
            out.append(f"the {name} axis is dead: {distinct[axis]} distinct value(s)")
            continue
        same = np.r_[False, np.diff(mag[:, axis]) == 0]
        for a, b in _runs(same):
            a -= 1  # the run's first sample
            if b - a < max(20, int(0.1 * n)):
                continue
            moved = max(float(np.ptp(mag[a:b, o])) for o in others)
            if moved > 6.0 * sigma:
                out.append(
                    f"the {name} axis is stuck at {mag[a, axis]:.6g} for samples {a}–{b - 1} "
                    f"while the others move"
                )
                break
    return out


def _event_runs(
    calibration: Calibration, mag: np.ndarray, reference: Any = _UNSET
) -> tuple[list[tuple[int, int]], np.ndarray, float]:
    """Index runs ``[a, b)`` of the events of :func:`disturbance_events`, ``|z|`` (N,) and
    the lag-1 autocorrelation ρ of the residual's bulk."""
    ref = reference_ellipsoid(mag) if reference is _UNSET else reference
    if ref is not None:
        r = _distance_residual(ref[0], ref[1], mag)
    else:
        r = np.linalg.norm(calibration.apply(mag), axis=1) - calibration.field_strength
    sigma = robust_sigma(r)
    if not sigma > 0:
        return [], np.zeros(len(mag)), 0.0
    z = np.abs(r - np.median(r)) / sigma
    big = z > 4.0
    p = max(float(np.mean(big)), 6.3e-5)
    if p >= 0.5:
        return [], z, 0.0
    n = len(mag)
    length = max(3, math.ceil(math.log(FALSE_ALARM * 1e3 / n) / math.log(p)))
    # Correlated residuals (real sensors, slow motion) make runs longer by chance: scale
    # the run length by (1 + ρ)/(1 − ρ), ρ the lag-1 autocorrelation of the bulk residual
    # (successive pairs within 2 robust σ, so that a burst does not raise its own bar).
    signed = r - np.median(r)
    pair = (z[1:] < 2.0) & (z[:-1] < 2.0)  # pairs of bulk samples only, bursts excluded
    a, b = signed[1:][pair], signed[:-1][pair]
    denom = float(np.sqrt(np.dot(a - a.mean(), a - a.mean()) * np.dot(b - b.mean(), b - b.mean())))
    rho = float(np.dot(a - a.mean(), b - b.mean()) / denom) if denom > 0 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    length = math.ceil(length * (1.0 + rho) / (1.0 - rho))
    return [(a, b) for a, b in _runs(big) if b - a >= length], z, rho


def disturbance_events(
    calibration: Calibration,
    mag: np.ndarray,
    t: np.ndarray | None = None,
    reference: Any = _UNSET,
) -> list[tuple[float, float]]:
    r"""Time ranges of residual bursts: runs of successive samples beyond 4 robust σ.

    The residual is that of the :func:`reference_ellipsoid` (so that the model error of a
    too-simple ``calibration`` is no event; ``calibration``'s own when no ellipsoid fits).
    With ``z = (r − median r)/σ_rob`` (``σ_rob`` = 1.4826 × the median absolute deviation) and
    ``p`` the share of samples with ``|z| > 4`` (at least the Gaussian 6.3e-5), a run of
    ``L`` successive ones happens by chance at ``N p^L`` places; runs longer than the
    ``L`` that makes that :data:`FALSE_ALARM`·10³ are events (isolated outliers are not),
    with ``L`` scaled by ``(1 + ρ)/(1 − ρ)`` for the lag-1 autocorrelation ρ of the
    residual's bulk (successive samples within 2 robust σ; time-correlated noise makes
    chance runs longer).

    Returns
    -------
    list of (float, float)
        ``(start, end)`` in seconds of ``t`` (sample indices when ``t`` is ``None``).
    """
    runs, _, _ = _event_runs(calibration, mag, reference)
    times = np.arange(len(mag), dtype=float) if t is None else np.asarray(t, dtype=float)
    return [(float(times[a]), float(times[b - 1])) for a, b in runs]


#: False-alarm probability of the runs test of :func:`event_exclusion`: the chance that a
#: fit whose residual outside the events is independent noise is judged to hold a burst.
EVENT_RUNS_ALARM = 1e-3

#: :func:`event_exclusion` needs at least this share of the samples outside the events:
#: beyond half the samples no robust fit can tell the bulk from the outliers (the 50 %
#: breakdown point of any equivariant estimator).
EVENT_MAX_SHARE = 0.5


def runs_test_z(residual: np.ndarray) -> float:
    r"""Wald–Wolfowitz runs test of the signs of ``residual`` about its median: ``z``.

    ``R`` runs of equal sign among ``n₊`` positive and ``n₋`` other values have, for
    independent values, mean ``μ = 2n₊n₋/n + 1`` and variance
    ``σ² = 2n₊n₋(2n₊n₋ − n)/(n²(n − 1))``; ``z = (R − μ)/σ``. A residual that is correlated
    in time (a systematic error along a smooth trajectory) has too few runs: ``z`` well
    below 0. ``0`` when fewer than 10 values or only one sign.

    Parameters
    ----------
    residual : ndarray, shape (n,)
        In time order.

    Returns
    -------
    float
    """
    r = np.asarray(residual, dtype=float)
    if len(r) < 10:
        return 0.0
    s = r > np.median(r)
    n1 = int(s.sum())
    n2 = len(s) - n1
    n = n1 + n2
    if n1 == 0 or n2 == 0:
        return 0.0
    runs = 1 + int(np.count_nonzero(s[1:] != s[:-1]))
    mu = 2.0 * n1 * n2 / n + 1.0
    var = 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1.0))
    return float((runs - mu) / math.sqrt(var)) if var > 0 else 0.0


def event_mask(runs: list[tuple[int, int]], z: np.ndarray, edge: float = 2.0) -> np.ndarray:
    r"""Samples of the events ``runs``, widened to the samples beyond ``edge`` robust σ.

    An event is a run beyond 4 σ (:func:`disturbance_events`); its onset and decay, and a
    part of it that happens to be tangent to the ellipsoid, lie between 2 and 4 σ. Every
    run beyond ``edge`` that overlaps an event is taken whole (hysteresis).

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    mask = np.zeros(len(z), bool)
    for a, b in runs:
        mask[a:b] = True
    for a, b in _runs(z > edge):
        if mask[a:b].any():
            mask[a:b] = True
    return mask


def event_exclusion(
    calibration: Calibration, mag: np.ndarray, mask: np.ndarray, rho: float = 0.0
) -> dict:
    r"""Did ``calibration`` leave the disturbance events ``mask`` out of its fit?

    Two conditions, both needed (docs/verdict.md):

    1. **Enough data remain.** At least :data:`EVENT_MAX_SHARE` of the samples lie outside
       the events (the breakdown point of a robust fit).
    2. **No burst in the fit.** A burst that pulled the fit moves the ellipsoid, and the
       samples outside the events then carry a systematic residual, which is smooth along
       the trajectory: correlated in time beyond the noise. The calibration's relative
       magnitude residual on the samples outside the events, in time order, passes the runs
       test (:func:`runs_test_z`) at the false-alarm rate :data:`EVENT_RUNS_ALARM`
       (one-sided, too few runs). The noise's own correlation is taken out as in
       :func:`disturbance_events`: with ``ρ`` the lag-1 autocorrelation of the reference
       residual's bulk, every ``⌈(1 + ρ)/(1 − ρ)⌉``-th sample is tested (an AR(1) noise's
       effective sample size is ``n (1 − ρ)/(1 + ρ)``). A fit whose residual there is
       independent noise has left the bursts out (a robust fit down-weighted them, or a
       refit dropped them).

    Parameters
    ----------
    calibration : Calibration
    mag : ndarray, shape (N, 3)
        Raw samples in time order.
    mask : ndarray of bool, shape (N,)
        The events' samples (:func:`event_mask`).
    rho : float
        Lag-1 autocorrelation of the noise, in [0, 0.99].

    Returns
    -------
    dict
        ``excluded`` (bool), ``reason`` (why not, or ``""``), ``runs_z``, ``z_limit``,
        ``stride``, ``n_event_samples`` and ``share_outside``.
    """
    limit = NormalDist().inv_cdf(EVENT_RUNS_ALARM)
    n_in = int(mask.sum())
    share = 1.0 - n_in / max(len(mask), 1)
    stride = max(1, math.ceil((1.0 + rho) / (1.0 - rho)))
    r = np.linalg.norm(calibration.apply(mag[~mask]), axis=1) / calibration.field_strength - 1.0
    z = runs_test_z(r[::stride])
    out = {
        "excluded": False,
        "reason": "",
        "runs_z": z,
        "z_limit": limit,
        "stride": stride,
        "n_event_samples": n_in,
        "share_outside": share,
    }
    if share < EVENT_MAX_SHARE:
        out["reason"] = (
            f"only {100 * share:.0f} % of the samples lie outside the events "
            f"(at least {100 * EVENT_MAX_SHARE:.0f} % are needed)"
        )
    elif z < limit:
        out["reason"] = (
            f"the fit's residual outside the events is correlated in time beyond the noise "
            f"(runs test z = {z:.1f} < {limit:.2f}, false alarm {EVENT_RUNS_ALARM:g}): the "
            "disturbance is in the fit"
        )
    else:
        out["excluded"] = True
    return out


def field_mismatch(calibration: Calibration, expected_field: float) -> str:
    r"""Reason why the raw field magnitude contradicts ``expected_field``, or ``""``.

    The raw radius ``F/det(P)^{1/3}`` (raw units) against the model's intensity converted
    to the data's unit: the log of the ratio has a spread of about :data:`FIELD_LOG_SIGMA`
    (MEMS sensitivity tolerance and the gain of soft iron, ≈ 15 % at 1σ; the WMM's own
    error is < 1 %); beyond 3σ (a factor of 1.57 either way) the site is disturbed or the
    unit is wrong (a wrong unit is a factor of 10 or more).
    """
    if not (expected_field and math.isfinite(expected_field) and expected_field > 0):
        return ""
    det = float(np.linalg.det(spd_part(calibration.soft_iron_matrix)))
    if not det > 0:
        return ""
    radius = calibration.field_strength / det ** (1.0 / 3.0)
    ratio = radius / expected_field
    if abs(math.log(ratio)) > 3.0 * FIELD_LOG_SIGMA:
        return (
            f"the field magnitude {radius:.4g} is {ratio:.3g}× the World Magnetic Model's "
            f"{expected_field:.4g}: a disturbed site or the wrong unit"
        )
    return ""


def _raw_radius(calibration: Calibration) -> float | None:
    det = float(np.linalg.det(spd_part(calibration.soft_iron_matrix)))
    return calibration.field_strength / det ** (1.0 / 3.0) if det > 0 else None


# ---------------------------------------------------------------------- assess
def assess(
    calibration: Calibration,
    data: Any,
    *,
    inclination: float | None = None,
    noise: float | None = None,
    predict: bool = True,
    target_deg: float = DEFAULT_TARGET_DEG,
    expected_field: float | None = None,
) -> Quality:
    r"""Judge whether ``data`` determine ``calibration`` and how well it will do.

    The verdict (docs/verdict.md) is ``"good"`` when the predicted random-attitude heading
    RMSE (:func:`predict_heading_error`) is at most ``target_deg``, ``"poor"`` above it,
    ``"insufficient"`` when the data do not determine the calibration (failed fit, fewer
    than 30 samples, planar data, an infinite prediction). Hard failures (:attr:`Quality.failures`)
    also make it ``"insufficient"``; the MotionCal-style figures are advice only.

    Parameters
    ----------
    calibration : Calibration
        A fit of ``data``.
    data : array_like, shape (N, 3), or Recording
        The raw samples it was fitted on (a Recording gives time stamps for the
        disturbance events and the accelerometer for the inclination).
    inclination : float, optional
        Magnetic inclination, radians (given or the WMM's); estimated from the
        accelerometer when the data have one, else 53.7°.
    noise : float, optional
        Raw per-axis noise σ; estimated when omitted.
    predict : bool
        Compute the predicted heading error (default ``True``).
    target_deg : float
        Heading RMSE (degrees) a "good" calibration must be predicted to reach; default
        :data:`DEFAULT_TARGET_DEG`.
    expected_field : float, optional
        The World Magnetic Model's intensity in the data's unit (``--lat/--lon``); a raw
        field magnitude far from it is a hard failure.

    Returns
    -------
    Quality

    Raises
    ------
    InputError
        Bad shapes, non-finite samples or a non-positive target.

    Examples
    --------
    >>> import numpy as np, magfit
    >>> from magfit.analysis.diagnostics import assess
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(2000, 3)); u /= np.linalg.norm(u, axis=1, keepdims=True)
    >>> raw = u * 50.0 + [10.0, -5.0, 3.0] + rng.normal(scale=0.2, size=u.shape)
    >>> q = assess(magfit.fit(raw, "quadric", field_strength=50.0), raw)
    >>> q.verdict, q.metrics["frame_determined"]  # magnetometer only: the frame is unknown
    ('poor', False)
    """
    if not isinstance(calibration, Calibration):
        raise InputError(f"`calibration` must be a Calibration, got {type(calibration).__name__}")
    if isinstance(target_deg, bool) or not (
        isinstance(target_deg, (int, float, np.number)) and float(target_deg) > 0
    ):
        raise InputError(f"`target_deg` must be a positive number, got {target_deg!r}")
    target = float(target_deg)
    mag = as_mag_array(data.mag if isinstance(data, Recording) else data, "data")
    th = THRESHOLDS
    metrics: dict = {"n_samples": len(mag), "planarity_index": planarity_index(mag)}
    reasons: list = []
    advice: list = []
    failures: list = []
    worst = 0  # 0 good, 1 poor, 2 insufficient

    def flag(level: int, reason: str, tip: str | None = None) -> None:
        nonlocal worst
        worst = max(worst, level)
        reasons.append(reason)
        if tip and tip not in advice:
            advice.append(tip)

    def tip(text: str) -> None:
        if text not in advice:
            advice.append(text)

    def fail(reason: str) -> None:
        failures.append(reason)
        flag(2, reason)

    def done(pred: float = math.inf) -> Quality:
        return Quality(VERDICTS[worst], advice, reasons, metrics, failures, pred, target)

    metrics["condition_number"] = condition_number(mag)
    if len(mag) < th["min_samples"]:
        flag(2, f"only {len(mag)} samples", f"record at least {th['min_samples']} samples")
    finite = np.all(np.isfinite(calibration.soft_iron_matrix)) and np.all(
        np.isfinite(calibration.hard_iron_offset)
    )
    valid = bool(calibration.success and finite)
    radius = _raw_radius(calibration) if valid else None
    ref = reference_ellipsoid(mag) if len(mag) >= 10 else None
    for reason in (not_rotated(mag, radius, ref), *clipped_axes(mag), *dead_axes(mag)):
        if reason:
            fail(reason)
    if valid and expected_field is not None:
        reason = field_mismatch(calibration, float(expected_field))
        if reason:
            fail(reason)
    if valid:
        u = _directions(calibration, mag)
    else:
        flag(2, f"the fit failed: {calibration.message}")
        # Directions about a sphere-fit centre (§2.4 item 2) still show what is missing.
        u = _sphere_directions(mag)
        if u is None:
            return done()
    metrics["coverage_fraction"] = coverage_fraction(u)
    metrics["hemispheres"] = hemisphere_shares(u)
    if valid:
        metrics.update(motioncal_metrics(calibration, mag))
    rot_tip, normal = _rotation_advice(u)
    metrics["least_varied_direction"] = normal.tolist()

    k = metrics["planarity_index"]
    lo, hi = th["planarity_index"]
    # a tilt-aided fit takes the out-of-plane terms from the accelerometer and the
    # inclination, not from the magnitude: near-planar data are what it is made for, and
    # its predicted error (with its own parameter covariance) decides the verdict
    tilted = _free_parameters(calibration) == "tilt" and getattr(data, "acc", None) is not None
    if k < lo and not tilted:
        flag(2, f"planarity index {k:.3f} < {lo}: the data do not determine 9 parameters", rot_tip)
    elif k < hi:
        tip(f"planarity index {k:.3f} < {hi}: {rot_tip}")
    cov = metrics["coverage_fraction"]
    if cov < th["coverage_fraction"][1]:
        tip(f"direction coverage {100 * cov:.0f} %: {rot_tip}")
    for name, share in metrics["hemispheres"].items():
        if share < th["hemisphere_share"]:
            tip(
                f"{100 * share:.1f} % of the directions in the sensor's {name} hemisphere (the "
                f"{name} axis never pointed along the field): turn the device so that it "
                f"does, e.g. upside down"
            )
    if not valid:
        return done()
    for name, text in (
        ("gaps_percent", rot_tip),
        ("variance_percent", "keep away from iron and magnets while recording"),
        ("wobble_percent", "cover all directions evenly"),
        ("fit_error_percent", "keep away from iron and magnets while recording"),
    ):
        if metrics[name] > th[name]:
            tip(f"{name.replace('_percent', '')} {metrics[name]:.1f} % > {th[name]} %: {text}")
    t = data.t if isinstance(data, Recording) else None
    runs, z, rho = _event_runs(calibration, mag, ref)
    times = np.arange(len(mag), dtype=float) if t is None else np.asarray(t, dtype=float)
    events = [(float(times[a]), float(times[b - 1])) for a, b in runs]
    metrics["disturbance_events"] = [list(e) for e in events]
    pred_mag, pred_ref, pred_rows = mag, ref, None
    mask = None
    if events:
        mask = event_mask(runs, z)
        test = event_exclusion(calibration, mag, mask, rho)
        clean = mag[~mask]
        if test["excluded"] and planarity_index(clean) < lo <= k:
            test["excluded"] = False
            test["reason"] = "the samples outside the events are near-planar"
        if test["excluded"]:
            still = not_rotated(clean, radius)
            if still:
                test["excluded"], test["reason"] = False, f"outside the events {still}"
        metrics["disturbance_test"] = test
        unit = "s" if t is not None else "samples"
        spans = ", ".join(f"{a:.6g}–{b:.6g} {unit}" for a, b in events[:5])
        more = f" and {len(events) - 5} more" if len(events) > 5 else ""
        if test["excluded"]:
            reasons.append(
                f"warning: {len(events)} disturbance event(s) ({test['n_event_samples']} "
                f"samples) left out of the fit: {spans}{more} (outside them the residual is "
                f"independent noise, runs test z = {test['runs_z']:.1f} ≥ "
                f"{test['z_limit']:.2f}); the prediction uses the {len(clean)} samples outside"
            )
            tip("keep away from iron and magnets while recording, or cut the events out")
            pred_mag, pred_ref, pred_rows = clean, reference_ellipsoid(clean), ~mask
        else:
            fail(
                f"{len(events)} disturbance event(s) in the residual: {spans}{more}; "
                f"{test['reason']}"
            )
            tip("keep away from iron and magnets while recording, or cut the events out")
    if not predict:
        return done()
    if inclination is None:
        inc, source = _inclination(calibration, data, mag)
    else:
        inc, source = float(inclination), "given"
    metrics["inclination_deg"] = math.degrees(inc)
    metrics["inclination_source"] = source
    try:
        parts = predict_heading_error(
            calibration,
            pred_mag,
            inclination=inc,
            noise=noise,
            reference=pred_ref,
            tilt=tilt_rows(calibration, data, pred_rows),
        )
    except (InputError, np.linalg.LinAlgError) as exc:
        parts = {"total": math.inf, "error": str(exc)}
    frame = frame_error(calibration, data, inc, exclude=mask)
    parts["frame"] = frame["frame"]
    parts["frame_source"] = frame["source"]
    parts["total"] = math.hypot(float(parts["total"]), frame["frame"])
    metrics["predicted_heading_error_terms_deg"] = parts
    metrics["frame_determined"] = frame["determined"]
    metrics["frame"] = frame
    pred = float(parts["total"])
    metrics["predicted_heading_error_deg"] = pred
    if not math.isfinite(pred):
        flag(2, "the data do not determine the calibration (infinite predicted error)", rot_tip)
    elif pred > target:
        tip_text = rot_tip
        if frame["determined"] and frame["frame"] > target and "rotation_deg" in frame:
            tip_text = (
                f"the calibration leaves a {frame['rotation_deg']:.1f}° rotation to the "
                f"{frame['source']} frame ({frame['frame']:.2f}° of heading): fit with "
                "`auto` or `aligned`, which rotate into that frame when the data determine it"
            )
        flag(1, f"predicted heading error {pred:.2f}° > target {target:g}°", tip_text)
    else:
        reasons.append(f"predicted heading error {pred:.2f}° ≤ target {target:g}°")
    if math.isfinite(pred) and not frame["determined"]:
        flag(
            1,
            "these data do not determine the rotation from the magnetometer to the body "
            "frame (no accelerometer with static samples, no usable gyro): the prediction "
            f"assumes {FRAME_PRIOR_STD_DEG:.1f}° per axis, and the verdict cannot be good",
            "record the accelerometer (and gyro) with the magnetometer, so that the frame can "
            "be measured (and aligned by `auto` or `aligned`)",
        )
    return done(pred)


def judge(
    calibration: Calibration, data: Any, **assess_options: Any
) -> tuple[Calibration, Quality]:
    r"""Assess ``calibration`` and record the verdict in it; hard failures fail it.

    This is what ``magfit fit`` does after fitting (docs/verdict.md): the quality goes to
    ``diagnostics["quality"]`` (:meth:`Quality.to_dict`), and a hard failure (never
    rotated, field far from the site's, clipping, a dead axis, disturbance events left in
    the fit) turns a
    successful result into a failed one whose ``message`` lists the failures.

    Parameters
    ----------
    calibration : Calibration
        A fit of ``data``.
    data : array_like, shape (N, 3), or Recording
        The samples it was fitted on; a recording with the columns of the calibration's
        interference terms when it has them (they are removed before the assessment).
    **assess_options
        Keywords of :func:`assess` (``inclination``, ``target_deg``, ``expected_field``, …).

    Returns
    -------
    calibration : Calibration
        A new result with ``diagnostics["quality"]``; ``success`` false after a hard failure.
    quality : Quality
        The assessment itself.
    """
    if calibration.interference:
        if not isinstance(data, Recording):
            raise InputError(
                "the calibration has interference terms: judge it on the recording with "
                "their columns, not on bare samples"
            )
        data = remove_interference(calibration.interference, data)
    quality = assess(calibration.without_interference(), data, **assess_options)
    judged = calibration.replace()
    if quality.failures and judged.success:
        judged = judged.replace(success=False, message="; ".join(quality.failures))
    judged.diagnostics["quality"] = quality.to_dict()
    return judged, quality
