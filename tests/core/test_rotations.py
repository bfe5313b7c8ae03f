"""Scalar-first quaternion helpers (magfit.core.rotations) against SciPy and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers import euler_by_hand
from magfit.attitude.heading import quat_to_matrix, rotate_to_world
from magfit.core.errors import InputError
from magfit.core.rotations import (
    accumulate,
    as_scalar_first,
    conjugate,
    cumulative_product,
    from_scalar_first,
    matrices,
    matrix_rotvec,
    product,
    rotation_angle_deg,
    rotvec_matrix,
    rotvec_quat,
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


def _scipy_first(rot: Rotation) -> np.ndarray:
    """SciPy's quaternions reordered to scalar first (the oracle's side of a comparison)."""
    q = rot.as_quat()
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def _same_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternions ``a`` with the sign of ``b`` (``q`` and ``−q`` are one rotation)."""
    return a * np.sign(np.sum(a * b, axis=-1, keepdims=True))


def test_rotvec_quat_and_matrix_of_many_vectors_equal_scipy():
    rng = np.random.default_rng(6)
    v = np.vstack(
        [
            np.zeros(3),
            rng.normal(scale=1e-9, size=(20, 3)),  # the small-angle side of sin(θ/2)/θ
            rng.normal(scale=1.5, size=(300, 3)),
            [[math.pi, 0.0, 0.0], [0.0, -math.pi, 0.0]],
        ]
    )
    want = Rotation.from_rotvec(v)
    np.testing.assert_allclose(rotvec_quat(v), _scipy_first(want), atol=1e-15)
    np.testing.assert_allclose(rotvec_matrix(v), want.as_matrix(), atol=1e-14)
    assert rotvec_matrix(v[:322].reshape(2, 161, 3)).shape == (2, 161, 3, 3)
    # hand-computed: 90° about z carries x onto y; θ = 0 is the identity
    np.testing.assert_allclose(rotvec_quat([0.0, 0.0, math.pi / 2]), [0.5**0.5, 0, 0, 0.5**0.5])
    np.testing.assert_array_equal(rotvec_matrix(np.zeros(3)), np.eye(3))


def test_matrix_rotvec_equals_scipy():
    rng = np.random.default_rng(7)
    rot = Rotation.concatenate(
        [
            Rotation.random(2000, rng=rng),  # every branch of the largest-element choice
            Rotation.from_rotvec(rng.normal(scale=1e-8, size=(50, 3))),  # near the identity
            Rotation.from_rotvec(rng.normal(scale=1e-3, size=(50, 3))),
            Rotation.identity(),
        ]
    )
    got = matrix_rotvec(rot.as_matrix())
    np.testing.assert_allclose(got, rot.as_rotvec(), rtol=1e-12, atol=1e-14)
    tiny = rot.as_rotvec()[2000:2050]
    np.testing.assert_allclose(got[2000:2050], tiny, rtol=1e-12, atol=0)  # relative near 0
    np.testing.assert_array_equal(matrix_rotvec(np.eye(3)), np.zeros(3))
    # within the angle π the vector is unique: a round trip returns it
    v = rng.normal(size=(500, 3))
    v *= rng.uniform(0.0, math.pi - 1e-6, size=(500, 1)) / np.linalg.norm(v, axis=1, keepdims=True)
    np.testing.assert_allclose(matrix_rotvec(rotvec_matrix(v)), v, atol=1e-12)
    # at π the axis is the same up to its sign
    half_turn = matrix_rotvec(rotvec_matrix([0.0, math.pi, 0.0]))
    np.testing.assert_allclose(np.abs(half_turn), [0.0, math.pi, 0.0], atol=1e-12)


def test_matrix_rotvec_refuses_what_is_not_a_rotation():
    for bad, match in (
        (np.diag([1.0, 1.0, -1.0]), "not a rotation"),  # a reflection
        (2.0 * np.eye(3), "not a rotation"),
        (np.eye(3) + 1e-6, "not a rotation"),
        (np.full((3, 3), np.nan), "non-finite"),
        (np.eye(4), "shape"),
        ("abc", "numeric"),
    ):
        with pytest.raises(InputError, match=match):
            matrix_rotvec(bad)


