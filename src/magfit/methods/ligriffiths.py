r"""Li & Griffiths ellipsoid-specific least squares, docs/theory.md §4.3.

Model
    Quadric ``a x² + b y² + c z² + 2f yz + 2g xz + 2h xy + 2p x + 2q y + 2r z + d = 0``,
    ``v = [a, b, c, f, g, h, p, q, r, d]``, minimised as ``Σ (D_k v)²`` subject to
    ``kJ − I² = 1`` with ``I = a + b + c``, ``J = ab + bc + ca − f² − g² − h²`` (eq. LG).
    For ``k = 4`` the constraint guarantees an ellipsoid: the fit never returns a
    hyperboloid (Q. Li, J. G. Griffiths, "Least squares ellipsoid specific fitting",
    Proc. Geometric Modeling and Processing 2004) [confirmed formulation, re-derived].
Solution
    The linear/constant block is eliminated from the scatter matrix of the reordered
    design ``[2x, 2y, 2z, 1 | x², y², z², 2yz, 2xz, 2xy]`` (Schur complement
    ``S̃ = S11 − S12 S22⁻¹ S12ᵀ``; for an ill-conditioned design, condition > 1e5, from a
    stacked QR instead, ``S̃ = R₁₁ᵀR₁₁``); ``v1`` is
    the generalized eigenvector of ``(S̃, C1)`` with ``v1ᵀC1v1 > 0`` (the only positive
    eigenvalue), ``v2 = −S22⁻¹ S12ᵀ v1``. Samples are pre-conditioned (§2.2).
Larger k [proposed, after Li & Griffiths' bisection]
    Ellipsoids with an axis ratio above about 2 violate ``4J − I² > 0``; the ``k = 4`` fit is
    then a biased, rounder ellipsoid. When the unconstrained (total-LS) quadric is an
    ellipsoid with ``I²/J > k``, the fit is repeated with ``k = 1.01·I²/J``, or,
    if that is no ellipsoid, with the largest ``k`` found by bisection that still gives
    one (``k_search=True``, default), never above ``k_max`` (default 16).
    ``diagnostics["k"]`` is the value used.
Conversion
    ``A_q = [[a,h,g],[h,b,f],[g,f,c]]``, ``s = 2[p,q,r]``, ``j = d`` through
    :func:`magfit.core.linear.quadric_to_ellipsoid` (frame ``"spd"``).
Minimum data
    10 samples, not on one plane (planar rank deficiency is not cured by the constraint).
"""

from __future__ import annotations

import math

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.linear import QuadricDesign, chunked_gram, design_r_factor, quadric_to_ellipsoid
from magfit.methods.lsq import Normalised, normalise
from magfit.methods.nxp import GRAM_CONDITION_LIMIT
from magfit.methods.options import Option
from magfit.methods.problem import FitProblem
from magfit.methods.registry import register

__all__ = ["constraint_matrix", "fit_li_griffiths", "li_griffiths_solve", "li_griffiths_vector"]


#: The reordered design ``[2x, 2y, 2z, 1 | x², y², z², 2yz, 2xz, 2xy]`` of eq. (LG): the
#: quadric design's columns, linear block first (eliminated by the Schur complement), the
#: quadratic block in the paper's ``v = [a, b, c, f, g, h]`` order, scaled.
DESIGN = QuadricDesign(columns=(6, 7, 8, 9, 0, 1, 2, 5, 4, 3), scale=(2, 2, 2, 1, 1, 1, 1, 2, 2, 2))


def constraint_matrix(k: float) -> np.ndarray:
    r"""``C1`` (6×6) with ``v1ᵀ C1 v1 = kJ − I²`` for ``v1 = [a, b, c, f, g, h]``."""
    import scipy.linalg

    c = k / 2.0 - 1.0
    top = np.full((3, 3), c) - (1.0 + c) * np.eye(3)
    return scipy.linalg.block_diag(top, -k * np.eye(3))


