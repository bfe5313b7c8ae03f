"""Method A / quadric: hand-computed vectors, the paper's validity test, real recordings."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import sqrtm

import magfit
from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data, singular_values_of_product
from magfit.core.linear import quadric_to_ellipsoid


def test_noise_free_recovery_both_forms():
    y = ellipsoid_data(2300)
    for method in ("quadric", "A"):
        cal = magfit.fit(y, method)
        assert cal.success and cal.frame == "spd"
        np.testing.assert_allclose(cal.hard_iron_offset, O_GEN, rtol=1e-9)
        np.testing.assert_allclose(
            singular_values_of_product(cal.soft_iron_matrix, T_GEN, F_MG), 1.0, atol=1e-9
        )
        np.testing.assert_allclose(cal.soft_iron_matrix, cal.soft_iron_matrix.T, atol=1e-15)


def test_hand_computed_axis_aligned_ellipsoid():
    # x²/4 + y²/9 + z² = 1 centred at (1, 2, 3): six axis points, plus two more, exactly
    pts = []
    for sgn in (1, -1):
        pts += [[1 + 2 * sgn, 2, 3], [1, 2 + 3 * sgn, 3], [1, 2, 3 + sgn]]
    for a, b in ((0.6, 0.8), (0.8, -0.6), (-0.36, 0.48)):
        c = np.sqrt(max(1 - a * a - b * b, 0.0))
        pts += [[1 + 2 * a, 2 + 3 * b, 3 + c], [1 - 2 * a, 2 + 3 * c, 3 - b]]
    cal = magfit.fit(np.array(pts), "quadric")
    np.testing.assert_allclose(cal.hard_iron_offset, [1, 2, 3], rtol=1e-9)
    np.testing.assert_allclose(cal.soft_iron_matrix, np.diag([1 / 2, 1 / 3, 1.0]), atol=1e-9)


def test_paper_validity_uses_ratios_not_signs():
    # raw mG data with the origin inside the ellipsoid: all λ < 0 and q < 0 (docs/theory.md §3.1.4)
    y = ellipsoid_data(2300, offset=np.array([45.0, -35.0, 25.0]), noise=2.0)
    cal = magfit.fit(y, "A")
    assert cal.success
    assert all(r > 0 for r in cal.diagnostics["lambda_over_q"])
    from magfit.methods.quadric import quadric_rows

    theta = np.linalg.lstsq(quadric_rows(y)[:, :9], -np.ones(len(y)), rcond=None)[0]
    lam = np.linalg.eigvalsh(
        np.array(
            [
                [theta[0], theta[3] / 2, theta[4] / 2],
                [theta[3] / 2, theta[1], theta[5] / 2],
                [theta[4] / 2, theta[5] / 2, theta[2]],
            ]
        )
    )
    assert np.all(lam < 0)


def test_eigen_route_equals_closed_form():
    # (A4) vs the closed form o = −½A⁻¹s, r = oᵀAo − j, W = sqrtm(A/r) (docs/theory.md §3.1.3)
    rng = np.random.default_rng(1)
    m = rng.normal(size=(3, 3))
    a_q = -(m @ m.T + 3 * np.eye(3)) * 1e-5
    s = rng.normal(size=3) * 1e-3
    offset, w, _ratios, msg = quadric_to_ellipsoid(a_q, s, 1.0)
    assert msg == ""
    o_closed = -0.5 * np.linalg.solve(a_q, s)
    r = o_closed @ a_q @ o_closed - 1.0
    np.testing.assert_allclose(offset, o_closed, rtol=1e-10)
    np.testing.assert_allclose(w, np.real(sqrtm(a_q / r)), rtol=1e-9)


def test_hyperboloid_and_imaginary_rejected():
    _, w, _, msg = quadric_to_ellipsoid(np.diag([1.0, 1.0, -1.0]), np.zeros(3), -1.0)
    assert "hyperboloid" in msg and np.all(np.isnan(w))
    _, w, _, msg = quadric_to_ellipsoid(np.eye(3), np.zeros(3), 1.0)
    assert "imaginary" in msg


def test_fit_on_hyperboloid_data_fails_cleanly():
    # points exactly on the one-sheet hyperboloid x² + y² − z² = 1
    rng = np.random.default_rng(2)
    u, v = rng.uniform(0, 2 * np.pi, 500), rng.uniform(-1, 1, 500)
    pts = np.c_[np.cosh(v) * np.cos(u), np.cosh(v) * np.sin(u), np.sinh(v)]
    cal = magfit.fit(pts * 10 + 3, "quadric")
    assert not cal.success
    assert "not an ellipsoid" in cal.message
    assert np.all(np.isnan(cal.soft_iron_matrix))


def test_precondition_rescues_origin_near_surface():
    # ellipsoid passing (almost) through the origin: j = 1 on raw data is ill-posed
    y = ellipsoid_data(2000, T=np.eye(3), offset=np.array([F_MG * 0.999999, 0.0, 0.0]), noise=0.5)
    good = magfit.fit(y, "quadric")
    assert good.success
    np.testing.assert_allclose(good.hard_iron_offset, [F_MG * 0.999999, 0, 0], atol=0.5)
    raw = magfit.fit(y, "A")
    assert raw.diagnostics["condition_number"] > 100 * good.diagnostics["condition_number"]


def test_field_strength_scales_matrix():
    y = ellipsoid_data(500, noise=1.0)
    a = magfit.fit(y)
    b = magfit.fit(y, field_strength=50.8)
    np.testing.assert_allclose(b.soft_iron_matrix, a.soft_iron_matrix * 50.8, rtol=1e-12)
    assert b.residual_rms == pytest.approx(a.residual_rms * 50.8, rel=1e-9)
    assert b.field_strength == 50.8


def test_million_samples_chunked_matches_qr():
    # the chunked Gram path agrees with a direct QR least squares on the same data
    y = ellipsoid_data(200_000, noise=2.0, seed=4)
    cal = magfit.fit(y)
    from magfit.core.linear import lstsq_rows
    from magfit.methods.quadric import quadric_rows

    mu = y.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((y - mu) ** 2, axis=1)))
    theta, _, _ = lstsq_rows((y - mu) / s, quadric_rows, 9)
    a, b, c, d, e, f, g, h, k = theta
    a_q = np.array([[a, d / 2, e / 2], [d / 2, b, f / 2], [e / 2, f / 2, c]])
    off, _, _, _ = quadric_to_ellipsoid(a_q, np.array([g, h, k]))
    np.testing.assert_allclose(cal.hard_iron_offset, mu + s * off, rtol=1e-10)


# ------------------------------------------------------------------ real recordings
def test_tyrex_phone_calibration(data_dir):
    rec = magfit.read_csv(data_dir / "tyrex" / "calib_mag_Nexus5_d1.csv.gz", unit="uT")
    cal = magfit.fit(rec, "quadric")
    assert cal.success
    # SOURCE.md: hard-iron offset ≈ (58, −74, 412) µT (Android's estimate and an ellipsoid fit)
    np.testing.assert_allclose(cal.hard_iron_offset, [58.1, -73.5, 411.6], atol=1.5)
    radius = 1.0 / np.cbrt(np.linalg.det(cal.soft_iron_matrix))
    assert 40 < radius < 55  # µT, Earth field in Grenoble ≈ 47 µT
    norms = np.linalg.norm(cal.apply(rec), axis=1)
    assert np.sqrt(np.mean((norms - 1.0) ** 2)) < 0.03


@pytest.mark.parametrize("name", ["full-sphere.csv.gz", "full-sphere__mag_native.csv.gz"])
def test_sunsided_hmc5883l_full_sphere(data_dir, name):
    rec = magfit.read_csv(data_dir / "sunsided" / name, unit="G")
    raw = np.linalg.norm(rec.mag - rec.mag.mean(axis=0), axis=1)
    cal = magfit.fit(rec, "quadric")
    rel = np.sqrt(np.mean((np.linalg.norm(cal.apply(rec), axis=1) - 1.0) ** 2))
    assert cal.success and rel < 0.03
    assert rel < 0.5 * raw.std() / raw.mean()  # clearly better than the raw spread
