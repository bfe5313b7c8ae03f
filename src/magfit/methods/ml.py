r"""Maximum-likelihood ellipsoid fit (Sampson / ML2 form), docs/theory.md §4.4 and §6.2.

Model
    ``y_k = T h_k + o + ε_k``, ``|h_k| = F``, ``ε_k ~ N(0, σ² I)`` (eq. 0.1). The unknown
    directions are eliminated to first order (Sampson reduction, eq. ML2):

    .. math:: \min_{W = Wᵀ,\,o} \sum_k ρ(r_k²),\quad r_k = \frac{|W (y_k − o)| − F}
              {σ\,|W ĥ_k|},\quad ĥ_k = \frac{W (y_k − o)}{|W (y_k − o)|}

    with ρ the identity (``loss="linear"``: Gaussian ML) or a robust loss of
    :func:`scipy.optimize.least_squares` (``"huber"``, ``"soft_l1"``, ``"cauchy"``) whose
    ``f_scale`` is in units of σ. [proposed; the ML2 estimator is close to the Cramér–Rao
    bound of eq. F2: 150 Monte Carlo runs (N = 2300, σ = 2 mG, level test) gave a
    calibration-induced heading RMSE 5.7 % above it; 30 runs are checked in
    ``tests/methods/test_ml.py``.]
Parameters
    9: offset ``o`` (3) and symmetric ``W`` (6); ``F`` = ``field_strength`` fixed.
Solver
    ``scipy.optimize.least_squares`` (Levenberg–Marquardt for ``loss="linear"``,
    trust-region reflective for robust losses) with the analytic Jacobian
    of ``r_k`` (derivative of the weight ``|W ĥ_k|`` included), on pre-conditioned samples
    (§2.2), initialised from ``quadric`` (falling back to ``li-griffiths``).
Noise
    ``noise`` = σ in raw units; 0 (default) estimates it from the residuals (robust MAD
    scale for robust losses, re-estimated once after a first fit).
Diagnostics
    ``covariance`` (9×9, order :data:`magfit.analysis.uncertainty.PARAM_NAMES`, from F2 at the
    solution with σ), ``offset_std`` (3), ``matrix_std`` (3×3), ``noise_sigma``,
    ``predicted_heading_error_deg`` (``{"level", "random"}``, calibration-induced heading
    RMSE ``sqrt(mean gᵀF⁻¹g)`` over 36 level headings and 500 uniform random attitudes, see
    :func:`magfit.analysis.uncertainty.predicted_heading_error`) with ``inclination_deg`` used
    (the problem's inclination if known, else 53.70°), ``initial_guess``, ``passes`` (2
    when a robust loss re-estimates σ), and the solver and robust-weight keys of
    :meth:`magfit.methods.lsq.LsqResult.diagnostics` over all passes (``cost`` in units of
    σ², the down-weighted samples those with weight ``ρ′(r_k²/f_scale²)`` below 0.1:
    ``|r_k| > 3 f_scale`` for Cauchy, ``> 10 f_scale`` for Huber, ``> 9.95 f_scale`` for
    soft-L1). The covariance of a robust fit is computed on the other samples.
Minimum data
    9 samples with full 3-D coverage (the covariance is infinite on planar data).
Frame
    ``"spd"``. ML1 (exact ML over the nuisance directions) is not implemented.
"""

from __future__ import annotations

import math

import numpy as np

from magfit.analysis import uncertainty
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.numeric import UPPER_PAIRS, symmetric_basis, symmetric_values
from magfit.methods.lsq import (
    DOWNWEIGHT_WEIGHT,
    LOSSES,
    SOLVER_ERROR,
    LsqResult,
    normalise,
    solve,
)
from magfit.methods.options import Option, max_nfev, noise, tol
from magfit.methods.problem import FitProblem
from magfit.methods.registry import register, run

__all__ = ["LOSSES", "fit_ml", "ml_jacobian", "ml_residuals"]

#: ``W = Σ_l θ[3 + l] B_l`` with the entries in ``UPPER_PAIRS`` order (``W_xx, W_xy, …``).
_BASIS = symmetric_basis(UPPER_PAIRS)