def test_product_and_conjugate_equal_scipy(quats):
    a, b = quats[:250], quats[250:]
    ua = a / np.linalg.norm(a, axis=1, keepdims=True)
    ub = b / np.linalg.norm(b, axis=1, keepdims=True)
    want = from_scalar_first(a) * from_scalar_first(b)
    np.testing.assert_allclose(
        _same_rotation(product(ua, ub), _scipy_first(want)), _scipy_first(want), atol=1e-15
    )
    np.testing.assert_allclose(product(a, b), _hamilton_product(a, b), rtol=1e-15)
    inv = from_scalar_first(a).inv()
    np.testing.assert_allclose(matrices(conjugate(a)), inv.as_matrix(), atol=1e-14)
    np.testing.assert_allclose(
        product(conjugate(ua), ua), np.tile([1.0, 0, 0, 0], (250, 1)), atol=1e-15
    )
    # broadcasting: one quaternion against many
    np.testing.assert_allclose(product(ua[0], ub), product(np.tile(ua[0], (250, 1)), ub), atol=0)


def test_cumulative_product_equals_a_sequential_scipy_product():
    rng = np.random.default_rng(8)
    start = Rotation.random(rng=rng)
    rotvecs = rng.normal(scale=0.05, size=(1500, 3))
    steps = Rotation.from_rotvec(rotvecs)
    seq = [start]
    for k in range(len(steps)):
        seq.append(seq[-1] * steps[k])
    want = _scipy_first(Rotation.concatenate(seq))
    got = cumulative_product(_scipy_first(start) * 3.0, rotvec_quat(rotvecs))  # any length
    assert got.shape == (1501, 4)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(_same_rotation(got, want), want, atol=1e-12)
    # no steps: the start alone, normalised
    np.testing.assert_allclose(
        cumulative_product([2.0, 0, 0, 0], np.empty((0, 4))), [[1.0, 0, 0, 0]]
    )
    with pytest.raises(InputError, match="single"):
        cumulative_product(np.ones((2, 4)), np.ones((2, 4)))
    with pytest.raises(InputError, match="zero-length"):
        cumulative_product([1.0, 0, 0, 0], np.zeros((3, 4)))


def test_rotation_angle_by_hand():
    # a rotation by t about the axis (1, 1, 1)/sqrt(3), by Rodrigues' formula written out
    def about_diagonal(t):
        k = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]]) / math.sqrt(3)
        return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)

    base = euler_by_hand(10, 20, 30)
    for deg in (0.0, 1e-6, 0.5, 30.0, 120.0, 179.0, 179.999999, 180.0):
        got = rotation_angle_deg(about_diagonal(math.radians(deg)) @ base, base)
        assert isinstance(got, float) and got == pytest.approx(deg, abs=1e-9)


def test_nearest_rotation_is_the_polar_factor_and_always_proper():
    from magfit.core.rotations import nearest_rotation

    rng = np.random.default_rng(7)
    for _ in range(5):
        r = Rotation.random(random_state=rng).as_matrix()
        q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        p = q @ np.diag(rng.uniform(0.5, 2.0, 3)) @ q.T  # symmetric positive definite
        np.testing.assert_allclose(nearest_rotation(r @ p), r, atol=1e-12)
    # a reflection: the nearest proper rotation, by hand (diag(1, 1, -1) → the identity
    # up to the smallest singular direction; here diag(2, 3, -1) → I)
    got = nearest_rotation(np.diag([2.0, 3.0, -1.0]))
    np.testing.assert_allclose(got, np.eye(3), atol=1e-15)
    assert np.linalg.det(nearest_rotation(-np.eye(3) @ np.diag([1.0, 2.0, 3.0]))) > 0
