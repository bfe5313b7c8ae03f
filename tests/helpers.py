"""Small synthetic-data helpers shared by the tests (independent of magfit.studies.simulate).

These build noise-free or noisy ellipsoid data directly from the model
``y = T h + o`` so that estimator tests do not depend only on magfit's own simulator.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: A general distortion with a 3.2° polar rotation (docs/theory.md §2, §7.3), raw mG.
T_GEN = np.array([[1.30, 0.15, -0.10], [0.05, 0.80, 0.20], [-0.10, 0.25, 1.20]])
O_GEN = np.array([450.0, -350.0, 250.0])
F_MG = 507.7
INCLINATION_DEG = 53.70


def unit_vectors(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` directions uniform on the sphere; shape (n, 3)."""
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def ellipsoid_data(
    n: int = 2300,
    *,
    T: np.ndarray = T_GEN,
    offset: np.ndarray = O_GEN,
    field: float = F_MG,
    noise: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """Raw samples ``y = field·T h + o + ε`` with ``h`` uniform unit vectors; shape (n, 3)."""
    rng = np.random.default_rng(seed)
    h = unit_vectors(n, rng) * field
    y = h @ np.asarray(T).T + offset
    if noise:
        y = y + rng.normal(scale=noise, size=y.shape)
    return y


def inertial_data(
    n: int = 2300,
    *,
    T: np.ndarray = T_GEN,
    offset: np.ndarray = O_GEN,
    field: float = F_MG,
    inclination_deg: float = INCLINATION_DEG,
    noise: float = 0.0,
    seed: int = 0,
) -> dict:
    """Static samples at uniform random attitudes with matching accelerometer rows.

    World frame NED, field ``F [cos I, 0, sin I]``; accelerometer = specific force
    ``R_kᵀ [0, 0, −g]`` (reads +g on the up axis). Returns a dict with ``mag``, ``acc``
    (m/s²), ``quat`` (scalar first, body → NED) and ``rot`` (scipy Rotation).
    """
    rng = np.random.default_rng(seed)
    rot = Rotation.random(n, random_state=rng)
    inc = np.deg2rad(inclination_deg)
    m_n = field * np.array([np.cos(inc), 0.0, np.sin(inc)])
    h = rot.inv().apply(m_n)
    acc = rot.inv().apply(np.array([0.0, 0.0, -9.81]))
    y = h @ np.asarray(T).T + offset
    if noise:
        y = y + rng.normal(scale=noise, size=y.shape)
    q = rot.as_quat()  # scalar last
    quat = np.c_[q[:, 3], q[:, :3]]
    return {"mag": y, "acc": acc, "quat": quat, "rot": rot}


def singular_values_of_product(W: np.ndarray, T: np.ndarray, field: float = 1.0) -> np.ndarray:
    """Singular values of ``W·T·field``: all 1 when W inverts T up to a rotation."""
    return np.linalg.svd(W @ np.asarray(T) * field, compute_uv=False)
