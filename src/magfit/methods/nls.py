r"""Nonlinear least-squares ellipsoid fits — the paper's Methods B, D and D′.

Every fit here goes through :func:`scipy.optimize.least_squares` with an analytic
Jacobian; there is no hand-written solver. Registry keys and aliases:

``nls-full`` (alias ``B``) — 12-parameter full-matrix NLS (``ALGORITHMS.md`` §3.2)
    Model ``h = D (y − b)`` with a full 3×3 ``D`` and offset ``b`` (eq. B1 context),
    ``p = [vec_rowmajor(D), b]``. Residual ``r_k = |D(y_k − b)|² − |H_k|²`` (B1,
    ``residual="squared"``) or ``|D(y_k − b)| − |H_k|`` (``residual="distance"``,
    [proposed]). Jacobian (§3.2.3): ``∂r_k/∂d_ij = 2 v_i u_j``, ``∂r_k/∂b = −2 Dᵀ v``
    with ``u = y_k − b``, ``v = D u`` (divided by ``|v|`` for the distance residual).
    Solver: Levenberg–Marquardt (MINPACK, ``method="lm"``, Marquardt scaling
    ``x_scale="jac"``, §3.2.4), which is what MATLAB ``fsolve`` switches to on an
    overdetermined system [confirmed]. ``JᵀJ`` has exactly three zero eigenvalues (the
    rotation gauge ``δD = [ω]× D``, §2, reported in the diagnostics). MINPACK's undamped
    Gauss–Newton trial steps turn rounding noise into a random rotation of ``D`` along
    that null space (measured: 1e-15 input perturbations rotated the result by up to
    7°, and it varied with memory alignment), so by default (``gauge="pin"``) three
    residual rows ``skew(R₀ᵀD) = 0`` are appended (``R₀`` = rotation of the start);
    they vanish on the whole solution set, so the ellipsoid and the cost are those of
    the 12-parameter problem, and ``D`` keeps the rotation of its start — the identity
    for every start used here, which matches the prototype's observation that LM from
    ``D₀ ∝ I`` ends within 0.05° of the SPD frame (§3.2.5) [proposed].
    ``gauge="free"`` leaves the rotation to the solver path. Frame ``"full"`` (as
    returned).
    The paper's ``B`` = squared residual (B1) [reconstructed eq. 15] with the crude start
    a user would give (``init="mean"``: offset = data mean, matrix = identity scaled to
    the mean (RMS) radius) — the paper does not state its start [reconstructed]. The
    registry key uses the same residual from the quadric start (§3.2.4 preference 1)
    [proposed].
``nls-tri`` — the corrected Method D (§3.4.2 proposed parameterisation, §3.4.3 "D-correct")
    ``L = K⁻¹`` lower triangular, ``p = [L00, L10, L11, L20, L21, L22, b]`` (9 parameters,
    no gauge freedom), residual ``|L(y_k − b)|² − |H_k|²`` (D2) or the distance form,
    minimised in the sum-of-squares sense. Jacobian ``∂r_k/∂L_ij = 2 (L u)_i u_j``
    (j ≤ i), ``∂r_k/∂b = −2 LᵀL u``. A negative diagonal entry is a row-sign (reflection)
    gauge that magnitudes cannot see; it is flipped to positive at the end, so the result
    is the unique sensor-frame representative. Frame ``"sensor"`` [proposed].
``nls-sum`` (alias ``D``) — Method D as published (§3.4.3 "D-faithful")
    Model (D1) ``y = K h + b``, ``K = diag(s) N(ρ, φ, λ)`` (angle parameterisation,
    ``p = [s_x, s_y, s_z, ρ, φ, λ, b]``) [reconstructed]; cost = the *signed sum*
    ``E(p) = Σ_k (|K⁻¹(y_k − b)|² − |H_k|²)`` (paper eq. 25) [confirmed from prose],
    handed to a trust-region solver as a length-1 residual (MINPACK LM needs at least as
    many residuals as unknowns). One equation in nine unknowns: the crude start
    (offset = mean, ``s`` = RMS radius / F, angles 0) already satisfies ``E = 0``, so the
    solver returns its initial guess — the paper's finding [verified]. Frame ``"sensor"``.
``nls-sum-full`` (alias ``Dp``, ``D'``) — Method D′ (§3.5) [reconstructed]
    Method B's full-matrix model with D's summed cost; inherits D's ill-posedness. Frame
    ``"full"``.

Exact compression of the squared residual [proposed]
    ``|A(y − b)|² − |H|²`` is linear in the ten quadric coefficients ``θ(p)``, so
    ``Σ_k r_k² = |R [θ(p); −1]|²`` with ``RᵀR`` the 11×11 Gram matrix of the monomial
    design (:func:`design_r`). With the linear loss the squared residual is therefore
    solved as an 11-row problem with the same cost, gradient and ``JᵀJ`` as the N-row
    one (hence the same LM iterates up to rounding): the cost per iteration does not
    depend on N. The distance residual and robust losses use the N-row form.
Common to all
    Samples are pre-conditioned (``u = (y − μ)/s``, §2.2) and the targets normalised
    (``F = 1``) before solving, then mapped back (``o = μ + s·o_u``, ``W = F·W_u/s``); this
    makes every fit exactly translation and scale equivariant. ``problem.field_strength``
    is the target magnitude; a per-sample ``problem.reference_magnitude`` replaces it
    (targets ``|H_k|``; the result's ``field_strength`` is then their mean).
    Robust losses (``loss="huber"|"cauchy"|"soft_l1"``) use ``least_squares``' trust-region
    reflective solver (LM supports only the linear loss). ``f_scale`` is the soft margin
    as a fraction of the field strength: residuals beyond ``f_scale·F`` (distance) or
    ``2·f_scale·F²`` (squared, the same point to first order) are down-weighted and listed
    in the diagnostics [proposed].
Minimum data
    9 samples (12 for the full-matrix model) with 3-D coverage; planar data are refused by
    the registry, near-planar data warn (:class:`~magfit.core.errors.MagfitWarning`).
Failures
    Non-convergence, non-finite residuals and solver errors give ``success=False`` with a
    message, never an exception.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from magfit.core.calibration import Calibration, lower_triangular_part
from magfit.core.errors import InputError, MagfitWarning
from magfit.core.numeric import CHUNK
from magfit.methods.options import Option, f_scale, max_nfev, tol
from magfit.methods.problem import FitProblem
from magfit.methods.registry import add_alias, register, run

__all__ = [
    "fit_nls_full",
    "fit_nls_sum",
    "fit_nls_sum_full",
    "fit_nls_tri",
    "full_jacobian",
    "full_residual",
    "tri_jacobian",
    "tri_residual",
]

RESIDUALS = ("squared", "distance")
INITS = ("quadric", "sphere", "mean")
LOSSES = ("linear", "huber", "cauchy", "soft_l1")
SUM_SOLVERS = ("trf", "dogbox")

#: Cap on the number of down-weighted sample indices listed in the diagnostics.
MAX_LISTED = 10000

_TRI_IDX = ((0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2))
_TRI_ROWS = np.array([i for i, _ in _TRI_IDX])
_TRI_COLS = np.array([j for _, j in _TRI_IDX])


# ---------------------------------------------------------------------- public helpers
def full_residual(
    p: np.ndarray, mag: np.ndarray, field: float | np.ndarray, squared: bool = True
) -> np.ndarray:
    r"""Residuals of the full-matrix model ``h = D (y − b)`` (eq. B1).

    Parameters
    ----------
    p : ndarray, shape (12,)
        ``[vec_rowmajor(D) (9), b (3)]``.
    mag : ndarray, shape (N, 3)
        Raw samples ``y_k``.
    field : float or ndarray, shape (N,)
        Target magnitude ``|H_k|`` (constant or per sample).
    squared : bool
        ``True``: ``|D(y_k − b)|² − |H_k|²`` (B1); ``False``: ``|D(y_k − b)| − |H_k|``.

    Returns
    -------
    ndarray, shape (N,)
    """
    d = p[:9].reshape(3, 3)
    v = (mag - p[9:12]) @ d.T
    sq = np.einsum("ij,ij->i", v, v)
    field = np.asarray(field, dtype=float)
    if squared:
        return sq - field * field
    return np.sqrt(sq) - field


def full_jacobian(
    p: np.ndarray, mag: np.ndarray, field: float | np.ndarray, squared: bool = True
) -> np.ndarray:
    r"""Analytic Jacobian of :func:`full_residual` (``ALGORITHMS.md`` §3.2.3).

    ``∂r_k/∂d_ij = 2 v_i u_j`` (row-major ``vec(D)``), ``∂r_k/∂b = −2 Dᵀ v`` with
    ``u = y_k − b`` and ``v = D u``; both divided by ``|v|`` when ``squared`` is false.

    Parameters
    ----------
    p, mag, field, squared
        As for :func:`full_residual` (``field`` does not enter the derivative).

    Returns
    -------
    ndarray, shape (N, 12)
    """
    d = p[:9].reshape(3, 3)
    u = mag - p[9:12]
    v = u @ d.T
    jac = np.empty((len(mag), 12))
    np.multiply(v[:, :, None], u[:, None, :], out=jac[:, :9].reshape(-1, 3, 3))
    jac[:, 9:] = -(v @ d)
    if squared:
        jac *= 2.0
    else:
        norm = np.sqrt(np.einsum("ij,ij->i", v, v))
        jac /= norm[:, None]
    return jac


def _tri_matrix(p: np.ndarray) -> np.ndarray:
    lower = np.zeros((3, 3))
    lower[_TRI_ROWS, _TRI_COLS] = p[:6]
    return lower


def tri_residual(
    p: np.ndarray, mag: np.ndarray, field: float | np.ndarray, squared: bool = True
) -> np.ndarray:
    r"""Residuals of the lower-triangular model ``h = L (y − b)`` (eq. D2, ``L = K⁻¹``).

    Parameters
    ----------
    p : ndarray, shape (9,)
        ``[L00, L10, L11, L20, L21, L22, b (3)]``.
    mag : ndarray, shape (N, 3)
    field : float or ndarray, shape (N,)
    squared : bool
        Squared (D2) or distance residual.

    Returns
    -------
    ndarray, shape (N,)
    """
    lower = _tri_matrix(p)
    v = (mag - p[6:9]) @ lower.T
    sq = np.einsum("ij,ij->i", v, v)
    field = np.asarray(field, dtype=float)
    if squared:
        return sq - field * field
    return np.sqrt(sq) - field


def tri_jacobian(
    p: np.ndarray, mag: np.ndarray, field: float | np.ndarray, squared: bool = True
) -> np.ndarray:
    r"""Analytic Jacobian of :func:`tri_residual` (``ALGORITHMS.md`` §3.4.2).

    ``∂r_k/∂L_ij = 2 (L u)_i u_j`` for ``j ≤ i``, ``∂r_k/∂b = −2 LᵀL u``.

    Returns
    -------
    ndarray, shape (N, 9)
    """
    lower = _tri_matrix(p)
    u = mag - p[6:9]
    v = u @ lower.T
    jac = np.empty((len(mag), 9))
    np.multiply(v[:, _TRI_ROWS], u[:, _TRI_COLS], out=jac[:, :6])
    jac[:, 6:] = -(v @ lower)
    if squared:
        jac *= 2.0
    else:
        norm = np.sqrt(np.einsum("ij,ij->i", v, v))
        jac /= norm[:, None]
    return jac


# ---------------------------------------------------------------------- compressed (B1)/(D2)
def design_r(u: np.ndarray, ref2: float | np.ndarray) -> np.ndarray:
    r"""Square-root factor of the monomial design of the squared residual; shape (11, 11).

    The squared residual is linear in the quadric coefficients,
    ``r_k = φ_kᵀ θ(p) − |H_k|²`` with ``φ = [x², y², z², 2xy, 2xz, 2yz, x, y, z, 1]``, so
    with ``A = [Φ | h²]`` and any ``R`` such that ``RᵀR = AᵀA``,
    ``Σ_k r_k² = |R [θ; −1]|²`` exactly: the N-row least-squares problem has the same
    cost, gradient and Gauss–Newton matrix ``JᵀJ`` as the 11-row problem
    ``R [θ(p); −1]`` [proposed]. ``AᵀA`` is accumulated chunk by chunk (one matrix product
    per chunk — a tall QR is slower on small N and much slower under BLAS thread
    contention) and ``R = Λ^½ Vᵀ`` from its eigendecomposition (negative rounding-level
    eigenvalues, which occur for noise-free data where ``AᵀA`` is singular, are set to 0).
    The pre-conditioning of :func:`normalise` keeps ``cond(AᵀA)`` small, so the squared
    condition number costs nothing noticeable.

    Parameters
    ----------
    u : ndarray, shape (N, 3)
        Pre-conditioned samples.
    ref2 : float or ndarray, shape (N,)
        ``|H_k|²``.
    """
    ref2 = np.broadcast_to(np.asarray(ref2, dtype=float), (len(u),))
    gram = np.zeros((11, 11))
    block = np.empty((11, min(CHUNK, len(u))))
    for start in range(0, len(u), CHUNK):
        ct = u[start : start + CHUNK].T
        out = block[:, : ct.shape[1]]
        np.multiply(ct, ct, out=out[0:3])
        np.multiply(ct[0], ct[1], out=out[3])
        np.multiply(ct[0], ct[2], out=out[4])
        np.multiply(ct[1], ct[2], out=out[5])
        out[3:6] *= 2.0
        out[6:9] = ct
        out[9] = 1.0
        out[10] = ref2[start : start + CHUNK]
        gram += out @ out.T
    lam, vec = np.linalg.eigh(gram)
    return np.sqrt(np.maximum(lam, 0.0))[:, None] * vec.T


_FULL_BASIS = np.eye(9).reshape(9, 3, 3)
_SYM_IDX = np.array([0, 4, 8, 1, 2, 5])  # M00, M11, M22, M01, M02, M12 of a raveled 3×3
_TRI_BASIS = _FULL_BASIS[[3 * i + j for i, j in _TRI_IDX]]


def _quadric_coefficients(matrix: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """``[θ(p); −1]`` of ``(y − b)ᵀAᵀA(y − b) − |H|²`` in the monomials of :func:`design_r`."""
    m = matrix.T @ matrix
    mb = m @ offset
    theta = np.empty(11)
    theta[:6] = m.ravel()[_SYM_IDX]
    theta[6:9] = -2.0 * mb
    theta[9] = offset @ mb
    theta[10] = -1.0
    return theta


def _quadric_coefficients_jacobian(
    matrix: np.ndarray, offset: np.ndarray, basis: np.ndarray
) -> np.ndarray:
    """Jacobian of :func:`_quadric_coefficients` for ``A = Σ a_l basis_l``; shape (11, k + 3)."""
    k = len(basis)
    m = matrix.T @ matrix
    d_m = basis.transpose(0, 2, 1) @ matrix
    d_m += d_m.transpose(0, 2, 1)  # ∂(AᵀA)/∂a_l
    flat = d_m.reshape(k, 9)
    jac = np.zeros((11, k + 3))
    jac[0:6, :k] = flat[:, _SYM_IDX].T
    dmb = d_m @ offset  # (k, 3)
    jac[6:9, :k] = -2.0 * dmb.T
    jac[9, :k] = dmb @ offset
    jac[6:9, k:] = -2.0 * m
    jac[9, k:] = 2.0 * (m @ offset)
    return jac


def _compressed(
    r: np.ndarray, basis: np.ndarray, n_params: int
) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]:
    """Residual and Jacobian of the compressed problem ``R [θ(p); −1]``, padded to ≥ n rows."""
    k = len(basis)
    rows = max(11, n_params)
    flat_basis = basis.reshape(k, 9)

    def matrix_of(p: np.ndarray) -> np.ndarray:
        return (p[:k] @ flat_basis).reshape(3, 3)

    def fun(p: np.ndarray) -> np.ndarray:
        out = np.zeros(rows)
        out[:11] = r @ _quadric_coefficients(matrix_of(p), p[k : k + 3])
        return out

    def jac(p: np.ndarray) -> np.ndarray:
        out = np.zeros((rows, n_params))
        out[:11] = r @ _quadric_coefficients_jacobian(matrix_of(p), p[k : k + 3], basis)
        return out

    return fun, jac


# ---------------------------------------------------------------------- angle model (D1)
def _angle_matrix(p: np.ndarray) -> np.ndarray:
    """``K = diag(s) N(ρ, φ, λ)`` of (D1) from ``p = [s_x, s_y, s_z, ρ, φ, λ, ...]``."""
    sx, sy, sz, rho, phi, lam = p[:6]
    n = np.array(
        [
            [1.0, 0.0, 0.0],
            [math.sin(rho), math.cos(rho), 0.0],
            [math.sin(lam), math.sin(phi) * math.cos(lam), math.cos(phi) * math.cos(lam)],
        ]
    )
    return np.array([sx, sy, sz])[:, None] * n


def _angle_matrix_derivatives(p: np.ndarray) -> np.ndarray:
    """``∂K/∂p_j`` for the six shape parameters of (D1); shape (6, 3, 3)."""
    sy, sz, rho, phi, lam = p[1:6]
    out = np.zeros((6, 3, 3))
    n = _angle_matrix(np.r_[1.0, 1.0, 1.0, p[3:6]])
    out[0, 0] = n[0]
    out[1, 1] = n[1]
    out[2, 2] = n[2]
    out[3, 1] = sy * np.array([math.cos(rho), -math.sin(rho), 0.0])
    out[4, 2] = sz * np.array([0.0, math.cos(phi) * math.cos(lam), -math.sin(phi) * math.cos(lam)])
    out[5, 2] = sz * np.array(
        [math.cos(lam), -math.sin(phi) * math.sin(lam), -math.cos(phi) * math.sin(lam)]
    )
    return out


def _angle_sum(p: np.ndarray, u: np.ndarray, ref2: float | np.ndarray) -> np.ndarray:
    """``[E(p)]`` with ``E = Σ_k (|K⁻¹(u_k − b)|² − |H_k|²)`` (paper eq. 25); shape (1,)."""
    k_inv = np.linalg.inv(_angle_matrix(p))
    h = (u - p[6:9]) @ k_inv.T
    return np.array([np.einsum("ij,ij->", h, h) - np.sum(np.broadcast_to(ref2, len(u)))])


def _angle_sum_jacobian(p: np.ndarray, u: np.ndarray, ref2: Any) -> np.ndarray:
    """Analytic ``∂E/∂p`` (§3.4.2 angle form: ``∂F_k/∂K = −2 K⁻ᵀ h hᵀ``); shape (1, 9)."""
    k_inv = np.linalg.inv(_angle_matrix(p))
    h = (u - p[6:9]) @ k_inv.T
    dk = -2.0 * k_inv.T @ (h.T @ h)  # ∂E/∂K
    jac = np.empty((1, 9))
    jac[0, :6] = np.einsum("ij,kij->k", dk, _angle_matrix_derivatives(p))
    jac[0, 6:] = -2.0 * k_inv.T @ h.sum(axis=0)
    return jac


# ---------------------------------------------------------------------- shared machinery
@dataclass
class Normalised:
    """A problem in pre-conditioned coordinates ``u = (y − μ)/s`` with targets ``ref``.

    ``ref`` is 1.0 for a constant field, else the per-sample references divided by their
    mean; ``field`` is the physical value that ``ref = 1`` stands for.
    """

    u: np.ndarray
    ref: float | np.ndarray
    mu: np.ndarray
    scale: float
    field: float

    @property
    def ref2(self) -> float | np.ndarray:
        return self.ref * self.ref

    def physical(self, offset_u: np.ndarray, matrix_u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map ``(o_u, W_u)`` back to raw units: ``o = μ + s·o_u``, ``W = F·W_u/s``."""
        return self.mu + self.scale * offset_u, matrix_u * (self.field / self.scale)

    def residual_rms(self, offset_u: np.ndarray, matrix_u: np.ndarray) -> float:
        """RMS of ``|m_k| − |H_k|`` in physical units."""
        v = (self.u - offset_u) @ matrix_u.T
        res = np.sqrt(np.einsum("ij,ij->i", v, v)) - self.ref
        return float(self.field * np.sqrt(np.mean(res * res)))


