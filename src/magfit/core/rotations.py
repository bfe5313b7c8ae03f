r"""Quaternion conventions on top of :class:`scipy.spatial.transform.Rotation`.

magfit's recordings store the reference orientation as Hamilton quaternions, scalar first
(the CSV columns ``qw,qx,qy,qz``), body → world: ``v_world = R(q) v_body``. SciPy's
``Rotation.from_quat``/``as_quat`` use scalar-last ``[x, y, z, w]`` (the
``scalar_first`` argument needs SciPy ≥ 1.14; magfit supports SciPy ≥ 1.10), so the
conversion here only reorders columns. The quaternion algebra (products, rotating
vectors) is SciPy's, with one exception: :func:`matrices`, the rotation matrices of unit
quaternions, is the closed form in NumPy, so that code which needs only matrices (the
fit's uncertainty diagnostics) does not import :mod:`scipy.spatial` (about 70 ms of
start-up); it equals ``Rotation.as_matrix`` to rounding (tested). SciPy is imported on
the first call that needs it.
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
    "from_scalar_first",
    "matrices",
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


def rotvec_matrix(rotvec: object) -> np.ndarray:
    r"""Rotation matrix of a rotation vector (axis × angle, radians), without SciPy.

    The quaternion ``(cos(θ/2), sin(θ/2) v/θ)`` through :func:`matrices`; ``θ = 0`` gives
    the identity.

    Parameters
    ----------
    rotvec : array_like, shape (3,)
        Rotation vector, radians.

    Returns
    -------
    ndarray, shape (3, 3)
        What ``Rotation.from_rotvec(rotvec).as_matrix()`` gives, to rounding.

    Examples
    --------
    >>> import math
    >>> (rotvec_matrix([0.0, 0.0, math.pi / 2]) @ [1.0, 0.0, 0.0]).round(12).tolist()
    [0.0, 1.0, 0.0]
    """
    v = np.asarray(rotvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(v))
    half = 0.5 * np.sinc(theta / (2.0 * np.pi))  # sin(θ/2)/θ, 1/2 at θ = 0
    return matrices(np.r_[np.cos(theta / 2.0), half * v])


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

    For body-frame increments ``S_k = exp([ω_k Δt_k]×)`` this integrates an orientation
    body → world. The products are formed by a ⌈log₂(M + 1)⌉-step parallel prefix scan
    (Hillis–Steele; composition is associative) of SciPy compositions, so the cost is
    O(M log M) in vectorised calls instead of M Python-level products.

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
    q = np.vstack([head, tail])
    shift = 1
    while shift < len(q):
        q[shift:] = (Rotation.from_quat(q[:-shift]) * Rotation.from_quat(q[shift:])).as_quat()
        shift *= 2
    return Rotation.from_quat(q)
