"""Small numeric kernels used across magfit (fast on ``(N, 3)`` arrays)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import numpy as np

__all__ = [
    "CHUNK",
    "SYM_FLAT",
    "SYM_PAIRS",
    "UPPER_PAIRS",
    "all_finite",
    "calibrated_norms",
    "centre_and_scatter",
    "centred_chunks",
    "golden_minimum",
    "magnitude_rms",
    "robust_sigma",
    "row_norms",
    "symmetric_basis",
    "symmetric_matrix",
    "symmetric_values",
]

#: Rows per chunk of the kernels that work through large N (bounds memory). A chunk of
#: 16,384 samples stays in a core's cache: on 5,000,000 samples the Gram pass of
#: ``quadric`` took 0.14 s with it and 0.16-0.18 s with 32,768 or 65,536 (dev VM).
CHUNK = 16384

#: The one table of the six independent entries ``(i, j)`` of a symmetric 3×3 matrix
#: ``M``: the diagonal, then the upper off-diagonal entries row by row —
#: ``M₀₀, M₁₁, M₂₂, M₀₁, M₀₂, M₁₂``. It is the order of the quadric monomials
#: ``x², y², z², xy, xz, yz`` (:data:`magfit.core.linear.QUADRIC_TERMS`), of TWOSTEP's
#: ``E₁₁, E₂₂, E₃₃, E₁₂, E₁₃, E₂₃`` (docs/theory.md §3.3.1) and of the EKF state.
SYM_PAIRS: tuple[tuple[int, int], ...] = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
#: Row-major upper-triangle order ``M₀₀, M₀₁, M₀₂, M₁₁, M₁₂, M₂₂``, derived from
#: :data:`SYM_PAIRS` by sorting (the order of ``uncertainty.PARAM_NAMES`` and of ``ml``).
UPPER_PAIRS: tuple[tuple[int, int], ...] = tuple(sorted(SYM_PAIRS))
#: Positions of :data:`SYM_PAIRS` in a row-major raveled 3×3 matrix: ``[0, 4, 8, 1, 2, 5]``.
SYM_FLAT = np.array([3 * i + j for i, j in SYM_PAIRS])


def centre_and_scatter(
    mag: np.ndarray, keep_centred: bool = False
) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    r"""Sample mean ``μ`` (shape (3,)) and scatter matrix ``Σ (y − μ)(y − μ)ᵀ`` (3, 3).

    Computed with BLAS matrix products (several times faster than ``mean(axis=0)`` on
    ``(N, 3)`` arrays). Up to :data:`CHUNK` samples the mean comes first and the scatter
    is taken about it; with ``keep_centred`` the centred samples ``(y − μ)ᵀ`` (shape
    (3, N)) are then returned too. Beyond, one pass over the data, chunk by chunk, sums
    ``d = y − c`` and ``d dᵀ`` about the first chunk's mean ``c``, and
    ``Σ (y − μ)(y − μ)ᵀ = Σ d dᵀ − N δ δᵀ`` with ``δ = μ − c`` (small against the
    spread, as ``c`` is a mean of the same data). The memory beyond ``mag`` stays one
    chunk (fresh memory is slow to touch: a ones vector of 5,000,000 took 0.39 s on first
    use on the development VM), and the centred samples are not kept (``None``).
    """
    n = len(mag)
    if n <= CHUNK:
        mu = np.ones(n) @ mag / n if n else np.full(3, np.nan)
        d = np.array(mag.T, order="C")  # always a copy: fast rows
        d -= mu[:, None]
        return (mu, d @ d.T, d) if keep_centred else (mu, d @ d.T)
    ones = np.ones(CHUNK)
    centre = ones @ mag[:CHUNK] / CHUNK
    total = np.zeros(3)
    scatter = np.zeros((3, 3))
    for d in centred_chunks(mag, centre):
        total += d @ ones[: d.shape[1]]
        scatter += d @ d.T
    delta = total / n
    scatter -= n * np.outer(delta, delta)
    mu = centre + delta
    return (mu, scatter, None) if keep_centred else (mu, scatter)


def all_finite(x: np.ndarray) -> bool:
    r"""Whether every value of ``x`` (any shape, float) is finite, without a boolean array.

    The sum is finite only when every value is (a nan or an inf makes it nan or inf); an
    overflow of the sum is told apart by the exact test, chunk by chunk.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        if math.isfinite(float(np.sum(x))):
            return True
    flat = np.asarray(x).reshape(-1)
    return all(np.isfinite(flat[i : i + CHUNK]).all() for i in range(0, flat.size, CHUNK))