def li_griffiths_vector(s_tilde: np.ndarray, v2_map: np.ndarray, k: float) -> np.ndarray | None:
    r"""Quadric ``v`` (10, order of eq. LG) for constraint parameter ``k``.

    Parameters
    ----------
    s_tilde : ndarray, shape (6, 6)
        Schur complement ``S11 − S12 S22⁻¹ S12ᵀ``.
    v2_map : ndarray, shape (4, 6)
        ``−S22⁻¹ S12ᵀ`` (gives ``v2`` from ``v1``).
    k : float

    Returns
    -------
    ndarray, shape (10,) or None
        ``None`` when no eigenvector satisfies the constraint (degenerate data).
    """
    import scipy.linalg

    c1 = constraint_matrix(k)
    lam, vec = scipy.linalg.eig(s_tilde, c1)
    best, best_val = None, math.inf
    for i in range(6):
        v1 = np.real(vec[:, i])
        if not np.all(np.isfinite(v1)) or abs(np.imag(lam[i])) > 1e-9 * (1 + abs(lam[i])):
            continue
        form = float(v1 @ c1 @ v1)
        if form <= 0:
            continue
        val = float(v1 @ s_tilde @ v1) / form
        if val < best_val:
            best, best_val = v1, val
    if best is None:
        return None
    return np.r_[best, v2_map @ best]


