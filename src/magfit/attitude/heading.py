r"""Tilt-compensated heading and reference heading from an orientation quaternion.

Implements docs/theory.md §5:

* (H1) vector form, valid in any right-handed body frame and for any forward axis
  **[verified]**::

      d = −s·a/|a|          (down; s = gravity_sign, +1 for specific force)
      e = (d × m)/|d × m|   (magnetic east)
      n = e × d             (magnetic north, horizontal)
      ψ = atan2(fwdᵀe, fwdᵀn)

* (H2) Euler form for an FRD body frame (forward x, right y, down z) in NED, used as a
  cross-check of (H1) **[confirmed]**.
* (H3) reference heading: the compass azimuth (clockwise from north) of the body forward
  axis rotated into the world frame by a Hamilton, scalar-first, body → world quaternion;
  world ENU or NED **[confirmed]**.
* (H4) wrapping to [−180°, 180°) and the circular-mean offset δ0 **[confirmed]**.

Angles are radians unless ``degrees=True``. Heading is clockwise from (magnetic or
reference) north seen from above.

Minimum data: one sample; no fitting happens here.
"""

from __future__ import annotations

import math

import numpy as np

from magfit.core.errors import InputError
from magfit.core.rotations import from_scalar_first, matrices

__all__ = [
    "FORWARD_AXES",
    "WORLD_FRAMES",
    "azimuth_in_world",
    "circular_mean",
    "forward_vector",
    "heading_errors",
    "heading_euler",
    "quat_to_matrix",
    "reference_heading",
    "rotate_to_world",
    "tilt_compensated_heading",
    "wrap_angle",
]

FORWARD_AXES = ("x", "y", "z")
WORLD_FRAMES = ("enu", "ned")