def normalise(problem: FitProblem) -> Normalised:
    r"""Pre-condition a problem (``ALGORITHMS.md`` §2.2) and normalise its targets to 1.

    Parameters
    ----------
    problem : FitProblem

    Returns
    -------
    Normalised
    """
    mu, scale = problem.precondition()
    u = (problem.mag - mu) / scale
    if problem.reference_magnitude is None:
        return Normalised(u=u, ref=1.0, mu=mu, scale=scale, field=problem.field_strength)
    ref = np.asarray(problem.reference_magnitude, dtype=float)
    field = float(np.mean(ref))
    return Normalised(u=u, ref=ref / field, mu=mu, scale=scale, field=field)


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """Validate a string option; raise :class:`InputError` naming it."""
    if not isinstance(value, str) or value not in choices:
        valid = ", ".join(repr(c) for c in choices)
        raise InputError(f"option `{name}` must be one of {valid}, got {value!r}")
    return value


def check_positive(name: str, value: Any, *, integer: bool = False) -> None:
    """Validate a positive numeric option; raise :class:`InputError` naming it."""
    ok = isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
    if ok:
        ok = math.isfinite(float(value)) and float(value) > 0
    if ok and integer:
        ok = float(value).is_integer()
    if not ok:
        kind = "a positive integer" if integer else "a positive number"
        raise InputError(f"option `{name}` must be {kind}, got {value!r}")


