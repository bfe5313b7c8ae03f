"""Heading formulas (docs/theory.md §5) against each other, scipy and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers import F_MG, INCLINATION_DEG
from magfit.attitude.heading import (
    azimuth_in_world,
    circular_mean,
    forward_vector,
    heading_errors,
    heading_euler,
    quat_to_matrix,
    reference_heading,
    rotate_to_world,
    tilt_compensated_heading,
    wrap_angle,
)
from magfit.core.errors import InputError

G = 9.81
NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _scalar_first(rot: Rotation) -> np.ndarray:
    q = rot.as_quat()
    return np.c_[q[:, 3], q[:, :3]]


@pytest.fixture(scope="module")
def ned_data():
    """Noise-free FRD body data in NED (magnetic north = x), pitch below 80°."""
    rng = np.random.default_rng(7)
    rot = Rotation.random(3000, random_state=rng)
    pitch = rot.as_euler("ZYX")[:, 1]
    rot = rot[np.abs(pitch) < math.radians(80.0)]
    inc = math.radians(INCLINATION_DEG)
    m_n = F_MG * np.array([math.cos(inc), 0.0, math.sin(inc)])
    mag = rot.inv().apply(m_n)
    acc = rot.inv().apply([0.0, 0.0, -G])
    return rot, mag, acc


def _diff_deg(a, b) -> np.ndarray:
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b), degrees=True))


def test_h1_h2_h3_and_scipy_agree(ned_data):
    rot, mag, acc = ned_data
    yaw = np.rad2deg(rot.as_euler("ZYX")[:, 0])  # scipy: intrinsic Z-Y-X yaw
    h1 = tilt_compensated_heading(mag, acc, degrees=True)
    h2 = heading_euler(mag, acc, degrees=True)
    h3 = reference_heading(_scalar_first(rot), world="ned", degrees=True)
    assert np.max(_diff_deg(h1, yaw)) < 1e-10
    assert np.max(_diff_deg(h2, yaw)) < 1e-10
    assert np.max(_diff_deg(h3, yaw)) < 1e-10


def test_h3_closed_form_zyx_yaw(ned_data):
    q = _scalar_first(ned_data[0])
    q0, q1, q2, q3 = q.T
    closed = np.arctan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2**2 + q3**2))
    assert np.max(np.abs(wrap_angle(reference_heading(q, world="ned") - closed))) < 1e-12


@pytest.mark.parametrize("axis", ["y", "z", "-x"])
def test_other_forward_axes_match_scipy(ned_data, axis):
    rot, mag, acc = ned_data
    # a body rotation S taking x to the forward axis: heading of fwd = yaw of rot·S
    s = {
        "y": Rotation.from_euler("z", 90, degrees=True),
        "z": Rotation.from_euler("y", -90, degrees=True),
        "-x": Rotation.from_euler("z", 180, degrees=True),
    }[axis]
    assert np.allclose(s.apply([1.0, 0.0, 0.0]), forward_vector(axis))
    composite = rot * s
    pitch = composite.as_euler("ZYX")[:, 1]
    ok = np.abs(pitch) < math.radians(80.0)
    yaw = np.rad2deg(composite.as_euler("ZYX")[:, 0])[ok]
    h1 = tilt_compensated_heading(mag, acc, forward=axis, degrees=True)[ok]
    h3 = reference_heading(_scalar_first(rot), world="ned", forward=axis, degrees=True)[ok]
    assert np.max(_diff_deg(h1, yaw)) < 1e-10
    assert np.max(_diff_deg(h3, yaw)) < 1e-10


def test_enu_reference_is_90_minus_enu_yaw(ned_data):
    rot_ned = ned_data[0]
    rot_enu = Rotation.from_matrix(NED_TO_ENU) * rot_ned
    yaw_enu = np.rad2deg(rot_enu.as_euler("ZYX")[:, 0])
    h = reference_heading(_scalar_first(rot_enu), world="enu", degrees=True)
    assert np.max(_diff_deg(h, 90.0 - yaw_enu)) < 1e-10
    # the same heading as from the NED quaternion
    h_ned = reference_heading(_scalar_first(rot_ned), world="ned", degrees=True)
    assert np.max(_diff_deg(h, h_ned)) < 1e-10


def test_h1_is_frame_agnostic_flu_vs_frd(ned_data):
    _, mag, acc = ned_data
    flip = np.array([1.0, -1.0, -1.0])  # FRD -> FLU (x forward, y left, z up)
    h_flu = tilt_compensated_heading(mag * flip, acc * flip, degrees=True)
    assert np.max(_diff_deg(h_flu, heading_euler(mag, acc, degrees=True))) < 1e-10


def test_gravity_sign_flips_down(ned_data):
    _, mag, acc = ned_data
    a = tilt_compensated_heading(mag, acc)
    b = tilt_compensated_heading(mag, -acc, gravity_sign=-1.0)
    assert np.max(np.abs(wrap_angle(a - b))) < 1e-12


def test_single_sample_and_hand_vector():
    # level NED device facing north-east: field rotated by -45° in the body
    c = math.cos(math.radians(45.0))
    mag = [c * 30.0, -c * 30.0, 40.0]
    assert tilt_compensated_heading(mag, [0.0, 0.0, -G], degrees=True) == pytest.approx(45.0)
    assert heading_euler(mag, [0.0, 0.0, -G], degrees=True) == pytest.approx(45.0)
    assert isinstance(tilt_compensated_heading(mag, [0.0, 0.0, -G]), float)


def test_quaternion_rotation_matches_scipy():
    rng = np.random.default_rng(3)
    rot = Rotation.random(50, random_state=rng)
    q = _scalar_first(rot) * rng.uniform(0.5, 2.0, size=(50, 1))  # unnormalised on purpose
    assert np.allclose(quat_to_matrix(q), rot.as_matrix(), atol=1e-14)
    v = rng.normal(size=(50, 3))
    assert np.allclose(rotate_to_world(q, v), rot.apply(v), atol=1e-12)
    assert np.allclose(rotate_to_world(q, v[0]), rot.apply(v[0]), atol=1e-12)
    assert quat_to_matrix(q[0]).shape == (3, 3)


def test_azimuth_in_world_conventions():
    assert azimuth_in_world([1.0, 0.0, 5.0], world="enu", degrees=True) == pytest.approx(90.0)
    assert azimuth_in_world([1.0, 0.0, 5.0], world="ned", degrees=True) == pytest.approx(0.0)
    assert azimuth_in_world([0.0, -1.0, 0.0], world="ned", degrees=True) == pytest.approx(-90.0)


def test_wrap_angle_range():
    x = np.array([-540.0, -180.0, -1e-13, 0.0, 179.999, 180.0, 540.0, 725.0])
    w = wrap_angle(x, degrees=True)
    assert np.all(w >= -180.0) and np.all(w < 180.0)
    assert np.allclose(w, [-180.0, -180.0, -1e-13, 0.0, 179.999, -180.0, -180.0, 5.0])
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert isinstance(wrap_angle(1.0), float)


def test_circular_mean():
    assert circular_mean([350.0, 10.0], degrees=True) == pytest.approx(0.0, abs=1e-12)
    assert circular_mean([179.0, -179.0], degrees=True) == pytest.approx(-180.0)
    assert circular_mean(np.deg2rad([10.0, 20.0, 30.0])) == pytest.approx(math.radians(20.0))
    assert math.isnan(circular_mean([0.0, 180.0], degrees=True))


def test_heading_errors_remove_offset():
    rng = np.random.default_rng(0)
    ref = rng.uniform(-180, 180, 500)
    noise = rng.normal(scale=1.0, size=500)
    est = ref + 8.26 + noise
    err, off = heading_errors(est, ref, degrees=True)
    assert off == pytest.approx(8.26 + np.mean(noise), abs=1e-3)
    assert np.sqrt(np.mean(err**2)) == pytest.approx(np.std(noise), rel=1e-3)
    err0, off0 = heading_errors(est, ref, degrees=True, remove_offset=False)
    assert off0 == 0.0 and np.mean(err0) == pytest.approx(8.26 + np.mean(noise), abs=1e-9)


def test_uniform_random_headings_give_103_9_deg():
    rng = np.random.default_rng(11)
    est = rng.uniform(-180, 180, 400_000)
    ref = rng.uniform(-180, 180, 400_000)
    err, _ = heading_errors(est, ref, degrees=True)
    assert np.sqrt(np.mean(err**2)) == pytest.approx(180.0 / math.sqrt(3.0), abs=0.3)


def test_nan_where_field_parallel_to_gravity():
    out = tilt_compensated_heading([[0.0, 0.0, 5.0]], [[0.0, 0.0, -G]])
    assert np.isnan(out[0])


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: tilt_compensated_heading([[1, 2]], [[0, 0, 1]]), "shape"),
        (lambda: tilt_compensated_heading([[1, 2, 3]] * 2, [[0, 0, 1]]), "differ in shape"),
        (lambda: tilt_compensated_heading([1, 2, 3], [0, 0, 1], gravity_sign=2), "gravity_sign"),
        (lambda: tilt_compensated_heading([1, 2, 3], [0, 0, 1], forward="w"), "forward"),
        (lambda: tilt_compensated_heading([1, 2, 3], [0, 0, 1], forward=[0, 0, 0]), "non-zero"),
        (lambda: tilt_compensated_heading([1, 2, 3], [0, 0, 1], forward=object()), "forward"),
        (lambda: tilt_compensated_heading("abc", [0, 0, 1]), "numeric"),
        (lambda: heading_euler([[1, 2, 3]] * 2, [[0, 0, 1]]), "differ in shape"),
        (lambda: reference_heading([1, 0, 0, 0], world="nwu"), "world"),
        (lambda: reference_heading([0, 0, 0, 0]), "zero-length"),
        (lambda: reference_heading([[1, 0, 0]]), "shape"),
        (lambda: rotate_to_world([[1, 0, 0, 0]] * 2, [[1, 0, 0]] * 3), "rows"),
        (lambda: circular_mean([]), "empty"),
        (lambda: heading_errors([1.0, 2.0], [1.0]), "differ in length"),
    ],
)
def test_errors(call, match):
    with pytest.raises(InputError, match=match):
        call()
