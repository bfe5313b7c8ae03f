r"""Linear-algebra building blocks shared by the algebraic fits.

* :func:`precondition` — centre and scale (``ALGORITHMS.md`` §2.2).
* :func:`lstsq_rows` — least squares over design rows built chunk by chunk and reduced by
  stacked QR, so a million samples never materialise the full design matrix (memory stays
  a few times one chunk) and accuracy is that of QR, not of the normal equations.
* :func:`quadric_to_ellipsoid` — the paper's eigendecomposition route (eqs. 9–12,
  ``ALGORITHMS.md`` §3.1.3) from quadric coefficients to ``(o, W)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg import solve_triangular

__all__ = ["precondition", "lstsq_rows", "quadric_to_ellipsoid", "CHUNK"]

#: Rows per chunk when building design matrices.
CHUNK = 65536


def precondition(mag: np.ndarray) -> tuple[np.ndarray, float]:
    r"""Centre ``μ`` (sample mean) and scale ``s`` (RMS of ``|y − μ|``) of the samples.

    Parameters
    ----------
    mag : ndarray, shape (N, 3)

    Returns
    -------
    mu : ndarray, shape (3,)
    s : float
        Positive; ``u = (y − μ)/s`` has unit RMS radius.
    """
    mu = mag.mean(axis=0)
    d = mag - mu
    s = float(np.sqrt(np.einsum("ij,ij->", d, d) / len(mag)))
    return mu, s


def lstsq_rows(
    u: np.ndarray, build: Callable[[np.ndarray], np.ndarray], ncols: int
) -> tuple[np.ndarray, float, float]:
    r"""Solve ``min |A θ − r|`` where ``[A | r] = build(u)`` row block by row block.

    Parameters
    ----------
    u : ndarray, shape (N, 3)
        (Pre-conditioned) samples.
    build : callable
        Maps a chunk of ``u`` (shape (n, 3)) to its augmented design block, shape
        ``(n, ncols + 1)``, the last column being the right-hand side.
    ncols : int
        Number of unknowns.

    Returns
    -------
    theta : ndarray, shape (ncols,)
    residual_norm : float
        ``|A θ − r|``.
    condition : float
        2-norm condition number of ``A`` (from its triangular factor).
    """
    r = None
    for start in range(0, len(u), CHUNK):
        block = build(u[start : start + CHUNK])
        if r is not None:
            block = np.vstack((r, block))
        r = np.linalg.qr(block, mode="r")
    r11 = r[:ncols, :ncols]
    sv = np.linalg.svd(r11, compute_uv=False)
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    if not np.isfinite(condition) or condition > 1e15:
        theta = np.linalg.lstsq(r11, r[:ncols, ncols], rcond=None)[0]
    else:
        theta = solve_triangular(r11, r[:ncols, ncols])
    resid = float(abs(r[ncols, ncols])) if r.shape[0] > ncols else 0.0
    return theta, resid, condition


def quadric_to_ellipsoid(
    a_q: np.ndarray, s: np.ndarray, j: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    r"""Centre and SPD correction of the quadric ``yᵀA_q y + s y + j = 0``.

    The paper's route (eqs. 9–12): ``A_q = P Λ Pᵀ``; ``s' = s P``; complete the square,
    ``q = Σ s'ᵢ²/(4λᵢ) − j``; offset in the eigen frame ``b_A = s'ᵢ/(2λᵢ)``;
    ``G = diag(sqrt(λᵢ/q))``; then ``W = P G Pᵀ`` and ``o = −P b_A`` so that
    ``|W (y − o)| = 1`` on the surface.

    Parameters
    ----------
    a_q : ndarray, shape (3, 3)
        Symmetric quadric matrix.
    s : ndarray, shape (3,)
        Linear coefficients.
    j : float
        Constant term.

    Returns
    -------
    offset : ndarray, shape (3,)
    matrix : ndarray, shape (3, 3)
        SPD ``W`` for a unit sphere; NaN-filled when the quadric is no real ellipsoid.
    ratios : ndarray, shape (3,)
        ``λᵢ/q``; all positive exactly when the quadric is a real ellipsoid.
    message : str
        Empty for an ellipsoid, otherwise what the quadric is.
    """
    lam, p = np.linalg.eigh(0.5 * (a_q + a_q.T))
    sp = s @ p
    with np.errstate(divide="ignore", invalid="ignore"):
        q = float(np.sum(sp * sp / (4.0 * lam)) - j)
        ratios = lam / q
    if not np.all(np.isfinite(ratios)) or np.any(lam == 0):
        return (
            np.full(3, np.nan),
            np.full((3, 3), np.nan),
            ratios,
            "degenerate quadric (a zero eigenvalue): not an ellipsoid",
        )
    b_a = sp / (2.0 * lam)
    offset = -p @ b_a
    if np.all(ratios > 0):
        matrix = (p * np.sqrt(ratios)) @ p.T
        return offset, 0.5 * (matrix + matrix.T), ratios, ""
    kind = "an imaginary ellipsoid" if np.all(ratios < 0) else "a hyperboloid"
    return (
        offset,
        np.full((3, 3), np.nan),
        ratios,
        f"the fitted quadric is {kind} (λ/q = {np.array2string(ratios, precision=3)}), "
        "not an ellipsoid",
    )