def initial_guess(norm: Normalised, init: str) -> tuple[np.ndarray, np.ndarray, str]:
    r"""Starting ellipsoid ``(W0, b0)`` in normalised coordinates (``ALGORITHMS.md`` §3.2.4).

    ``"quadric"``: Method A on the pre-conditioned samples; ``"sphere"``: sphere fit;
    ``"mean"``: ``b0`` = data mean, ``W0`` = identity scaled so the RMS radius maps to the
    RMS target (the crude guess). A failed quadric falls back to the sphere, a failed
    sphere to the mean.

    Returns
    -------
    matrix : ndarray, shape (3, 3)
    offset : ndarray, shape (3,)
    used : str
        The start actually used.
    """
    sub = FitProblem(mag=norm.u, field_strength=1.0)
    order = INITS[INITS.index(init) :]
    rms_ref = float(np.sqrt(np.mean(norm.ref2)))
    for name in order:
        if name == "mean":
            break
        try:
            cal = run(name, sub, precondition=False)
        except (np.linalg.LinAlgError, ValueError):
            continue
        w, o = cal.soft_iron_matrix, cal.hard_iron_offset
        if cal.success and np.all(np.isfinite(w)) and np.all(np.isfinite(o)):
            return w * rms_ref, o, name
    rms = float(np.sqrt(np.einsum("ij,ij->", norm.u, norm.u) / len(norm.u)))
    return np.eye(3) * (rms_ref / rms), np.zeros(3), "mean"


