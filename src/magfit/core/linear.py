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

from magfit.core.numeric import CHUNK, centre_and_scatter, row_norms

__all__ = [
    "CHUNK",
    "centre_and_scatter",
    "gram_lstsq",
    "lstsq_rows",
    "precondition",
    "quadric_to_ellipsoid",
    "row_norms",
]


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
    mu, scatter = centre_and_scatter(mag)
    return mu, float(np.sqrt(np.trace(scatter) / len(mag)))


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


def gram_lstsq(
    mag: np.ndarray,
    mu: np.ndarray,
    scale: float,
    build_t: Callable[[np.ndarray, np.ndarray], None],
    ncols: int,
    qr_build: Callable[[np.ndarray], np.ndarray] | None = None,
    centred_t: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    r"""Least squares through the Gram matrix of the augmented design, with a QR fallback.

    The design is built column-major (``build_t(uT, out)`` fills ``out``, shape
    ``(ncols + 1, n)``, from ``uT = (y − μ)ᵀ/s``, shape (3, n)) and reduced chunk by chunk
    to the ``(ncols + 1)²`` Gram matrix — the sufficient statistic a streaming fit keeps
    (``ALGORITHMS.md`` §4.7). When the design is ill-conditioned (condition number above
    1e5, where squaring it in the normal equations would cost accuracy) the solve is
    redone by stacked QR through ``qr_build`` (row-major builder for :func:`lstsq_rows`).
    ``centred_t`` — ``(y − μ)ᵀ`` when already computed (one chunk only) — saves a pass.

    Returns
    -------
    theta : ndarray, shape (ncols,)
    condition : float
        2-norm condition number of the design matrix.
    """
    gram = np.zeros((ncols + 1, ncols + 1))
    block = np.empty((ncols + 1, min(CHUNK, len(mag))))
    for start in range(0, len(mag), CHUNK):
        chunk = mag[start : start + CHUNK]
        if centred_t is not None and len(mag) <= CHUNK:
            ut = centred_t / scale
        else:
            ut = (chunk.T - mu[:, None]) / scale
        out = block[:, : len(chunk)]
        build_t(ut, out)
        gram += out @ out.T
    ata = gram[:ncols, :ncols]
    eig = np.linalg.eigvalsh(ata)
    condition = float(np.sqrt(eig[-1] / eig[0])) if eig[0] > 0 else float("inf")
    if condition < 1e5:
        return np.linalg.solve(ata, gram[:ncols, ncols]), condition
    if qr_build is None:
        return np.linalg.lstsq(ata, gram[:ncols, ncols], rcond=None)[0], condition
    theta, _, condition = lstsq_rows((mag - mu) / scale, qr_build, ncols)
    return theta, condition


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
    if not (np.isfinite(lam).all() and lam.all()):
        return (
            np.full(3, np.nan),
            np.full((3, 3), np.nan),
            np.full(3, np.nan),
            "degenerate quadric (a zero eigenvalue): not an ellipsoid",
        )
    q = float(np.sum(sp * sp / (4.0 * lam)) - j)
    ratios = lam / q if q != 0 else np.full(3, np.nan)
    if not np.isfinite(ratios).all():
        return (
            np.full(3, np.nan),
            np.full((3, 3), np.nan),
            ratios,
            "degenerate quadric (a zero eigenvalue): not an ellipsoid",
        )
    b_a = sp / (2.0 * lam)
    offset = -p @ b_a
    if ratios.min() > 0:
        matrix = (p * np.sqrt(ratios)) @ p.T
        return offset, 0.5 * (matrix + matrix.T), ratios, ""
    kind = "an imaginary ellipsoid" if ratios.max() < 0 else "a hyperboloid"
    return (
        offset,
        np.full((3, 3), np.nan),
        ratios,
        f"the fitted quadric is {kind} (λ/q = {np.array2string(ratios, precision=3)}), "
        "not an ellipsoid",
    )
