r"""TWOSTEP (Alonso & Shuster) — the paper's Method C, and Method C′.

``twostep`` (alias ``C``), docs/theory.md §3.3
    Model ``h = Q (y − b)`` with ``Q`` symmetric positive definite (9 parameters)
    [confirmed from the paper's prose]. Intermediate parameters (C1)
    ``E = Q² − I``, ``c = Q² b``, ``β = cᵀ(I + E)⁻¹c``; per-sample linear model (C2)
    ``z_k = |y_k|² − |H_k|² = L_k θ′ − β(θ′) + v_k`` with
    ``L_k = [2y₁, 2y₂, 2y₃, −y₁², −y₂², −y₃², −2y₁y₂, −2y₁y₃, −2y₂y₃]`` and
    ``θ′ = [c₁ c₂ c₃ E₁₁ E₂₂ E₃₃ E₁₂ E₁₃ E₂₃]`` [reconstructed after Alonso & Shuster 2002].
    Step 1 (C3): the centred, weighted linear estimate (weights ``1/σ_k²``,
    ``σ_k² = 4σ²|u_k|² + 6σ⁴``, bias ``μ_k = −3σ²``). Step 2 (C4): Gauss–Newton /
    Fisher scoring on the full likelihood, centred part plus the centre term that carries
    ``β`` — a short hand-written loop because that iteration *is* the published algorithm
    (its Fisher matrix and stopping rule), not a generic least-squares solver.
    Extraction (C5): ``I + E = U S Uᵀ`` must be positive definite, ``Q = U S^½ Uᵀ`` (the
    exact matrix square root; the ``I + E/2`` small-distortion shortcut only with the
    option ``extraction="small"``), ``b = (I + E)⁻¹ c``. Frame ``"spd"``.
Constant |H| (§3.3.5) [verified]
    With one field magnitude for every sample (all ground calibrations) centring removes
    ``F²`` and (C3) has an exact one-parameter family of solutions ``(α(I+E), αc)``:
    ``F̃`` is (numerically) singular. Step 2 restores the scale through the centre term.
    Robust recipe [proposed], the default ``init="quadric"``: start step 2 from Method A
    (``Q₀ = W_A``, ``E₀ = Q₀² − I``, ``c₀ = (I + E₀) o_A``); the gradient uses
    ``F̃θ′ − Σ w L̃ᵀz̃`` (the pseudo-inverse form, so a singular ``F̃`` never has to be
    inverted) and the step uses ``F = F̃ + σ̄⁻² v vᵀ``. ``init="centred"`` starts from the
    step-1 estimate itself (pseudo-inverse of ``F̃``), Alonso & Shuster's own order.
Deviations [proposed]
    Samples are pre-conditioned (``u = (y − μ)/s``, §2.2) and the targets normalised;
    the weights are computed around the starting offset (``b = 0`` in the centred
    coordinates for ``init="centred"``), not around the raw origin as in Alonso & Shuster,
    which makes the method translation and scale equivariant. Unless ``noise_std`` (raw
    units) is given, a first pass runs with ``σ = 0``, ``σ`` is estimated from its full
    residuals ``z_k − L_kθ′ + β`` (variance ``4σ²|Q²(u_k − b)|²``; the centred step-1
    residuals cannot be used, since on constant-|H| data ``E = −I, c = 0`` fits them
    exactly) and steps 1–2 are redone; ``σ`` only enters through the small ``6σ⁴`` and
    ``−3σ²`` terms.
Reference magnitude
    ``problem.reference_magnitude`` (per-sample ``|H_k|``, e.g. from a spacecraft field
    model) replaces the constant ``field_strength``; then (C3) alone is well posed.
``twostep-full`` (alias ``Cp``, ``C'``), §3.5 proposed definition [reconstructed]
    The TWOSTEP estimate ``(Q, b)`` is the initial guess of Method B's 12-parameter LM
    (:func:`magfit.methods.lsq.fit_full_normalised`); the result is taken as returned
    (frame ``"full"``, no polar projection). The registry key uses quadric-initialised
    TWOSTEP and B's squared residual (B1); the alias ``Cp`` is the same thing — the
    paper re-ran C "with Method B's error model", which is exactly B's cost and solver
    started from C's estimate, and our C is already the TWOSTEP the paper describes.
Minimum data
    9 samples with 3-D coverage (planar data are refused by the registry, near-planar
    data warn).
Failures
    ``I + E`` not positive definite, non-convergence of step 2 or a singular Fisher
    matrix give ``success=False`` with a message, never an exception.
"""

