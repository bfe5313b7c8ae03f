"""NXP 7- and 10-element eigenvector calibrations (docs/theory.md §4.2).

Oracles: noise-free exact recovery; the closed-form NXP radius ``F·det(T)^{1/3}``; the
smallest eigenvector of the normal matrix ``S = Σ φφᵀ`` computed independently with
``scipy.linalg.eigh``; a hyperboloid that must be rejected; the real recordings.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import magfit
from helpers import F_MG, O_GEN, T_GEN, T_SYM, ellipsoid_data, hyperboloid_data, soft_iron_sv

T_DIAG = np.diag([1.3, 0.8, 1.1])


def test_nxp10_noise_free_recovery():
    cal = magfit.fit(ellipsoid_data(2300), "nxp10", field_strength=F_MG)
    assert cal.success, cal.message
    assert cal.frame == "spd"
    assert np.abs(cal.hard_iron_offset - O_GEN).max() / np.linalg.norm(O_GEN) < 1e-9
    np.testing.assert_allclose(soft_iron_sv(cal, T_GEN), 1.0, atol=1e-9)
    np.testing.assert_allclose(cal.soft_iron_matrix, cal.soft_iron_matrix.T, atol=1e-15)
    assert cal.diagnostics["fit_error_percent"] < 1e-9


def test_nxp7_exact_on_diagonal_distortion():
    cal = magfit.fit(ellipsoid_data(2300, T=T_DIAG), "nxp7", field_strength=F_MG)
    assert cal.success
    assert np.abs(cal.hard_iron_offset - O_GEN).max() / np.linalg.norm(O_GEN) < 1e-9
    w = cal.soft_iron_matrix
    np.testing.assert_array_equal(w, np.diag(np.diag(w)))
    np.testing.assert_allclose(np.diag(w) * np.diag(T_DIAG), 1.0, rtol=1e-9)


def test_nxp7_biased_with_cross_terms():
    y = ellipsoid_data(2300, T=T_GEN)
    seven = magfit.fit(y, "nxp7", field_strength=F_MG)
    ten = magfit.fit(y, "nxp10", field_strength=F_MG)
    err7 = np.linalg.norm(seven.hard_iron_offset - O_GEN)
    err10 = np.linalg.norm(ten.hard_iron_offset - O_GEN)
    assert err7 > 0.5  # mG: a model error, not rounding
    assert err10 < 1e-9 * F_MG
    assert np.abs(soft_iron_sv(seven, T_GEN) - 1).max() > 0.05
    assert seven.residual_rms > 1e3 * ten.residual_rms


@pytest.mark.parametrize("method, T", [("nxp7", T_DIAG), ("nxp10", T_GEN)])
def test_radius_closed_form(method, T):
    # NXP's normalised radius B·det(A)^{−1/6} equals F·det(T)^{1/3} (geometric mean gain)
    cal = magfit.fit(ellipsoid_data(1000, T=T), method)
    assert cal.diagnostics["radius"] == pytest.approx(F_MG * np.linalg.det(T) ** (1 / 3), rel=1e-9)
    assert cal.field_strength == 1.0


def _normal_matrix_solution(y):
    """Independent NXP-10: eigh of S = ΦᵀΦ on the same pre-conditioned samples."""
    mu = y.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((y - mu) ** 2, axis=1)))
    u = (y - mu) / s
    x, yy, z = u.T
    phi = np.c_[x * x, 2 * x * yy, 2 * x * z, yy * yy, 2 * yy * z, z * z, x, yy, z, np.ones(len(u))]
    _, vec = scipy.linalg.eigh(phi.T @ phi)
    v = vec[:, 0]
    a = np.array([[v[0], v[1], v[2]], [v[1], v[3], v[4]], [v[2], v[4], v[5]]])
    if np.linalg.det(a) < 0:
        v, a = -v, -a
    o = -0.5 * np.linalg.solve(a, v[6:9])
    b2 = o @ a @ o - v[9]
    return mu + s * o, a / b2 / s**2


def test_nxp10_matches_normal_matrix_eigenvector():
    y = ellipsoid_data(2300, T=T_SYM, noise=3.0, seed=4)
    cal = magfit.fit(y, "nxp10")
    offset, m = _normal_matrix_solution(y)
    np.testing.assert_allclose(cal.hard_iron_offset, offset, atol=1e-6)
    np.testing.assert_allclose(cal.soft_iron_matrix.T @ cal.soft_iron_matrix, m, rtol=1e-6)


def test_fit_error_grows_with_noise():
    e1 = magfit.fit(ellipsoid_data(2300, T=T_SYM, noise=1.0, seed=1), "nxp10")
    e4 = magfit.fit(ellipsoid_data(2300, T=T_SYM, noise=4.0, seed=1), "nxp10")
    ratio = e4.diagnostics["fit_error_percent"] / e1.diagnostics["fit_error_percent"]
    assert ratio == pytest.approx(4.0, rel=0.1)


@pytest.mark.parametrize("method", ["nxp7", "nxp10"])
def test_rejectshyperboloid_data(method):
    cal = magfit.fit(hyperboloid_data(), method)
    assert not cal.success
    assert "not an ellipsoid" in cal.message
    assert np.all(np.isnan(cal.soft_iron_matrix))


def test_sign_of_eigenvector_irrelevant():
    # mirrored data flip the sign pattern of the design; the result must still be valid
    y = ellipsoid_data(500, T=T_SYM, noise=1.0, seed=3)
    a = magfit.fit(y, "nxp10")
    b = magfit.fit(-y, "nxp10")
    assert a.success and b.success
    np.testing.assert_allclose(b.hard_iron_offset, -a.hard_iron_offset, atol=1e-8)
    np.testing.assert_allclose(b.soft_iron_matrix, a.soft_iron_matrix, rtol=1e-8)


@pytest.mark.parametrize("method", ["nxp7", "nxp10"])
def test_real_recording_tyrex(data_dir, method):
    rec = magfit.read_csv(data_dir / "tyrex/calib_mag_Nexus5_d1.csv.gz", unit="uT")
    q = magfit.fit(rec, "quadric")
    cal = magfit.fit(rec, method)
    assert cal.success and cal.unit == "uT"
    np.testing.assert_allclose(cal.hard_iron_offset, q.hard_iron_offset, atol=2.0)
    # NXP accepts field estimates of 22–67 µT; Grenoble's field is ≈ 47 µT
    assert 22 < cal.diagnostics["radius"] < 67


@pytest.mark.parametrize("method", ["nxp7", "nxp10"])
def test_real_recording_full_sphere(data_dir, method):
    rec = magfit.read_csv(data_dir / "sunsided/full-sphere.csv.gz")
    cal = magfit.fit(rec, method)
    norm = np.linalg.norm(cal.apply(rec.mag), axis=1)
    assert norm.std() / norm.mean() < (0.01 if method == "nxp10" else 0.03)


def _pre(y):
    mu = y.mean(axis=0)
    return (y - mu) / np.sqrt(np.mean(np.sum((y - mu) ** 2, axis=1)))


def test_gram_and_qr_paths_agree():
    from magfit.methods.nxp import DESIGN10, smallest_right_vector, smallest_vector

    u = _pre(ellipsoid_data(2300, T=T_SYM, noise=2.0, seed=9))
    v_gram, lam_gram, cond = smallest_vector(u, DESIGN10)
    v_qr, lam_qr, cond_qr = smallest_right_vector(DESIGN10.r_factor(u), 10)
    assert cond < 1e5
    np.testing.assert_allclose(v_gram * np.sign(v_gram @ v_qr), v_qr, atol=1e-10)
    assert lam_gram == pytest.approx(lam_qr, rel=1e-6)
    assert cond == pytest.approx(cond_qr, rel=1e-9)


def test_ill_conditioned_design_uses_qr():
    from magfit.methods.nxp import DESIGN10, smallest_right_vector, smallest_vector

    rng = np.random.default_rng(0)
    ang = rng.uniform(0, 2 * np.pi, 500)
    y = np.c_[np.cos(ang), np.sin(ang), 1e-6 * rng.normal(size=500)] * 50 + [1.0, 2.0, 3.0]
    u = _pre(y)
    v, _, cond = smallest_vector(u, DESIGN10)
    assert cond > 1e5
    expected = smallest_right_vector(DESIGN10.r_factor(u), 10)
    np.testing.assert_array_equal(v, expected[0])
    assert cond == expected[2]
