"""Scalar-first quaternion helpers (magfit.core.rotations) against SciPy and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magfit.attitude.heading import quat_to_matrix, rotate_to_world
from magfit.core.errors import InputError
from magfit.core.rotations import (
    accumulate,
    as_scalar_first,
    from_scalar_first,
    matrices,
    rotvec_matrix,
    scalar_first_to_last,
    scalar_last_to_first,
)


def _hamilton_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of scalar-first Hamilton quaternions, written out (reference)."""
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)


def _hamilton_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ⊗ b`` of scalar-first quaternions, written out (reference)."""
    w1, x1, y1, z1 = a.T
    w2, x2, y2, z2 = b.T
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=1,
    )


@pytest.fixture
def quats() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.normal(size=(500, 4)) * rng.uniform(0.2, 3.0, size=(500, 1))  # unnormalised


def test_reordering_round_trips_and_matches_scipy(quats):
    last = scalar_first_to_last(quats)
    np.testing.assert_array_equal(last, np.c_[quats[:, 1:], quats[:, :1]])
    np.testing.assert_array_equal(scalar_last_to_first(last), quats)
    rot = Rotation.from_quat(last)
    np.testing.assert_allclose(from_scalar_first(quats).as_quat(), rot.as_quat(), atol=0)
    single = from_scalar_first(quats[0])
    assert single.single and np.allclose(single.as_matrix(), rot[0].as_matrix(), atol=1e-15)


def test_matrices_and_rotated_vectors_follow_the_hamilton_convention(quats):
    rng = np.random.default_rng(1)
    ref = _hamilton_matrix(quats)
    np.testing.assert_allclose(from_scalar_first(quats).as_matrix(), ref, atol=1e-14)
    np.testing.assert_allclose(quat_to_matrix(quats), ref, atol=1e-14)
    v = rng.normal(size=(len(quats), 3))
    np.testing.assert_allclose(
        rotate_to_world(quats, v), np.einsum("nij,nj->ni", ref, v), atol=1e-13
    )
    # 90° about z, body → world: body x is world y
    c = math.cos(math.pi / 4)
    np.testing.assert_allclose(rotate_to_world([c, 0, 0, c], [1.0, 0, 0]), [[0, 1, 0]], atol=1e-15)


def test_composition_is_the_hamilton_product(quats):
    a, b = quats[:250], quats[250:]
    got = as_scalar_first(from_scalar_first(a) * from_scalar_first(b))
    want = _hamilton_product(a, b)
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    # q and −q are the same rotation
    sign = np.sign(np.sum(got * want, axis=1, keepdims=True))
    np.testing.assert_allclose(got * sign, want, atol=1e-14)


def test_as_scalar_first_positive_scalar():
    rot = Rotation.random(200, random_state=3)
    q = as_scalar_first(rot, positive_scalar=True)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=1e-14)
    assert np.allclose((from_scalar_first(q).inv() * rot).magnitude(), 0.0, atol=1e-7)
    assert as_scalar_first(rot[0]).shape == (4,)


def test_accumulate_matches_a_sequential_product_and_a_constant_rate():
    rng = np.random.default_rng(4)
    start = Rotation.random(random_state=5)
    steps = Rotation.from_rotvec(rng.normal(scale=0.05, size=(999, 3)))
    seq = [start]
    for k in range(len(steps)):
        seq.append(seq[-1] * steps[k])
    got = accumulate(start, steps)
    assert len(got) == 1000
    err = (Rotation.from_quat(np.array([r.as_quat() for r in seq])).inv() * got).magnitude()
    assert np.max(err) < 1e-12
    # constant rate about z: the angle grows linearly
    steps = Rotation.from_rotvec(np.tile([0.0, 0.0, 0.01], (300, 1)))
    angle = accumulate(Rotation.identity(), steps).as_rotvec()[:, 2]
    np.testing.assert_allclose(np.unwrap(angle), 0.01 * np.arange(301), atol=1e-12)
    one = accumulate(start, Rotation.from_quat(np.array([[0.0, 0.0, 0.0, 1.0]])))
    assert len(one) == 2


def test_invalid_quaternions():
    for bad, match in (
        (np.zeros((2, 4)), "zero-length"),
        ([[np.nan, 0, 0, 1]], "non-finite"),
        (np.ones((3, 3)), "shape"),
        ("abcd", "numeric"),
    ):
        with pytest.raises(InputError, match=match):
            from_scalar_first(bad)
    with pytest.raises(InputError, match="shape"):
        scalar_first_to_last(np.ones(3))
    with pytest.raises(InputError, match="single"):
        accumulate(Rotation.random(2, random_state=0), Rotation.random(2, random_state=1))


def test_matrices_equal_scipy_and_are_rotations():
    q = np.random.default_rng(5).normal(size=(200, 4)) * 3.0  # any length
    r = matrices(q)
    np.testing.assert_allclose(r, from_scalar_first(q).as_matrix(), atol=2e-15)
    np.testing.assert_allclose(
        r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-14)
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)  # 60° about x, by hand
    np.testing.assert_allclose(
        matrices([c, s, 0.0, 0.0]),
        [[1, 0, 0], [0, 0.5, -math.sqrt(3) / 2], [0, math.sqrt(3) / 2, 0.5]],
        atol=1e-15,
    )
    with pytest.raises(InputError, match="zero-length"):
        matrices([0.0, 0.0, 0.0, 0.0])


def test_rotvec_matrix_equals_scipy():
    rng = np.random.default_rng(3)
    vectors = [np.zeros(3), np.array([1e-12, 0.0, 0.0]), *rng.normal(scale=1.5, size=(50, 3))]
    for v in vectors:
        np.testing.assert_allclose(
            rotvec_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=2e-15
        )
