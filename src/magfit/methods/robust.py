r"""Robust (iteratively reweighted) quadric fit: ``robust-quadric`` [proposed].

Model
    The quadric of Method A (docs/theory.md §3.1, eq. A2, pre-conditioned §2.2) fitted
    by weighted least squares ``min Σ w_k (φ_kᵀθ + 1)²``, with weights from the first-order
    geometric residual of the current ellipsoid (raw units, the distance of the sample from
    the ellipsoid surface along its normal, cf. ``s_k`` of eq. ML2)

    .. math:: d_k = \frac{|W (y_k − o)| − F}{|W ĥ_k|}

    scaled by the robust scale ``σ̂ = 1.4826 · median |d_k|`` (re-estimated at every Huber
    step, then frozen at the first Tukey step) and passed through a weight
    function: Tukey's biweight ``w = (1 − (z/c)²)²`` for ``|z| < c`` else 0 (``c = 4.685``,
    default) or Huber's ``w = min(1, c/|z|)`` (``c = 1.345``). Tukey starts with three
    Huber iterations (a redescending loss needs a good start). The iteration stops at a
    fixed point: the weights change by less than ``tol`` (or after ``max_iter``).
    With ``constraint="ellipsoid"`` each step is the weighted Li–Griffiths fit instead
    (docs/theory.md §4.3, ``Σ w_k (D_k v)²`` under ``4J − I² = 1``), so the result is always
    an ellipsoid; the default ``"none"`` fails when the weighted quadric is not one.
Purpose
    Magnetically disturbed samples (a passing magnet, a motor current) lie off the
    ellipsoid; an unweighted algebraic fit bends towards them, the robust fit rejects them.
Diagnostics
    The robust-weight keys of :func:`magfit.methods.lsq.robust_diagnostics` (``loss``,
    ``robust_weights_min``, ``n_downweighted``, ``downweighted_fraction``,
    ``downweighted_indices``, ``downweighted_truncated``; down-weighted = final weight below
    ``weight_threshold``, default 0.1, for Tukey ``|z| > 3.9``), ``scale`` (σ̂, raw units),
    ``iterations`` (reweighting steps), ``converged``, ``condition_number``.
Minimum data
    9 inlier samples with full 3-D coverage (as ``quadric``); the breakdown point is that of
    the M-estimator (well below 50 %; tested with 5 % disturbed samples).
Cost
    The design (N×10) is built once; each reweighting step forms the weighted 10×10 Gram
    matrix (stacked QR of the weighted rows when the design is ill-conditioned).

:func:`irls` is the generic loop, reusable for other linear fits.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.linear import lstsq_rows, quadric_parts, quadric_to_ellipsoid
from magfit.methods.ligriffiths import li_griffiths_solve
from magfit.methods.lsq import normalise, robust_diagnostics, robust_weights
from magfit.methods.options import Option, max_iter
from magfit.methods.problem import FitProblem
from magfit.methods.quadric import quadric_rows
from magfit.methods.registry import register

__all__ = [
    "CONSTRAINTS",
    "ROBUST_LOSSES",
    "IrlsResult",
    "fit_robust_quadric",
    "irls",
    "weight_function",
]

ROBUST_LOSSES = {"tukey": 4.685, "huber": 1.345}


def weight_function(z: np.ndarray, loss: str = "tukey", tuning: float | None = None) -> np.ndarray:
    r"""IRLS weights for standardised residuals ``z``.

    Parameters
    ----------
    z : ndarray
        Residuals divided by the robust scale.
    loss : {"tukey", "huber"}
    tuning : float, optional
        Tuning constant ``c`` (default 4.685 for Tukey, 1.345 for Huber: 95 % Gaussian
        efficiency).

    Returns
    -------
    ndarray
        Weights in [0, 1], same shape as ``z``
        (:func:`magfit.methods.lsq.robust_weights` with the margin ``c``).
    """
    if loss not in ROBUST_LOSSES:
        raise InputError(f"`loss` must be one of {', '.join(ROBUST_LOSSES)}, got {loss!r}")
    c = ROBUST_LOSSES[loss] if tuning is None else float(tuning)
    return robust_weights(z, loss, c)


@dataclass
class IrlsResult:
    """Outcome of :func:`irls`."""

    params: Any
    weights: np.ndarray
    residuals: np.ndarray
    scale: float
    iterations: int
    converged: bool
    message: str = ""


def irls(
    fit_weighted: Callable[[np.ndarray], Any],
    residuals: Callable[[Any], np.ndarray | None],
    n: int,
    *,
    loss: str = "tukey",
    tuning: float | None = None,
    max_iter: int = 50,
    tol: float = 1e-9,
    scale_floor: float = 0.0,
    huber_start: int = 3,
    freeze_scale: bool = True,
) -> IrlsResult:
    r"""Iteratively reweighted least squares to a fixed point of the weights.

    Parameters
    ----------
    fit_weighted : callable
        ``fit_weighted(w)`` with ``w`` shape (n,) returns the parameters of the weighted fit.
    residuals : callable
        ``residuals(params)`` returns the residuals, shape (n,), or ``None`` if the
        parameters are invalid.
    n : int
        Number of samples.
    loss, tuning
        Weight function, see :func:`weight_function`.
    max_iter : int
        Maximum reweighting steps.
    tol : float
        Fixed point reached when ``max |Δw| < tol``.
    scale_floor : float
        Lower bound of the robust scale (avoids dividing by zero on noise-free data).
    huber_start : int
        Huber iterations before a Tukey loss takes over.
    freeze_scale : bool
        With a Tukey loss, keep the scale of the first Tukey step fixed afterwards (a
        redescending M-estimate with fixed scale reaches its fixed point in far fewer
        steps); Huber steps always re-estimate it.

    Returns
    -------
    IrlsResult
    """
    weight_function(np.zeros(1), loss, tuning)  # validates loss
    w = np.ones(n)
    params = fit_weighted(w)
    res = residuals(params)
    if res is None:
        return IrlsResult(params, w, np.full(n, np.nan), math.nan, 0, False, "invalid start")
    scale = math.nan
    for it in range(1, max_iter + 1):
        stage = "huber" if (loss == "tukey" and it <= huber_start) else loss
        frozen = freeze_scale and loss == "tukey" and it > huber_start + 1
        if not frozen:
            scale = max(float(1.4826 * np.median(np.abs(res))), scale_floor)
        if scale > 0:
            z = res / scale
        else:  # more than half the residuals are exactly zero: keep only those
            z = np.where(res == 0, 0.0, np.inf)
        w_new = weight_function(z, stage, None if stage != loss else tuning)
        change = float(np.max(np.abs(w_new - w)))
        w = w_new
        params = fit_weighted(w)
        res = residuals(params)
        if res is None:
            return IrlsResult(params, w, np.full(n, np.nan), scale, it, False, "invalid fit")
        if stage == loss and change < tol:
            return IrlsResult(params, w, res, scale, it, True)
    return IrlsResult(params, w, res, scale, max_iter, False, "no fixed point reached")


def _weighted_quadric(
    u: np.ndarray, phi: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray, str, float]:
    """Weighted quadric fit on pre-conditioned samples → offset, W (unit sphere), message.

    ``phi`` is the augmented design ``quadric_rows(u)``. The weighted normal equations are
    solved when the design is well conditioned (condition number < 1e5, as in
    :func:`magfit.core.linear.gram_lstsq`), otherwise stacked QR of the weighted rows.
    """
    gram = phi.T @ (phi * w[:, None])
    ata = gram[:9, :9]
    eig = np.linalg.eigvalsh(ata)
    cond = float(np.sqrt(eig[-1] / eig[0])) if eig[0] > 0 else math.inf
    if cond < 1e5:
        theta = np.linalg.solve(ata, gram[:9, 9])
    else:
        aug = np.c_[u, np.sqrt(w)]

        def build(chunk: np.ndarray) -> np.ndarray:
            return quadric_rows(chunk[:, :3]) * chunk[:, 3:4]

        theta, _, cond = lstsq_rows(aug, build, 9)
    offset, matrix, _, message = quadric_to_ellipsoid(*quadric_parts(theta), 1.0)
    return offset, matrix, message, cond


def _distances(u: np.ndarray, offset: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    m = (u - offset) @ matrix
    norm = np.linalg.norm(m, axis=1)
    hat = m / np.where(norm > 0, norm, 1.0)[:, None]
    return (norm - 1.0) / np.linalg.norm(hat @ matrix, axis=1)


#: Values of the ``constraint`` option: each reweighting step solves the unconstrained
#: quadric (``"none"``) or the Li–Griffiths ellipsoid of the same weights (``"ellipsoid"``).
CONSTRAINTS = ("none", "ellipsoid")

OPTIONS = (
    Option("loss", "tukey", str, "weight function", choices=("tukey", "huber")),
    Option(
        "constraint",
        "none",
        str,
        "none: the weighted quadric (fails on a hyperboloid); ellipsoid: the weighted "
        "Li-Griffiths fit, never a hyperboloid",
        choices=CONSTRAINTS,
    ),
    Option(
        "tuning",
        0.0,
        float,
        "tuning constant c; 0 = the loss's default (4.685 / 1.345)",
        low=0.0,
        unit="robust scales",
    ),
    max_iter(100),
    Option(
        "tol",
        1e-8,
        float,
        "fixed point when the weights change by less than this",
        low=0,
        low_open=True,
        unit="weight",
    ),
    Option(
        "weight_threshold",
        0.1,
        float,
        "final weight below which a sample is reported",
        low=0,
        low_open=True,
        high=1.0,
        unit="weight",
    ),
)


@register(
    "robust-quadric",
    summary="quadric fit with IRLS (Tukey/Huber) weights: ignores magnetically disturbed samples",
    options=OPTIONS,
    min_samples=9,
)
def fit_robust_quadric(
    problem: FitProblem,
    *,
    loss: str,
    constraint: str,
    tuning: float,
    max_iter: int,
    tol: float,
    weight_threshold: float,
) -> Calibration:
    r"""Iteratively reweighted quadric fit.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 9).
    loss : {"tukey", "huber"}
        Weight function (default Tukey's biweight).
    constraint : {"none", "ellipsoid"}
        ``"none"`` (default): each step is the weighted quadric, and the fit fails when it
        is not an ellipsoid. ``"ellipsoid"``: each step is the weighted Li–Griffiths fit
        (:func:`magfit.methods.ligriffiths.li_griffiths_solve`, ``k = 4`` with its
        search), which is always an ellipsoid — what ``auto`` uses when the unconstrained
        robust fit is not one.
    tuning : float
        Tuning constant ``c``; 0 = default of the loss (4.685 / 1.345).
    max_iter : int
        Maximum reweighting steps.
    tol : float
        Fixed point when the weights change by less than this.
    weight_threshold : float
        Samples whose final weight is below this are reported as down-weighted.

    Returns
    -------
    Calibration
        Frame ``"spd"``; diagnostics as in the module docstring. ``residual_rms`` is taken
        over the samples that were not down-weighted.
    """
    if loss not in ROBUST_LOSSES:
        raise InputError(f"option 'loss' must be one of {', '.join(ROBUST_LOSSES)}, got {loss!r}")
    if not (math.isfinite(tuning) and tuning >= 0):
        raise InputError(f"option 'tuning' must be >= 0 (0 = default), got {tuning!r}")
    if max_iter < 1:
        raise InputError(f"option 'max_iter' must be positive, got {max_iter!r}")
    if not (math.isfinite(tol) and tol > 0):
        raise InputError(f"option 'tol' must be positive, got {tol!r}")
    if not (0 < weight_threshold <= 1):
        raise InputError(f"option 'weight_threshold' must be in (0, 1], got {weight_threshold!r}")
    if constraint not in CONSTRAINTS:
        raise InputError(
            f"option 'constraint' must be one of {', '.join(CONSTRAINTS)}, got {constraint!r}"
        )
    norm = normalise(problem, references=False)
    u = norm.u
    cache: dict = {}
    phi = quadric_rows(u) if constraint == "none" else None

    def fit_w(w: np.ndarray):
        if constraint == "ellipsoid":
            offset, matrix, message, info = li_griffiths_solve(u, weights=w)
            res = (offset, matrix, message, info["condition_number"])
        else:
            res = _weighted_quadric(u, phi, w)
        cache["cond"] = res[3]
        return res

    def resid(params) -> np.ndarray | None:
        offset, matrix, message, _ = params
        return None if message else _distances(u, offset, matrix)

    out = irls(
        fit_w,
        resid,
        len(u),
        loss=loss,
        tuning=tuning or None,
        max_iter=max_iter,
        tol=tol,
        scale_floor=1e-9,
    )
    offset_u, w_u, message, _ = out.params
    diagnostics = {
        "iterations": out.iterations,
        "converged": out.converged,
        "scale": out.scale * norm.scale,
        "loss": loss,
        "constraint": constraint,
        **robust_diagnostics(out.weights, weight_threshold),
        "condition_number": cache.get("cond", math.nan),
    }
    if message or not np.all(np.isfinite(w_u)):
        message = f"robust-quadric: {message or out.message}"
        return norm.calibration(
            offset_u, None, success=False, message=message, diagnostics=diagnostics
        )
    inliers = out.weights >= weight_threshold
    res = np.linalg.norm((u[inliers] - offset_u) @ w_u, axis=1) - 1.0
    return norm.calibration(
        offset_u,
        w_u,
        residual_rms=float(np.sqrt(np.mean(res * res))) * norm.field,
        success=out.converged,
        message="" if out.converged else f"robust-quadric: {out.message}",
        diagnostics=diagnostics,
    )
