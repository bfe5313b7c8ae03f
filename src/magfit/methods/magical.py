r"""MAG.I.C.AL alternating least squares (Papafotis & Sotiriadis 2019), docs/theory.md §4.5.

Model
    ``y_k = T h_k + o + ε_k``, ``|h_k| = F``, full ``T`` (12 parameters: 9 + 3), eq. 0.1.
Iteration (eq. MG) [reconstructed from the paper's abstract and an independent
implementation; verified to converge]
    On pre-conditioned samples ``u = (y − μ)/s`` (§2.2) with target radius 1, start from
    ``T = I``, ``o = 0`` (= ``T = (rms|y − ȳ|/F)·I``, ``o = ȳ`` in raw units) and repeat

    1. ``h_k = T⁻¹(u_k − o) / |T⁻¹(u_k − o)|`` (project onto the unit sphere),
    2. ``[T o] = argmin Σ |u_k − T h_k − o|²`` (linear LS, 12 unknowns, 4×4 normal matrix),

    until ``|ΔT|/|T| < tol`` (Frobenius norm) or ``max_iter``. Every step is linear and
    cheap. The cost is the exact-ML cost (ML1 of §4.4) evaluated at the projected
    directions.
Frame
    The alternation leaves the rotation gauge near its initial guess; the result
    ``W = T⁻¹`` is post-processed to the SPD frame (§2.1, polar decomposition
    ``W = R P`` → ``P``). The rotation ``R`` (the solver's own frame relative to the
    SPD frame) is kept in ``diagnostics["rotation_to_spd"]`` (3×3, ``W_full = R W_spd``)
    and its angle in ``diagnostics["rotation_angle_deg"]``.
Minimum data
    12 samples, not on one plane.
"""

from __future__ import annotations

import math

import numpy as np

from magfit.core.calibration import Calibration, spd_part
from magfit.core.errors import InputError
from magfit.methods.lsq import normalise
from magfit.methods.options import Option, max_iter
from magfit.methods.problem import FitProblem
from magfit.methods.registry import register

__all__ = ["fit_magical", "magical_iterations"]


def magical_iterations(
    u: np.ndarray, max_iter: int = 2000, tol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    r"""Run the alternation on samples ``u`` (target radius 1).

    Parameters
    ----------
    u : ndarray, shape (N, 3)
        Pre-conditioned samples (unit RMS radius about their mean).
    max_iter : int
        Maximum number of iterations.
    tol : float
        Stop when ``|ΔT|_F / |T|_F < tol``.

    Returns
    -------
    T : ndarray, shape (3, 3)
    o : ndarray, shape (3,)
    iterations : int
    converged : bool
    """
    t = np.eye(3)
    o = np.zeros(3)
    design = np.empty((len(u), 4))
    design[:, 3] = 1.0
    for it in range(1, max_iter + 1):
        h = (u - o) @ np.linalg.inv(t).T
        norm = np.linalg.norm(h, axis=1)
        if np.any(norm == 0) or not np.all(np.isfinite(norm)):
            return t, o, it, False
        design[:, :3] = h / norm[:, None]
        gram = design.T @ design
        sol = np.linalg.solve(gram, design.T @ u)  # (4, 3): rows Tᵀ, oᵀ
        t_new, o = sol[:3].T, sol[3]
        change = np.linalg.norm(t_new - t) / np.linalg.norm(t_new)
        t = t_new
        if change < tol:
            return t, o, it, True
    return t, o, max_iter, False


OPTIONS = (
    max_iter(2000),
    Option(
        "tol",
        1e-12,
        float,
        "relative change of T that ends the iteration",
        low=0,
        low_open=True,
        unit="relative",
    ),
)


@register(
    "magical",
    summary="MAG.I.C.AL alternating least squares (full T), reported in the SPD frame",
    options=OPTIONS,
    min_samples=12,
)
def fit_magical(problem: FitProblem, *, max_iter: int, tol: float) -> Calibration:
    r"""MAG.I.C.AL alternating least-squares calibration.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 12).
    max_iter : int
        Maximum iterations (default 2000).
    tol : float
        Relative change of ``T`` that ends the iteration (default 1e-12).

    Returns
    -------
    Calibration
        Frame ``"spd"``; diagnostics ``iterations``, ``converged``, ``rotation_to_spd``,
        ``rotation_angle_deg``. ``success`` is false (with a message) when the iteration
        did not converge or ``T`` is singular or a reflection.
    """
    from scipy.spatial.transform import Rotation

    if max_iter < 1:
        raise InputError(f"option 'max_iter' must be positive, got {max_iter!r}")
    if not (math.isfinite(tol) and tol > 0):
        raise InputError(f"option 'tol' must be positive, got {tol!r}")
    norm = normalise(problem, references=False)
    try:
        t, o_u, iterations, converged = magical_iterations(norm.u, max_iter, tol)
    except np.linalg.LinAlgError:
        t, o_u, iterations, converged = np.full((3, 3), np.nan), np.zeros(3), 0, False
    diagnostics: dict = {"iterations": iterations, "converged": converged}
    det = np.linalg.det(t) if np.all(np.isfinite(t)) else math.nan
    if not det > 0:
        message = "magical: T is singular or a reflection"
        return norm.calibration(o_u, None, success=False, message=message, diagnostics=diagnostics)
    w_full = np.linalg.inv(t)
    w_spd = spd_part(w_full)
    rot = w_full @ np.linalg.inv(w_spd)
    u_, _, vt = np.linalg.svd(rot)
    rot = u_ @ vt
    diagnostics["rotation_to_spd"] = rot.tolist()
    diagnostics["rotation_angle_deg"] = math.degrees(Rotation.from_matrix(rot).magnitude())
    return norm.calibration(
        o_u,
        w_spd,
        success=converged,
        message="" if converged else f"magical: no convergence in {max_iter} iterations",
        diagnostics=diagnostics,
    )
