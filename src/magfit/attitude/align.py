r"""Inertial alignment: the rotation from the calibrated-magnetometer frame to the IMU frame.

Magnitude-only fits determine ``W`` only up to a left rotation (docs/theory.md §2); the
SPD representative leaves the rotation part of the distortion (and any mag-to-accelerometer
misalignment) uncorrected, which costs heading accuracy (§5.4: ≈ ``tan I`` × the component
about the north axis). This module fixes the rotation with inertial data.

Dot-product invariance (DP, §4.6.1) [proposed formulation, verified]
    For static samples in a homogeneous field ``d_kᵀ R m̂_k = κ = sin I``, with ``d_k`` the
    unit "down" vector from the accelerometer and ``m̂_k`` the unit calibrated field.
    Unknowns ``R`` (3) and ``κ`` (1). Linear initialisation by the SVD of the ``N × 10``
    stack ``[vec(d_k m̂_kᵀ), −1]``, then Gauss–Newton on SO(3) with
    ``J_k = [((R m̂_k) × d_k)ᵀ, −1]`` and Huber reweighting (robust to the few samples a
    static detector lets through with dynamic acceleration or a local disturbance).
Gyro form (§4.6.2) [proposed, verified in the spec's prototype]
    ``W y_{k+ℓ} − c − Φ_k (W y_k − c) = 0`` with ``Φ_k = R_{k+ℓ}ᵀ R_k`` integrated from the
    gyro rates: linear and homogeneous in ``(vec W, c)``, 12 unknowns, solved by SVD. It
    identifies ``W`` including its rotation relative to the gyro frame.
Uncertainty [proposed]
    Covariance of ``(ω, κ)`` from the Gauss–Newton normal matrix and the residual variance,
    and a block jackknife over time (8 contiguous blocks of static samples) that also sees
    correlated errors (hand motion); the larger of the two is reported.
When the rotation is applied [proposed]
    Only when it is well determined: enough static samples, attitude diversity about at
    least two axes (the Schur-complemented rotation information is not near singular), a
    small rotation standard deviation (formal and jackknife), a small dot-product residual
    and, when the inclination is known, ``asin κ`` consistent with it; and the guard of
    :func:`_guard`: the residual falls significantly against ``R = I`` (F test) and the
    inclination moves from its pre-rotation estimate only as a true rotation moves it.
    Otherwise the input frame is kept and :attr:`Alignment.reason` says why.
Minimum data
    DP: 10 static samples with attitudes about ≥ 2 axes (a rotation about the vertical is
    unobservable from level-only data). Gyro form: ≥ 5 sample pairs with rotations about
    varying axes.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from magfit.attitude.static import GRAVITY, static_mask
from magfit.core.calibration import Calibration, spd_part
from magfit.core.errors import InputError
from magfit.core.linear import algebraic_ellipsoid, precondition
from magfit.core.numeric import golden_minimum, robust_sigma
from magfit.core.recording import as_mag_array, as_row_mask
from magfit.core.rotations import (
    conjugate,
    cumulative_product,
    matrices,
    matrix_rotvec,
    nearest_rotation,
    product,
    rotvec_matrix,
    rotvec_quat,
)

__all__ = [
    "GRAVITY",
    "Alignment",
    "align_calibration",
    "distrusted_samples",
    "dot_product_alignment",
    "down_vectors",
    "estimate_gyro_bias_and_offset",
    "estimate_time_offset",
    "gyro_alignment",
    "gyro_calibration",
    "static_mask",
]

#: Default gates of :func:`align_calibration`.
MIN_STATIC = 50
MIN_DIVERSITY = 0.1
MAX_ROTATION_STD_DEG = 0.3
MAX_RESIDUAL_DEG = 3.0
MAX_INCLINATION_DIFF_DEG = 3.0
#: Shape mismatch (relative difference of ``WᵀW``) from which a gyro rotation is refused,
#: when the mismatch is also significant (:func:`shape_test`): a few percent of gyro bias
#: or noise still leave the rotation good to a fraction of a degree.
MAX_SHAPE_MISMATCH = 0.01
#: Contiguous blocks of sample pairs of the gyro form's jackknife (:func:`shape_test`).
SHAPE_TEST_BLOCKS = 20


@dataclass
class Alignment:
    r"""Result of an alignment estimate.

    Attributes
    ----------
    rotation : ndarray, shape (3, 3)
        ``R``: calibrated-magnetometer frame → accelerometer (or gyro) frame.
    rotation_vector_deg : ndarray, shape (3,)
        Rotation vector of ``R`` in degrees.
    rotation_std_deg : ndarray, shape (3,)
        Standard deviation of each rotation-vector component, degrees.
    kappa, kappa_std : float
        ``κ = sin I`` estimated by DP and its standard deviation (NaN for the gyro form).
    inclination_deg, inclination_std_deg : float
        ``asin κ`` and its standard deviation, degrees.
    residual_deg : float
        RMS of the dot-product residual expressed as an angle, degrees.
    diversity : float
        ``sqrt(λ_min/λ_max)`` of the rotation information (κ eliminated): 0 when one axis
        is unobservable (level-only or single-axis data), ≈ 0.5–1 for tumbling.
    n_used : int
        Static samples (DP) or sample pairs (gyro) used.
    source : {"acc", "gyro"}
    applied : bool
        Whether :func:`align_calibration` applied the rotation.
    reason : str
        Why it was not applied ("" when applied).
    iterations : int
    """

    rotation: np.ndarray
    rotation_vector_deg: np.ndarray
    rotation_std_deg: np.ndarray
    kappa: float = math.nan
    kappa_std: float = math.nan
    inclination_deg: float = math.nan
    inclination_std_deg: float = math.nan
    residual_deg: float = math.nan
    diversity: float = math.nan
    n_used: int = 0
    source: str = "acc"
    applied: bool = False
    reason: str = ""
    iterations: int = 0
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain numbers for ``Calibration.diagnostics["alignment"]`` (degrees)."""
        return {
            "source": self.source,
            "applied": bool(self.applied),
            "reason": self.reason,
            "rotation_vector_deg": [float(v) for v in self.rotation_vector_deg],
            "rotation_std_deg": [float(v) for v in self.rotation_std_deg],
            "rotation_angle_deg": float(np.linalg.norm(self.rotation_vector_deg)),
            "kappa": float(self.kappa),
            "kappa_std": float(self.kappa_std),
            "inclination_deg": float(self.inclination_deg),
            "inclination_std_deg": float(self.inclination_std_deg),
            "residual_deg": float(self.residual_deg),
            "diversity": float(self.diversity),
            "n_used": int(self.n_used),
            "iterations": int(self.iterations),
            **self.extra,
        }