from __future__ import annotations

import math

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.linear import QuadricDesign
from magfit.core.numeric import CHUNK, symmetric_matrix, symmetric_values
from magfit.methods.lsq import (
    RESIDUALS,
    Normalised,
    failed_fit,
    fit_full_normalised,
    initial_guess,
    never_raises,
    normalise,
)
from magfit.methods.nls import GAUGE, ON_LIMIT, fsolve_status
from magfit.methods.options import Option, max_iter, max_nfev, noise, tol
from magfit.methods.problem import FitProblem
from magfit.methods.registry import add_alias, register

__all__ = [
    "L_DESIGN",
    "beta_and_gradient",
    "extract",
    "fit_twostep",
    "fit_twostep_full",
    "linear_rows",
    "state_from_ellipsoid",
    "symmetric_from_state",
]

#: ``L_k`` of (C2): the quadric design's columns in ``θ′`` order (Alonso & Shuster's,
#: linear terms first), scaled so that ``L_k θ′ = 2 y_kᵀc − y_kᵀ E y_k``.
L_DESIGN = QuadricDesign(
    columns=(6, 7, 8, 0, 1, 2, 3, 4, 5), scale=(2, 2, 2, -1, -1, -1, -2, -2, -2)
)

TWOSTEP_INITS = ("quadric", "centred")

#: Floor on σ (normalised units) in the dimensionless stopping rule of (C4).
_SIGMA_FLOOR = 1e-6


def linear_rows(y: np.ndarray) -> np.ndarray:
    r"""Rows ``L_k`` of (C2); shape (N, 9).

    ``L_k = [2y₁, 2y₂, 2y₃, −y₁², −y₂², −y₃², −2y₁y₂, −2y₁y₃, −2y₂y₃]`` so that
    ``L_k θ′ = 2 y_kᵀc − y_kᵀ E y_k`` for ``θ′ = [c, E₁₁, E₂₂, E₃₃, E₁₂, E₁₃, E₂₃]``.

    The quadric design's columns and scales of :data:`L_DESIGN`.

    Parameters
    ----------
    y : ndarray, shape (N, 3)
    """
    return L_DESIGN.rows(np.asarray(y, dtype=float))


def symmetric_from_state(theta: np.ndarray) -> np.ndarray:
    """``E`` (3, 3) from ``θ′[3:9] = [E₁₁, E₂₂, E₃₃, E₁₂, E₁₃, E₂₃]`` (``SYM_PAIRS`` order)."""
    return symmetric_matrix(theta[3:9])