def _solver_diagnostics(result: Any, solver: str, power: int, field: float) -> dict:
    njev = getattr(result, "njev", None)
    return {
        "solver": solver,
        "iterations": int(njev) if njev is not None else int(result.nfev),
        "nfev": int(result.nfev),
        "njev": None if njev is None else int(njev),
        "cost": float(result.cost) * field ** (2 * power),
        "status": int(result.status),
        "solver_message": str(result.message),
    }


def _robust_diagnostics(res: np.ndarray, loss: str, threshold: float) -> dict:
    """Which samples a robust loss down-weighted (``|r_k| > threshold``)."""
    z = (res / threshold) ** 2
    if loss == "huber":
        weight = np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    elif loss == "soft_l1":
        weight = 1.0 / np.sqrt(1.0 + z)
    else:  # cauchy
        weight = 1.0 / (1.0 + z)
    mask = np.abs(res) > threshold
    idx = np.flatnonzero(mask)
    return {
        "downweighted": int(idx.size),
        "downweighted_fraction": float(idx.size / len(res)),
        "downweighted_indices": idx[:MAX_LISTED].tolist(),
        "downweighted_indices_truncated": bool(idx.size > MAX_LISTED),
        "min_weight": float(weight.min()),
    }


def solve(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], np.ndarray],
    p0: np.ndarray,
    *,
    method: str,
    loss: str = "linear",
    f_scale: float = 1.0,
    tol: float = 1e-12,
    max_nfev: int = 200,
) -> tuple[Any, str]:
    r"""Call :func:`scipy.optimize.least_squares`; return ``(result, error_message)``.

    Solver exceptions (non-finite residuals at the start, linear-algebra failures) are
    turned into ``(None, message)`` so that callers can return ``success=False``.
    """
    try:
        with np.errstate(all="ignore"):
            result = least_squares(
                fun,
                p0,
                jac=jac,
                method=method,
                loss=loss,
                f_scale=f_scale,
                x_scale="jac",
                ftol=tol,
                xtol=tol,
                gtol=tol,
                max_nfev=max_nfev,
            )
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        return None, f"solver failed: {exc}"
    if not np.all(np.isfinite(result.x)):
        return None, "solver returned non-finite parameters"
    return result, ""


