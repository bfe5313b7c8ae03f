r"""Linear-algebra building blocks shared by the algebraic fits.

* :func:`precondition` — centre and scale (docs/theory.md §2.2), the one kernel (a
  :class:`~magfit.methods.registry.FitProblem` caches its result).
* :func:`quadric_design` — the quadric design in its one column order
  :data:`QUADRIC_TERMS`; every other design (:class:`QuadricDesign`: TWOSTEP's ``L_k``,
  NXP's, Li–Griffiths', the symmetric form of the NLS compression) is a documented
  selection and scaling of these columns.
* :func:`chunked_gram` — the Gram matrix ``ΦᵀΦ`` of a design built chunk by chunk.
* :func:`design_r_factor` — the triangular factor of a design by chunked stacked QR, so a
  million samples never materialise the full design matrix (memory stays a few times one
  chunk) and accuracy is that of QR, not of the normal equations; :func:`lstsq_rows`
  solves least squares with it.
* :func:`quadric_to_ellipsoid` — the paper's eigendecomposition route (eqs. 9–12,
  docs/theory.md §3.1.3) from quadric coefficients to ``(o, W)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from magfit.core.numeric import (
    CHUNK,
    SYM_PAIRS,
    centre_and_scatter,
    centred_chunks,
    row_norms,
    symmetric_matrix,
)

__all__ = [
    "CHUNK",
    "QUADRIC_TERMS",
    "SYMMETRIC_FORM",
    "QuadricDesign",
    "algebraic_ellipsoid",
    "centre_and_scatter",
    "chunked_gram",
    "design_r_factor",
    "gram_lstsq",
    "lstsq_rows",
    "precondition",
    "quadric_design",
    "quadric_parts",
    "quadric_to_ellipsoid",
    "row_norms",
    "triangular_condition",
]

#: The quadric design's monomials of ``u = (x, y, z)``, in the one column order magfit uses
#: (Method A, docs/theory.md §3.1, eq. A2): the quadratic terms in
#: :data:`~magfit.core.numeric.SYM_PAIRS` order, then the linear terms and the constant.
QUADRIC_TERMS = ("x²", "y²", "z²", "xy", "xz", "yz", "x", "y", "z", "1")
#: Column scaling of :data:`QUADRIC_TERMS` to the symmetric form
#: ``uᵀMu + lᵀu + c = Σ_l m_l φ_l`` with ``M`` in ``SYM_PAIRS`` order (cross terms doubled).
SYMMETRIC_FORM = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0])
_TERM_AXES = (*SYM_PAIRS, (0,), (1,), (2,), ())


def precondition(
    mag: np.ndarray, stats: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, float]:
    r"""Centre ``μ`` (sample mean) and scale ``s`` (RMS of ``|y − μ|``), docs/theory.md §2.2.

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
    stats : (ndarray (3,), ndarray (3, 3)), optional
        Mean and scatter matrix of ``mag`` when already known
        (:func:`~magfit.core.numeric.centre_and_scatter`).

    Returns
    -------
    mu : ndarray, shape (3,)
    s : float
        ``u = (y − μ)/s`` has unit RMS radius (0 for identical samples).
    """
    mu, scatter = centre_and_scatter(mag) if stats is None else stats
    return mu, float(np.sqrt(max(np.trace(scatter), 0.0) / len(mag)))


def quadric_design(
    u: np.ndarray,
    *,
    columns: Sequence[int] | None = None,
    scale: Sequence[float] | np.ndarray | None = None,
    out: np.ndarray | None = None,
    transposed: bool = False,
) -> np.ndarray:
    r"""The quadric design: column ``l`` is ``scale[l]`` times ``QUADRIC_TERMS[columns[l]]``.

    Parameters
    ----------
    u : ndarray, shape (n, 3), or (3, n) with ``transposed``
        Samples (usually pre-conditioned, ``(y − μ)/s``).
    columns : sequence of int, optional
        Which monomials of :data:`QUADRIC_TERMS`, in which order (default all ten).
    scale : sequence of float, optional
        Factors applied to the columns after they are built (e.g. :data:`SYMMETRIC_FORM`;
        factors ±1, ±2 are exact in floating point).
    out : ndarray, shape (n, k), or (k, n) with ``transposed``, optional
        Filled in place (a view of a larger array is fine).
    transposed : bool
        Column-major: samples and design rows as columns (the layout of the Gram
        accumulation, :func:`chunked_gram`).

    Returns
    -------
    ndarray, shape (n, k), or (k, n) with ``transposed``
        ``out`` when given.
    """
    terms = range(len(QUADRIC_TERMS)) if columns is None else columns
    ut = u if transposed else u.T
    if out is None:
        out = np.empty((len(terms), ut.shape[1]) if transposed else (ut.shape[1], len(terms)))
    out_t = out if transposed else out.T
    for row, term in enumerate(terms):
        axes = _TERM_AXES[term]
        if len(axes) == 2:
            np.multiply(ut[axes[0]], ut[axes[1]], out=out_t[row])
        elif axes:
            out_t[row] = ut[axes[0]]
        else:
            out_t[row] = 1.0
    if scale is not None:
        out_t *= np.asarray(scale, dtype=float)[:, None]
    return out


@dataclass(frozen=True)
class QuadricDesign:
    r"""A design derived from the quadric design by column selection and scaling.

    Column ``l`` is ``scale[l]`` times the monomial ``QUADRIC_TERMS[columns[l]]``
    (:func:`quadric_design`). Every algebraic fit's design is one of these.

    Attributes
    ----------
    columns : tuple of int
        Indices into :data:`QUADRIC_TERMS` (default all ten, in order).
    scale : tuple of float, optional
        Factors of the columns (default 1).
    """

    columns: tuple[int, ...] = tuple(range(len(QUADRIC_TERMS)))
    scale: tuple[float, ...] | None = None

    @property
    def size(self) -> int:
        """Number of columns ``p``."""
        return len(self.columns)

    def rows(self, u: np.ndarray) -> np.ndarray:
        """Design rows of samples ``u`` (n, 3); shape (n, p)."""
        return quadric_design(u, columns=self.columns, scale=self.scale)

    def rows_t(self, ut: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Column-major design of ``ut`` (3, n), filling ``out`` (p, n) when given."""
        return quadric_design(ut, columns=self.columns, scale=self.scale, out=out, transposed=True)

    def gram(self, u: np.ndarray) -> np.ndarray:
        """``ΦᵀΦ`` (p, p) of the samples ``u`` (N, 3), chunk by chunk (:func:`chunked_gram`)."""
        return chunked_gram(u, self.rows_t, self.size)

    def r_factor(self, u: np.ndarray) -> np.ndarray:
        """Stacked-QR factor ``R`` of the design of ``u`` (:func:`design_r_factor`)."""
        return design_r_factor(u, self.rows)