def state_from_ellipsoid(offset: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    r"""``θ′`` (9,) of the ellipsoid ``|W(u − b)| = 1`` (C1): ``E = WᵀW − I``, ``c = WᵀW b``."""
    q2 = matrix.T @ matrix
    return np.r_[q2 @ offset, symmetric_values(q2 - np.eye(3))]


def beta_and_gradient(theta: np.ndarray) -> tuple[float, np.ndarray]:
    r"""``β = cᵀ(I + E)⁻¹c`` and ``∂β/∂θ′`` (C1, C4).

    With ``b̃ = (I + E)⁻¹ c``: ``∂β/∂c = 2 b̃``, ``∂β/∂E_ii = −b̃_i²``,
    ``∂β/∂E_ij = −2 b̃_i b̃_j`` (i < j).

    Parameters
    ----------
    theta : ndarray, shape (9,)
        ``θ′ = [c (3), E₁₁, E₂₂, E₃₃, E₁₂, E₁₃, E₂₃]``.

    Returns
    -------
    beta : float
    gradient : ndarray, shape (9,)

    Raises
    ------
    numpy.linalg.LinAlgError
        When ``I + E`` is singular.
    """
    theta = np.asarray(theta, dtype=float)
    c = theta[:3]
    b = np.linalg.solve(np.eye(3) + symmetric_from_state(theta), c)
    grad = np.empty(9)
    grad[:3] = 2.0 * b
    grad[3:6] = -b * b
    grad[6] = -2.0 * b[0] * b[1]
    grad[7] = -2.0 * b[0] * b[2]
    grad[8] = -2.0 * b[1] * b[2]
    return float(c @ b), grad


def extract(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    r"""Offset and SPD ``Q`` from ``θ′`` (C5).

    ``I + E = U S Uᵀ`` (must be positive definite), ``Q = U S^½ Uᵀ``,
    ``b = (I + E)⁻¹ c``.

    Parameters
    ----------
    theta : ndarray, shape (9,)

    Returns
    -------
    offset : ndarray, shape (3,)
        ``b``; NaN when ``I + E`` is singular.
    q : ndarray, shape (3, 3)
        SPD ``Q``; NaN-filled when ``I + E`` is not positive definite.
    ok : bool
        ``I + E`` positive definite and everything finite.
    """
    theta = np.asarray(theta, dtype=float)
    if not np.all(np.isfinite(theta)):
        return np.full(3, np.nan), np.full((3, 3), np.nan), False
    q2 = np.eye(3) + symmetric_from_state(theta)
    s, u = np.linalg.eigh(q2)
    if np.any(s == 0):
        return np.full(3, np.nan), np.full((3, 3), np.nan), False
    offset = u @ ((u.T @ theta[:3]) / s)
    if s[0] < 0:
        return offset, np.full((3, 3), np.nan), False
    q = (u * np.sqrt(s)) @ u.T
    return offset, 0.5 * (q + q.T), True


def _chunks(u: np.ndarray, ref2: float | np.ndarray):
    """Yield ``(slice, L rows, z)`` chunk by chunk (one chunk is built once and reused)."""
    ref2 = np.broadcast_to(np.asarray(ref2, dtype=float), (len(u),))
    for start in range(0, len(u), CHUNK):
        sl = slice(start, start + CHUNK)
        c = u[sl]
        yield sl, linear_rows(c), np.einsum("ij,ij->i", c, c) - ref2[sl]


class _Step1:
    r"""Weighted centred statistics of (C3), accumulated chunk by chunk.

    Two passes (weighted means, then the centred Gram matrix ``F̃`` and right-hand side
    ``Σ w L̃ᵀ z̃``) keep memory at a few chunks and avoid the cancellation of the
    one-pass ``Σ w LᵀL − σ̄⁻² L̄ᵀL̄`` form.
    """

    def __init__(self, u: np.ndarray, ref2: float | np.ndarray, w: np.ndarray) -> None:
        single = len(u) <= CHUNK
        cache = list(_chunks(u, ref2)) if single else None
        sum_w, swl, swz = 0.0, np.zeros(9), 0.0
        for sl, rows, z in cache or _chunks(u, ref2):
            wc = w[sl]
            sum_w += float(wc.sum())
            swl += wc @ rows
            swz += float(wc @ z)
        self.sum_w = sum_w
        self.l_bar = swl / sum_w
        self.z_bar = swz / sum_w
        self.f_tilde = np.zeros((9, 9))
        self.rhs = np.zeros(9)
        for sl, rows, z in cache or _chunks(u, ref2):
            lt = rows - self.l_bar
            wl = lt * w[sl, None]
            self.f_tilde += wl.T @ lt
            self.rhs += wl.T @ (z - self.z_bar)
        self.theta_star = np.linalg.lstsq(self.f_tilde, self.rhs, rcond=None)[0]


def _gauss_newton(
    theta: np.ndarray, stats: _Step1, sigma2: float, max_iterations: int, tol: float
) -> tuple[np.ndarray, bool, int, float, str]:
    """Step 2 (C4) from ``theta``; returns ``(θ′, converged, iterations, ΔᵀFΔ, error)``."""
    mu_bar = -3.0 * sigma2
    s_bar_inv = stats.sum_w  # σ̄⁻² (the weights carry the common factor σ²)
    threshold = tol * max(sigma2, _SIGMA_FLOOR**2)
    step_metric = math.inf
    for iteration in range(1, max_iterations + 1):
        try:
            beta, dbeta = beta_and_gradient(theta)
        except np.linalg.LinAlgError:
            return theta, False, iteration, step_metric, "TWOSTEP step 2 reached a singular I + E"
        centre = stats.z_bar - mu_bar - stats.l_bar @ theta + beta
        v = stats.l_bar - dbeta
        grad = stats.f_tilde @ theta - stats.rhs - s_bar_inv * centre * v
        fisher = stats.f_tilde + s_bar_inv * np.outer(v, v)
        try:
            step = np.linalg.solve(fisher, grad)
        except np.linalg.LinAlgError:
            step = np.linalg.lstsq(fisher, grad, rcond=None)[0]
        if not np.all(np.isfinite(step)):
            return theta, False, iteration, step_metric, "TWOSTEP step 2 diverged"
        theta = theta - step
        step_metric = float(step @ fisher @ step)
        small = np.max(np.abs(step)) <= 1e-13 * (1.0 + np.max(np.abs(theta)))
        if step_metric <= threshold or small:
            return theta, True, iteration, step_metric, ""
    return (
        theta,
        False,
        max_iterations,
        step_metric,
        f"TWOSTEP step 2 did not converge in {max_iterations} iterations",
    )


def _noise_estimate(u: np.ndarray, ref2: float | np.ndarray, theta: np.ndarray) -> float:
    """σ² from the full residuals ``v_k = z_k − L_kθ′ + β``, ``Var v_k ≈ 4σ²|Q²(u_k − b)|²``."""
    beta, _ = beta_and_gradient(theta)
    q2 = np.eye(3) + symmetric_from_state(theta)
    offset = np.linalg.solve(q2, theta[:3])
    total = 0.0
    for sl, rows, z in _chunks(u, ref2):
        g = (u[sl] - offset) @ q2
        res = z - rows @ theta + beta
        total += float(np.sum(res * res / (4.0 * np.einsum("ij,ij->i", g, g))))
    return total / max(len(u) - 9, 1)


def twostep_normalised(
    norm: Normalised,
    *,
    init: str = "quadric",
    noise_std: float | None = None,
    max_iterations: int = 50,
    tol: float = 1e-12,
) -> tuple[np.ndarray, np.ndarray, bool, str, dict]:
    r"""TWOSTEP (C3–C5) on a normalised problem.

    Parameters
    ----------
    norm : Normalised
        Pre-conditioned samples and targets (:func:`magfit.methods.lsq.normalise`).
    init : {"quadric", "centred"}
        Start of step 2: Method A (robust recipe) or the step-1 estimate.
    noise_std : float, optional
        Per-axis noise σ in normalised units. When ``None`` a first pass runs with
        ``σ = 0`` weights, σ is estimated from its residuals, and steps 1–2 are redone
        with it (the centred step-1 residuals cannot be used: on constant-|H| data the
        trivial ``E = −I, c = 0`` fits them exactly).
    max_iterations : int
        Gauss–Newton iterations (per pass) before giving up.
    tol : float
        Stop when ``ΔᵀFΔ`` (Fisher-weighted step, dimensionless) falls below it.

    Returns
    -------
    offset : ndarray, shape (3,)
    q : ndarray, shape (3, 3)
        SPD, normalised units (``|Q(u − b)| ≈ ref``).
    ok : bool
    message : str
    diagnostics : dict
    """
    u, ref2 = norm.u, norm.ref2
    diagnostics: dict = {"init": init}
    nan_result = (np.full(3, np.nan), np.full((3, 3), np.nan), False)
    if init == "quadric":
        matrix0, offset0, used = initial_guess(norm, "quadric")
    else:
        matrix0, offset0, used = None, np.zeros(3), "centred"
    diagnostics["init_used"] = used
    d = u - offset0
    radius2 = np.einsum("ij,ij->i", d, d)
    if not radius2.min() > 0:
        message = "a sample coincides with the starting offset: TWOSTEP weights are infinite"
        return (*nan_result, message, diagnostics)
    sigma2 = 0.0 if noise_std is None else float(noise_std) ** 2
    stats = _Step1(u, ref2, 1.0 / (4.0 * radius2 + 6.0 * sigma2))
    sv = np.linalg.svd(stats.f_tilde, compute_uv=False)
    diagnostics["condition_number_step1"] = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    centred_offset, _, centred_ok = extract(stats.theta_star)
    diagnostics["centred_estimate_pd"] = bool(centred_ok)
    diagnostics["centred_estimate_offset"] = centred_offset
    theta = stats.theta_star.copy() if matrix0 is None else state_from_ellipsoid(offset0, matrix0)
    theta, converged, iterations, metric, error = _gauss_newton(
        theta, stats, sigma2, max_iterations, tol
    )
    if noise_std is None and converged:
        try:
            sigma2 = _noise_estimate(u, ref2, theta)
        except np.linalg.LinAlgError:
            sigma2 = 0.0
        stats = _Step1(u, ref2, 1.0 / (4.0 * radius2 + 6.0 * sigma2))
        theta, converged, more, metric, error = _gauss_newton(
            theta, stats, sigma2, max_iterations, tol
        )
        iterations += more
    diagnostics.update(
        iterations=iterations,
        converged=converged,
        step_fisher_norm=metric,
        noise_std_normalised=math.sqrt(sigma2),
    )
    offset, q, ok = extract(theta)
    if not ok:
        message = error or "TWOSTEP gave I + E that is not positive definite"
        return offset, q, False, message, diagnostics
    if not converged:
        return offset, q, False, error, diagnostics
    return offset, q, True, "", diagnostics


OPTIONS = (
    Option(
        "init",
        "quadric",
        str,
        "start of step 2: Method A, or the centred step-1 estimate",
        choices=TWOSTEP_INITS,
    ),
    noise(None, "per-axis noise σ; null = estimate it from a first σ = 0 pass"),
    max_iter(50),
    Option("tol", 1e-12, float, "threshold on the Fisher-weighted step ΔᵀFΔ", low=0, low_open=True),
    Option(
        "extraction",
        "sqrt",
        str,
        "Q from I + E: the exact square root, or the small-distortion shortcut I + E/2",
        choices=("sqrt", "small"),
    ),
)


@register(
    "twostep",
    summary="paper Method C: TWOSTEP (Alonso & Shuster), symmetric Q, quadric start",
    options=OPTIONS,
    min_samples=9,
    paper="C",
)
@never_raises("spd")
def fit_twostep(
    problem: FitProblem,
    *,
    init: str,
    noise: float | None,
    max_iter: int,
    tol: float,
    extraction: str,
) -> Calibration:
    r"""TWOSTEP calibration ``h = Q (y − b)``, ``Q`` SPD (§3.3).

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 9); ``reference_magnitude`` (per-sample ``|H_k|``) is
        used when given, else the constant ``field_strength``.
    init : {"quadric", "centred"}
        Start of the Gauss–Newton step 2: Method A (default, robust recipe of §3.3.5) or
        the centred step-1 estimate (Alonso & Shuster's order).
    noise_std : float or None
        Per-axis noise σ in raw units; ``None`` estimates it from a first σ = 0 pass.
    max_iterations : int
        Gauss–Newton iterations of step 2 before ``success=False``.
    tol : float
        Stopping threshold on the Fisher-weighted step ``ΔᵀFΔ``.
    extraction : {"sqrt", "small"}
        ``Q`` from the estimated ``I + E`` (C5): the exact square root (default) or the
        small-distortion shortcut ``Q ≈ I + E/2`` (in the pre-conditioned coordinates of
        §2.2), the implementation detail docs/theory.md §3.3.5 suspects behind the
        paper's poor C; ``magfit reproduce`` reports it as the column "C-small".

    Returns
    -------
    Calibration
        Frame ``"spd"``. ``diagnostics``: ``iterations``, ``converged``,
        ``condition_number_step1`` (of ``F̃``; ≫ 1e8 on constant-|H| data),
        ``centred_estimate_pd`` (whether step 1 alone gave a valid ``I + E``) and
        ``centred_estimate_offset`` (its offset, raw units; NaN when ``I + E`` is singular),
        ``noise_std`` (raw units), ``cost``, ``init_used``.
    """
    noise_std = noise
    max_iterations = max_iter
    norm = normalise(problem)
    sigma = None if noise_std is None else float(noise_std) / norm.scale
    offset_u, q_u, ok, message, diagnostics = twostep_normalised(
        norm, init=init, noise_std=sigma, max_iterations=int(max_iterations), tol=float(tol)
    )
    diagnostics["noise_std"] = diagnostics.pop("noise_std_normalised", math.nan) * norm.scale
    centred = diagnostics.pop("centred_estimate_offset", np.full(3, np.nan))
    diagnostics["centred_estimate_offset"] = (norm.mu + norm.scale * centred).tolist()
    if not np.all(np.isfinite(q_u)) or not np.all(np.isfinite(offset_u)):
        return failed_fit(norm.field, "spd", message, diagnostics)
    diagnostics["extraction"] = extraction
    if extraction == "small":
        q_u = 0.5 * (np.eye(3) + q_u @ q_u)  # I + E/2 with E = Q² − I
    return norm.fitted(
        offset_u,
        q_u,
        success=ok,
        message=message,
        diagnostics=diagnostics,
    )


add_alias("C", "twostep", {}, "paper Method C: TWOSTEP (Alonso & Shuster), symmetric Q")


FULL_OPTIONS = (
    Option("twostep_init", "quadric", str, "init of the TWOSTEP stage", choices=TWOSTEP_INITS),
    noise(None, "per-axis noise σ; null = estimate it from a first σ = 0 pass"),
    Option("residual", "squared", str, "B's residual (B1) or the distance form", choices=RESIDUALS),
    tol(1e-12),
    max_nfev(200),
    GAUGE,
    ON_LIMIT,
)


@register(
    "twostep-full",
    summary="paper Method C': TWOSTEP estimate refined by Method B's 12-parameter LM",
    options=FULL_OPTIONS,
    min_samples=12,
    paper="C'",
)
@never_raises("full")
def fit_twostep_full(
    problem: FitProblem,
    *,
    twostep_init: str,
    noise: float | None,
    residual: str,
    tol: float,
    max_nfev: int,
    gauge: str,
    on_limit: str,
) -> Calibration:
    r"""Method C′ (§3.5): TWOSTEP ``(Q, b)`` as the start of Method B's LM.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 12).
    twostep_init : {"quadric", "centred"}
        ``init`` of the TWOSTEP stage.
    noise_std : float or None
        As for :func:`fit_twostep`.
    residual : {"squared", "distance"}
        B's residual (B1, default) or the distance form.
    tol, max_nfev, gauge, on_limit
        As for :func:`magfit.methods.nls.fit_nls_full` (the pinned gauge keeps TWOSTEP's
        SPD rotation; the paper aliases keep the iterate at the evaluation limit as fsolve
        does, but report it as not converged, ``success=False``, when it did not converge
        or ended worse than its start: :func:`magfit.methods.nls.fsolve_status`).

    Returns
    -------
    Calibration
        Frame ``"full"`` (as the LM returned it). ``diagnostics``: B's entries plus
        ``twostep`` (the TWOSTEP stage's diagnostics and message) and ``init_used``
        (``"twostep"``, or the fallback start when TWOSTEP failed).
    """
    noise_std = noise
    norm = normalise(problem)
    sigma = None if noise_std is None else float(noise_std) / norm.scale
    offset_u, q_u, ok, message, stage = twostep_normalised(norm, init=twostep_init, noise_std=sigma)
    stage["message"] = message
    stage["noise_std"] = stage.pop("noise_std_normalised", math.nan) * norm.scale
    stage["centred_estimate_offset"] = (
        norm.mu + norm.scale * stage.pop("centred_estimate_offset", np.full(3, np.nan))
    ).tolist()
    diagnostics: dict = {"twostep": stage}
    if ok:
        matrix0, offset0, used = q_u, offset_u, "twostep"
    else:
        matrix0, offset0, used = initial_guess(norm, "quadric")
    diagnostics["init_used"] = used
    cal = fit_full_normalised(
        norm,
        matrix0,
        offset0,
        residual=residual,
        loss="linear",
        f_scale=1.0,
        tol=float(tol),
        max_nfev=int(max_nfev),
        diagnostics=diagnostics,
        gauge=gauge,
        on_limit=on_limit,
    )
    start = norm.fitted(offset0, matrix0, frame="full")
    return fsolve_status(cal, start, problem.mag, residual, on_limit)


_CP_PRESET = {"on_limit": "accept"}
add_alias("Cp", "twostep-full", _CP_PRESET, "paper Method C': TWOSTEP, then Method B's LM (B1)")
add_alias("C'", "twostep-full", _CP_PRESET, "paper Method C': TWOSTEP, then Method B's LM (B1)")