def _rows(values: object, name: str, width: int = 3) -> tuple[np.ndarray, bool]:
    """``values`` as float rows of ``width``; also return whether it was a single row."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"Expected `{name}` to be numeric with shape (N, {width}).") from None
    single = arr.ndim == 1
    if single:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InputError(f"Expected `{name}` to have shape (N, {width}), got {np.shape(values)}.")
    return arr, single


def _out(angles: np.ndarray, single: bool, degrees: bool) -> np.ndarray | float:
    if degrees:
        angles = np.rad2deg(angles)
    return float(angles[0]) if single else angles


def forward_vector(forward: str | object = "x") -> np.ndarray:
    r"""Unit body forward axis from ``"x"``, ``"y"``, ``"z"`` or a 3-vector.

    Parameters
    ----------
    forward : {"x", "y", "z"} or array_like, shape (3,)
        Body axis whose heading is wanted (a leading ``-`` flips it, e.g. ``"-z"``).

    Returns
    -------
    ndarray, shape (3,)
    """
    if isinstance(forward, str):
        text = forward.strip().lower()
        sign = -1.0 if text.startswith("-") else 1.0
        axis = text.lstrip("+-")
        if axis not in FORWARD_AXES:
            raise InputError(
                f"`forward` must be one of x, y, z (optionally signed), got {forward!r}"
            )
        vec = np.zeros(3)
        vec[FORWARD_AXES.index(axis)] = sign
        return vec
    try:
        vec = np.asarray(forward, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"`forward` must be x, y, z or a 3-vector, got {forward!r}") from None
    norm = float(np.linalg.norm(vec)) if vec.shape == (3,) else 0.0
    if vec.shape != (3,) or not math.isfinite(norm) or norm == 0.0:
        raise InputError(f"`forward` must be a non-zero finite 3-vector, got {forward!r}")
    return vec / norm


def _check_world(world: str) -> str:
    w = str(world).lower()
    if w not in WORLD_FRAMES:
        raise InputError(f"`world` must be 'enu' or 'ned', got {world!r}")
    return w


def wrap_angle(angle: object, *, degrees: bool = False) -> np.ndarray | float:
    r"""Wrap angles to [−π, π) (or [−180°, 180°) with ``degrees=True``), (H4).

    Parameters
    ----------
    angle : float or array_like
        Angles in radians (degrees with ``degrees=True``).

    Returns
    -------
    float or ndarray
        Same shape as ``angle``.

    Examples
    --------
    >>> wrap_angle([180.0, -180.0, 190.0, -541.0], degrees=True)
    array([-180., -180., -170.,  179.])
    """
    half = 180.0 if degrees else math.pi
    arr = np.asarray(angle, dtype=float)
    out = np.mod(arr + half, 2.0 * half) - half
    # mod can return 2*half for tiny negative inputs because of rounding
    out = np.where(out >= half, out - 2.0 * half, out)
    return float(out) if out.ndim == 0 else out


def circular_mean(angle: object, *, degrees: bool = False) -> float:
    r"""Circular mean ``atan2(Σ sin, Σ cos)`` of angles (δ0 of (H4)).

    Parameters
    ----------
    angle : array_like, shape (N,)
        Angles in radians (degrees with ``degrees=True``); N ≥ 1.

    Returns
    -------
    float
        In [−π, π) (or degrees). ``nan`` when the resultant vanishes (to rounding), e.g.
        for two opposite angles.
    """
    arr = np.asarray(angle, dtype=float).ravel()
    if arr.size == 0:
        raise InputError("`angle` is empty: the circular mean needs at least one value")
    rad = np.deg2rad(arr) if degrees else arr
    s, c = float(np.sum(np.sin(rad))), float(np.sum(np.cos(rad)))
    if math.hypot(s, c) <= 1e-12 * arr.size:
        return math.nan
    mean = float(wrap_angle(math.atan2(s, c)))
    return math.degrees(mean) if degrees else mean


def heading_errors(
    heading: object,
    reference: object,
    *,
    remove_offset: bool = True,
    degrees: bool = False,
) -> tuple[np.ndarray, float]:
    r"""Wrapped heading errors and the circular-mean offset removed from them, (H4).

    ``e_k = wrap(ψ_k − ψ_ref,k − δ0)`` with ``δ0`` the circular mean of ``ψ − ψ_ref``.

    Parameters
    ----------
    heading, reference : array_like, shape (N,)
        Estimated and reference headings (radians, or degrees with ``degrees=True``).
    remove_offset : bool
        Estimate and remove ``δ0`` (default); otherwise ``δ0 = 0``.

    Returns
    -------
    errors : ndarray, shape (N,)
    offset : float
        ``δ0`` in the same unit.
    """
    psi = np.asarray(heading, dtype=float).ravel()
    ref = np.asarray(reference, dtype=float).ravel()
    if psi.shape != ref.shape:
        raise InputError(
            f"`heading` and `reference` differ in length: {psi.shape[0]} vs {ref.shape[0]}"
        )
    diff = wrap_angle(psi - ref, degrees=degrees)
    diff = np.atleast_1d(diff)
    offset = circular_mean(diff, degrees=degrees) if remove_offset else 0.0
    if not math.isfinite(offset):
        offset = 0.0
    return np.atleast_1d(wrap_angle(diff - offset, degrees=degrees)), offset


def tilt_compensated_heading(
    mag: object,
    acc: object,
    *,
    forward: str | object = "x",
    gravity_sign: float = 1.0,
    degrees: bool = False,
) -> np.ndarray | float:
    r"""Compass heading of the body forward axis from field and accelerometer, (H1).

    Parameters
    ----------
    mag : array_like, shape (N, 3) or (3,)
        Calibrated magnetic field in the accelerometer (body) frame, any unit.
    acc : array_like, shape (N, 3) or (3,)
        Accelerometer, specific force (reads +g on the up axis at rest), any unit.
    forward : {"x", "y", "z"} or array_like, shape (3,)
        Body forward axis.
    gravity_sign : float
        ``+1`` for specific force (down = −a/|a|); ``−1`` for drivers that report
        gravity (down = +a/|a|).
    degrees : bool
        Return degrees instead of radians.

    Returns
    -------
    float or ndarray, shape (N,)
        Heading in [−π, π), clockwise from magnetic north seen from above. ``nan`` where
        the field is parallel to gravity or the accelerometer reads zero.

    Examples
    --------
    A level FLU device (x forward, y left, z up) pointing east; north is then on its
    +y axis and the field dips 60°:

    >>> round(tilt_compensated_heading([0.0, 0.5, -0.866], [0, 0, 9.81], degrees=True), 6)
    90.0
    """
    m, single_m = _rows(mag, "mag")
    a, single_a = _rows(acc, "acc")
    if m.shape != a.shape:
        raise InputError(f"`mag` and `acc` differ in shape: {m.shape} vs {a.shape}")
    if gravity_sign not in (1, -1, 1.0, -1.0):
        raise InputError(f"`gravity_sign` must be +1 or -1, got {gravity_sign!r}")
    fwd = forward_vector(forward)
    with np.errstate(invalid="ignore", divide="ignore"):
        down = -float(gravity_sign) * a / np.linalg.norm(a, axis=1, keepdims=True)
        east = np.cross(down, m)
        east /= np.linalg.norm(east, axis=1, keepdims=True)
        north = np.cross(east, down)
    psi = np.arctan2(east @ fwd, north @ fwd)
    return _out(wrap_angle(psi), single_m and single_a, degrees)


def heading_euler(mag: object, acc: object, *, degrees: bool = False) -> np.ndarray | float:
    r"""Euler-angle form (H2) for an FRD body frame, forward = body x.

    ``φ = atan2(d_y, d_z)``, ``θ = asin(−d_x)``, ``m_h = R_y(θ)R_x(φ) m`` and
    ``ψ = atan2(−m_hy, m_hx)``; ``d = −a/|a|``. Agrees with (H1) for ``forward="x"`` when the
    body frame is FRD (for other right-handed frames use :func:`tilt_compensated_heading`).

    Parameters
    ----------
    mag, acc : array_like, shape (N, 3) or (3,)
        Calibrated field and specific force in the FRD body frame.
    degrees : bool
        Return degrees.

    Returns
    -------
    float or ndarray, shape (N,)
    """
    m, single_m = _rows(mag, "mag")
    a, single_a = _rows(acc, "acc")
    if m.shape != a.shape:
        raise InputError(f"`mag` and `acc` differ in shape: {m.shape} vs {a.shape}")
    with np.errstate(invalid="ignore", divide="ignore"):
        d = -a / np.linalg.norm(a, axis=1, keepdims=True)
    phi = np.arctan2(d[:, 1], d[:, 2])
    theta = np.arcsin(np.clip(-d[:, 0], -1.0, 1.0))
    mx, my, mz = m.T
    mhx = mx * np.cos(theta) + my * np.sin(theta) * np.sin(phi) + mz * np.sin(theta) * np.cos(phi)
    mhy = my * np.cos(phi) - mz * np.sin(phi)
    return _out(wrap_angle(np.arctan2(-mhy, mhx)), single_m and single_a, degrees)


def quat_to_matrix(quat: object) -> np.ndarray:
    r"""Rotation matrices of Hamilton, scalar-first quaternions (normalised first).

    :func:`magfit.core.rotations.matrices` (the closed form, without importing SciPy's
    rotations).

    Parameters
    ----------
    quat : array_like, shape (N, 4) or (4,)
        ``[w, x, y, z]``, body → world.

    Returns
    -------
    ndarray, shape (N, 3, 3) or (3, 3)
        ``R`` with ``v_world = R v_body``.
    """
    q, single = _rows(quat, "quat", 4)
    r = matrices(q)
    return r[0] if single else r


def rotate_to_world(quat: object, vectors: object) -> np.ndarray:
    r"""Rotate body-frame vectors into the world frame: ``v_world = R(q) v_body``.

    Parameters
    ----------
    quat : array_like, shape (N, 4)
        Hamilton, scalar first, body → world.
    vectors : array_like, shape (N, 3) or (3,)
        Body-frame vectors (one per quaternion, or one for all).

    Returns
    -------
    ndarray, shape (N, 3)
    """
    q, _ = _rows(np.atleast_2d(np.asarray(quat, dtype=float)), "quat", 4)
    rot = from_scalar_first(q)
    v = np.asarray(vectors, dtype=float)
    if v.shape == (3,):
        return rot.apply(v)
    v, _ = _rows(v, "vectors")
    if len(v) != len(q):
        raise InputError(f"`vectors` has {len(v)} rows but `quat` has {len(q)}")
    return rot.apply(v)


def azimuth_in_world(
    vectors: object, *, world: str = "enu", degrees: bool = False
) -> np.ndarray | float:
    r"""Compass azimuth (clockwise from the world's north axis) of world-frame vectors.

    ENU: ``atan2(v_E, v_N) = atan2(v_x, v_y)``; NED: ``atan2(v_y, v_x)``. Only the
    horizontal part matters.

    Parameters
    ----------
    vectors : array_like, shape (N, 3) or (3,)
    world : {"enu", "ned"}
    degrees : bool

    Returns
    -------
    float or ndarray, shape (N,)
    """
    v, single = _rows(vectors, "vectors")
    w = _check_world(world)
    psi = np.arctan2(v[:, 0], v[:, 1]) if w == "enu" else np.arctan2(v[:, 1], v[:, 0])
    return _out(wrap_angle(psi), single, degrees)


def reference_heading(
    quat: object,
    *,
    world: str = "enu",
    forward: str | object = "x",
    degrees: bool = False,
) -> np.ndarray | float:
    r"""Heading of the body forward axis from a reference orientation, (H3).

    Parameters
    ----------
    quat : array_like, shape (N, 4) or (4,)
        Hamilton, scalar first, body → world.
    world : {"enu", "ned"}
        World frame of the quaternion (north = y for ENU, x for NED).
    forward : {"x", "y", "z"} or array_like, shape (3,)
        Body forward axis.
    degrees : bool

    Returns
    -------
    float or ndarray, shape (N,)
        Clockwise from the world's north axis, in [−π, π). For NED and forward x this is
        the ZYX yaw ``atan2(2(q0q3 + q1q2), 1 − 2(q2² + q3²))``.

    Examples
    --------
    >>> import math
    >>> q = [math.cos(math.radians(15)), 0.0, 0.0, math.sin(math.radians(15))]  # yaw 30°
    >>> round(reference_heading(q, world="ned", degrees=True), 9)
    30.0
    >>> round(reference_heading(q, world="enu", degrees=True), 9)   # 30° CCW from east
    60.0
    """
    q, single = _rows(quat, "quat", 4)
    fwd_world = rotate_to_world(q, forward_vector(forward))
    return _out(np.atleast_1d(azimuth_in_world(fwd_world, world=world)), single, degrees)
