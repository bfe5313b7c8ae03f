r"""Swing / min–max calibration — the hobbyist baseline (docs/theory.md §10.1).

Model
    Per axis ``i``: offset ``o_i = (max_i + min_i)/2`` and half-range
    ``r_i = (max_i − min_i)/2`` of the raw samples. Without axis scaling
    ``W = (F/r̄)·I`` with ``r̄`` the mean of the ``r_i``; with ``scale=True``
    ``W = F·diag(1/r_i)`` (the Arduino form ``diag(r̄/r_i)`` rescaled to ``|m| ≈ F``).
    The robust variant (``percentile=p``) replaces min/max by the ``p``-th and
    ``(100 − p)``-th percentiles [proposed, §10.1].
Parameters
    ``o`` (3) and one radius, or three radii with ``scale=True``; no solver.
Minimum data
    6 samples; in practice the sensor must be swung so that every axis points along and
    against the field at least once (the six "axis extremes").
What it recovers
    Exact for a pure hard iron on data that visit every axis extreme (registry tag
    ``recovers="sphere"``). Because an ellipsoid is centrally symmetric, the midpoint
    offset is also unbiased for any soft iron *when the extremes are visited*; what soft
    iron biases is ``W`` (a diagonal or isotropic matrix cannot model cross-coupling).
    Noise biases the extremes outward (the percentile variant trades that for an inward
    bias of ``r_i``; the offset stays unbiased for symmetric coverage).
Diagnostics and warnings
    ``extreme_gap_deg`` (+x, +y, +z, −x, −y, −z): angle between each axis direction and
    the nearest sample direction ``(y − o)/r`` (per-axis normalised). A gap above
    :data:`GAP_WARN_DEG` means that extreme was evidently not visited: the offset along
    that axis is biased, ``extremes_visited`` is false and a
    :class:`~magfit.core.errors.MagfitWarning` names the axes. ``relative_residual`` (RMS of
    ``|m| − F`` over ``F``) above :data:`MISFIT_WARN` sets ``model_misfit`` and warns
    that the data show soft iron (or noise) that min–max does not model.
Frame
    ``"spd"`` (``W`` is diagonal); no rotation is recovered (§2).

Status: the method is the common practice of hobbyist libraries [confirmed as practice,
§10.1]; the coverage and misfit checks are magfit's [proposed].
"""

from __future__ import annotations

import warnings

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.errors import MagfitWarning
from magfit.core.numeric import magnitude_rms
from magfit.methods.options import Option
from magfit.methods.problem import FitProblem
from magfit.methods.registry import add_alias, register

__all__ = ["GAP_WARN_DEG", "MISFIT_WARN", "extreme_gaps", "fit_minmax"]

#: Gap (degrees) between an axis direction and the nearest sample above which that axis
#: extreme counts as not visited. Uniform coverage with N samples leaves gaps of about
#: ``sqrt(4/N)`` rad (≈ 2.4° for N = 2300, ≈ 16° for N = 50).
GAP_WARN_DEG = 20.0
#: Relative residual ``rms(|m| − F)/F`` above which min–max's model counts as misfitting.
MISFIT_WARN = 0.02

_AXIS_NAMES = ("+x", "+y", "+z", "-x", "-y", "-z")


def extreme_gaps(mag: np.ndarray, offset: np.ndarray, radii: np.ndarray) -> np.ndarray:
    r"""Angular gap between each of the six axis directions and the nearest sample.

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
        Raw samples.
    offset : ndarray, shape (3,)
        Centre, raw units.
    radii : ndarray, shape (3,)
        Per-axis half-ranges, raw units (all positive).

    Returns
    -------
    ndarray, shape (6,)
        Degrees, in the order +x, +y, +z, −x, −y, −z.
    """
    v = (mag - offset) / radii
    norm = np.sqrt(np.einsum("ij,ij->i", v, v))
    keep = norm > 0
    d = v[keep] / norm[keep, None]
    cosines = np.concatenate((d.max(axis=0), (-d).max(axis=0)))
    return np.degrees(np.arccos(np.clip(cosines, -1.0, 1.0)))


