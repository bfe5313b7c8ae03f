r"""Sphere fit: hard iron only (NXP/Freescale "4-element"), docs/theory.md §4.1.

Model
    ``W = (F/B)·I``: unknown offset ``o`` (3) and radius ``B`` (1).
Equation (S1)
    ``|y_k|² = 2 oᵀy_k + (B² − |o|²)``, linear in ``β = [2o, B² − |o|²]``; solved by QR
    on pre-conditioned samples ``u = (y − μ)/s`` (§2.2), then mapped back.
Minimum data
    4 samples not on one plane.
Limits
    Biased when soft iron is present (anisotropic ellipsoid): use ``quadric``. Needs far
    less coverage than a 9-parameter fit, which makes it the fallback for poor coverage.
"""

from __future__ import annotations

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.linear import sphere_lstsq
from magfit.core.numeric import calibrated_norms
from magfit.methods.options import Option
from magfit.methods.problem import FitProblem
from magfit.methods.registry import register

__all__ = ["fit_sphere"]


OPTIONS = (Option("precondition", True, bool, "centre and scale the samples before solving"),)


@register(
    "sphere",
    summary="hard iron only: offset and one radius (NXP 4-element)",
    options=OPTIONS,
    min_samples=4,
    full_matrix=False,
    recovers="sphere",
)
def fit_sphere(problem: FitProblem, *, precondition: bool) -> Calibration:
    r"""Closed-form sphere fit.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 4).
    precondition : bool
        Centre and scale before solving (default ``True``).

    Returns
    -------
    Calibration
        Frame ``"spd"``; ``diagnostics`` has ``radius`` (raw units), ``condition_number``
        and NXP's ``fit_error_percent``.
    """
    mag = problem.mag
    mu, scale = problem.precondition() if precondition else (np.zeros(3), 1.0)
    centre, radius_sq, cond = sphere_lstsq(
        mag, mu, scale, problem.centred_t() if precondition else None
    )
    diagnostics = {"condition_number": cond, "iterations": 0}
    if not radius_sq > 0:
        return Calibration(
            hard_iron_offset=mu + scale * centre,
            soft_iron_matrix=np.full((3, 3), np.nan),
            field_strength=problem.field_strength,
            success=False,
            message="sphere fit gave a non-positive squared radius",
            diagnostics=diagnostics,
        )
    radius = float(np.sqrt(radius_sq))
    diagnostics["radius"] = radius * scale
    # NXP's fit error: 100·sqrt(E/N)/(2B²) with E the residual of |u|² = 2oᵀu + (B² − |o|²)
    dist = calibrated_norms(mag, mu + scale * centre, np.eye(3) / scale)
    e = np.sum((dist * dist - radius_sq) ** 2)
    diagnostics["fit_error_percent"] = float(100.0 * np.sqrt(e / len(mag)) / (2.0 * radius_sq))
    return Calibration(
        hard_iron_offset=mu + scale * centre,
        soft_iron_matrix=np.eye(3) * (problem.field_strength / (radius * scale)),
        field_strength=problem.field_strength,
        frame="spd",
        diagnostics=diagnostics,
    )
