r"""``aligned``: a magnitude fit rotated into the accelerometer/gyro frame (§4.6, §5.4).

Model
    ``m = R W (y − o)`` with ``(o, W)`` from a base method (default ``quadric``, frame
    ``"spd"``) and ``R`` from the dot-product invariance (DP, ``ALGORITHMS.md`` §4.6.1) on
    static samples or from the gyro form (§4.6.2); see :mod:`magfit.attitude.align`.
Parameters
    The base method's 9 (``o``, ``WᵀW``) plus the 3 of ``R``; ``κ = sin I`` is a by-product.
Minimum data
    Those of the base method; for the rotation ≥ ``min_static`` static samples with
    attitudes about two axes (DP) or a gyro stream with time stamps.
Policy [proposed]
    ``R`` is applied (frame ``"aligned"``) only when the data determine it well; otherwise
    the base frame is kept and ``message`` says why. Without accelerometer or gyro data the
    result is the base fit with that note (so the method runs on magnetometer-only data).
"""

from __future__ import annotations

from magfit.attitude.align import (
    MAX_INCLINATION_DIFF_DEG,
    MAX_RESIDUAL_DEG,
    MAX_ROTATION_STD_DEG,
    MIN_DIVERSITY,
    MIN_STATIC,
    align_calibration,
)
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.methods.registry import FitProblem, _check_options, register, resolve

__all__ = ["fit_aligned"]


def run_base(problem: FitProblem, base: str) -> Calibration:
    """Run registered method ``base`` with its default options on ``problem``."""
    if base in ("aligned", "auto"):
        raise InputError(f"option 'base' cannot be {base!r}; use a fitting method")
    spec, preset = resolve(base)
    for name in spec.needs:
        if getattr(problem, name) is None:
            raise InputError(f"base method {spec.key!r} needs `{name}` data")
    cal = spec.func(problem, **_check_options(spec, preset))
    cal.diagnostics["base_method"] = base
    return cal


@register(
    "aligned",
    summary="base fit (quadric) rotated into the accelerometer/gyro frame when well determined",
    defaults={
        "base": "quadric",
        "source": "auto",
        "min_static": MIN_STATIC,
        "min_diversity": MIN_DIVERSITY,
        "max_rotation_std_deg": MAX_ROTATION_STD_DEG,
        "max_residual_deg": MAX_RESIDUAL_DEG,
        "max_inclination_diff_deg": MAX_INCLINATION_DIFF_DEG,
        "lag_s": 0.5,
    },
    min_samples=9,
)
def fit_aligned(
    problem: FitProblem,
    base: str = "quadric",
    source: str = "auto",
    min_static: int = MIN_STATIC,
    min_diversity: float = MIN_DIVERSITY,
    max_rotation_std_deg: float = MAX_ROTATION_STD_DEG,
    max_residual_deg: float = MAX_RESIDUAL_DEG,
    max_inclination_diff_deg: float = MAX_INCLINATION_DIFF_DEG,
    lag_s: float = 0.5,
) -> Calibration:
    r"""Base fit, then :func:`magfit.attitude.align.align_calibration`.

    Parameters
    ----------
    problem : FitProblem
        Samples; ``acc``/``gyr``/``t``/``inclination`` are used when present.
    base : str
        Registry key of the magnitude fit (default ``"quadric"``).
    source : {"auto", "acc", "gyro"}
        Where the rotation comes from.
    min_static, min_diversity, max_rotation_std_deg, max_residual_deg,
    max_inclination_diff_deg, lag_s
        Gates and the gyro lag, see :mod:`magfit.attitude.align`.

    Returns
    -------
    Calibration
        Frame ``"aligned"`` when the rotation was applied, else the base frame with the
        reason in ``message``; ``diagnostics["alignment"]`` holds R (rotation vector,
        degrees), κ, the inclination and their standard deviations.
    """
    if source not in ("auto", "acc", "gyro"):
        raise InputError(f"option 'source' must be 'auto', 'acc' or 'gyro', got {source!r}")
    cal = run_base(problem, base)
    if not cal.success:
        return cal
    if source == "auto" and problem.acc is None and (problem.gyr is None or problem.t is None):
        return align_calibration(cal, problem.mag)
    return align_calibration(
        cal,
        problem.mag,
        acc=problem.acc,
        gyr=problem.gyr,
        t=problem.t,
        inclination=problem.inclination,
        source=source,
        min_static=min_static,
        min_diversity=min_diversity,
        max_rotation_std_deg=max_rotation_std_deg,
        max_residual_deg=max_residual_deg,
        max_inclination_diff_deg=max_inclination_diff_deg,
        lag_s=lag_s,
    )
