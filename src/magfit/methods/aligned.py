r"""``aligned``: a magnitude fit rotated into the accelerometer/gyro frame (§4.6, §5.4).

Model
    ``m = R W (y − o)`` with ``(o, W)`` from a base method (default ``quadric``, frame
    ``"spd"``) and ``R`` from the dot-product invariance (DP, docs/theory.md §4.6.1) on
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
from magfit.methods.options import Option
from magfit.methods.problem import FitProblem
from magfit.methods.registry import call, check_options, register, resolve

__all__ = ["fit_aligned"]


def _check_base(base: str) -> str | None:
    """Error text when ``base`` is not a registered fitting method, else ``None``."""
    if base in ("aligned", "auto"):
        return f"cannot be {base!r}; use a fitting method"
    try:
        resolve(base)
    except InputError as exc:
        return str(exc)
    return None


def run_base(problem: FitProblem, base: str) -> Calibration:
    """Run registered method ``base`` with its default options on ``problem``."""
    spec, preset = resolve(base)
    for name in spec.needs:
        if getattr(problem, name) is None:
            raise InputError(f"base method {spec.key!r} needs `{name}` data")
    cal = call(spec, problem, check_options(spec, preset))
    cal.diagnostics["base_method"] = base
    return cal


OPTIONS = (
    Option("base", "quadric", str, "registry key of the magnitude fit", check=_check_base),
    Option("source", "auto", str, "where the rotation comes from", choices=("auto", "acc", "gyro")),
    Option("min_static", MIN_STATIC, int, "fewest quasi-static samples", low=1, unit="samples"),
    Option(
        "min_diversity", MIN_DIVERSITY, float, "smallest spread of the down directions", low=0.0
    ),
    Option(
        "max_rotation_std_deg",
        MAX_ROTATION_STD_DEG,
        float,
        "largest standard deviation of the rotation",
        low=0,
        low_open=True,
        unit="deg",
    ),
    Option(
        "max_residual_deg",
        MAX_RESIDUAL_DEG,
        float,
        "largest RMS residual of the fit",
        low=0,
        low_open=True,
        unit="deg",
    ),
    Option(
        "max_inclination_diff_deg",
        MAX_INCLINATION_DIFF_DEG,
        float,
        "largest inclination change against the pre-rotation estimate",
        low=0,
        low_open=True,
        unit="deg",
    ),
    Option("lag_s", 0.5, float, "largest gyro–magnetometer lag searched", low=0.0, unit="s"),
    Option(
        "gyro_bias",
        False,
        bool,
        "estimate the gyro bias and time offset before the gyro form (hand-held data)",
    ),
)


@register(
    "aligned",
    summary="base fit (quadric) rotated into the accelerometer/gyro frame when well determined",
    options=OPTIONS,
    min_samples=9,
)
def fit_aligned(
    problem: FitProblem,
    *,
    base: str,
    source: str,
    min_static: int,
    min_diversity: float,
    max_rotation_std_deg: float,
    max_residual_deg: float,
    max_inclination_diff_deg: float,
    lag_s: float,
    gyro_bias: bool,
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
    gyro_bias : bool
        Estimate the gyro bias and the gyro-to-magnetometer time offset jointly before
        the gyro form (:func:`magfit.attitude.align.estimate_gyro_bias_and_offset`);
        default ``False``. The estimate is in ``diagnostics["alignment"]``.

    Returns
    -------
    Calibration
        Frame ``"aligned"`` when the rotation was applied, else the base frame with the
        reason in ``message``; ``diagnostics["alignment"]`` holds R (rotation vector,
        degrees), κ, the inclination and their standard deviations.
    """
    cal = run_base(problem, base)
    if not cal.success:
        return cal
    if source == "auto" and problem.acc is None and (problem.gyr is None or problem.t is None):
        return align_calibration(cal, problem.mag)
    return problem.align_calibration(
        cal,
        source,
        min_static=min_static,
        min_diversity=min_diversity,
        max_rotation_std_deg=max_rotation_std_deg,
        max_residual_deg=max_residual_deg,
        max_inclination_diff_deg=max_inclination_diff_deg,
        lag_s=lag_s,
        gyro_bias=gyro_bias,
    )