def robust_sigma(residual: np.ndarray) -> float:
    r"""1.4826 × the median absolute deviation about the median: the σ of the Gaussian part
    of ``residual`` (any shape, flattened), in its units."""
    r = np.asarray(residual, dtype=float)
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def row_norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of ``x`` (shape (N, 3)); shape (N,)."""
    return np.sqrt(np.einsum("ij,ij->i", x, x))


def centred_chunks(x: np.ndarray, centre: np.ndarray | None) -> Iterator[np.ndarray]:
    r"""``(x − centre)ᵀ`` of the rows of ``x`` (N, m), :data:`CHUNK` rows at a time.

    Each chunk, shape (m, ≤ :data:`CHUNK`), is written into one work array that the next
    chunk overwrites (never a view of ``x``, which is left unchanged): the memory beyond
    ``x`` is one chunk whatever N is. With ``centre=None`` the chunks are views ``xᵀ``
    of ``x`` itself (read them, do not write them).
    """
    if centre is None:
        for start in range(0, len(x), CHUNK):
            yield x[start : start + CHUNK].T
        return
    work = np.empty((x.shape[1], min(CHUNK, len(x))))
    for start in range(0, len(x), CHUNK):
        block = x[start : start + CHUNK]
        d = work[:, : len(block)]
        np.subtract(block.T, centre[:, None], out=d)
        yield d


def _norm_chunks(mag: np.ndarray, offset: np.ndarray, matrix: np.ndarray) -> Iterator[np.ndarray]:
    """``|W (y_k − o)|`` of the rows of ``mag`` (N, 3), :data:`CHUNK` rows at a time (each
    yielded array is new)."""
    for d in centred_chunks(mag, offset):
        m = matrix @ d
        yield np.sqrt(np.einsum("ij,ij->j", m, m))


def calibrated_norms(mag: np.ndarray, offset: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``|W (y_k − o)|`` for every row of ``mag`` (shape (N, 3)); shape (N,)."""
    out = np.empty(len(mag))
    start = 0
    for norms in _norm_chunks(mag, offset, matrix):
        out[start : start + len(norms)] = norms
        start += len(norms)
    return out


def magnitude_rms(mag: np.ndarray, offset: np.ndarray, matrix: np.ndarray, target: float) -> float:
    r"""RMS of ``|W (y_k − o)| − target`` over the rows of ``mag`` (N, 3), in the units of
    ``target``; memory of one chunk (no array of N values)."""
    total = 0.0
    for norms in _norm_chunks(mag, offset, matrix):
        norms -= target
        total += float(norms @ norms)
    return math.sqrt(total / len(mag)) if len(mag) else math.nan


def _pair_index(pairs: tuple[tuple[int, int], ...]) -> tuple[np.ndarray, np.ndarray]:
    return np.array([i for i, _ in pairs]), np.array([j for _, j in pairs])


def symmetric_basis(pairs: tuple[tuple[int, int], ...] = SYM_PAIRS) -> np.ndarray:
    r"""Basis matrices ``B_l = e_i e_jᵀ + e_j e_iᵀ`` (``e_i e_iᵀ`` on the diagonal).

    Parameters
    ----------
    pairs : tuple of (int, int)
        Entry order, :data:`SYM_PAIRS` (default) or :data:`UPPER_PAIRS`.

    Returns
    -------
    ndarray, shape (6, 3, 3)
        ``M = Σ_l m_l B_l`` for the values ``m`` of :func:`symmetric_values`.
    """
    rows, cols = _pair_index(pairs)
    basis = np.zeros((6, 3, 3))
    basis[np.arange(6), rows, cols] = 1.0
    basis[np.arange(6), cols, rows] = 1.0
    return basis