def _failed(norm: Normalised, frame: str, message: str, diagnostics: dict) -> Calibration:
    return Calibration(
        hard_iron_offset=np.full(3, np.nan),
        soft_iron_matrix=np.full((3, 3), np.nan),
        field_strength=norm.field,
        frame=frame,
        success=False,
        message=message,
        diagnostics=diagnostics,
    )


def _check_common(residual: str, init: str, loss: str, f_scale: Any, tol: Any, max_nfev: Any):
    check_choice("residual", residual, RESIDUALS)
    check_choice("init", init, INITS)
    check_choice("loss", loss, LOSSES)
    check_positive("f_scale", f_scale)
    check_positive("tol", tol)
    check_positive("max_nfev", max_nfev, integer=True)


GAUGES = ("pin", "free")


def gauge_rows(matrix0: np.ndarray) -> np.ndarray:
    r"""Jacobian (3, 12) of the gauge rows ``skew(R₀ᵀD) = 0`` for ``p = [vec(D), b]``.

    ``R₀`` is the rotation of the polar decomposition of the start ``D₀ = R₀P₀``. The
    rows ``[G₀₁ − G₁₀, G₀₂ − G₂₀, G₁₂ − G₂₁]`` of ``G = R₀ᵀD`` are linear in ``D`` and
    vanish exactly when ``D = R₀ S`` with ``S`` symmetric; every ellipsoid ``(DᵀD, b)``
    has such a representative (``S = sqrtm(DᵀD)``), so adding them changes neither the
    fitted ellipsoid nor the cost — it only removes the rotation gauge from the solver.
    """
    u, _, vt = np.linalg.svd(matrix0)
    r0 = u @ vt
    jac = np.zeros((3, 12))
    for row, (a, b) in enumerate(((0, 1), (0, 2), (1, 2))):
        # ∂G_ab/∂D_ij = R0[i, a] δ_jb
        jac[row, b:9:3] += r0[:, a]
        jac[row, a:9:3] -= r0[:, b]
    return jac


def fit_full_normalised(
    norm: Normalised,
    matrix0: np.ndarray,
    offset0: np.ndarray,
    *,
    residual: str,
    loss: str,
    f_scale: float,
    tol: float,
    max_nfev: int,
    diagnostics: dict,
    gauge: str = "pin",
    on_limit: str = "fail",
) -> Calibration:
    r"""Method B's 12-parameter fit from a given start, in normalised coordinates.

    Shared by ``nls-full`` and ``twostep-full``. LM (``method="lm"``) for the linear
    loss, trust-region reflective for robust losses. Frame ``"full"``.

    ``gauge="pin"`` appends the three rows of :func:`gauge_rows` (weighted like an
    average data column): with the rank-3 null space of ``JᵀJ`` left free, MINPACK's
    undamped Gauss–Newton trial steps turn rounding noise into a random rotation of
    ``D`` (measured: 1e-15 relative input perturbations changed ``D`` by 3e-3 from the
    quadric start and by 0.2 — a 7° rotation — from the crude start, and made the result
    depend on memory alignment), while ``DᵀD``, ``b`` and the cost are unaffected.
    Pinned, ``D`` keeps the rotation of its start (the identity for every start used
    here, i.e. the SPD representative up to the solver tolerance) and the fit is
    reproducible. ``gauge="free"`` is the raw 12-parameter problem.

    ``on_limit="accept"`` returns the last iterate as a successful fit (with a
    :class:`~magfit.core.errors.MagfitWarning` and ``diagnostics["converged"] = False``) when
    the solver stops at ``max_nfev``, as MATLAB ``fsolve`` does with exit flag 0; the
    default ``"fail"`` reports ``success=False``.
    """
    squared = residual == "squared"
    u, ref = norm.u, norm.ref
    method = "lm" if loss == "linear" else "trf"
    threshold = f_scale * (2.0 if squared else 1.0)

    def fun(p: np.ndarray) -> np.ndarray:
        return full_residual(p, u, ref, squared)

    def jac(p: np.ndarray) -> np.ndarray:
        return full_jacobian(p, u, ref, squared)

    compress = squared and loss == "linear"
    if compress:
        d_fun, d_jac = _compressed(design_r(u, norm.ref2), _FULL_BASIS, 12)
    else:
        d_fun, d_jac = fun, jac
    diagnostics["compressed"] = compress
    diagnostics["gauge"] = gauge
    p0 = np.r_[np.asarray(matrix0, dtype=float).ravel(), offset0]
    if gauge == "pin":
        g_jac = gauge_rows(np.asarray(matrix0, dtype=float))
        g_jac *= float(np.linalg.norm(d_jac(p0))) / math.sqrt(12.0)

        def s_fun(p: np.ndarray) -> np.ndarray:
            return np.concatenate((d_fun(p), g_jac @ p))

        def s_jac(p: np.ndarray) -> np.ndarray:
            return np.vstack((d_jac(p), g_jac))

    else:
        s_fun, s_jac = d_fun, d_jac
    result, error = solve(
        s_fun, s_jac, p0, method=method, loss=loss, f_scale=threshold, tol=tol, max_nfev=max_nfev
    )
    if result is None:
        return _failed(norm, "full", error, diagnostics)
    diagnostics.update(_solver_diagnostics(result, method, 2 if squared else 1, norm.field))
    p = result.x
    data_res = d_fun(p)
    diagnostics["cost"] = 0.5 * float(data_res @ data_res) * norm.field ** (4 if squared else 2)
    d_u, b_u = p[:9].reshape(3, 3), p[9:12]
    j = d_jac(p)  # the data rows only: B's own Gauss–Newton matrix
    eig = np.abs(np.linalg.eigvalsh(j.T @ j))[::-1]
    diagnostics["jtj_singular_values"] = eig.tolist()
    diagnostics["jtj_rank"] = int(np.sum(eig > eig[0] * 1e-10))
    diagnostics["rotation_from_spd_deg"] = _rotation_from_spd_deg(d_u)
    if loss != "linear":
        diagnostics.update(_robust_diagnostics(fun(p), loss, threshold))
    offset, matrix = norm.physical(b_u, d_u)
    success = bool(result.success)
    message = "" if success else f"did not converge: {result.message}"
    diagnostics["converged"] = success
    if not success and on_limit == "accept" and result.status == 0 and np.isfinite(p).all():
        success = True
        message = (
            "stopped at the evaluation limit without converging (like fsolve's exit flag 0); "
            "the result is the last iterate"
        )
        warnings.warn(f"full-matrix LM: {message}", MagfitWarning, stacklevel=4)
    return Calibration(
        hard_iron_offset=offset,
        soft_iron_matrix=matrix,
        field_strength=norm.field,
        frame="full",
        residual_rms=norm.residual_rms(b_u, d_u),
        success=success,
        message=message,
        diagnostics=diagnostics,
    )


