r"""Quaternion conventions, and the rotation kernels magfit computes without SciPy.

magfit's recordings store the reference orientation as Hamilton quaternions, scalar first
(the CSV columns ``qw,qx,qy,qz``), body → world: ``v_world = R(q) v_body``. SciPy's
``Rotation.from_quat``/``as_quat`` use scalar-last ``[x, y, z, w]`` (the
``scalar_first`` argument needs SciPy ≥ 1.14; magfit supports SciPy ≥ 1.10), so the
conversion here only reorders columns.

The kernels a fit and its verdict need are closed forms in NumPy on scalar-first arrays,
so that ``magfit fit`` does not import :mod:`scipy.spatial` (which brings qhull, the k-d
tree and :mod:`scipy.sparse`: 0.1–0.4 s of start-up): :func:`matrices` (quaternion →
matrix), :func:`rotvec_quat` and :func:`rotvec_matrix` (rotation vector → quaternion,
matrix), :func:`matrix_rotvec` (matrix → rotation vector), :func:`product` and
:func:`conjugate` (the Hamilton product and the inverse), :func:`cumulative_product`
(the running products that integrate body rates) and :func:`nearest_rotation` (the
orthogonal Procrustes solution). Each equals SciPy's ``Rotation`` to
rounding (tested with SciPy as the oracle). :func:`from_scalar_first`,
:func:`as_scalar_first` and :func:`accumulate` take or give SciPy ``Rotation`` objects
and import SciPy on first call.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from magfit.core.errors import InputError

if TYPE_CHECKING:  # pragma: no cover - annotations only
    from scipy.spatial.transform import Rotation

__all__ = [
    "accumulate",
    "as_scalar_first",
    "conjugate",
    "cumulative_product",
    "from_scalar_first",
    "matrices",
    "matrix_rotvec",
    "nearest_rotation",
    "product",
    "rotation_angle_deg",
    "rotvec_matrix",
    "rotvec_quat",
    "scalar_first_to_last",
    "scalar_last_to_first",
]


def _reorder(quat: object, order: list[int]) -> np.ndarray:
    q = np.asarray(quat, dtype=float)
    if q.ndim < 1 or q.shape[-1] != 4:
        raise InputError(f"Expected quaternions with shape (..., 4), got {q.shape}.")
    return q[..., order]


def scalar_first_to_last(quat: object) -> np.ndarray:
    r"""Reorder ``[w, x, y, z]`` (shape (..., 4)) to SciPy's ``[x, y, z, w]``; a new array."""
    return _reorder(quat, [1, 2, 3, 0])


def scalar_last_to_first(quat: object) -> np.ndarray:
    r"""Reorder SciPy's ``[x, y, z, w]`` (shape (..., 4)) to ``[w, x, y, z]``; a new array."""
    return _reorder(quat, [3, 0, 1, 2])


def from_scalar_first(quat: object, name: str = "quat") -> Rotation:
    r"""Rotation(s) from Hamilton, scalar-first quaternions (normalised by SciPy).

    Parameters
    ----------
    quat : array_like, shape (N, 4) or (4,)
        ``[w, x, y, z]``; any non-zero length.
    name : str
        Argument name for error messages.

    Returns
    -------
    scipy.spatial.transform.Rotation
        N rotations, or a single one for shape (4,).

    Raises
    ------
    InputError
        A wrong shape, or a zero-length or non-finite quaternion.

    Examples
    --------
    >>> import math
    >>> c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)  # 90° about z
    >>> from_scalar_first([c, 0.0, 0.0, s]).apply([1.0, 0.0, 0.0]).round(12).tolist()
    [0.0, 1.0, 0.0]
    """
    from scipy.spatial.transform import Rotation

    q, _ = _checked(quat, name)
    return Rotation.from_quat(scalar_first_to_last(q))