def _unpack(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    o = theta[:3]
    w = np.einsum("i,ijk->jk", theta[3:], _BASIS)
    return o, w


def _pack(o: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.r_[o, symmetric_values(w, UPPER_PAIRS)]


#: Samples per block of the residual and normal-equation sums: the work arrays are a few
#: (CHUNK, 9) blocks whatever N is.
CHUNK = 32768


def _norm(x: np.ndarray) -> np.ndarray:
    """Row norms of (M, 3)."""
    return np.sqrt(np.einsum("ka,ka->k", x, x))


def ml_residuals(theta: np.ndarray, u: np.ndarray, field: float, sigma: float) -> np.ndarray:
    r"""Normalised ML2 residuals ``r_k`` (dimensionless), shape (N,).

    Parameters
    ----------
    theta : ndarray, shape (9,)
        ``[o (3), W_xx, W_xy, W_xz, W_yy, W_yz, W_zz]``.
    u : ndarray, shape (N, 3)
        Samples.
    field : float
        Target magnitude ``F``.
    sigma : float
        Noise σ in the units of ``u``.
    """
    o, w = _unpack(theta)
    out = np.empty(len(u))
    for start in range(0, len(u), CHUNK):
        v = (u[start : start + CHUNK] - o) @ w
        n = _norm(v)
        h = v / n[:, None]
        s = _norm(h @ w)
        out[start : start + CHUNK] = (n - field) / (sigma * s)
    return out


def _residuals_and_jacobian(
    theta: np.ndarray, u: np.ndarray, field: float, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Residuals (M,) and Jacobian (M, 9) of one block of samples (see :func:`ml_jacobian`)."""
    o, w = _unpack(theta)
    d = u - o
    v = d @ w
    n = _norm(v)
    h = v / n[:, None]
    g = h @ w
    s = _norm(g)
    q = g @ w  # W g (W symmetric)
    qh = np.einsum("ka,ka->k", q, h)
    jac = np.empty((len(u), 9))
    r = (n - field) / (sigma * s)
    a = 1.0 / (sigma * s)
    ab = a * (n - field) / (s * s)  # ds = dsg / s, dr = (dn − (n − F) ds / s) / (σ s)
    # offset: dv = −W e_i, so dn = −g_i and q·dĥ = (qh g_i − (W q)_i) / n.
    jac[:, :3] = -a[:, None] * g - (ab / n)[:, None] * (qh[:, None] * g - q @ w)
    # W_ab: dv = B d, dn = hᵀB d, q·dĥ = (qᵀB d − qh hᵀB d) / n, gᵀ dW ĥ = gᵀB ĥ, so the
    # column is Σ_t x_tᵀ B_ab y_t for the three pairs (x_t, y_t) below (x_a y_b + x_b y_a).
    x = (((a + ab * qh / n)[:, None] * h).T, (-ab[:, None] * g).T, (-(ab / n)[:, None] * q).T)
    y = (d.T, h.T, d.T)
    for col, (i, j) in enumerate(UPPER_PAIRS, start=3):
        acc = x[0][i] * y[0][j] + x[1][i] * y[1][j] + x[2][i] * y[2][j]
        if i != j:
            acc += x[0][j] * y[0][i] + x[1][j] * y[1][i] + x[2][j] * y[2][i]
        jac[:, col] = acc
    return r, jac


def ml_jacobian(theta: np.ndarray, u: np.ndarray, field: float, sigma: float) -> np.ndarray:
    r"""Analytic Jacobian ``∂r_k/∂θ`` of :func:`ml_residuals`, shape (N, 9).

    With ``v = W (u − o)``, ``n = |v|``, ``ĥ = v/n``, ``g = W ĥ``, ``s = |g|``:
    ``dn = ĥ·dv``, ``dĥ = (I − ĥĥᵀ) dv / n``, ``dg = dW ĥ + W dĥ``, ``ds = g·dg / s`` and
    ``dr = (dn − (n − F) ds / s) / (σ s)``; ``dv = −W e_i`` for ``o_i`` and ``E_ab (u − o)``
    for ``W_ab``. Computed from (N, 3) products only (``g·W dĥ = (W g)·dĥ``, each ``W_ab``
    column a sum of products of columns), in blocks of :data:`CHUNK` samples.
    """
    jac = np.empty((len(u), 9))
    for start in range(0, len(u), CHUNK):
        rows = slice(start, start + CHUNK)
        jac[rows] = _residuals_and_jacobian(theta, u[rows], field, sigma)[1]
    return jac


def _cost(theta: np.ndarray, u: np.ndarray, field: float, sigma: float) -> float:
    """``½ Σ r_k²`` summed block by block."""
    total = 0.0
    for start in range(0, len(u), CHUNK):
        r = ml_residuals(theta, u[start : start + CHUNK], field, sigma)
        total += float(r @ r)
    return 0.5 * total


def _normal_equations(
    theta: np.ndarray, u: np.ndarray, field: float, sigma: float
) -> tuple[float, np.ndarray, np.ndarray]:
    """``½ Σ r²``, ``JᵀJ`` (9, 9) and ``Jᵀr`` (9,), accumulated block by block."""
    cost, jtj, jtr = 0.0, np.zeros((9, 9)), np.zeros(9)
    for start in range(0, len(u), CHUNK):
        r, jac = _residuals_and_jacobian(theta, u[start : start + CHUNK], field, sigma)
        cost += 0.5 * float(r @ r)
        jtj += jac.T @ jac
        jtr += jac.T @ r
    return cost, jtj, jtr


def _levenberg_marquardt(
    theta: np.ndarray, u: np.ndarray, sigma: float, tol: float, max_nfev: int
) -> LsqResult:
    r"""Minimise ``½ Σ r_k²`` (linear loss) by Levenberg–Marquardt on the normal equations.

    Each iteration needs only the 9×9 system ``(JᵀJ + μ D) δ = −Jᵀr`` (``D`` the largest
    ``diag JᵀJ`` seen, Marquardt's scaling as ``x_scale="jac"``), accumulated over blocks of
    samples, so the memory does not grow with N beyond the residual vector. Convergence as
    MINPACK's: ``gtol`` on the cosine between ``r`` and the columns of ``J`` (status 1),
    ``ftol`` on the actual and predicted relative reduction of the cost (status 2), ``xtol``
    on the scaled step (status 3); status 0 when ``max_nfev`` residual evaluations are spent.
    The minimiser is the same as that of :func:`magfit.methods.lsq.solve` with
    ``method="lm"``: both stop within the tolerance of the same stationary point.
    """
    common = {"method": "lm-normal", "loss": "linear", "f_scale": 1.0}
    theta = np.array(theta, dtype=float)
    with np.errstate(all="ignore"):
        cost, jtj, jtr = _normal_equations(theta, u, 1.0, sigma)
    nfev, njev = 1, 1
    if not (math.isfinite(cost) and np.all(np.isfinite(jtj))):
        return LsqResult(theta, SOLVER_ERROR, "solver failed: non-finite residuals", **common)
    scale = np.maximum(np.diag(jtj), np.finfo(float).tiny)
    mu = 1e-6
    status, message = 0, "The maximum number of function evaluations is exceeded."
    while True:
        diag = np.diag(jtj)
        gnorm = np.abs(jtr) / np.sqrt(np.maximum(diag, np.finfo(float).tiny))
        if cost == 0.0 or float(gnorm.max()) <= tol * math.sqrt(2.0 * cost):
            status, message = 1, "`gtol` termination condition is satisfied."
            break
        if nfev >= max_nfev:
            break
        d = np.sqrt(scale)
        a = jtj / np.outer(d, d)
        try:
            z = np.linalg.solve(a + mu * np.eye(9), -jtr / d)
        except np.linalg.LinAlgError:
            mu = max(10.0 * mu, 1e-3)
            continue
        step = z / d
        trial = theta + step
        with np.errstate(all="ignore"):
            new_cost = _cost(trial, u, 1.0, sigma)
        nfev += 1
        predicted = -(jtr @ step) - 0.5 * float(step @ jtj @ step)
        small_step = float(np.linalg.norm(z)) <= tol * (float(np.linalg.norm(d * theta)) + tol)
        if math.isfinite(new_cost) and new_cost <= cost:
            reduction = cost - new_cost
            theta = trial
            if reduction <= tol * cost and predicted <= tol * cost:
                cost = new_cost
                status, message = 2, "`ftol` termination condition is satisfied."
                break
            if small_step:
                cost = new_cost
                status, message = 3, "`xtol` termination condition is satisfied."
                break
            with np.errstate(all="ignore"):
                cost, jtj, jtr = _normal_equations(theta, u, 1.0, sigma)
            njev += 1
            scale = np.maximum(scale, np.diag(jtj))
            mu = max(0.1 * mu, 1e-15)
        elif small_step:
            status, message = 3, "`xtol` termination condition is satisfied."
            break
        else:
            mu = max(10.0 * mu, 1e-3)
            if mu > 1e20:
                status, message = SOLVER_ERROR, "solver failed: no decrease of the cost"
                break
    fun = ml_residuals(theta, u, 1.0, sigma)
    optimality = float(np.abs(jtr).max())
    return LsqResult(
        x=theta,
        status=status,
        message=message,
        nfev=nfev,
        njev=njev,
        cost=float(cost),
        optimality=optimality,
        fun=fun,
        **common,
    )


def _initial(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """Initial (o, W) in pre-conditioned units from quadric, else Li–Griffiths, else sphere."""
    sub = FitProblem(mag=u, field_strength=1.0)
    for name in ("quadric", "li-griffiths"):
        cal = run(name, sub)
        if cal.success and np.all(np.isfinite(cal.soft_iron_matrix)):
            return cal.hard_iron_offset, cal.soft_iron_matrix, name
    cal = run("sphere", sub)
    return cal.hard_iron_offset, cal.soft_iron_matrix, "sphere"


def _robust_sigma(theta: np.ndarray, u: np.ndarray) -> float:
    """1.4826·median |geometric residual| (first-order distance), units of ``u``."""
    r = ml_residuals(theta, u, 1.0, 1.0)
    return float(1.4826 * np.median(np.abs(r)))


def _rms_sigma(theta: np.ndarray, u: np.ndarray) -> float:
    r = ml_residuals(theta, u, 1.0, 1.0)
    dof = max(len(u) - 9, 1)
    return float(np.sqrt(np.dot(r, r) / dof))


OPTIONS = (
    noise(None, "per-axis noise σ; null = estimate it from the residuals"),
    Option(
        "loss",
        "linear",
        str,
        "loss of the solver; non-linear losses down-weight outliers",
        choices=("linear", "huber", "soft_l1", "cauchy"),
    ),
    Option("f_sigma", 2.0, float, "soft margin of the robust loss", low=0, low_open=True, unit="σ"),
    max_nfev(200),
    tol(1e-12),
)


@register(
    "ml",
    summary="maximum likelihood (Sampson ML2) with covariance, predicted heading error, "
    "optional robust loss",
    options=OPTIONS,
    min_samples=9,
)
def fit_ml(
    problem: FitProblem,
    *,
    noise: float | None,
    loss: str,
    f_sigma: float,
    max_nfev: int,
    tol: float,
) -> Calibration:
    r"""Maximum-likelihood (ML2) fit of ``o`` and symmetric ``W``.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 9); ``problem.inclination`` (radians) is used for the
        predicted heading error when known.
    noise : float
        Per-axis raw noise σ (raw units); 0 = estimate from the residuals.
    loss : {"linear", "huber", "soft_l1", "cauchy"}
        Loss of :func:`scipy.optimize.least_squares`; non-linear losses down-weight
        outliers (magnetic disturbances).
    f_scale : float
        Soft inlier threshold of the robust loss, in units of σ (default 2).
    max_nfev : int
        Maximum function evaluations of the solver.
    tol : float
        ``ftol``, ``xtol`` and ``gtol`` of the solver.

    Returns
    -------
    Calibration
        Frame ``"spd"``; diagnostics as in the module docstring.
    """
    noise = 0.0 if noise is None else noise
    f_scale = f_sigma
    if loss not in LOSSES:
        raise InputError(f"option 'loss' must be one of {', '.join(LOSSES)}, got {loss!r}")
    if not (math.isfinite(noise) and noise >= 0):
        raise InputError(f"option 'noise' must be >= 0 (0 = estimate), got {noise!r}")
    if not (math.isfinite(f_scale) and f_scale > 0):
        raise InputError(f"option 'f_scale' must be positive, got {f_scale!r}")
    if max_nfev < 1:
        raise InputError(f"option 'max_nfev' must be positive, got {max_nfev!r}")
    if not (math.isfinite(tol) and tol > 0):
        raise InputError(f"option 'tol' must be positive, got {tol!r}")

    mag = problem.mag
    norm = normalise(problem, references=False)
    u, scale = norm.u, norm.scale
    o0, w0, init = _initial(u)
    theta = _pack(o0, 0.5 * (w0 + w0.T))
    robust = loss != "linear"
    if noise > 0:
        sigma_u = noise / scale
    else:
        sigma_u = _robust_sigma(theta, u) if robust else _rms_sigma(theta, u)
    sigma_u = max(sigma_u, 1e-12)

    passes = 2 if (robust and noise == 0) else 1
    solves: list[LsqResult] = []
    for k in range(passes):
        if robust:
            sol = solve(
                ml_residuals,
                theta,
                ml_jacobian,
                method="trf",
                loss=loss,
                f_scale=f_scale,
                tol=tol,
                max_nfev=max_nfev,
                args=(u, 1.0, sigma_u),
            )
        else:
            sol = _levenberg_marquardt(theta, u, sigma_u, tol, max_nfev)
        solves.append(sol)
        if not sol.ok:
            break
        theta = sol.x
        if k + 1 < passes:
            sigma_u = max(_robust_sigma(theta, u), 1e-12)
    if noise == 0 and not robust:
        sigma_u = _rms_sigma(theta, u)

    o_u, w_u = _unpack(theta)
    eig = np.linalg.eigvalsh(w_u)
    success = bool(sol.converged and eig[0] > 0)
    if success:
        message = ""
    elif not sol.ok:
        message = sol.message
    elif not sol.converged:
        message = f"least_squares did not converge: {sol.message}"
    else:
        message = "the solution is not positive definite"
    cal = norm.calibration(o_u, w_u, success=success, message=message)
    diagnostics: dict = {
        "initial_guess": init,
        **sol.diagnostics(before=tuple(solves[:-1])),
        "passes": len(solves),
        "noise_sigma": float(sigma_u * scale),
        "noise_estimated": noise == 0,
    }
    if success:
        inliers = sol.weights() >= DOWNWEIGHT_WEIGHT  # all samples for the linear loss
        kept = mag if inliers.all() else mag[inliers]  # no copy of the input when all are in
        _add_uncertainty(cal, kept, sigma_u * scale, problem.inclination, diagnostics)
    cal.diagnostics = diagnostics
    return cal


def _add_uncertainty(
    cal: Calibration,
    mag: np.ndarray,
    sigma: float,
    inclination: float | None,
    diagnostics: dict,
) -> None:
    """Covariance, standard deviations and predicted heading errors (§6.2, eq. F3)."""
    if sigma <= 0 or len(mag) <= 9:
        return
    # F2 is a sum over samples: accumulated block by block so that its (N, 9) gradients
    # never exist for all N at once (same covariance as parameter_covariance(cal, mag, σ)).
    info = sum(
        uncertainty.fisher_information(cal, mag[start : start + CHUNK], sigma)
        for start in range(0, len(mag), CHUNK)
    )
    cov = uncertainty._inverse(info)  # the Jacobi-scaled inverse parameter_covariance uses
    offset_std, matrix_std = uncertainty.parameter_std(cal, mag, covariance=cov)
    diagnostics["covariance"] = cov.tolist()
    diagnostics["parameter_names"] = list(uncertainty.PARAM_NAMES)
    diagnostics["offset_std"] = offset_std.tolist()
    diagnostics["matrix_std"] = matrix_std.tolist()
    inc = uncertainty.DEFAULT_INCLINATION if inclination is None else float(inclination)
    diagnostics["inclination_deg"] = math.degrees(inc)
    diagnostics["inclination_source"] = "default" if inclination is None else "given"
    diagnostics["predicted_heading_error_deg"] = {
        kind: uncertainty.predicted_heading_error(
            cal, covariance=cov, inclination=inc, attitudes=kind
        )
        for kind in ("level", "random")
    }
