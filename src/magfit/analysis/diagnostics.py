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

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from magfit.analysis.uncertainty import predicted_heading_error
from magfit.core.calibration import Calibration, _jsonable
from magfit.core.errors import InputError
from magfit.core.grid import COVERAGE_GRID, REGION_GRID, EqualAreaGrid
from magfit.core.linear import precondition, quadric_design, sphere_lstsq
from magfit.core.numeric import PLANAR_EXACT, centre_and_scatter
from magfit.core.numeric import planarity_index as _planarity
from magfit.core.recording import Recording, as_mag_array

__all__ = [
    "VERDICTS",
    "Quality",
    "assess",
    "condition_number",
    "coverage_fraction",
    "hemisphere_shares",
    "motioncal_metrics",
    "planarity_index",
    "predicted_error",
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
) -> float:
    r"""Predicted heading error (deg), :func:`~magfit.analysis.uncertainty.predicted_heading_error`,
    evaluated on samples rescaled to unit RMS radius.

    Heading is invariant to the scale of the raw data; the rescaling keeps offsets (raw
    units) and matrix entries (inverse raw units) of comparable size, so that the
    information matrix is not judged singular merely because the data are in mG or LSB.
    """

    _, s = precondition(mag)
    if not s > 0:
        return math.inf
    scaled = calibration._replace(
        hard_iron_offset=calibration.hard_iron_offset / s,
        soft_iron_matrix=calibration.soft_iron_matrix * s,
    )
    return predicted_heading_error(
        scaled,
        mag / s,
        noise=None if noise is None else noise / s,
        inclination=inclination,
        attitudes=attitudes,
    )


@dataclass
class Quality:
    r"""Verdict and numbers of :func:`assess`.

    Attributes
    ----------
    verdict : {"good", "poor", "insufficient"}
    advice : list of str
        Concrete actions (empty when nothing is to be done).
    reasons : list of str
        Which numbers set the verdict.
    metrics : dict
        The numbers (see the module docstring).
    """

    verdict: str
    advice: list = field(default_factory=list)
    reasons: list = field(default_factory=list)
    metrics: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain-JSON form (for ``diagnostics["quality"]``)."""

        return {
            "verdict": self.verdict,
            "advice": list(self.advice),
            "reasons": list(self.reasons),
            **_jsonable(self.metrics),
        }


#: Thresholds of :func:`assess`: (insufficient below, poor below) or (poor above).
THRESHOLDS = {
    "planarity_index": (0.1, 0.3),
    "coverage_fraction": (0.25, 0.5),
    "min_samples": 30,
    "gaps_percent": 15.0,
    "variance_percent": 4.5,
    "wobble_percent": 4.0,
    "fit_error_percent": 5.0,
    "predicted_heading_error_deg": 1.0,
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


def assess(
    calibration: Calibration,
    data: Any,
    *,
    inclination: float | None = None,
    noise: float | None = None,
    predict: bool = True,
) -> Quality:
    r"""Judge whether ``data`` determine ``calibration`` and how well it will do.

    Parameters
    ----------
    calibration : Calibration
        A fit of ``data``.
    data : array_like, shape (N, 3), or Recording
        The raw samples it was fitted on.
    inclination : float, optional
        Magnetic inclination, radians (for the predicted heading error; default 53.7°).
    noise : float, optional
        Raw per-axis noise σ; estimated from the residuals when omitted.
    predict : bool
        Compute the predicted heading error (the most expensive number; default ``True``).

    Returns
    -------
    Quality

    Raises
    ------
    InputError
        Bad shapes or non-finite samples.

    Examples
    --------
    >>> import numpy as np, magfit
    >>> from magfit.analysis.diagnostics import assess
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(2000, 3)); u /= np.linalg.norm(u, axis=1, keepdims=True)
    >>> raw = u * 50.0 + [10.0, -5.0, 3.0] + rng.normal(scale=0.2, size=u.shape)
    >>> assess(magfit.fit(raw, "quadric", field_strength=50.0), raw).verdict
    'good'
    """
    if not isinstance(calibration, Calibration):
        raise InputError(f"`calibration` must be a Calibration, got {type(calibration).__name__}")
    mag = as_mag_array(data.mag if isinstance(data, Recording) else data, "data")
    th = THRESHOLDS
    metrics: dict = {"n_samples": len(mag), "planarity_index": planarity_index(mag)}
    reasons: list = []
    advice: list = []
    worst = 0  # 0 good, 1 poor, 2 insufficient

    def flag(level: int, reason: str, tip: str | None = None) -> None:
        nonlocal worst
        worst = max(worst, level)
        reasons.append(reason)
        if tip and tip not in advice:
            advice.append(tip)

    metrics["condition_number"] = condition_number(mag)
    if len(mag) < th["min_samples"]:
        flag(2, f"only {len(mag)} samples", f"record at least {th['min_samples']} samples")
    finite = np.all(np.isfinite(calibration.soft_iron_matrix)) and np.all(
        np.isfinite(calibration.hard_iron_offset)
    )
    valid = bool(calibration.success and finite)
    if valid:
        u = _directions(calibration, mag)
    else:
        flag(2, f"the fit failed: {calibration.message}")
        # Directions about a sphere-fit centre (§2.4 item 2) still show what is missing.
        u = _sphere_directions(mag)
        if u is None:
            return Quality(VERDICTS[worst], advice, reasons, metrics)
    metrics["coverage_fraction"] = coverage_fraction(u)
    metrics["hemispheres"] = hemisphere_shares(u)
    if valid:
        metrics.update(motioncal_metrics(calibration, mag))
    rot_tip, normal = _rotation_advice(u)
    metrics["least_varied_direction"] = normal.tolist()

    k = metrics["planarity_index"]
    lo, hi = th["planarity_index"]
    if k < hi:
        flag(2 if k < lo else 1, f"planarity index {k:.3f} < {lo if k < lo else hi}", rot_tip)
    cov = metrics["coverage_fraction"]
    lo, hi = th["coverage_fraction"]
    if cov < hi:
        flag(
            2 if cov < lo else 1,
            f"direction coverage {100 * cov:.0f} % < {100 * (lo if cov < lo else hi):.0f} %",
            rot_tip,
        )
    for name, share in metrics["hemispheres"].items():
        if share < th["hemisphere_share"]:
            flag(
                1,
                f"{100 * share:.1f} % of the directions in the {name} hemisphere",
                f"too few samples with the field in the sensor's {name} hemisphere (the "
                f"{name} axis never pointed along the field): turn the device so that it "
                f"does, e.g. upside down",
            )
    if not valid:
        return Quality(VERDICTS[worst], advice, reasons, metrics)
    for name, tip in (
        ("gaps_percent", rot_tip),
        ("variance_percent", "keep away from iron and magnets while recording"),
        ("wobble_percent", "cover all directions evenly"),
        ("fit_error_percent", "keep away from iron and magnets while recording"),
    ):
        if metrics[name] > th[name]:
            flag(1, f"{name.replace('_percent', '')} {metrics[name]:.1f} % > {th[name]} %", tip)
    if predict:
        pred = {}
        for att in ("level", "random"):
            try:
                pred[att] = predicted_error(calibration, mag, noise, inclination, att)
            except (InputError, np.linalg.LinAlgError):
                pred[att] = math.inf
        metrics["predicted_heading_error_deg"] = pred
        err = max(pred.values())
        if not err <= th["predicted_heading_error_deg"]:
            flag(
                1,
                f"predicted heading error {err:.2f} deg > {th['predicted_heading_error_deg']} deg",
                rot_tip,
            )
    return Quality(VERDICTS[worst], advice, reasons, metrics)
