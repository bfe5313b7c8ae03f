"""Small numeric kernels used across magfit (fast on ``(N, 3)`` arrays)."""

from __future__ import annotations

import numpy as np

__all__ = ["CHUNK", "calibrated_norms", "centre_and_scatter", "row_norms"]

#: Rows per chunk when building design matrices (bounds memory for large N).
CHUNK = 65536


def centre_and_scatter(
    mag: np.ndarray, keep_centred: bool = False
) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    r"""Sample mean ``μ`` (shape (3,)) and scatter matrix ``Σ (y − μ)(y − μ)ᵀ`` (3, 3).

    Computed with BLAS matrix products (several times faster than ``mean(axis=0)`` on
    ``(N, 3)`` arrays) and chunked, so memory stays small for millions of samples. With
    ``keep_centred`` the centred samples ``(y − μ)ᵀ`` (shape (3, N)) are returned too when
    they fit in one chunk (else ``None``).
    """
    n = len(mag)
    mu = np.ones(n) @ mag / n
    scatter = np.zeros((3, 3))
    d = None
    for start in range(0, n, CHUNK):
        d = np.ascontiguousarray(mag[start : start + CHUNK].T)  # transposed copy: fast rows
        d -= mu[:, None]
        scatter += d @ d.T
    if keep_centred:
        return mu, scatter, d if n <= CHUNK else None
    return mu, scatter


def row_norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of ``x`` (shape (N, 3)); shape (N,)."""
    return np.sqrt(np.einsum("ij,ij->i", x, x))


def calibrated_norms(mag: np.ndarray, offset: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``|W (y_k − o)|`` for every row of ``mag`` (shape (N, 3)); shape (N,)."""
    out = np.empty(len(mag))
    for start in range(0, len(mag), CHUNK):
        d = np.ascontiguousarray(mag[start : start + CHUNK].T)
        d -= offset[:, None]
        m = matrix @ d
        out[start : start + CHUNK] = np.sqrt(np.einsum("ij,ij->j", m, m))
    return out