def _checked(quat: object, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``quat`` as a float array of shape (N, 4) or (4,), and its lengths; or InputError."""
    try:
        q = np.asarray(quat, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"Expected `{name}` to be numeric with shape (N, 4).") from None
    if q.ndim not in (1, 2) or q.shape[-1] != 4:
        raise InputError(f"Expected `{name}` to have shape (N, 4) or (4,), got {q.shape}.")
    norm = np.linalg.norm(q, axis=-1)
    if not np.all(np.isfinite(norm)) or np.any(norm == 0.0):
        raise InputError(f"`{name}` has zero-length or non-finite quaternions")
    return q, norm


def matrices(quat: object, name: str = "quat") -> np.ndarray:
    r"""Rotation matrices of Hamilton, scalar-first quaternions (normalised first).

    The closed form ``R = I + 2w[v]× + 2[v]×²`` of a unit quaternion ``(w, v)``, written
    out element by element. Arguments and errors as :func:`from_scalar_first`.

    Returns
    -------
    ndarray, shape (N, 3, 3) or (3, 3)
        ``R`` with ``v_world = R v_body`` (what ``from_scalar_first(quat).as_matrix()``
        gives, to rounding).

    Examples
    --------
    >>> import math
    >>> c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)  # 90° about z
    >>> (matrices([c, 0.0, 0.0, s]) @ [1.0, 0.0, 0.0]).round(12).tolist()
    [0.0, 1.0, 0.0]
    """
    q, norm = _checked(quat, name)
    w, x, y, z = np.moveaxis(q / norm[..., None], -1, 0)
    out = np.empty((*q.shape[:-1], 3, 3))
    out[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[..., 0, 1] = 2.0 * (x * y - z * w)
    out[..., 0, 2] = 2.0 * (x * z + y * w)
    out[..., 1, 0] = 2.0 * (x * y + z * w)
    out[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[..., 1, 2] = 2.0 * (y * z - x * w)
    out[..., 2, 0] = 2.0 * (x * z - y * w)
    out[..., 2, 1] = 2.0 * (y * z + x * w)
    out[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return out


def rotvec_quat(rotvec: object) -> np.ndarray:
    r"""Unit quaternions (Hamilton, scalar first) of rotation vectors, without SciPy.

    ``(cos(θ/2), sin(θ/2) v/θ)`` with ``θ = |v|``; ``sin(θ/2)/θ`` is taken as
    ``sinc(θ/2π)/2``, which is ``1/2`` at ``θ = 0`` and exact to rounding near it.

    Parameters
    ----------
    rotvec : array_like, shape (..., 3)
        Rotation vectors (axis × angle), radians.

    Returns
    -------
    ndarray, shape (..., 4)
        ``[w, x, y, z]`` with ``w ≥ 0`` for ``θ ≤ π``; what
        ``Rotation.from_rotvec(rotvec).as_quat()`` gives, reordered, to rounding.

    Raises
    ------
    InputError
        A wrong shape or a non-finite vector.

    Examples
    --------
    >>> import math
    >>> rotvec_quat([0.0, 0.0, math.pi]).round(12).tolist()
    [0.0, 0.0, 0.0, 1.0]
    """
    v = _vectors(rotvec, "rotvec", (3,))
    theta = np.sqrt(np.sum(v * v, axis=-1))
    half = 0.5 * np.sinc(theta / (2.0 * np.pi))  # sin(θ/2)/θ, 1/2 at θ = 0
    out = np.empty((*v.shape[:-1], 4))
    out[..., 0] = np.cos(theta / 2.0)
    out[..., 1:] = half[..., None] * v
    return out


def rotvec_matrix(rotvec: object) -> np.ndarray:
    r"""Rotation matrices of rotation vectors (axis × angle, radians), without SciPy.

    :func:`matrices` of :func:`rotvec_quat`; ``θ = 0`` gives the identity.

    Parameters
    ----------
    rotvec : array_like, shape (..., 3)
        Rotation vectors, radians.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        What ``Rotation.from_rotvec(rotvec).as_matrix()`` gives, to rounding.

    Examples
    --------
    >>> import math
    >>> (rotvec_matrix([0.0, 0.0, math.pi / 2]) @ [1.0, 0.0, 0.0]).round(12).tolist()
    [0.0, 1.0, 0.0]
    """
    q = rotvec_quat(rotvec)
    return matrices(q.reshape(-1, 4)).reshape(*q.shape[:-1], 3, 3)


#: Largest deviation of ``R Rᵀ`` from ``I`` that :func:`matrix_rotvec` accepts as a
#: rotation: products of a few hundred rotations stay within 1e-13; a matrix that is not a
#: rotation is far outside.
ORTHOGONALITY_TOL = 1e-9


def matrix_rotvec(matrix: object) -> np.ndarray:
    r"""Rotation vectors (axis × angle, radians) of rotation matrices, without SciPy.

    The quaternion is built from the largest of ``1 + tr R`` and ``1 + 2R_ii − tr R``
    (Shepperd's choice, so that the element divided by is never small), normalised and
    given ``w ≥ 0``; then ``θ = 2 atan2(|v|, w)`` and the vector ``θ v/|v|`` (zero at
    ``v = 0``). At ``θ = π`` the sign of the axis is arbitrary, as for any rotation-vector
    conversion.

    Parameters
    ----------
    matrix : array_like, shape (..., 3, 3)
        Rotation matrices (orthogonal to rounding, determinant +1); they are not
        re-orthogonalised.

    Returns
    -------
    ndarray, shape (..., 3)
        What ``Rotation.from_matrix(matrix).as_rotvec()`` gives, to rounding.

    Raises
    ------
    InputError
        A wrong shape, a non-finite entry, or a matrix that is not a rotation (``R Rᵀ``
        off ``I`` by more than :data:`ORTHOGONALITY_TOL`, or ``det R ≤ 0``).

    Examples
    --------
    >>> import numpy as np
    >>> matrix_rotvec([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).round(12).tolist()
    [0.0, 0.0, 1.570796326795]
    """
    m = _vectors(matrix, "matrix", (3, 3))
    gram = m @ np.swapaxes(m, -1, -2)
    if m.size and (
        float(np.max(np.abs(gram - np.eye(3)))) > ORTHOGONALITY_TOL or np.any(np.linalg.det(m) <= 0)
    ):
        raise InputError("`matrix` is not a rotation matrix (orthogonal, determinant +1)")
    d0, d1, d2 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = d0 + d1 + d2
    s21, s02, s10 = (
        m[..., 2, 1] + m[..., 1, 2],
        m[..., 0, 2] + m[..., 2, 0],
        m[..., 1, 0] + m[..., 0, 1],
    )
    a21, a02, a10 = (
        m[..., 2, 1] - m[..., 1, 2],
        m[..., 0, 2] - m[..., 2, 0],
        m[..., 1, 0] - m[..., 0, 1],
    )
    candidates = np.stack(  # (..., 4 choices, [w, x, y, z])
        [
            np.stack([1.0 + trace, a21, a02, a10], axis=-1),
            np.stack([a21, 1.0 + 2.0 * d0 - trace, s10, s02], axis=-1),
            np.stack([a02, s10, 1.0 + 2.0 * d1 - trace, s21], axis=-1),
            np.stack([a10, s02, s21, 1.0 + 2.0 * d2 - trace], axis=-1),
        ],
        axis=-2,
    )
    choice = np.argmax(np.stack([trace, d0, d1, d2], axis=-1), axis=-1)
    q = np.take_along_axis(candidates, choice[..., None, None], axis=-2)[..., 0, :]
    q = q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    q = np.where(q[..., :1] < 0.0, -q, q)
    sin_half = np.sqrt(np.sum(q[..., 1:] * q[..., 1:], axis=-1))
    theta = 2.0 * np.arctan2(sin_half, q[..., 0])
    scale = np.divide(theta, sin_half, out=np.zeros_like(theta), where=sin_half > 0.0)
    return scale[..., None] * q[..., 1:]


def nearest_rotation(matrix: object) -> np.ndarray:
    r"""The proper rotation nearest to ``matrix`` in the Frobenius norm (Procrustes).

    ``R = U diag(1, 1, det(U Vᵀ)) Vᵀ`` from the SVD ``M = U Σ Vᵀ``: the rotation factor
    of the polar decomposition when ``det M > 0``, and a proper rotation (``det R = +1``)
    also when ``M`` holds a reflection.

    Parameters
    ----------
    matrix : array_like, shape (3, 3)

    Returns
    -------
    ndarray, shape (3, 3)

    Raises
    ------
    numpy.linalg.LinAlgError
        The SVD did not converge (a non-finite matrix).
    """
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=float))
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float | np.ndarray:
    r"""Angle of ``bᵀ a`` (the rotation between rotation matrices ``a`` and ``b``), degrees.

    ``atan2(|axial part|, (trace − 1)/2)``, accurate near 0° and near 180° alike.

    Parameters
    ----------
    a, b : ndarray, shape (..., 3, 3)
        Rotation matrices; leading dimensions broadcast.

    Returns
    -------
    float or ndarray
        In [0, 180]; a float for two single matrices.

    Examples
    --------
    >>> round(rotation_angle_deg(rotvec_matrix([0.0, 0.0, np.pi / 6]), np.eye(3)), 9)
    30.0
    """
    m = np.swapaxes(np.asarray(b, float), -1, -2) @ np.asarray(a, float)
    axial = np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )
    sine = 0.5 * np.linalg.norm(axial, axis=-1)
    cosine = 0.5 * (np.trace(m, axis1=-2, axis2=-1) - 1.0)
    angle = np.degrees(np.arctan2(sine, cosine))
    return float(angle) if np.ndim(angle) == 0 else angle


def product(a: object, b: object) -> np.ndarray:
    r"""Hamilton products ``a ⊗ b`` of scalar-first quaternions (broadcast), without SciPy.

    ``R(a ⊗ b) = R(a) R(b)``: ``b`` is applied first. Not normalised (the product of
    unit quaternions is one, to rounding).

    Parameters
    ----------
    a, b : array_like, shape (..., 4)
        ``[w, x, y, z]``.

    Returns
    -------
    ndarray, shape (..., 4)
        What ``(Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()`` gives for unit
        quaternions, reordered, to rounding.

    Examples
    --------
    >>> import math
    >>> c = math.cos(math.pi / 8); s = math.sin(math.pi / 8)  # 45° about z
    >>> product([c, 0, 0, s], [c, 0, 0, s]).round(12).tolist()  # 90° about z
    [0.707106781187, 0.0, 0.0, 0.707106781187]
    """
    p = _vectors(a, "a", (4,))
    q = _vectors(b, "b", (4,))
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[..., 0] = pw * qw - px * qx - py * qy - pz * qz
    out[..., 1] = pw * qx + px * qw + py * qz - pz * qy
    out[..., 2] = pw * qy - px * qz + py * qw + pz * qx
    out[..., 3] = pw * qz + px * qy - py * qx + pz * qw
    return out


def conjugate(quat: object) -> np.ndarray:
    r"""``[w, −x, −y, −z]``: the inverse rotation of unit quaternions (shape (..., 4))."""
    q = _vectors(quat, "quat", (4,)).copy()
    q[..., 1:] *= -1.0
    return q


def cumulative_product(start: object, steps: object) -> np.ndarray:
    r"""Running products ``q_0 = start``, ``q_k = q_{k−1} ⊗ s_{k−1}`` (k = 1 … M), unit.

    For body-frame increments ``s_k`` (:func:`rotvec_quat` of ``ω_k Δt_k``) this
    integrates an orientation body → world. The products are formed by a
    ⌈log₂(M + 1)⌉-step parallel prefix scan (Hillis–Steele; the product is associative),
    each step one vectorised :func:`product` of the array with itself shifted and a
    normalisation, so the cost is O(M log M) in array operations instead of M
    Python-level products.

    Parameters
    ----------
    start : array_like, shape (4,)
        ``q_0``, scalar first, any non-zero length.
    steps : array_like, shape (M, 4)
        ``s_0 … s_{M−1}`` (M ≥ 0), scalar first, any non-zero length.

    Returns
    -------
    ndarray, shape (M + 1, 4)
        Unit quaternions, scalar first.

    Raises
    ------
    InputError
        ``start`` is not one quaternion, or a quaternion is zero or non-finite.

    Examples
    --------
    >>> import numpy as np
    >>> steps = rotvec_quat(np.tile([0.0, 0.0, np.pi / 8], (4, 1)))
    >>> q = cumulative_product([1.0, 0.0, 0.0, 0.0], steps)
    >>> np.degrees(np.linalg.norm(matrix_rotvec(matrices(q)), axis=1)).round(9).tolist()
    [0.0, 22.5, 45.0, 67.5, 90.0]
    """
    head, head_norm = _checked(start, "start")
    if head.shape != (4,):
        raise InputError("`start` must be a single rotation")
    tail = np.asarray(steps, dtype=float).reshape(-1, 4)
    if len(tail):
        tail, tail_norm = _checked(tail, "steps")
        tail = tail / tail_norm[:, None]
    q = np.vstack([head / head_norm, tail])
    shift = 1
    while shift < len(q):
        step = product(q[:-shift], q[shift:])
        q[shift:] = step / np.sqrt(np.einsum("ij,ij->i", step, step))[:, None]
        shift *= 2
    return q


def _vectors(value: object, name: str, tail: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float array whose last axes are ``tail``; or InputError."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"Expected `{name}` to be numeric.") from None
    if v.ndim < len(tail) or v.shape[v.ndim - len(tail) :] != tail:
        shape = ", ".join(["...", *map(str, tail)])
        raise InputError(f"Expected `{name}` to have shape ({shape}), got {v.shape}.")
    if not np.all(np.isfinite(v)):
        raise InputError(f"`{name}` has non-finite values")
    return v


def as_scalar_first(rotation: Rotation, *, positive_scalar: bool = False) -> np.ndarray:
    r"""Hamilton, scalar-first unit quaternions ``[w, x, y, z]`` of ``rotation``.

    Parameters
    ----------
    rotation : scipy.spatial.transform.Rotation
    positive_scalar : bool
        Flip the sign of quaternions with ``w < 0`` (``q`` and ``−q`` are the same
        rotation), so that ``w ≥ 0``.

    Returns
    -------
    ndarray, shape (N, 4) or (4,)
    """
    q = scalar_last_to_first(rotation.as_quat())
    if positive_scalar:
        q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    return q


def accumulate(start: Rotation, steps: Rotation) -> Rotation:
    r"""Running products ``R_0 = start``, ``R_k = R_{k−1} · S_{k−1}`` (k = 1 … M).

    :func:`cumulative_product` on SciPy ``Rotation`` objects (the quaternions are
    reordered on the way in and out).

    Parameters
    ----------
    start : scipy.spatial.transform.Rotation
        A single rotation ``R_0``.
    steps : scipy.spatial.transform.Rotation
        M rotations ``S_0 … S_{M−1}`` (M ≥ 0).

    Returns
    -------
    scipy.spatial.transform.Rotation
        M + 1 rotations.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> steps = Rotation.from_rotvec(np.tile([0.0, 0.0, np.pi / 8], (4, 1)))
    >>> np.degrees(accumulate(Rotation.identity(), steps).magnitude()).round(9).tolist()
    [0.0, 22.5, 45.0, 67.5, 90.0]
    """
    from scipy.spatial.transform import Rotation

    head = np.asarray(start.as_quat(), dtype=float)
    if head.shape != (4,):
        raise InputError("`start` must be a single rotation")
    tail = np.asarray(steps.as_quat(), dtype=float).reshape(-1, 4)
    q = cumulative_product(scalar_last_to_first(head), scalar_last_to_first(tail))
    return Rotation.from_quat(scalar_first_to_last(q))