def symmetric_matrix(
    values: np.ndarray, pairs: tuple[tuple[int, int], ...] = SYM_PAIRS
) -> np.ndarray:
    r"""Symmetric matrices from their six independent entries.

    Parameters
    ----------
    values : ndarray, shape (..., 6)
        Entries in the order of ``pairs``.
    pairs : tuple of (int, int)
        :data:`SYM_PAIRS` (default) or :data:`UPPER_PAIRS`.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    values = np.asarray(values, dtype=float)
    rows, cols = _pair_index(pairs)
    out = np.empty((*values.shape[:-1], 3, 3))
    out[..., rows, cols] = values
    out[..., cols, rows] = values
    return out


def symmetric_values(
    matrix: np.ndarray, pairs: tuple[tuple[int, int], ...] = SYM_PAIRS
) -> np.ndarray:
    r"""The six entries ``M_ij`` (order ``pairs``) of matrices ``M``, shape (..., 3, 3) → (..., 6).

    Only the entries named by ``pairs`` (the diagonal and upper triangle) are read.
    """
    rows, cols = _pair_index(pairs)
    return np.asarray(matrix, dtype=float)[..., rows, cols]


#: Planarity index below which data count as exactly planar (rounding-level thickness).
PLANAR_EXACT = 1e-6


def planarity_index(mag: np.ndarray, scatter: np.ndarray | None = None) -> float:
    r"""``sqrt(λ_min/λ_max)`` of the sample covariance (docs/theory.md §2.4).

    ≈ 1 for full-sphere coverage, → 0 for samples on one plane; 0 for identical samples.
    ``scatter`` (3, 3) may be passed when already known.
    """
    if scatter is None:
        scatter = centre_and_scatter(np.asarray(mag, dtype=float))[1]
    eig = np.linalg.eigvalsh(scatter)
    if eig[-1] <= 0:
        return 0.0
    return float(math.sqrt(max(eig[0], 0.0) / eig[-1]))


#: ``(√5 − 1)/2``: the golden-section ratio.
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def golden_minimum(
    func: Callable[[float], float],
    lo: float,
    hi: float,
    xtol: float,
    *,
    parabolic: bool = False,
) -> tuple[float, float, int]:
    r"""Minimum of a unimodal ``func`` on ``[lo, hi]`` by golden-section search.

    Each step keeps the sub-interval that holds the smaller of two interior values and
    shrinks the bracket by ``(√5 − 1)/2``, until it is narrower than ``xtol``; about
    ``log(xtol/(hi − lo))/log 0.618`` evaluations. With ``parabolic``, one more
    evaluation at the vertex of the parabola through the best point and its two
    neighbours (exact for a quadratic ``func``, so a coarse ``xtol`` suffices for a smooth
    one). (SciPy's bounded Brent search does the same job; importing ``scipy.optimize``
    costs a ``fit`` more time than the search.)

    Parameters
    ----------
    func : callable
        ``float -> float``.
    lo, hi : float
        The bracket, ``lo < hi``.
    xtol : float
        Width (in ``x``) at which to stop, > 0.
    parabolic : bool
        Finish with one parabolic interpolation step.

    Returns
    -------
    x : float
        Where the smallest value seen was (within ``xtol`` of an end when the minimum is
        there: the ends themselves are not evaluated).
    fx : float
    evaluations : int
    """
    if not (hi > lo and xtol > 0):
        raise ValueError("golden_minimum needs lo < hi and xtol > 0")
    a, b = float(lo), float(hi)
    c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    fc, fd = func(c), func(d)
    seen = [(fc, c), (fd, d)]
    while b - a > xtol:
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - _GOLDEN * (b - a)
            fc = func(c)
            seen.append((fc, c))
        else:
            a, c, fc = c, d, fd
            d = a + _GOLDEN * (b - a)
            fd = func(d)
            seen.append((fd, d))
    if parabolic:
        pts = sorted((x, f) for f, x in seen)
        i = min(range(len(pts)), key=lambda k: pts[k][1])
        if 0 < i < len(pts) - 1:
            (x0, f0), (x1, f1), (x2, f2) = pts[i - 1 : i + 2]
            num = (x1 - x0) ** 2 * (f1 - f2) - (x1 - x2) ** 2 * (f1 - f0)
            den = (x1 - x0) * (f1 - f2) - (x1 - x2) * (f1 - f0)
            if den != 0:
                v = x1 - 0.5 * num / den
                if x0 < v < x2:
                    seen.append((func(v), v))
    fx, x = min(seen)
    return x, fx, len(seen)
