"""magfit.methods.aligned: the ``aligned`` method (base fit + inertial rotation).

Oracles: a known mounting rotation built into the model data of tests/helpers.py
(``inertial_data`` with ``T = T_GEN · R_m``, so the one correction that maps the raw
samples onto the body-frame field is ``W = (T_GEN R_m)⁻¹``), literal error texts of the
option checks, and the base ``quadric`` fit of the same samples. The DP/gyro maths
themselves are tested in tests/attitude/test_align.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magfit
from helpers import F_MG, O_GEN, T_GEN, inertial_data
from magfit.core.errors import InputError

#: Magnetometer mounted 8° off the IMU about a skew axis.
R_MOUNT = Rotation.from_rotvec(np.radians(8.0) * np.array([1.0, -2.0, 2.0]) / 3.0).as_matrix()
T_MOUNT = T_GEN @ R_MOUNT


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation taking W = b to W = a (both invert the same T up to R)."""
    r = a @ np.linalg.inv(b)
    u, _, vt = np.linalg.svd(r)  # nearest rotation (a and b need not be exactly related)
    return math.degrees(Rotation.from_matrix(u @ vt).magnitude())


@pytest.mark.parametrize(
    "options, match",
    [
        ({"base": "aligned"}, r"option 'base' of method 'aligned': cannot be 'aligned'"),
        ({"base": "auto"}, r"option 'base' of method 'aligned': cannot be 'auto'"),
        ({"base": "no-such"}, r"unknown method 'no-such'; valid methods: .*quadric"),
        ({"source": "mag"}, r"option 'source' of method 'aligned' must be one of auto, acc, gyro"),
        ({"min_static": 0}, r"option 'min_static' .* >= 1, got 0"),
        ({"max_rotation_std_deg": 0.0}, r"option 'max_rotation_std_deg' .* > 0"),
        ({"max_residual_deg": -1.0}, r"option 'max_residual_deg' .* > 0"),
        ({"lag_s": -0.1}, r"option 'lag_s'"),
    ],
)
def test_bad_options_raise_input_error_naming_the_problem(options, match):
    d = inertial_data(200)
    with pytest.raises(InputError, match=match):
        magfit.fit(d["mag"], "aligned", acc=d["acc"], **options)


def test_known_mounting_rotation_is_recovered():
    d = inertial_data(2300, T=T_MOUNT, noise=2.0, seed=3)
    cal = magfit.fit(d["mag"], "aligned", acc=d["acc"], field_strength=F_MG)
    assert cal.success and cal.frame == "aligned", cal.message
    info = cal.diagnostics["alignment"]
    assert info["applied"] and info["source"] == "acc"
    assert cal.diagnostics["base_method"] == "quadric"
    assert cal.diagnostics["frame_before_alignment"] == "spd"
    w_true = np.linalg.inv(T_MOUNT)
    # Tolerance: σ = 2 mG on F = 508 mG is 0.23° of direction noise per sample; over
    # ~2300 static samples the rotation's standard deviation is of order 0.01°
    # (test_align.py's §8.8 figure: < 0.05° at this noise and N). 0.05° is far below
    # the 8° mounting and the polar rotation the SPD frame leaves out (> 3°).
    assert _angle_deg(cal.soft_iron_matrix, w_true) < 0.05
    base = magfit.fit(d["mag"], "quadric", field_strength=F_MG)
    assert _angle_deg(base.soft_iron_matrix, w_true) > 3.0
    # only W is rotated: same offset, same magnitudes
    np.testing.assert_allclose(cal.hard_iron_offset, base.hard_iron_offset, rtol=0, atol=0)
    np.testing.assert_allclose(
        np.linalg.norm(cal.apply(d["mag"]), axis=1),
        np.linalg.norm(base.apply(d["mag"]), axis=1),
        rtol=1e-12,
    )
    np.testing.assert_allclose(cal.hard_iron_offset, O_GEN, atol=1.0)
    # the applied rotation takes the SPD W to the aligned one
    r = cal.soft_iron_matrix @ np.linalg.inv(base.soft_iron_matrix)
    np.testing.assert_allclose(
        np.asarray(info["rotation_vector_deg"]),
        np.degrees(Rotation.from_matrix(r).as_rotvec()),
        atol=1e-6,
    )


def test_aligned_body_frame_field_matches_the_simulated_attitudes():
    d = inertial_data(1500, T=T_MOUNT, noise=0.0, seed=4)
    cal = magfit.fit(d["mag"], "aligned", acc=d["acc"], field_strength=F_MG)
    assert cal.frame == "aligned"
    # body-frame field predicted from the true attitudes
    inc = math.radians(53.70)
    h = d["rot"].inv().apply(F_MG * np.array([math.cos(inc), 0.0, math.sin(inc)]))
    np.testing.assert_allclose(cal.apply(d["mag"]), h, atol=1e-6 * F_MG)