def _schur(
    u: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Schur complement, ``v2`` map and design condition (Gram path, else stacked QR) of the
    design of ``u`` (N, 3), its rows scaled by ``√weights`` (N,) when given."""
    import scipy.linalg

    if weights is None:
        x, build_t, build = u, DESIGN.rows_t, DESIGN.rows
    else:
        x = np.c_[u, np.sqrt(weights)]

        def build_t(xt: np.ndarray, out: np.ndarray) -> np.ndarray:
            DESIGN.rows_t(xt[:3], out)
            out *= xt[3]
            return out

        def build(chunk: np.ndarray) -> np.ndarray:
            return DESIGN.rows(chunk[:, :3]) * chunk[:, 3:4]

    gram = chunked_gram(x, build_t, DESIGN.size)
    lam = np.linalg.eigvalsh(gram)
    cond = float(np.sqrt(lam[-1] / lam[1])) if lam[1] > 0 else math.inf
    if cond < GRAM_CONDITION_LIMIT:
        s22, s21, s11 = gram[:4, :4], gram[:4, 4:], gram[4:, 4:]
        v2_map = -np.linalg.solve(s22, s21)
        s_tilde = s11 + s21.T @ v2_map
    else:
        r = design_r_factor(x, build)
        if r.shape[0] < 10:
            r = np.vstack((r, np.zeros((10 - r.shape[0], 10))))
        r22, r21, r11 = r[:4, :4], r[:4, 4:], r[4:10, 4:]
        v2_map = -scipy.linalg.solve_triangular(r22, r21)
        s_tilde = r11.T @ r11
    return 0.5 * (s_tilde + s_tilde.T), v2_map, cond


def _convert(v: np.ndarray):
    a, b, c, f, g, h, p, q, r, d = v
    a_q = np.array([[a, h, g], [h, b, f], [g, f, c]])
    return quadric_to_ellipsoid(a_q, 2.0 * np.array([p, q, r]), float(d))


def _ij(v1: np.ndarray) -> tuple[float, float]:
    a, b, c, f, g, h = v1
    return a + b + c, a * b + b * c + c * a - f * f - g * g - h * h


OPTIONS = (
    Option("k", 4.0, float, "constraint parameter (4: every solution is an ellipsoid)", low=4.0),
    Option("k_search", True, bool, "search a larger k for elongated ellipsoids"),
    Option("k_max", 16.0, float, "largest k the search may use (must be >= k)", low=4.0),
)


@register(
    "li-griffiths",
    summary="Li & Griffiths ellipsoid-specific LS (never a hyperboloid), pre-conditioned",
    options=OPTIONS,
    min_samples=10,
)
def fit_li_griffiths(problem: FitProblem, *, k: float, k_search: bool, k_max: float) -> Calibration:
    r"""Ellipsoid-specific least-squares fit.

    Parameters
    ----------
    problem : FitProblem
        Validated samples (N ≥ 10).
    k : float
        Constraint parameter (default 4: every solution is an ellipsoid); must be ≥ 4.
    k_search : bool
        Search larger ``k`` when the unconstrained fit is an ellipsoid outside the
        ``k`` constraint (elongated ellipsoids, axis ratio above ~2).
    k_max : float
        Largest ``k`` the search may use (default 16, axis ratios up to about 4; larger
        values let poorly covered data produce needle-like ellipsoids).

    Returns
    -------
    Calibration
        Frame ``"spd"``; diagnostics ``k``, ``k_searched``, ``shape_index``
        (``(4J − I²)/I²`` of the solution, > 0 inside the ``k = 4`` set),
        ``condition_number``.
    """
    if not (math.isfinite(k) and k >= 4.0):
        raise InputError(f"option 'k' must be a number >= 4, got {k!r}")
    if not (math.isfinite(k_max) and k_max >= k):
        raise InputError(f"option 'k_max' must be a number >= k, got {k_max!r}")
    norm = normalise(problem, references=False)
    offset_u, w_u, message, diagnostics = li_griffiths_solve(
        norm.u, k=k, k_search=k_search, k_max=k_max
    )
    if message:
        return _failure(norm, offset_u, diagnostics, message)
    return norm.calibration(offset_u, w_u, diagnostics=diagnostics)


def li_griffiths_solve(
    u: np.ndarray,
    *,
    k: float = 4.0,
    k_search: bool = True,
    k_max: float = 16.0,
    weights: np.ndarray | None = None,
) -> tuple[np.ndarray | None, np.ndarray | None, str, dict]:
    r"""The (weighted) Li–Griffiths ellipsoid of pre-conditioned samples.

    Parameters
    ----------
    u : ndarray, shape (N, 3)
        Pre-conditioned samples (unit-scale, §2.2).
    k, k_search, k_max
        As :func:`fit_li_griffiths` (not validated here).
    weights : ndarray, shape (N,), optional
        Non-negative weights of the squared algebraic residuals ``Σ w_k (D_k v)²``
        (default 1); a zero weight leaves the sample out.

    Returns
    -------
    offset : ndarray (3,) or None
    matrix : ndarray (3, 3) or None
        ``W`` mapping the ellipsoid onto the unit sphere, in the units of ``u``.
    message : str
        Empty on success, else why there is no ellipsoid.
    diagnostics : dict
        ``condition_number``, ``k``, ``k_searched``, ``shape_index``, ``lambda_over_q``
        (the last three once an eigenvector was found), ``note`` when ``k`` was raised.
    """
    s_tilde, v2_map, cond = _schur(u, weights)
    diagnostics: dict = {"condition_number": cond, "iterations": 0, "k_searched": False}
    v = li_griffiths_vector(s_tilde, v2_map, k)
    if v is None:
        return None, None, "no eigenvector satisfies the constraint", diagnostics
    k_used = k
    result = _convert(v)
    if k_search:
        # unconstrained (total-LS) quadric on the Schur complement
        v1_tls = np.linalg.eigh(s_tilde)[1][:, 0]
        i_tls, j_tls = _ij(v1_tls)
        tls_ok = not _convert(np.r_[v1_tls, v2_map @ v1_tls])[3]
        if tls_ok and j_tls > 0 and i_tls * i_tls / j_tls >= k:
            diagnostics["k_searched"] = True
            k_hi = min(1.01 * i_tls * i_tls / j_tls, k_max)
            cand = li_griffiths_vector(s_tilde, v2_map, k_hi)
            if cand is not None and not _convert(cand)[3]:
                v, k_used = cand, k_hi
            else:
                lo, hi = k, k_hi
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    cand = li_griffiths_vector(s_tilde, v2_map, mid)
                    if cand is not None and not _convert(cand)[3]:
                        lo, v = mid, cand
                    else:
                        hi = mid
                k_used = lo
            result = _convert(v)
    offset_u, w_u, ratios, message = result
    v1 = v[:6]
    diagnostics["k"] = float(k_used)
    i_v, j_v = _ij(v1)
    diagnostics["shape_index"] = float((4.0 * j_v - i_v * i_v) / (i_v * i_v)) if i_v else 0.0
    diagnostics["lambda_over_q"] = np.asarray(ratios).tolist()
    if message:
        return offset_u, None, message, diagnostics
    if diagnostics["k_searched"]:
        diagnostics["note"] = (
            f"the 4J - I^2 > 0 constraint excluded the data's ellipsoid; k raised to {k_used:.4g}"
        )
    return offset_u, w_u, "", diagnostics


def _failure(
    norm: Normalised, offset_u: np.ndarray | None, diagnostics: dict, message: str
) -> Calibration:
    message = f"li-griffiths: {message}"
    return norm.calibration(offset_u, None, success=False, message=message, diagnostics=diagnostics)