def quadric_parts(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""``A_q`` (3, 3) and ``s`` (3,) of ``Σ_l θ_l φ_l = uᵀA_q u + s u + …``.

    ``θ`` are the coefficients of the first nine columns of :data:`QUADRIC_TERMS`
    (unscaled monomials: the cross coefficients are halved into ``A_q``).
    """
    half = np.array([theta[0], theta[1], theta[2], theta[3] / 2, theta[4] / 2, theta[5] / 2])
    return symmetric_matrix(half), np.array([theta[6], theta[7], theta[8]])


def chunked_gram(
    x: np.ndarray,
    build_t: Callable[[np.ndarray, np.ndarray], object],
    nrows: int,
    *,
    mu: np.ndarray | None = None,
    scale: float = 1.0,
    centred_t: np.ndarray | None = None,
) -> np.ndarray:
    r"""Gram matrix ``ΦΦᵀ`` of a column-major design built chunk by chunk.

    Parameters
    ----------
    x : ndarray, shape (N, m)
        Samples (and any extra per-sample columns the builder reads).
    build_t : callable
        ``build_t(ut, out)`` fills ``out`` (shape (nrows, n)) from a chunk ``ut`` (m, n).
    nrows : int
        Rows of the design (unknowns plus right-hand sides).
    mu, scale : ndarray (m,), float, optional
        When ``mu`` is given the chunk is pre-conditioned, ``ut = (x − μ)ᵀ/s``.
    centred_t : ndarray, shape (m, N), optional
        ``(x − μ)ᵀ`` when already computed (one chunk only); saves a pass.

    Returns
    -------
    ndarray, shape (nrows, nrows)
    """
    if centred_t is not None and centred_t.shape[1] == len(x):
        block = np.empty((nrows, len(x)))
        build_t(centred_t / scale, block)
        return block @ block.T
    gram = np.zeros((nrows, nrows))
    block = None
    for ut in centred_chunks(x, mu):  # pre-conditioned in one work array when mu is given
        if mu is not None:
            ut /= scale
        if block is None:  # the first chunk is the longest
            block = np.empty((nrows, ut.shape[1]))
        out = block[:, : ut.shape[1]]
        build_t(ut, out)
        gram += out @ out.T
    return gram


def design_r_factor(u: np.ndarray, build: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    r"""Triangular factor ``R`` (``RᵀR = ΦᵀΦ``) of the design ``Φ = build(u)``, chunked QR.

    Each chunk's rows are stacked under the ``R`` of the chunks before and reduced again.

    Parameters
    ----------
    u : ndarray, shape (N, m)
    build : callable
        Maps a chunk of ``u`` to its design rows, shape (n, p).

    Returns
    -------
    ndarray, shape (min(N, p), p)
    """
    r = None
    for start in range(0, len(u), CHUNK):
        block = build(u[start : start + CHUNK])
        if r is not None:
            block = np.vstack((r, block))
        r = np.linalg.qr(block, mode="r")
    return r


def triangular_condition(r11: np.ndarray) -> float:
    """2-norm condition number of a (triangular) factor ``R₁₁``, shape (p, p); ∞ if singular."""
    sv = np.linalg.svd(r11, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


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
    from scipy.linalg import solve_triangular

    r = design_r_factor(u, build)
    r11 = r[:ncols, :ncols]
    condition = triangular_condition(r11)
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
    to the ``(ncols + 1)²`` Gram matrix (:func:`chunked_gram`) — the sufficient statistic a
    streaming fit keeps (docs/theory.md §4.7). When the design is ill-conditioned
    (condition number above 1e5, where squaring it in the normal equations would cost
    accuracy) the solve is redone by stacked QR through ``qr_build`` (row-major builder
    for :func:`lstsq_rows`).
    ``centred_t`` — ``(y − μ)ᵀ`` when already computed (one chunk only) — saves a pass.

    Returns
    -------
    theta : ndarray, shape (ncols,)
    condition : float
        2-norm condition number of the design matrix.
    """
    gram = chunked_gram(mag, build_t, ncols + 1, mu=mu, scale=scale, centred_t=centred_t)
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


def _sphere_rows(u: np.ndarray) -> np.ndarray:
    out = np.empty((len(u), 5))
    out[:, :3] = u
    out[:, 3] = 1.0
    out[:, 4] = np.einsum("ij,ij->i", u, u)
    return out


def _sphere_columns(ut: np.ndarray, out: np.ndarray) -> None:
    out[:3] = ut
    out[3] = 1.0
    out[4] = np.einsum("ij,ij->j", ut, ut)


def sphere_lstsq(
    mag: np.ndarray, mu: np.ndarray, scale: float, centred_t: np.ndarray | None = None
) -> tuple[np.ndarray, float, float]:
    r"""Linear sphere fit ``|u|² = 2 cᵀu + (r² − |c|²)`` of ``u = (y − μ)/s`` (docs/theory.md §4.1).

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
        Raw samples.
    mu : ndarray, shape (3,)
        Centre of the pre-conditioning (raw units); zeros for none.
    scale : float
        Scale of the pre-conditioning (raw units); 1 for none.
    centred_t : ndarray, shape (3, N), optional
        ``(y − μ)ᵀ`` when already computed.

    Returns
    -------
    centre : ndarray, shape (3,)
        Sphere centre ``c`` in pre-conditioned units (raw: ``μ + s·c``).
    radius_sq : float
        ``r²`` in pre-conditioned units; not positive when the data make no sphere.
    condition : float
        Condition number of the design.
    """
    beta, cond = gram_lstsq(mag, mu, scale, _sphere_columns, 4, _sphere_rows, centred_t)
    centre = 0.5 * beta[:3]
    return centre, float(beta[3] + centre @ centre), cond


def algebraic_ellipsoid(mag: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    r"""The 9-parameter algebraic ellipsoid of ``mag`` as ``(o, W)`` with ``|W (y − o)| ≈ 1``.

    Method A's linear least squares (docs/theory.md §3.1, ``uᵀMu + lᵀu = 1`` on
    pre-conditioned samples, normal equations when well conditioned), converted to an
    offset and a symmetric matrix by :func:`quadric_to_ellipsoid`.

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
        Raw samples.

    Returns
    -------
    (ndarray, ndarray) or None
        Offset, shape (3,), raw units, and ``W``, shape (3, 3), per raw unit; ``None``
        when the samples make no real ellipsoid.
    """
    mu, s = precondition(mag)
    if not s > 0:
        return None
    u = (mag - mu) / s
    a = quadric_design(u, columns=range(9))
    gram = a.T @ a
    rhs = a.sum(axis=0)
    lam = np.linalg.eigvalsh(gram)
    if lam[0] > 1e-10 * lam[-1]:  # normal equations on pre-conditioned data (§2.2)
        theta = np.linalg.solve(gram, rhs)
    else:
        theta, *_ = np.linalg.lstsq(a, np.ones(len(u)), rcond=None)
    a_q, lin = quadric_parts(theta)
    offset_u, w_u, _, message = quadric_to_ellipsoid(a_q, lin, -1.0)
    if message or not np.all(np.isfinite(w_u)):
        return None
    return mu + s * offset_u, w_u / s
