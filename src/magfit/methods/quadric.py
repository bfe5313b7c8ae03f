r"""Algebraic quadric fit — the paper's Method A (docs/theory.md §3.1).

Model
    General quadric ``a x² + b y² + c z² + d xy + e xz + f yz + g x + h y + k z + j = 0``
    with Rosin's normalisation ``j = 1`` (9 unknowns), solved by linear least squares
    (eq. A2) with QR; then the paper's eigendecomposition (eqs. 9–12, §3.1.3) gives the
    offset and the SPD correction ``W = P G Pᵀ`` [confirmed].
Validity
    The fitted quadric is a real ellipsoid exactly when all three ``λᵢ/q > 0`` (§3.1.4;
    ``λᵢ < 0`` and ``q < 0`` together is the normal case on raw data). A hyperboloid or an
    imaginary ellipsoid gives ``success=False`` with a message, never a matrix.
Pre-conditioning
    ``quadric`` centres and scales the samples first (§2.2, [proposed]); this removes the
    failure of ``j = 1`` when the origin lies near the ellipsoid surface. The alias ``A``
    is the paper's exact procedure on raw data (``precondition=False``).
Minimum data
    9 samples, not on one plane (planar data leave the out-of-plane parameters
    undetermined; near-planar data make them arbitrary — §3.1.4).
Frame
    ``"spd"``: the rotation part of the distortion is not recovered (§2).
"""

from __future__ import annotations

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.linear import QuadricDesign, gram_lstsq, quadric_parts, quadric_to_ellipsoid
from magfit.methods.options import Option
from magfit.methods.problem import FitProblem
from magfit.methods.registry import add_alias, register

__all__ = ["AUGMENTED", "fit_quadric", "quadric_columns", "quadric_rows"]

#: The augmented design ``[φ | −1]`` of eq. (A2): the quadric design with the constant
#: column scaled by −1 (with ``j = 1`` it is the right-hand side).
AUGMENTED = QuadricDesign(scale=(1.0,) * 9 + (-1.0,))


def quadric_rows(u: np.ndarray) -> np.ndarray:
    """Augmented design block ``[x², y², z², xy, xz, yz, x, y, z | −1]``; shape (n, 10)."""
    return AUGMENTED.rows(u)


def quadric_columns(ut: np.ndarray, out: np.ndarray) -> None:
    """Column-major :func:`quadric_rows`: fills ``out`` (10, n) from ``ut`` (3, n)."""
    AUGMENTED.rows_t(ut, out)


OPTIONS = (
    Option(
        "precondition",
        True,
        bool,
        "centre and scale before solving; false is the paper's raw-data form (alias A)",
    ),
)


@register(
    "quadric",
    summary="paper Method A: algebraic quadric LS + eigendecomposition (pre-conditioned)",
    options=OPTIONS,
    min_samples=9,
    paper="A",
)
def fit_quadric(problem: FitProblem, *, precondition: bool) -> Calibration:
    r"""Closed-form quadric (ellipsoid) fit.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 9).
    precondition : bool
        Centre and scale before solving (default ``True``); ``False`` is the paper's
        raw-data form (alias ``A``).

    Returns
    -------
    Calibration
        Frame ``"spd"``. ``diagnostics``: ``condition_number`` of the design matrix,
        ``lambda_over_q`` (the validity ratios), ``iterations`` = 0.
    """
    mu, scale = problem.precondition() if precondition else (np.zeros(3), 1.0)
    theta, cond = gram_lstsq(
        problem.mag,
        mu,
        scale,
        quadric_columns,
        9,
        quadric_rows,
        problem.centred_t() if precondition else None,
    )
    offset_u, w_u, ratios, message = quadric_to_ellipsoid(*quadric_parts(theta), 1.0)
    diagnostics = {
        "condition_number": cond,
        "lambda_over_q": ratios.tolist(),
        "iterations": 0,
    }
    return Calibration(
        hard_iron_offset=mu + scale * offset_u,
        soft_iron_matrix=w_u * (problem.field_strength / scale),
        field_strength=problem.field_strength,
        frame="spd",
        success=not message,
        message=message,
        diagnostics=diagnostics,
    )


add_alias(
    "A",
    "quadric",
    {"precondition": False},
    "paper Method A exactly: raw data, constant term 1, eigendecomposition (eqs. 9-12)",
)