OPTIONS = (
    Option("scale", False, bool, "also equalise the axis half-ranges"),
    Option(
        "percentile",
        0.0,
        float,
        "use the p-th and (100-p)-th percentiles, not the extremes",
        low=0.0,
        high=50.0,
        high_open=True,
        unit="percent",
    ),
)


@register(
    "minmax",
    summary="swing / min-max: per-axis midpoint offset (+ axis scale), hobbyist baseline",
    options=OPTIONS,
    min_samples=6,
    full_matrix=False,
    recovers="sphere",
)
def fit_minmax(problem: FitProblem, *, scale: bool, percentile: float) -> Calibration:
    r"""Per-axis midpoint (min–max) calibration.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 6).
    scale : bool
        Also equalise the axis half-ranges (``W = F·diag(1/r_i)``); default ``False``
        (``W = (F/r̄)·I``).
    percentile : float
        0 (default) uses the true extremes; ``p`` in (0, 50) uses the ``p``-th and
        ``(100 − p)``-th percentiles (e.g. 1 → 1st/99th), which ignores outliers.

    Returns
    -------
    Calibration
        Frame ``"spd"``. ``diagnostics``: ``axis_radius`` (raw units), ``axis_low``,
        ``axis_high``, ``extreme_gap_deg``, ``extremes_visited``, ``relative_residual``,
        ``model_misfit``, ``iterations`` = 0.
    """
    mag = problem.mag
    if percentile > 0:
        low, high = np.percentile(mag, [percentile, 100.0 - percentile], axis=0)
    else:
        low, high = mag.min(axis=0), mag.max(axis=0)
    offset = 0.5 * (low + high)
    radii = 0.5 * (high - low)
    diagnostics: dict = {
        "axis_low": low.tolist(),
        "axis_high": high.tolist(),
        "axis_radius": radii.tolist(),
        "iterations": 0,
    }
    field = problem.field_strength
    if not np.all(radii > 0):
        flat = ", ".join("xyz"[i] for i in np.flatnonzero(~(radii > 0)))
        return Calibration(
            hard_iron_offset=offset,
            soft_iron_matrix=np.full((3, 3), np.nan),
            field_strength=field,
            frame="spd",
            success=False,
            message=f"axis {flat} has no spread between its low and high value",
            diagnostics=diagnostics,
        )
    matrix = np.diag(field / radii) if scale else np.eye(3) * (field / radii.mean())
    gaps = extreme_gaps(mag, offset, radii)
    missing = [name for name, gap in zip(_AXIS_NAMES, gaps, strict=True) if gap > GAP_WARN_DEG]
    rms = magnitude_rms(mag, offset, matrix, field)
    relative = rms / field
    diagnostics.update(
        extreme_gap_deg=gaps.tolist(),
        extremes_visited=not missing,
        relative_residual=relative,
        model_misfit=relative > MISFIT_WARN,
    )
    notes = []
    if missing:
        worst = float(gaps.max())
        notes.append(f"axis extremes {', '.join(missing)} not visited")
        warnings.warn(
            f"minmax: the axis extremes {', '.join(missing)} were evidently not visited "
            f"(nearest sample up to {worst:.0f} deg away, limit {GAP_WARN_DEG:.0f} deg): the "
            "offset along those axes is biased; swing the sensor so that every axis points "
            "along and against the field, or use quadric",
            MagfitWarning,
            stacklevel=3,
        )
    if relative > MISFIT_WARN:
        notes.append("model misfit (soft iron?)")
        warnings.warn(
            f"minmax: residual {100 * relative:.1f}% of the field strength: the data show soft "
            "iron or cross-axis scale errors (or heavy noise) that min-max does not model, so "
            "its soft-iron matrix is biased; use quadric",
            MagfitWarning,
            stacklevel=3,
        )
    return Calibration(
        hard_iron_offset=offset,
        soft_iron_matrix=matrix,
        field_strength=field,
        frame="spd",
        residual_rms=rms,
        message="; ".join(notes),
        diagnostics=diagnostics,
    )


add_alias(
    "swing",
    "minmax",
    {},
    "swing method: per-axis min/max midpoint offset",
)