def _rotation_from_spd_deg(matrix: np.ndarray) -> float:
    """Angle of the rotation ``R`` in the polar decomposition ``W = R P``; degrees."""
    try:
        u, _, vt = np.linalg.svd(matrix)
    except np.linalg.LinAlgError:
        return math.nan
    r = u @ vt
    cos = (np.trace(r) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def never_raises(frame: str) -> Callable[[Callable[..., Calibration]], Callable[..., Calibration]]:
    """Turn a linear-algebra failure inside a fit into ``success=False`` with a message.

    Option errors (:class:`~magfit.core.errors.InputError`) still propagate: they are raised
    before any work.
    """

    def decorator(func: Callable[..., Calibration]) -> Callable[..., Calibration]:
        @functools.wraps(func)
        def wrapper(problem: FitProblem, **options: Any) -> Calibration:
            try:
                with np.errstate(all="ignore"):
                    return func(problem, **options)
            except (np.linalg.LinAlgError, FloatingPointError) as exc:
                return Calibration(
                    hard_iron_offset=np.full(3, np.nan),
                    soft_iron_matrix=np.full((3, 3), np.nan),
                    field_strength=problem.field_strength,
                    frame=frame,
                    success=False,
                    message=f"linear algebra failed during the fit: {exc}",
                )

        return wrapper

    return decorator


#: Options of B and nls-tri (and, with the gauge and limit rule, of C′).
COMMON_OPTIONS = (
    Option(
        "residual",
        "squared",
        str,
        "|D(y−b)|² − F² (B1, compressed) or |D(y−b)| − F",
        choices=RESIDUALS,
    ),
    Option(
        "init", "quadric", str, "starting point (mean = the paper's crude guess)", choices=INITS
    ),
    Option(
        "loss", "linear", str, "solver loss; a robust loss switches from LM to trf", choices=LOSSES
    ),
    f_scale(0.05),
    tol(1e-12),
    max_nfev(200),
)
#: B's rotation gauge: pinned to the start's rotation, or free.
GAUGE = Option(
    "gauge",
    "pin",
    str,
    "pin the rotation gauge of W to the start, or leave it free",
    choices=("pin", "free"),
)
#: What to do at the evaluation limit: fail, or accept the last iterate as fsolve does.
ON_LIMIT = Option(
    "on_limit",
    "fail",
    str,
    "at the evaluation limit: fail, or accept the last iterate (fsolve-like)",
    choices=("fail", "accept"),
)


# ---------------------------------------------------------------------- nls-full (B)
FULL_OPTIONS = (*COMMON_OPTIONS, GAUGE, ON_LIMIT)


@register(
    "nls-full",
    summary="paper Method B: 12-parameter full-matrix NLS (LM), analytic Jacobian",
    options=FULL_OPTIONS,
    min_samples=12,
    paper="B",
)
@never_raises("full")
def fit_nls_full(
    problem: FitProblem,
    *,
    residual: str,
    init: str,
    loss: str,
    f_scale: float,
    tol: float,
    max_nfev: int,
    gauge: str,
    on_limit: str,
) -> Calibration:
    r"""Full-matrix nonlinear least squares ``h = D (y − b)`` (Method B, §3.2).

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 12); ``field_strength`` or ``reference_magnitude`` is the
        target magnitude.
    residual : {"squared", "distance"}
        ``|D(y − b)|² − F²`` (B1, the paper; default, solved in the exact compressed form
        of :func:`design_r`, cost independent of N) or ``|D(y − b)| − F`` ([proposed],
        near-ML weighting, N-row problem).
    init : {"quadric", "sphere", "mean"}
        Starting point (§3.2.4); ``"mean"`` is the crude user guess the alias ``B`` uses.
    loss : {"linear", "huber", "cauchy", "soft_l1"}
        ``least_squares`` loss; a robust loss switches from LM to ``trf``.
    f_scale : float
        Robust soft margin as a fraction of the field strength (see module docstring).
    tol : float
        ``ftol = xtol = gtol`` of the solver.
    max_nfev : int
        Maximum number of residual evaluations.
    gauge : {"pin", "free"}
        ``"pin"`` (default) adds the three gauge rows of :func:`gauge_rows`, which vanish
        on the solution set, so that ``D`` keeps the rotation of its start and the
        result is reproducible; ``"free"`` leaves the rotation to the solver path (and to
        rounding noise), see :func:`fit_full_normalised`.
    on_limit : {"fail", "accept"}
        What to do when the solver stops at ``max_nfev``: report ``success=False``
        (default) or, like MATLAB ``fsolve`` (exit flag 0), return the last iterate with a
        :class:`~magfit.core.errors.MagfitWarning` (the alias ``B`` does this, as the paper used
        fsolve's result).

    Returns
    -------
    Calibration
        Frame ``"full"`` (as returned). ``diagnostics``: ``solver``, ``iterations``
        (Jacobian evaluations), ``nfev``, ``njev``, ``cost`` (½Σr², physical units),
        ``status``, ``solver_message``, ``init_used``, ``jtj_singular_values`` and
        ``jtj_rank`` (9: the 3-dimensional rotation gauge), ``rotation_from_spd_deg``;
        with a robust loss ``downweighted`` (count), ``downweighted_fraction``,
        ``downweighted_indices``, ``min_weight``.
    """
    norm = normalise(problem)
    matrix0, offset0, used = initial_guess(norm, init)
    diagnostics: dict = {"init_used": used}
    return fit_full_normalised(
        norm,
        matrix0,
        offset0,
        residual=residual,
        loss=loss,
        f_scale=float(f_scale),
        tol=float(tol),
        max_nfev=int(max_nfev),
        diagnostics=diagnostics,
        gauge=gauge,
        on_limit=on_limit,
    )


add_alias(
    "B",
    "nls-full",
    {"residual": "squared", "init": "mean", "on_limit": "accept"},
    "paper Method B: fsolve-like LM on |D(y-b)|^2 - F^2 from the crude start (mean, RMS radius)",
)


# ---------------------------------------------------------------------- nls-tri
@register(
    "nls-tri",
    summary="corrected Method D: 9-parameter lower-triangular NLS (sum of squares)",
    options=COMMON_OPTIONS,
    min_samples=9,
)
@never_raises("sensor")
def fit_nls_tri(
    problem: FitProblem,
    *,
    residual: str,
    init: str,
    loss: str,
    f_scale: float,
    tol: float,
    max_nfev: int,
) -> Calibration:
    r"""Lower-triangular nonlinear least squares ``h = L (y − b)`` (§3.4.2, D-correct).

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 9).
    residual, init, loss, f_scale, tol, max_nfev
        As for :func:`fit_nls_full`; ``residual="squared"`` is eq. (D2).

    Returns
    -------
    Calibration
        Frame ``"sensor"`` (``W`` lower triangular, positive diagonal). Diagnostics as for
        :func:`fit_nls_full` without the gauge entries (this model has none).
    """
    norm = normalise(problem)
    matrix0, offset0, used = initial_guess(norm, init)
    diagnostics: dict = {"init_used": used}
    squared = residual == "squared"
    u, ref = norm.u, norm.ref
    method = "lm" if loss == "linear" else "trf"
    threshold = float(f_scale) * (2.0 if squared else 1.0)
    try:
        lower0 = lower_triangular_part(matrix0)
    except np.linalg.LinAlgError:
        return _failed(norm, "sensor", "initial matrix is singular", diagnostics)
    p0 = np.r_[lower0[_TRI_ROWS, _TRI_COLS], offset0]

    def fun(p: np.ndarray) -> np.ndarray:
        return tri_residual(p, u, ref, squared)

    def jac(p: np.ndarray) -> np.ndarray:
        return tri_jacobian(p, u, ref, squared)

    compress = squared and loss == "linear"
    if compress:
        s_fun, s_jac = _compressed(design_r(u, norm.ref2), _TRI_BASIS, 9)
    else:
        s_fun, s_jac = fun, jac
    diagnostics["compressed"] = compress
    result, error = solve(
        s_fun,
        s_jac,
        p0,
        method=method,
        loss=loss,
        f_scale=threshold,
        tol=float(tol),
        max_nfev=int(max_nfev),
    )
    if result is None:
        return _failed(norm, "sensor", error, diagnostics)
    diagnostics.update(_solver_diagnostics(result, method, 2 if squared else 1, norm.field))
    p = result.x
    lower = _tri_matrix(p)
    signs = np.where(np.diag(lower) < 0, -1.0, 1.0)  # row-sign gauge → positive diagonal
    lower = signs[:, None] * lower
    offset_u = p[6:9]
    if loss != "linear":
        diagnostics.update(_robust_diagnostics(fun(p), loss, threshold))
    offset, matrix = norm.physical(offset_u, lower)
    success = bool(result.success) and bool(np.all(np.diag(lower) > 0))
    if not result.success:
        message = f"did not converge: {result.message}"
    elif not success:
        message = "the fitted triangular matrix is singular (a zero diagonal entry)"
    else:
        message = ""
    return Calibration(
        hard_iron_offset=offset,
        soft_iron_matrix=matrix,
        field_strength=norm.field,
        frame="sensor",
        residual_rms=norm.residual_rms(offset_u, lower),
        success=success,
        message=message,
        diagnostics=diagnostics,
    )


# ---------------------------------------------------------------------- nls-sum (D), D′
#: Options of the paper's D and D′.
SUM_OPTIONS = (
    Option("init", "mean", str, "starting point", choices=INITS),
    Option(
        "solver",
        "trf",
        str,
        "least_squares method for the one summed equation",
        choices=SUM_SOLVERS,
    ),
    tol(1e-8),
    max_nfev(200),
)

_D_NOTE = (
    "Method {name} as published minimises the signed sum of the per-sample errors: one "
    "equation for {n} unknowns, so any point with E = 0 is a solution and the result stays "
    "near its initial guess (returned_initial_guess={flag}); use {better} for a real fit"
)


def _sum_common(
    problem: FitProblem, init: str, solver: str, tol: Any, max_nfev: Any
) -> tuple[Normalised, np.ndarray, np.ndarray, dict]:
    norm = normalise(problem)
    matrix0, offset0, used = initial_guess(norm, init)
    return norm, matrix0, offset0, {"init_used": used}


def _sum_finish(
    norm: Normalised,
    result: Any,
    p0: np.ndarray,
    offset_u: np.ndarray,
    matrix_u: np.ndarray,
    e0: float,
    frame: str,
    diagnostics: dict,
    solver: str,
    note: tuple[str, int, str],
) -> Calibration:
    diagnostics.update(_solver_diagnostics(result, solver, 2, norm.field))
    step = float(np.linalg.norm(result.x - p0))
    returned_init = step <= 1e-6 * (1.0 + float(np.linalg.norm(p0)))
    v = (norm.u - offset_u) @ matrix_u.T
    per_sample = np.einsum("ij,ij->i", v, v) - norm.ref2
    diagnostics.update(
        {
            "summed_error_initial": e0 * norm.field**2,
            "summed_error_final": float(result.fun[0]) * norm.field**2,
            "step_norm": step,
            "returned_initial_guess": bool(returned_init),
            "per_sample_rms": float(np.sqrt(np.mean(per_sample**2))) * norm.field**2,
        }
    )
    name, n, better = note
    offset, matrix = norm.physical(offset_u, matrix_u)
    success = bool(result.success)
    message = _D_NOTE.format(name=name, n=n, flag=returned_init, better=better)
    if not success:
        message = f"did not converge: {result.message}; " + message
    return Calibration(
        hard_iron_offset=offset,
        soft_iron_matrix=matrix,
        field_strength=norm.field,
        frame=frame,
        residual_rms=norm.residual_rms(offset_u, matrix_u),
        success=success,
        message=message,
        diagnostics=diagnostics,
    )


@register(
    "nls-sum",
    summary="paper Method D as published: signed summed error, 9 parameters (ill-posed)",
    options=SUM_OPTIONS,
    min_samples=9,
    paper="D",
    recovers="none",
)
@never_raises("sensor")
def fit_nls_sum(
    problem: FitProblem,
    *,
    init: str,
    solver: str,
    tol: float,
    max_nfev: int,
) -> Calibration:
    r"""Method D as published: ``E(p) = Σ_k F_k(p)`` solved as one equation (§3.4.3).

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 9).
    init : {"mean", "quadric", "sphere"}
        Initial guess (default the crude one: mean offset, RMS radius, angles 0).
    solver : {"trf", "dogbox"}
        ``least_squares`` trust-region method (LM cannot take one residual).
    tol : float
        ``ftol = xtol = gtol``.
    max_nfev : int
        Maximum number of residual evaluations.

    Returns
    -------
    Calibration
        Frame ``"sensor"``. ``diagnostics``: solver entries as for :func:`fit_nls_full`
        plus ``summed_error_initial``/``summed_error_final`` (E in field units²),
        ``step_norm`` (normalised parameter change), ``returned_initial_guess`` and
        ``per_sample_rms`` (RMS of ``F_k`` in field units²). Reproduction only: the result
        is (near) its initial guess by construction.
    """
    norm, matrix0, offset0, diagnostics = _sum_common(problem, init, solver, tol, max_nfev)
    try:
        lower0 = lower_triangular_part(matrix0)
    except np.linalg.LinAlgError:
        return _failed(norm, "sensor", "initial matrix is singular", diagnostics)
    k0 = np.linalg.inv(lower0)  # K = L⁻¹, lower triangular with positive diagonal
    s0 = np.linalg.norm(k0, axis=1)
    rho0 = math.atan2(k0[1, 0], k0[1, 1])
    lam0 = math.asin(float(np.clip(k0[2, 0] / s0[2], -1.0, 1.0)))
    phi0 = math.atan2(k0[2, 1], k0[2, 2])
    p0 = np.r_[s0, rho0, phi0, lam0, offset0]
    u, ref2 = norm.u, norm.ref2

    def fun(p: np.ndarray) -> np.ndarray:
        return _angle_sum(p, u, ref2)

    def jac(p: np.ndarray) -> np.ndarray:
        return _angle_sum_jacobian(p, u, ref2)

    try:
        e0 = float(fun(p0)[0])
    except np.linalg.LinAlgError:
        return _failed(norm, "sensor", "initial matrix is singular", diagnostics)
    result, error = solve(fun, jac, p0, method=solver, tol=float(tol), max_nfev=int(max_nfev))
    if result is None:
        return _failed(norm, "sensor", error, diagnostics)
    try:
        lower = np.linalg.inv(_angle_matrix(result.x))
    except np.linalg.LinAlgError:
        return _failed(norm, "sensor", "the fitted K is singular", diagnostics)
    lower = np.tril(lower)
    lower = np.where(np.diag(lower) < 0, -1.0, 1.0)[:, None] * lower
    return _sum_finish(
        norm,
        result,
        p0,
        result.x[6:9],
        lower,
        e0,
        "sensor",
        diagnostics,
        solver,
        ("D", 9, "nls-tri"),
    )


add_alias("D", "nls-sum", {}, "paper Method D as published (signed summed error; ill-posed)")


@register(
    "nls-sum-full",
    summary="paper Method D': full-matrix model with D's signed summed error (ill-posed)",
    options=SUM_OPTIONS,
    min_samples=12,
    paper="D'",
    recovers="none",
)
@never_raises("full")
def fit_nls_sum_full(
    problem: FitProblem,
    *,
    init: str,
    solver: str,
    tol: float,
    max_nfev: int,
) -> Calibration:
    r"""Method D′ (§3.5): ``E(p) = Σ_k (|D(y_k − b)|² − |H_k|²)`` with a full ``D``.

    Parameters
    ----------
    problem, init, solver, tol, max_nfev
        As for :func:`fit_nls_sum`.

    Returns
    -------
    Calibration
        Frame ``"full"``; diagnostics as for :func:`fit_nls_sum`.
    """
    norm, matrix0, offset0, diagnostics = _sum_common(problem, init, solver, tol, max_nfev)
    u, ref = norm.u, norm.ref

    def fun(p: np.ndarray) -> np.ndarray:
        return np.array([np.sum(full_residual(p, u, ref, True))])

    def jac(p: np.ndarray) -> np.ndarray:
        return full_jacobian(p, u, ref, True).sum(axis=0)[None, :]

    p0 = np.r_[matrix0.ravel(), offset0]
    e0 = float(fun(p0)[0])
    result, error = solve(fun, jac, p0, method=solver, tol=float(tol), max_nfev=int(max_nfev))
    if result is None:
        return _failed(norm, "full", error, diagnostics)
    p = result.x
    return _sum_finish(
        norm,
        result,
        p0,
        p[9:12],
        p[:9].reshape(3, 3),
        e0,
        "full",
        diagnostics,
        solver,
        ("D'", 12, "nls-full"),
    )


add_alias("Dp", "nls-sum-full", {}, "paper Method D' (full matrix, signed summed error)")
add_alias("D'", "nls-sum-full", {}, "paper Method D' (full matrix, signed summed error)")