@pytest.mark.parametrize(
    "companions",
    [
        {},
        {"t": np.arange(300) / 100.0},  # time alone: no inertial data
        {"gyr": np.zeros((300, 3))},  # gyro without time: the gyro form cannot run
    ],
)
def test_without_inertial_data_the_base_fit_is_kept_with_a_reason(companions):
    d = inertial_data(300, T=T_MOUNT, seed=5)
    rec = magfit.Recording(mag=d["mag"], **companions)
    cal = magfit.fit(rec, "aligned", field_strength=F_MG)
    assert cal.success and cal.frame == "spd"
    assert "alignment not applied" in cal.message
    assert "no accelerometer or gyro data" in cal.message
    assert cal.diagnostics["alignment"]["applied"] is False
    base = magfit.fit(d["mag"], "quadric", field_strength=F_MG)
    np.testing.assert_allclose(cal.soft_iron_matrix, base.soft_iron_matrix, rtol=1e-12)


def test_forced_source_without_its_data_is_an_input_error():
    d = inertial_data(300)
    with pytest.raises(InputError, match="alignment source 'acc' needs `acc` data"):
        magfit.fit(d["mag"], "aligned", source="acc")
    with pytest.raises(InputError, match="alignment source 'gyro' needs `gyr` and `t` data"):
        magfit.fit(d["mag"], "aligned", source="gyro", acc=d["acc"])


def test_too_few_static_samples_is_refused_with_the_reason():
    d = inertial_data(300, T=T_MOUNT, seed=6)
    cal = magfit.fit(d["mag"], "aligned", acc=d["acc"], min_static=100000)
    assert cal.success and cal.frame == "spd"
    assert "alignment not applied" in cal.message
    reason = cal.diagnostics["alignment"]["reason"]
    assert reason and reason in cal.message


def test_another_base_method_is_used_and_recorded():
    d = inertial_data(1500, T=T_MOUNT, noise=1.0, seed=7)
    cal = magfit.fit(d["mag"], "aligned", acc=d["acc"], base="twostep", field_strength=F_MG)
    assert cal.diagnostics["base_method"] == "twostep"
    base = magfit.fit(d["mag"], "twostep", field_strength=F_MG)
    np.testing.assert_allclose(cal.hard_iron_offset, base.hard_iron_offset, rtol=1e-12)
    assert cal.frame == "aligned"
    # σ = 1 mG: the base changes, the alignment of its (spd) W must still hold to 0.1°
    assert _angle_deg(cal.soft_iron_matrix, np.linalg.inv(T_MOUNT)) < 0.1


def test_gyro_bias_option_makes_a_biased_gyro_usable():
    # a gyro with a bias of about 7°/s and a clock 30 ms late: the plain gyro form (which
    # estimates the time offset alone) is too uncertain and the rotation is refused; with
    # gyro_bias both are estimated first, and the rotation is the clean gyro's
    from magfit.studies.simulate import simulate_scenario

    rec = simulate_scenario("paper-cb", seed=1).recordings["calib"]
    bias = np.array([0.1, -0.05, 0.07])  # rad/s
    late = np.vstack([rec.gyr[3:], rec.gyr[-3:]]) + bias
    biased = magfit.Recording(mag=rec.mag, gyr=late, t=rec.t)
    clean = magfit.fit(magfit.Recording(mag=rec.mag, gyr=rec.gyr, t=rec.t), "aligned")
    plain = magfit.fit(biased, "aligned", source="gyro")
    fixed = magfit.fit(biased, "aligned", source="gyro", gyro_bias=True)
    assert plain.frame == "spd" and "rotation is not determined well enough" in plain.message
    assert clean.frame == fixed.frame == "aligned"
    info = fixed.diagnostics["alignment"]
    np.testing.assert_allclose(info["gyro_bias"], bias, atol=1e-3)
    near = _angle_deg(fixed.soft_iron_matrix, clean.soft_iron_matrix)
    # the uncorrected rotation (refused) is several times further from the clean one
    turn = Rotation.from_rotvec(np.radians(plain.diagnostics["alignment"]["rotation_vector_deg"]))
    far = _angle_deg(turn.as_matrix() @ plain.soft_iron_matrix, clean.soft_iron_matrix)
    assert near < 0.1 and near < 0.5 * far, (near, far)