def down_vectors(acc: np.ndarray, gravity_sign: float = 1.0) -> np.ndarray:
    r"""Unit down vectors ``d = −a/|a|`` (``gravity_sign=-1`` for gravity-reporting drivers)."""
    acc = np.asarray(acc, dtype=float)
    norms = np.linalg.norm(acc, axis=1, keepdims=True)
    norms[norms == 0] = 1.0
    return -float(gravity_sign) * acc / norms


# ---------------------------------------------------------------------- DP
def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    n[n == 0] = 1.0
    return v / n


def _dp_gauss_newton(
    m_hat: np.ndarray,
    down: np.ndarray,
    rot: np.ndarray,
    kappa: float,
    *,
    robust: bool,
    max_iter: int = 30,
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, int]:
    """GN (IRLS-Huber when ``robust``) from ``(rot, kappa)``; returns R, κ, e, weights, its."""
    weights = np.ones(len(m_hat))
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        v = m_hat @ rot.T
        e = np.einsum("ij,ij->i", down, v) - kappa
        if robust:
            scale = max(robust_sigma(e), 1e-9)
            r = np.abs(e) / (1.5 * scale)
            weights = np.where(r > 1.0, 1.0 / np.maximum(r, 1e-12), 1.0)
        jac = np.empty((len(e), 4))
        jac[:, :3] = np.cross(v, down)
        jac[:, 3] = -1.0
        jw = jac * weights[:, None]
        normal = jw.T @ jac
        grad = jw.T @ e
        try:
            step = -np.linalg.solve(normal, grad)
        except np.linalg.LinAlgError:
            step = -np.linalg.lstsq(normal, grad, rcond=None)[0]
        rot = rotvec_matrix(step[:3]) @ rot
        kappa += float(step[3])
        if np.max(np.abs(step)) < 1e-12:
            break
    v = m_hat @ rot.T
    e = np.einsum("ij,ij->i", down, v) - kappa
    return rot, kappa, e, weights, it


def _dp_linear_init(m_hat: np.ndarray, down: np.ndarray) -> tuple[np.ndarray, float]:
    rows = np.empty((len(m_hat), 10))
    rows[:, :9] = (down[:, :, None] * m_hat[:, None, :]).reshape(-1, 9)
    rows[:, 9] = -1.0
    _, _, vt = np.linalg.svd(rows, full_matrices=False)
    x = vt[-1]
    m = x[:9].reshape(3, 3)
    if np.linalg.det(m) < 0:
        m = -m
    rot = nearest_rotation(m)
    kappa = float(np.mean(np.einsum("ij,ij->i", down, m_hat @ rot.T)))
    return rot, kappa


def _dp_solve(m_hat, down, robust, starts=()):
    """Best of the SVD initialisation, the identity and ``starts``; returns R, κ, e, w, its."""
    best = None
    inits = [
        (rot, float(np.mean(np.einsum("ij,ij->i", down, m_hat @ rot.T))))
        for rot in (np.eye(3), *starts)
    ]
    if len(m_hat) >= 10:
        inits.insert(0, _dp_linear_init(m_hat, down))
    for rot0, kappa0 in inits:
        out = _dp_gauss_newton(m_hat, down, rot0, kappa0, robust=robust)
        cost = float(np.sum(out[3] * out[2] ** 2))
        if best is None or cost < best[0]:
            best = (cost, out)
    return best[1]


def _angular_ss(w: np.ndarray, e: np.ndarray, v: np.ndarray, down: np.ndarray) -> float:
    """Weighted sum of squares of the dot-product residual ``e`` as angles, ``e/|d × v|``."""
    c = np.cross(down, v)
    sens2 = np.einsum("ij,ij->i", c, c)
    return float(np.sum(w * e * e / np.maximum(sens2, 1e-12)))


def dot_product_alignment(
    m_hat: np.ndarray,
    down: np.ndarray,
    *,
    robust: bool = True,
    jackknife_blocks: int = 8,
    starts: tuple[np.ndarray, ...] = (),
) -> Alignment:
    r"""Estimate ``R`` and ``κ = sin I`` from ``d_kᵀ R m̂_k = κ`` (eq. DP, §4.6.1).

    Parameters
    ----------
    m_hat : ndarray, shape (N, 3)
        Calibrated field (any magnitude; normalised here), calibrated-magnetometer frame.
    down : ndarray, shape (N, 3)
        Down vectors in the accelerometer frame (normalised here), same rows.
    robust : bool
        Huber-reweighted Gauss–Newton (default ``True``).
    jackknife_blocks : int
        Contiguous blocks for the jackknife standard deviation (0 = formal only).
    starts : tuple of ndarray, shape (3, 3)
        More starting rotations for Gauss–Newton (the lowest robust cost wins): the linear
        start needs 10 distinct equations, which a few still holds do not give.

    Returns
    -------
    Alignment
        ``applied`` is ``False``; :func:`align_calibration` decides.

    Raises
    ------
    InputError
        Shapes differ or fewer than 4 samples.
    """
    m_hat = _unit(as_mag_array(m_hat, "m_hat"))
    down = _unit(as_mag_array(down, "down"))
    if len(m_hat) != len(down):
        raise InputError(f"`down` has {len(down)} rows but `m_hat` has {len(m_hat)}")
    if len(m_hat) < 4:
        raise InputError(f"dot-product alignment needs at least 4 samples, got {len(m_hat)}")
    rot, kappa, e, w, its = _dp_solve(m_hat, down, robust, starts)
    v = m_hat @ rot.T
    jac = np.empty((len(e), 4))
    jac[:, :3] = np.cross(v, down)
    jac[:, 3] = -1.0
    normal = (jac * w[:, None]).T @ jac
    dof = max(len(e) - 4, 1)
    s2 = float(np.sum(w * e * e) / max(np.sum(w) - 4, 1.0)) if len(e) > 4 else 0.0
    try:
        cov = s2 * np.linalg.inv(normal)
        ok = np.all(np.isfinite(cov)) and np.all(np.diag(cov) >= 0)
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        cov = np.full((4, 4), np.inf)
    info_rot = normal[:3, :3] - np.outer(normal[:3, 3], normal[3, :3]) / normal[3, 3]
    eig = np.linalg.eigvalsh(0.5 * (info_rot + info_rot.T))
    diversity = float(math.sqrt(max(eig[0], 0.0) / eig[-1])) if eig[-1] > 0 else 0.0
    std = np.sqrt(np.diag(cov))
    extra = {"rotation_std_formal_deg": np.degrees(std[:3]).tolist()}
    k = int(jackknife_blocks)
    if k >= 2 and len(e) >= 10 * k:
        blocks = np.array_split(np.arange(len(e)), k)
        vecs, kaps = [], []
        for b in blocks:
            keep = np.ones(len(e), bool)
            keep[b] = False
            r_i, k_i, _, _, _ = _dp_gauss_newton(
                m_hat[keep], down[keep], rot, kappa, robust=robust, max_iter=10
            )
            vecs.append(matrix_rotvec(r_i @ rot.T))
            kaps.append(k_i)
        jack = np.sqrt(np.diag(jackknife_covariance(vecs)))
        jack_k = math.sqrt(jackknife_covariance(np.array(kaps)[:, None])[0, 0])
        extra["rotation_std_jackknife_deg"] = np.degrees(jack).tolist()
        std = np.r_[np.maximum(std[:3], jack), max(std[3], jack_k)]
    kappa_c = min(max(kappa, -1.0), 1.0)
    cos_i = math.sqrt(max(1.0 - kappa_c * kappa_c, 1e-12))
    rms_e = float(np.sqrt(np.mean(e * e)))
    # The null model R = I (κ re-estimated), for the guard of align_calibration. Both sums
    # of squares are of the residual as an angle: a small angular error δ of either vector
    # changes d·v by at most |d × v| δ, so e/|d × v| has the same scale at every sample and
    # for every candidate R. The raw e is not comparable between solutions: it shrinks as
    # R turns the field onto the down vector (|d × v| → 0), which is how a spurious
    # rotation at a steep inclination "lowers" it (docs/verdict.md, alignment guard).
    dots = np.einsum("ij,ij->i", m_hat, down)
    k0 = float(np.sum(w * dots) / np.sum(w))
    e0 = dots - k0
    extra["ss_identity"] = _angular_ss(w, e0, m_hat, down)
    extra["ss_rotated"] = _angular_ss(w, e, v, down)
    extra["inclination_identity_deg"] = math.degrees(math.asin(min(max(k0, -1.0), 1.0)))
    return Alignment(
        rotation=rot,
        rotation_vector_deg=np.degrees(matrix_rotvec(rot)),
        rotation_std_deg=np.degrees(std[:3]),
        kappa=float(kappa),
        kappa_std=float(std[3]),
        inclination_deg=math.degrees(math.asin(kappa_c)),
        inclination_std_deg=math.degrees(float(std[3]) / cos_i),
        residual_deg=math.degrees(rms_e / cos_i),
        diversity=diversity,
        n_used=len(e),
        source="acc",
        iterations=its,
        extra={**extra, "dof": dof},
    )


