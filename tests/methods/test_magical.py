"""MAG.I.C.AL alternating least squares (docs/theory.md §4.5).

Oracles: noise-free exact recovery; the fixed-point property of eq. MG checked with an
independent ``numpy.linalg.lstsq`` step in raw units; agreement with ``ml`` on noisy data;
the real recordings.
"""

from __future__ import annotations

import numpy as np
import pytest

import magfit
from helpers import F_MG, O_GEN, T_GEN, T_SYM, ellipsoid_data, soft_iron_sv


@pytest.mark.parametrize("T", [T_GEN, np.diag([2.0, 0.8, 1.0])])
def test_noise_free_recovery(T):
    cal = magfit.fit(ellipsoid_data(2300, T=T), "magical", field_strength=F_MG)
    assert cal.success, cal.message
    assert cal.frame == "spd"
    assert cal.diagnostics["converged"]
    assert np.abs(cal.hard_iron_offset - O_GEN).max() / np.linalg.norm(O_GEN) < 1e-9
    np.testing.assert_allclose(soft_iron_sv(cal, T), 1.0, atol=1e-9)
    np.testing.assert_allclose(cal.soft_iron_matrix, cal.soft_iron_matrix.T, atol=1e-15)


def test_rotation_to_spd_frame_recorded():
    cal = magfit.fit(ellipsoid_data(2300, noise=2.0, seed=1), "magical", field_strength=F_MG)
    rot = np.array(cal.diagnostics["rotation_to_spd"])
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    # the gauge stays near the initial guess T = I (§4.5: a fraction of a degree)
    assert 0 < cal.diagnostics["rotation_angle_deg"] < 2.0
    angle = np.degrees(np.arccos((np.trace(rot) - 1) / 2))
    assert cal.diagnostics["rotation_angle_deg"] == pytest.approx(angle, abs=1e-6)


def test_fixed_point_of_the_alternation():
    # rebuild the solver's own frame W_full = R W_spd; one more MG step in raw units,
    # written independently, must return the same T = F·W_full⁻¹ and o
    y = ellipsoid_data(2300, T=T_SYM, noise=3.0, seed=2)
    cal = magfit.fit(y, "magical", field_strength=F_MG)
    w_full = np.array(cal.diagnostics["rotation_to_spd"]) @ cal.soft_iron_matrix
    h = (y - cal.hard_iron_offset) @ w_full.T
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    sol = np.linalg.lstsq(np.c_[F_MG * h, np.ones(len(h))], y, rcond=None)[0]
    np.testing.assert_allclose(sol[:3].T, np.linalg.inv(w_full), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sol[3], cal.hard_iron_offset, atol=1e-7)


def test_close_to_ml_on_noisy_data():
    y = ellipsoid_data(2300, T=T_SYM, noise=2.0, seed=3)
    mg = magfit.fit(y, "magical", field_strength=F_MG)
    ml = magfit.fit(y, "ml", field_strength=F_MG)
    std = np.array(ml.diagnostics["offset_std"])
    assert np.all(np.abs(mg.hard_iron_offset - ml.hard_iron_offset) < std)


def test_not_converged():
    cal = magfit.fit(ellipsoid_data(500, noise=1.0), "magical", max_iter=3)
    assert not cal.success
    assert "no convergence in 3 iterations" in cal.message
    assert cal.diagnostics["iterations"] == 3


def test_real_recording_tyrex(data_dir):
    rec = magfit.read_csv(data_dir / "tyrex/calib_mag_Nexus5_d1.csv.gz", unit="uT")
    q = magfit.fit(rec, "quadric")
    cal = magfit.fit(rec, "magical")
    assert cal.success and cal.unit == "uT"
    np.testing.assert_allclose(cal.hard_iron_offset, q.hard_iron_offset, atol=2.0)


def test_real_recording_full_sphere(data_dir):
    rec = magfit.read_csv(data_dir / "sunsided/full-sphere.csv.gz")
    cal = magfit.fit(rec, "magical")
    assert cal.success
    norm = np.linalg.norm(cal.apply(rec.mag), axis=1)
    assert norm.std() / norm.mean() < 0.01