# ---------------------------------------------------------------------- gyro form
#: The identity rotation as a scalar-first quaternion.
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def _integrate(gyr: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Body→world orientations from body rates (rad/s), starting at identity.

    ``R_{k+1} = R_k exp([ω̄_k Δt_k]×)`` (trapezoidal mean rate), accumulated by
    :func:`magfit.core.rotations.cumulative_product`; scalar-first unit quaternions,
    shape (N, 4).
    """
    dt = np.diff(t)
    rates = 0.5 * (gyr[:-1] + gyr[1:])
    return cumulative_product(_IDENTITY, rotvec_quat(rates * dt[:, None]))


def gyro_calibration(
    mag: np.ndarray,
    gyr: np.ndarray,
    t: np.ndarray,
    *,
    lag_s: float = 0.5,
    field_strength: float = 1.0,
    gyro_bias: np.ndarray | None = None,
    time_offset_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, int]:
    r"""Full ``W`` (with its rotation to the gyro frame) and ``o`` from gyro rates (§4.6.2).

    Solves ``W y_{k+ℓ} − c − Φ_k (W y_k − c) = 0``, ``c = W o``, ``Φ_k = R_{k+ℓ}ᵀ R_k``,
    in the least-squares sense by the smallest right singular vector (rows
    ``[(I₃ ⊗ y_{k+ℓ}ᵀ) − Φ_k (I₃ ⊗ y_kᵀ), −(I₃ − Φ_k)]``, row-major ``vec W``), on
    pre-conditioned samples.

    Parameters
    ----------
    mag : ndarray, shape (N, 3)
        Raw magnetometer samples.
    gyr : ndarray, shape (N, 3)
        Bias-free angular rate, rad/s, body (gyro) frame.
    t : ndarray, shape (N,)
        Time, s, increasing.
    lag_s : float
        Lag ``ℓ`` in seconds (0.3–1 s; the spec's prototype: 0.5 s).
    field_strength : float
        Target mean ``|W (y − o)|``.
    gyro_bias : ndarray, shape (3,), optional
        Subtracted from ``gyr`` (rad/s).
    time_offset_s : float
        The gyro's clock minus the magnetometer's: rates are taken at ``t + time_offset_s``
        (linear interpolation).

    Returns
    -------
    offset : ndarray, shape (3,)
    matrix : ndarray, shape (3, 3)
    n_pairs : int

    Raises
    ------
    InputError
        Bad shapes, non-increasing ``t``, or fewer than 5 sample pairs at this lag.
    """
    return _gyro_solutions(mag, gyr, t, (lag_s,), field_strength, gyro_bias, time_offset_s)[0][:3]


def _gyro_inputs(mag, gyr, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``mag``, ``gyr`` and ``t`` as float arrays, checked for the gyro form."""
    mag = as_mag_array(mag)
    gyr = as_mag_array(gyr, "gyr")
    t = np.asarray(t, dtype=float)
    if len(gyr) != len(mag) or t.shape != (len(mag),):
        raise InputError("`mag`, `gyr` and `t` must have the same number of rows")
    if np.any(np.diff(t) <= 0):
        raise InputError("`t` must be strictly increasing for the gyro form")
    return mag, gyr, t


def _gyro_solutions(
    mag,
    gyr,
    t,
    lags: tuple[float, ...],
    field_strength: float,
    gyro_bias,
    time_offset_s: float,
    exclude: np.ndarray | None = None,
) -> list[tuple[np.ndarray, np.ndarray, int, Callable[[], list[np.ndarray]] | None]]:
    """:func:`gyro_calibration` at each of ``lags``, on one integration of the rates.

    Each entry is the offset, the matrix, the number of sample pairs and, for the first
    lag with enough pairs, a function giving the block-jackknife matrices (else ``None``).
    ``exclude`` (bool, shape (N,)) drops the sample pairs with an excluded end.
    """
    mag, gyr, t = _gyro_inputs(mag, gyr, t)
    orient = _integrate(_corrected(gyr, t, gyro_bias, time_offset_s), t)
    mu, scale = precondition(mag)
    u = (mag - mu) / scale
    out = []
    for number, lag_s in enumerate(lags):
        k, j = _pairs(t, lag_s, exclude)
        rows = _gyro_rows(u, orient, k, j)
        _, _, vt = np.linalg.svd(rows, full_matrices=False)
        offset, matrix = _gyro_solution(vt[-1], mu, scale, mag, field_strength)
        replicates = None  # computed on demand: the jackknife costs 20 more solutions
        if number == 0 and len(k) >= SHAPE_TEST_BLOCKS * 5:
            replicates = functools.partial(
                _jackknife_matrices, rows, k, mu, scale, mag, field_strength
            )
        out.append((offset, matrix, len(k), replicates))
    return out


def _gyro_solution(
    x: np.ndarray, mu: np.ndarray, scale: float, mag: np.ndarray, field_strength: float
) -> tuple[np.ndarray, np.ndarray]:
    """Offset (3,) and matrix (3, 3), raw units, of a null vector ``x`` (12,) of the system."""
    w_u = x[:9].reshape(3, 3)
    c_u = x[9:]
    if np.linalg.det(w_u) < 0:
        w_u, c_u = -w_u, -c_u
    o_u = np.linalg.solve(w_u, c_u)
    offset = mu + scale * o_u
    matrix = w_u / scale
    mean_norm = float(np.mean(np.linalg.norm((mag - offset) @ matrix.T, axis=1)))
    return offset, matrix * (field_strength / mean_norm)


def _jackknife_matrices(
    rows: np.ndarray, k: np.ndarray, mu, scale: float, mag: np.ndarray, field_strength: float
) -> tuple[list[np.ndarray], list[tuple[int, int]]]:
    """The gyro solution's matrix with each of :data:`SHAPE_TEST_BLOCKS` contiguous blocks
    of sample pairs left out (from the blocks' normal matrices), and each block's range of
    first samples ``[k_lo, k_hi)`` (the pairs ``k`` are in time order)."""
    a = rows.reshape(len(k), 3, 12)
    edges = np.linspace(0, len(k), SHAPE_TEST_BLOCKS + 1).astype(int)
    pairs = list(itertools.pairwise(edges))
    grams = [np.einsum("nri,nrj->ij", a[lo:hi], a[lo:hi]) for lo, hi in pairs]
    total = sum(grams)
    out = []
    for gram in grams:
        _, vectors = np.linalg.eigh(total - gram)
        out.append(_gyro_solution(vectors[:, 0], mu, scale, mag, field_strength)[1])
    return out, [(int(k[lo]), int(k[hi - 1]) + 1) for lo, hi in pairs]


def _reference_changes(
    mag: np.ndarray, blocks: list[tuple[int, int]], exclude: np.ndarray | None
) -> list[np.ndarray] | None:
    r"""The magnitude shape's change ``(M_b − M)/|M|``, ``M = WᵀW``, with each block left out.

    ``W`` is the algebraic ellipsoid (:func:`~magfit.core.linear.algebraic_ellipsoid`) of
    the samples outside ``exclude``: a stand-in for the fit's own sampling variation on the
    same blocks as the gyro solution's (:func:`shape_test`). ``None`` when an ellipsoid
    cannot be fitted.
    """
    keep = np.ones(len(mag), bool) if exclude is None else ~exclude
    full = algebraic_ellipsoid(mag[keep])
    if full is None:
        return None
    m = full[1].T @ full[1]
    norm = float(np.linalg.norm(m))
    out = []
    for lo, hi in blocks:
        rest = keep.copy()
        rest[lo:hi] = False
        fit = algebraic_ellipsoid(mag[rest])
        if fit is None:
            return None
        out.append((fit[1].T @ fit[1] - m) / norm)
    return out


def jackknife_covariance(replicates) -> np.ndarray:
    r"""Jackknife covariance ``(B − 1)/B · Σ_b (θ_b − θ̄)(θ_b − θ̄)ᵀ`` of ``B`` leave-one-out
    estimates ``replicates`` (array_like, shape (B, p)); shape (p, p)."""
    reps = np.asarray(replicates, dtype=float)
    centred = reps - reps.mean(axis=0)
    return (len(reps) - 1) / len(reps) * centred.T @ centred


def shape_test(
    matrix: np.ndarray,
    replicates: list[np.ndarray],
    reference: np.ndarray,
    reference_changes: list[np.ndarray] | None = None,
) -> dict[str, float]:
    r"""Whether the gyro solution's ellipsoid differs from ``reference`` beyond its noise.

    ``d`` = the six upper entries of ``(WᵀW − W_refᵀW_ref)/|W_refᵀW_ref|`` of the full-data
    solution; its covariance ``S`` is the block jackknife's over the ``B`` leave-one-block-out
    ``replicates`` (contiguous blocks of sample pairs, so correlated noise stays inside a
    block). Both ellipsoids are estimates from the same samples: with
    ``reference_changes`` (the magnitude shape's relative change with each block left out,
    :func:`_reference_changes`) the replicates are of the difference, ``d_b`` less that
    change, so that ``S`` holds both sampling variations and their correlation.
    Hotelling's ``T² = dᵀS⁻¹d`` gives ``F = T² (B − 6)/(6 (B − 1))``, compared with the
    ``1 − GUARD_ALPHA`` quantile of ``F(6, B − 6)``.

    Returns
    -------
    dict
        ``f``, ``limit``, ``blocks`` and ``significant`` (1.0 or 0.0).
    """
    from scipy.special import fdtri

    m_ref = reference.T @ reference
    norm = float(np.linalg.norm(m_ref))
    upper = np.triu_indices(3)

    def entries(w: np.ndarray) -> np.ndarray:
        return ((w.T @ w - m_ref) / norm)[upper]

    d = entries(matrix)
    b, p = len(replicates), len(d)
    reps = [entries(w) for w in replicates]
    if reference_changes is not None:
        reps = [r - c[upper] for r, c in zip(reps, reference_changes, strict=True)]
    cov = jackknife_covariance(reps)
    try:
        t2 = float(d @ np.linalg.solve(cov, d))
    except np.linalg.LinAlgError:
        t2 = math.inf
    f = t2 * (b - p) / (p * (b - 1)) if math.isfinite(t2) else math.inf
    limit = float(fdtri(p, b - p, 1.0 - GUARD_ALPHA))
    return {"f": f, "limit": limit, "blocks": float(b), "significant": float(not f <= limit)}


def gyro_shape_refusal(alignment: Alignment, limit: float, max_std_deg: float) -> str:
    r"""Why a gyro rotation is not trusted for its ellipsoid, or ``""``.

    Refused when the shape mismatch exceeds ``limit`` (a fraction), unless the mismatch is
    within the noise of the gyro solution (not significant by :func:`shape_test`) and the
    rotation's block-jackknife std is at most ``max_std_deg`` on every axis: a noisy gyro
    solution may differ in shape and still fix the rotation.
    """
    mismatch = alignment.extra.get("shape_mismatch", 0.0)
    if not mismatch > limit:
        return ""
    test = alignment.extra.get("shape_test")
    jack = alignment.extra.get("rotation_jackknife_std_deg")
    if test is not None and not test["significant"]:
        worst = float(np.max(jack))
        if worst <= max_std_deg:
            return ""
        return (
            f"the gyro solution's ellipsoid differs from the fit by {100 * mismatch:.1f} % "
            f"(> {100 * limit:g} %, within its noise), and its rotation is not determined "
            f"well enough to be trusted in spite of it (jackknife std {worst:.3f} deg > "
            f"{max_std_deg:g} deg)"
        )
    beyond = "" if test is None else f", significant: F = {test['f']:.3g} > {test['limit']:.3g}"
    return (
        f"the gyro solution's ellipsoid differs from the fit by {100 * mismatch:.1f} % "
        f"(> {100 * limit:g} %{beyond}): gyro bias or timing error"
    )


def _corrected(gyr: np.ndarray, t: np.ndarray, bias, offset_s: float) -> np.ndarray:
    """Rates minus ``bias``, resampled at ``t + offset_s`` (edges held)."""
    g = gyr if bias is None else gyr - np.asarray(bias, dtype=float)
    if offset_s:
        g = np.column_stack([np.interp(t + offset_s, t, g[:, i]) for i in range(3)])
    return g


def _pairs(
    t: np.ndarray, lag_s: float, exclude: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``k`` and ``j`` of the sample pairs ``t_j ≥ t_k + lag_s`` (first such ``j``),
    without the pairs with an end in ``exclude`` (bool, shape (N,))."""
    if not lag_s > 0:
        raise InputError(f"`lag_s` must be positive, got {lag_s!r}")
    j = np.searchsorted(t, t + lag_s)
    k = np.nonzero(j < len(t))[0]
    if len(k) < 5:
        raise InputError(f"the gyro form needs at least 5 sample pairs {lag_s} s apart")
    j = j[k]
    if exclude is not None:
        keep = ~(exclude[k] | exclude[j])
        if keep.sum() < 5:
            raise InputError("fewer than 5 sample pairs outside the excluded samples")
        k, j = k[keep], j[keep]
    return k, j


def _gyro_rows(u: np.ndarray, orient: np.ndarray, k: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The (3n, 12) homogeneous system of the gyro form on pre-conditioned samples ``u``.

    Rows ``[(I₃ ⊗ u_jᵀ) − Φ (I₃ ⊗ u_kᵀ), −(I₃ − Φ)]`` with ``Φ = R_jᵀ R_k`` from the
    orientations ``orient`` (scalar-first quaternions, shape (N, 4)).
    """
    phi = matrices(product(conjugate(orient[j]), orient[k]))  # R_{k+l}^T R_k
    uk, uj = u[k], u[j]
    n = len(k)
    a = np.empty((n, 3, 12))
    a[:, :, 0:9] = -(phi[:, :, :, None] * uk[:, None, None, :]).reshape(n, 3, 9)
    for i in range(3):
        a[:, i, 3 * i : 3 * i + 3] += uj
    a[:, :, 9:12] = -(np.eye(3) - phi)
    return a.reshape(-1, 12)


def _system_residual(
    u: np.ndarray, gyr: np.ndarray, t: np.ndarray, k: np.ndarray, j: np.ndarray
) -> Callable[[np.ndarray | None, float], float]:
    r"""The gyro system's relative residual as a function of ``(bias, time_offset_s)``.

    ``σ₁₂²/Σσᵢ²``: the smallest singular value squared of the homogeneous system of
    :func:`_gyro_rows` on the pairs ``k, j`` over the total. With a bias or a timing
    error the integrated rotations ``Φ_k`` do not carry ``W y_k`` into ``W y_{k+ℓ}``,
    whatever ``W``, and the residual rises.
    """

    def cost(bias: np.ndarray | None, offset_s: float) -> float:
        orient = _integrate(_corrected(gyr, t, bias, offset_s), t)
        a = _gyro_rows(u, orient, k, j)
        lam = np.linalg.eigvalsh(a.T @ a)  # σᵢ² of the system, ascending
        return float(max(lam[0], 0.0) / np.sum(lam))

    return cost


def _residual_inputs(mag, gyr, t, lag_s, exclude=None):
    """Pre-conditioned samples, rates, times and the sample pairs of :func:`_system_residual`."""
    mag, gyr, t = _gyro_inputs(mag, gyr, t)
    mu, scale = precondition(mag)
    k, j = _pairs(t, lag_s, exclude)
    return (mag - mu) / scale, gyr, t, k, j


#: Bound (s) of the gyro-to-magnetometer time offset that :func:`estimate_time_offset`
#: and :func:`estimate_gyro_bias_and_offset` search.
MAX_TIME_OFFSET_S = 0.1
#: Bracket (s) at which :func:`estimate_time_offset`'s golden-section search stops; a
#: parabolic step through the best three points then gives the offset (it agreed with a
#: 0.1 ms bracket to 0.01 ms on the simulated and real recordings of the tests).
TIME_OFFSET_TOL_S = 2e-3


def estimate_time_offset(
    mag: np.ndarray,
    gyr: np.ndarray,
    t: np.ndarray,
    *,
    lag_s: float = 0.5,
    max_offset_s: float = MAX_TIME_OFFSET_S,
    exclude: np.ndarray | None = None,
) -> tuple[float, dict]:
    r"""Time offset (s) of the gyro rates against the magnetometer samples (§4.6.2).

    The offset ``δ`` within ``±max_offset_s`` that minimises the relative residual of the
    gyro system (:func:`_system_residual`), the rates read at ``t + δ``: golden-section
    search (:func:`~magfit.core.numeric.golden_minimum`) to a 2 ms bracket and a parabolic
    step, about a dozen integrations. A gyro whose
    sample is the mean rate over the following interval, or a filtered one that lags,
    is off by half a sample or more; uncorrected, that turns the gyro form's rotation by
    ``|ω| δ`` on average, tenths of a degree on a hand-held tumble.

    Parameters
    ----------
    mag, gyr : ndarray, shape (N, 3)
        Raw magnetometer samples and body rates (rad/s).
    t : ndarray, shape (N,)
        Strictly increasing times, s.
    lag_s : float
        Lag of the sample pairs, s.
    max_offset_s : float
        Search bound, s.
    exclude : ndarray of bool, shape (N,), optional
        Samples whose pairs are left out (as in :func:`gyro_alignment`).

    Returns
    -------
    time_offset_s : float
    info : dict
        ``residual_before`` and ``residual_after`` (the relative residual at 0 and at the
        offset), ``evaluations``.
    """
    if not max_offset_s > 0:
        raise InputError(f"`max_offset_s` must be positive, got {max_offset_s!r}")
    cost = _system_residual(*_residual_inputs(mag, gyr, t, lag_s, exclude))
    before = cost(None, 0.0)
    offset, after, evaluations = golden_minimum(
        lambda d: cost(None, d), -max_offset_s, max_offset_s, TIME_OFFSET_TOL_S, parabolic=True
    )
    if not after < before:  # the search found nothing better than no offset
        offset, after = 0.0, before
    return offset, {
        "residual_before": before,
        "residual_after": after,
        "evaluations": evaluations + 1,
    }


def estimate_gyro_bias_and_offset(
    mag: np.ndarray,
    gyr: np.ndarray,
    t: np.ndarray,
    *,
    lag_s: float = 0.5,
    max_offset_s: float = MAX_TIME_OFFSET_S,
    exclude: np.ndarray | None = None,
) -> tuple[np.ndarray, float, dict]:
    r"""Gyro bias and time offset that make the gyro form consistent (§4.6.2).

    Minimises the relative residual of the homogeneous gyro system
    (:func:`_system_residual`) jointly over the bias (3, rad/s) and the time offset (s,
    within ``±max_offset_s``). L-BFGS-B (numerical gradient) from zero. ``exclude``
    (bool, shape (N,)) leaves out the pairs that end on an excluded sample, as in
    :func:`estimate_time_offset`.

    Returns
    -------
    bias : ndarray, shape (3,)
    time_offset_s : float
    info : dict
        ``residual_before``, ``residual_after`` (the relative residual), ``evaluations``.
    """
    from scipy.optimize import minimize

    u, gyr, t, k, j = _residual_inputs(mag, gyr, t, lag_s, exclude)
    rate = float(np.sqrt(np.mean(gyr * gyr))) or 1.0
    system = _system_residual(u, gyr, t, k, j)

    def cost(p: np.ndarray) -> float:
        return system(p[:3] * 0.05 * rate, float(np.clip(p[3], -1.0, 1.0)) * max_offset_s)

    before = cost(np.zeros(4))
    res = minimize(
        lambda p: cost(p) / before,
        np.zeros(4),
        method="L-BFGS-B",
        bounds=[(-20.0, 20.0)] * 3 + [(-1.0, 1.0)],
        options={"maxfun": 150, "eps": 1e-4},
    )
    res.fun = float(res.fun) * before
    p = res.x
    bias = p[:3] * 0.05 * rate
    offset = float(np.clip(p[3], -1.0, 1.0)) * max_offset_s
    return (
        bias,
        offset,
        {
            "residual_before": before,
            "residual_after": float(res.fun),
            "evaluations": int(res.nfev),
        },
    )


def gyro_alignment(
    calibration: Calibration,
    mag: np.ndarray,
    gyr: np.ndarray,
    t: np.ndarray,
    *,
    lag_s: float = 0.5,
    estimate_bias: bool = False,
    estimate_offset: bool = True,
    test_above: float = MAX_SHAPE_MISMATCH,
    exclude: np.ndarray | None = None,
    jackknife_rotation: bool = False,
) -> Alignment:
    r"""Rotation ``R`` with ``R W ≈ W_gyro`` (Procrustes) from :func:`gyro_calibration`.

    The time offset of the rates is first estimated and removed
    (:func:`estimate_time_offset`, ``estimate_offset``; tens of milliseconds). With
    ``estimate_bias`` the gyro bias and the time offset are instead estimated jointly
    (:func:`estimate_gyro_bias_and_offset`, a few seconds); ``extra`` then also holds
    ``gyro_bias``. ``extra["time_offset_s"]`` is the offset removed, with the system
    residual before and after.

    Parameters
    ----------
    calibration : Calibration
        Magnitude fit whose frame is to be aligned.
    mag, gyr, t
        As in :func:`gyro_calibration`.
    lag_s : float
        Lag in seconds.
    estimate_bias : bool
        Estimate and remove a gyro bias with the time offset (default ``False``).
    estimate_offset : bool
        Estimate and remove the time offset alone (default ``True``; ignored with
        ``estimate_bias``).
    test_above : float
        Shape mismatch above which the jackknife test is made (default
        :data:`MAX_SHAPE_MISMATCH`, where :func:`gyro_shape_refusal` needs it; 0: always).
    exclude : ndarray of bool, shape (N,), optional
        Samples the magnitude fit did not trust (a robust fit's down-weighted ones): the
        sample pairs that end on one are left out of the gyro system, so that it and the
        fit it is compared with rest on the same samples (in the time offset and bias
        estimates too).
    jackknife_rotation : bool
        Compute the rotation's block-jackknife std whatever the mismatch (the shape test
        only above ``test_above``): the uncertainty of the rotation itself, where
        ``rotation_std_deg`` is the agreement between two lags.

    Returns
    -------
    Alignment
        ``source="gyro"``; ``rotation_std_deg`` is the rotation between the alignments
        obtained at ``lag_s`` and ``lag_s/2`` (a consistency measure, not a formal std),
        ``extra["shape_mismatch"]`` the relative difference of ``WᵀW`` between the gyro
        solution and ``calibration``; with at least 5 sample pairs per block and a
        mismatch above ``test_above``, ``extra["shape_test"]`` its significance
        (:func:`shape_test`, paired with the magnitude shape's change on the same blocks,
        :func:`_reference_changes`; ``"paired"`` is 0 when no ellipsoid could be fitted to
        pair with) and ``extra["rotation_jackknife_std_deg"]`` the rotation's
        block-jackknife std over
        :data:`SHAPE_TEST_BLOCKS` contiguous blocks of sample pairs. ``time_offset_s``,
        ``residual_before`` and ``residual_after`` are those of the offset (or bias and
        offset) estimate.
    """
    w_ref = calibration.soft_iron_matrix
    exclude = as_row_mask(exclude, len(mag))
    bias, offset, info = None, 0.0, {}
    if estimate_bias:
        bias, offset, info = estimate_gyro_bias_and_offset(
            mag, gyr, t, lag_s=lag_s, exclude=exclude
        )
        info = {**info, "gyro_bias": bias.tolist(), "time_offset_s": offset}
    elif estimate_offset:
        offset, info = estimate_time_offset(mag, gyr, t, lag_s=lag_s, exclude=exclude)
        info = {**info, "time_offset_s": offset}
    solutions = _gyro_solutions(
        mag, gyr, t, (lag_s, 0.5 * lag_s), calibration.field_strength, bias, offset, exclude
    )
    w_ref_inv = np.linalg.inv(w_ref)
    (_, w_g, n, jackknife), (_, w_half, _, _) = solutions
    rot = nearest_rotation(w_g @ w_ref_inv)
    spread = np.abs(np.degrees(matrix_rotvec(nearest_rotation(w_half @ w_ref_inv) @ rot.T)))
    m_ref = w_ref.T @ w_ref
    mismatch = float(np.linalg.norm(w_g.T @ w_g - m_ref) / np.linalg.norm(m_ref))
    tested = mismatch > test_above
    if jackknife is not None and (tested or jackknife_rotation):
        replicates, blocks = jackknife()
        # the rotation's block-jackknife std (contiguous blocks of sample pairs)
        turns = [matrix_rotvec(nearest_rotation(w @ w_ref_inv) @ rot.T) for w in replicates]
        jack = np.degrees(np.sqrt(np.diag(jackknife_covariance(turns))))
        info = {**info, "rotation_jackknife_std_deg": jack.tolist()}
        if tested:
            changes = _reference_changes(as_mag_array(mag), blocks, exclude)
            info["shape_test"] = shape_test(w_g, replicates, w_ref, changes)
            info["shape_test"]["paired"] = float(changes is not None)
    return Alignment(
        rotation=rot,
        rotation_vector_deg=np.degrees(matrix_rotvec(rot)),
        rotation_std_deg=spread,
        diversity=math.nan,
        n_used=n,
        source="gyro",
        extra={"shape_mismatch": mismatch, "lag_s": float(lag_s), **info},
    )


# ---------------------------------------------------------------------- policy
#: Tolerance (degrees) of the guard's inclination check: the issue's hand study found
#: every spurious rotation moving the inclination by more, every helpful one by less.
INCLINATION_MOVE_DEG = 3.0
#: False-alarm probability of the F test of a rotation against R = I.
GUARD_ALPHA = 1e-3


def _guard(a: Alignment) -> str:
    r"""Why a dot-product rotation is not trusted, or ``""`` (docs/verdict.md).

    (a) F test of the rotated model against ``R = I`` (3 extra parameters): the
    dot-product residual must fall significantly, ``F = ((SS₀ − SS₁)/3)/(SS₁/(n − 4))``
    above its ``1 − GUARD_ALPHA`` quantile (``n`` static samples, robust weights), with
    the residual of each sample taken as an angle, ``e_k/|d_k × R m̂_k|`` (a spurious
    rotation that turns the field towards the down vector shrinks the raw ``e`` without
    fitting the data better);
    (c), the rotation's jackknife uncertainty, is the ``max_rotation_std_deg`` gate; (b)
    the inclination must move from the pre-rotation estimate (``R = I``) by what a true
    rotation θ moves it on diverse attitudes, ``I − asin(sin I cos θ)``, within
    ``max(INCLINATION_MOVE_DEG, 3σ_I)``: a spurious rotation trades inclination for
    rotation and breaks this relation.
    """
    from scipy.special import fdtri  # F quantile; scipy.stats takes ~1 s to import

    ss0, ss1 = a.extra["ss_identity"], a.extra["ss_rotated"]
    n_eff = float(a.n_used)
    if not ss0 > ss1:
        return (
            f"the rotation does not lower the dot-product residual (sum of squares "
            f"{ss1:.4g} vs {ss0:.4g} at R = I)"
        )
    stat = ((ss0 - ss1) / 3.0) / (ss1 / max(n_eff - 4.0, 1.0)) if ss1 > 0 else math.inf
    limit = float(fdtri(3, max(n_eff - 4.0, 1.0), 1.0 - GUARD_ALPHA))
    if not stat > limit:
        return (
            f"the rotation does not lower the dot-product residual significantly "
            f"(F = {stat:.3g} < {limit:.3g} against R = I, {n_eff:.0f} samples)"
        )
    theta = math.radians(float(np.linalg.norm(a.rotation_vector_deg)))
    kappa = math.sin(math.radians(a.inclination_deg))
    expected = abs(a.inclination_deg - math.degrees(math.asin(kappa * math.cos(theta))))
    tol = max(INCLINATION_MOVE_DEG, 3.0 * a.inclination_std_deg)
    moved = abs(a.inclination_deg - a.extra["inclination_identity_deg"])
    if abs(moved - expected) > tol:
        return (
            f"the rotation moves the fitted inclination by {moved:.2f} deg from the "
            f"pre-rotation {a.extra['inclination_identity_deg']:.2f} deg, where a true "
            f"{math.degrees(theta):.1f} deg rotation moves it by {expected:.2f} (± {tol:.2f}): "
            "a spurious solution"
        )
    return ""


def _refusal(alignment: Alignment, inclination: float | None, gates: dict) -> str:
    a = alignment
    if a.n_used < gates["min_static"]:
        return (
            f"only {a.n_used} static samples (need {gates['min_static']}); hold the device "
            "still in several attitudes"
        )
    if a.source == "acc":
        if not a.diversity >= gates["min_diversity"]:
            return (
                f"attitude diversity {a.diversity:.3f} < {gates['min_diversity']}: the static "
                "samples do not span rotations about two axes (level-only or single-axis data)"
            )
        if not a.residual_deg <= gates["max_residual_deg"]:
            return (
                f"dot-product residual {a.residual_deg:.2f} deg > {gates['max_residual_deg']} deg: "
                "data too dynamic or field disturbed"
            )
        if inclination is not None:
            diff = abs(a.inclination_deg - math.degrees(inclination))
            tol = max(gates["max_inclination_diff_deg"], 3.0 * a.inclination_std_deg)
            if diff > tol:
                return (
                    f"estimated inclination {a.inclination_deg:.2f} deg differs from the given "
                    f"{math.degrees(inclination):.2f} deg by {diff:.2f} deg (> {tol:.2f}): "
                    "accelerometer and magnetometer disagree"
                )
    else:
        why = gyro_shape_refusal(a, MAX_SHAPE_MISMATCH, gates["max_rotation_std_deg"])
        if why:
            return why
    if a.source == "acc" and "ss_identity" in a.extra:
        why = _guard(a)
        if why:
            return why
    worst = float(np.max(a.rotation_std_deg))
    if not worst <= gates["max_rotation_std_deg"]:
        return (
            f"rotation not well determined (std {worst:.3f} deg > "
            f"{gates['max_rotation_std_deg']} deg)"
        )
    return ""


def align_calibration(
    calibration: Calibration,
    mag: np.ndarray,
    *,
    acc: np.ndarray | None = None,
    gyr: np.ndarray | None = None,
    t: np.ndarray | None = None,
    inclination: float | None = None,
    source: str = "auto",
    gravity: float | None = None,
    gravity_sign: float = 1.0,
    min_static: int = MIN_STATIC,
    min_diversity: float = MIN_DIVERSITY,
    max_rotation_std_deg: float = MAX_ROTATION_STD_DEG,
    max_residual_deg: float = MAX_RESIDUAL_DEG,
    max_inclination_diff_deg: float = MAX_INCLINATION_DIFF_DEG,
    lag_s: float = 0.5,
    gyro_bias: bool = False,
    exclude: np.ndarray | None = None,
) -> Calibration:
    r"""Rotate a calibration into the accelerometer/gyro frame when the data determine it.

    Parameters
    ----------
    calibration : Calibration
        A successful magnitude fit (any frame).
    mag : ndarray, shape (N, 3)
        Raw magnetometer samples the rotation is estimated on.
    acc, gyr : ndarray, shape (N, 3), optional
        Accelerometer (specific force) and gyro (rad/s) on the same rows.
    t : ndarray, shape (N,), optional
        Time, s (window of :func:`~magfit.attitude.static.static_mask`; required for
        the gyro form).
    inclination : float, optional
        Known inclination, radians; ``asin κ`` must agree with it.
    source : {"auto", "acc", "gyro"}
        ``"auto"``: DP when ``acc`` is given, the gyro form when ``gyr`` and ``t`` are and
        DP is refused or impossible (e.g. hand tumbling with no static samples).
    gravity, gravity_sign
        Gravity magnitude in the units of ``acc`` (inferred when ``None``); ``-1`` for
        drivers that report gravity instead of specific force.
    min_static, min_diversity, max_rotation_std_deg, max_residual_deg,
    max_inclination_diff_deg
        Gates; see the module docstring.
    lag_s : float
        Lag of the gyro form, s.
    gyro_bias : bool
        Before the gyro form, estimate the gyro bias and the gyro-to-magnetometer time
        offset jointly and remove them (:func:`estimate_gyro_bias_and_offset`; about a
        second per thousand samples). Hand-held recordings need it: an uncorrected bias
        makes the gyro solution's ellipsoid disagree with the magnitude fit, and the
        rotation is refused. Default ``False``.
    exclude : ndarray of bool, shape (N,), optional
        Samples the fit left out (outliers of a robust step): not static samples of the
        dot product, and the gyro form drops the pairs that end on one (with those of
        :func:`distrusted_samples`). The rates are still integrated over every sample:
        a subset of the rows would integrate across its gaps.

    Returns
    -------
    Calibration
        Frame ``"aligned"`` with ``W ← R W`` when applied, else an unchanged copy whose
        ``message`` says why; ``diagnostics["alignment"]`` holds the numbers either way.

    Raises
    ------
    InputError
        Unknown ``source``, or a source whose data are missing.
    """
    if source not in ("auto", "acc", "gyro"):
        raise InputError(f"`source` must be 'auto', 'acc' or 'gyro', got {source!r}")
    gates = {
        "min_static": int(min_static),
        "min_diversity": float(min_diversity),
        "max_rotation_std_deg": float(max_rotation_std_deg),
        "max_residual_deg": float(max_residual_deg),
        "max_inclination_diff_deg": float(max_inclination_diff_deg),
    }
    auto_source = source == "auto"
    if source == "auto":
        if acc is not None:
            source = "acc"
        elif gyr is not None and t is not None:
            source = "gyro"
        else:
            return _keep(calibration, None, "no accelerometer or gyro data: SPD frame kept")
    if source == "acc" and acc is None:
        raise InputError("alignment source 'acc' needs `acc` data")
    if source == "gyro" and (gyr is None or t is None):
        raise InputError("alignment source 'gyro' needs `gyr` and `t` data")
    if not calibration.success:
        return _keep(calibration, None, "base fit failed: nothing to align")
    mag = as_mag_array(mag)
    exclude = as_row_mask(exclude, len(mag))
    if source == "acc":
        acc = as_mag_array(acc, "acc")
        mask = static_mask(acc, gyr, t, gravity=gravity)
        if exclude is not None:
            mask &= ~exclude
        n_static = int(mask.sum())
        if n_static < max(gates["min_static"], 4):
            al = Alignment(
                rotation=np.eye(3),
                rotation_vector_deg=np.zeros(3),
                rotation_std_deg=np.full(3, math.inf),
                n_used=n_static,
            )
        else:
            # Canonical sample order (time, else the values) so that the jackknife blocks,
            # and therefore the result, do not depend on the row order of the input.
            idx = np.nonzero(mask)[0]
            m_hat = calibration.apply(mag[idx])
            down = down_vectors(acc[idx], gravity_sign)
            order = np.argsort(t[idx], kind="stable") if t is not None else np.lexsort(m_hat.T)
            al = dot_product_alignment(m_hat[order], down[order])
        al.extra["static_fraction"] = n_static / len(mag)
        al.reason = _refusal(al, inclination, gates)
        if al.reason and auto_source and gyr is not None and t is not None:
            gyro = _gyro_or_none(calibration, mag, gyr, t, lag_s, gyro_bias, exclude)
            if gyro is not None:
                gyro.reason = _refusal(gyro, inclination, gates)
                gyro.extra["acc_refused"] = al.reason
                if not gyro.reason:
                    al = gyro
                else:
                    al.reason = f"{al.reason}; gyro form: {gyro.reason}"
    else:
        al = _gyro_or_none(calibration, mag, gyr, t, lag_s, gyro_bias, exclude)
        if al is None:
            return _keep(calibration, None, "the gyro form could not be solved on these data")
        al.reason = _refusal(al, inclination, gates)
    if al.reason:
        return _keep(calibration, al, al.reason)
    al.applied = True
    out = calibration.replace(
        soft_iron_matrix=al.rotation @ calibration.soft_iron_matrix, frame="aligned"
    )
    out.diagnostics["alignment"] = al.to_dict()
    out.diagnostics["frame_before_alignment"] = calibration.frame
    return out


#: Methods whose ``downweighted_indices`` are positions of the samples they were fitted on
#: (one robust weight per sample); ``auto`` counts when it chose one of them.
PER_SAMPLE_WEIGHTS = ("robust-quadric",)


def distrusted_samples(
    calibration: Calibration, n: int, exclude: np.ndarray | None = None
) -> np.ndarray | None:
    r"""The samples a robust fit down-weighted (bool, shape (n,)), with those of ``exclude``.

    The fit's own list counts only for a model (:attr:`Calibration.model`) in
    :data:`PER_SAMPLE_WEIGHTS` fitted on these ``n`` samples (``n_samples`` 0, as inside a
    method, or ``n``) that lists them all. ``None`` when neither gives a sample.
    """
    own = _downweighted(calibration, n)
    if exclude is None:
        return own
    return exclude if own is None else own | exclude


def _downweighted(calibration: Calibration, n: int) -> np.ndarray | None:
    d = calibration.diagnostics
    if calibration.model not in PER_SAMPLE_WEIGHTS or calibration.n_samples not in (0, n):
        return None
    idx = d.get("downweighted_indices")
    if not idx or d.get("downweighted_truncated") or d.get("n_downweighted") != len(idx):
        return None
    idx = np.asarray(idx, dtype=int)
    if idx.min() < 0 or idx.max() >= n:
        return None
    mask = np.zeros(n, bool)
    mask[idx] = True
    return mask


def _gyro_or_none(
    calibration, mag, gyr, t, lag_s, gyro_bias=False, exclude=None
) -> Alignment | None:
    try:
        return gyro_alignment(
            calibration,
            mag,
            gyr,
            t,
            lag_s=lag_s,
            estimate_bias=gyro_bias,
            exclude=distrusted_samples(calibration, len(mag), exclude),
        )
    except (InputError, np.linalg.LinAlgError):
        return None


def _keep(calibration: Calibration, al: Alignment | None, reason: str) -> Calibration:
    out = calibration.replace()
    note = f"alignment not applied: {reason}"
    out.message = f"{out.message}; {note}" if out.message else note
    info = al.to_dict() if al is not None else {"applied": False}
    info["reason"] = reason
    info["applied"] = False
    out.diagnostics["alignment"] = info
    return out


def polar_rotation(matrix: np.ndarray) -> np.ndarray:
    """Rotation factor ``R`` of ``W = R P`` (``P`` = :func:`~magfit.core.calibration.spd_part`)."""
    return matrix @ np.linalg.inv(spd_part(matrix))
