"""Li & Griffiths ellipsoid-specific least squares (docs/theory.md §4.3).

Oracles: noise-free exact recovery; the constraint matrix against the hand-expanded
``kJ − I²``; an independent normal-equation implementation of eq. LG with numpy; a
hyperboloid data set on which ``quadric`` fails; an elongated ellipsoid that needs k > 4;
the real recordings.
"""

from __future__ import annotations

import numpy as np
import pytest

import magfit
from helpers import F_MG, O_GEN, T_GEN, T_SYM, ellipsoid_data, hyperboloid_data, soft_iron_sv
from magfit.methods.ligriffiths import constraint_matrix


def test_noise_free_recovery():
    cal = magfit.fit(ellipsoid_data(2300), "li-griffiths", field_strength=F_MG)
    assert cal.success, cal.message
    assert cal.frame == "spd"
    assert cal.diagnostics["k"] == 4.0 and not cal.diagnostics["k_searched"]
    assert np.abs(cal.hard_iron_offset - O_GEN).max() / np.linalg.norm(O_GEN) < 1e-9
    np.testing.assert_allclose(soft_iron_sv(cal, T_GEN), 1.0, atol=1e-9)
    assert cal.diagnostics["shape_index"] > 0


@pytest.mark.parametrize("k", [4.0, 7.5])
def test_constraint_matrix_is_kj_minus_i2(k):
    rng = np.random.default_rng(1)
    for _ in range(5):
        a, b, c, f, g, h = rng.normal(size=6)
        i_, j_ = a + b + c, a * b + b * c + c * a - f * f - g * g - h * h
        v = np.array([a, b, c, f, g, h])
        assert v @ constraint_matrix(k) @ v == pytest.approx(k * j_ - i_ * i_, rel=1e-12)


def _normal_equation_lg(y, k=4.0):
    """eq. LG written out with the 10×10 scatter matrix and numpy.linalg.eig."""
    mu = y.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((y - mu) ** 2, axis=1)))
    x, yy, z = ((y - mu) / s).T
    d = np.c_[
        x * x,
        yy * yy,
        z * z,
        2 * yy * z,
        2 * x * z,
        2 * x * yy,
        2 * x,
        2 * yy,
        2 * z,
        np.ones_like(x),
    ]
    S = d.T @ d
    s11, s12, s22 = S[:6, :6], S[:6, 6:], S[6:, 6:]
    lam, vec = np.linalg.eig(
        np.linalg.inv(constraint_matrix(k)) @ (s11 - s12 @ np.linalg.solve(s22, s12.T))
    )
    v1 = np.real(vec[:, np.argmax(np.real(lam))])
    v2 = -np.linalg.solve(s22, s12.T @ v1)
    a, b, c, f, g, h, p, q, r, dd = np.r_[v1, v2]
    aq = np.array([[a, h, g], [h, b, f], [g, f, c]])
    o = -np.linalg.solve(aq, np.array([p, q, r]))
    m = aq / (o @ aq @ o - dd)
    return mu + s * o, m / s**2


def test_matches_independent_normal_equations():
    y = ellipsoid_data(2300, T=T_SYM, noise=3.0, seed=6)
    cal = magfit.fit(y, "li-griffiths")
    offset, m = _normal_equation_lg(y)
    np.testing.assert_allclose(cal.hard_iron_offset, offset, atol=1e-6)
    np.testing.assert_allclose(cal.soft_iron_matrix.T @ cal.soft_iron_matrix, m, rtol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_never_a_hyperboloid_where_quadric_gives_one(seed):
    y = hyperboloid_data(seed=seed)
    quad = magfit.fit(y, "quadric")
    assert not quad.success and "hyperboloid" in quad.message  # the premise
    cal = magfit.fit(y, "li-griffiths")
    assert cal.success, cal.message
    assert np.all(np.linalg.eigvalsh(cal.soft_iron_matrix) > 0)
    assert np.all(np.array(cal.diagnostics["lambda_over_q"]) > 0)


def test_elongated_ellipsoid_searches_larger_k():
    T = np.diag([2.5, 2.5, 1.0])  # axis ratio 2.5: 4J − I² < 0 for the true ellipsoid
    y = ellipsoid_data(2300, T=T)
    cal = magfit.fit(y, "li-griffiths", field_strength=F_MG)
    assert cal.success
    assert cal.diagnostics["k_searched"] and cal.diagnostics["k"] > 4.0
    assert "k raised" in cal.diagnostics["note"]
    assert np.abs(cal.hard_iron_offset - O_GEN).max() / np.linalg.norm(O_GEN) < 1e-9
    np.testing.assert_allclose(soft_iron_sv(cal, T), 1.0, atol=1e-9)
    # without the search the k = 4 fit is a valid but biased (rounder) ellipsoid
    fixed = magfit.fit(y, "li-griffiths", field_strength=F_MG, k_search=False)
    assert fixed.success and fixed.diagnostics["k"] == 4.0
    assert np.abs(soft_iron_sv(fixed, T) - 1).max() > 0.05
    # a cap on k below the needed value gives the largest admissible k
    capped = magfit.fit(y, "li-griffiths", field_strength=F_MG, k_max=4.5)
    assert capped.diagnostics["k"] == pytest.approx(4.5)


def test_real_recording_tyrex(data_dir):
    rec = magfit.read_csv(data_dir / "tyrex/calib_mag_Nexus5_d1.csv.gz", unit="uT")
    q = magfit.fit(rec, "quadric")
    cal = magfit.fit(rec, "li-griffiths")
    assert cal.success and cal.unit == "uT"
    np.testing.assert_allclose(cal.hard_iron_offset, q.hard_iron_offset, atol=2.0)


def test_real_recording_full_sphere(data_dir):
    rec = magfit.read_csv(data_dir / "sunsided/full-sphere.csv.gz")
    cal = magfit.fit(rec, "li-griffiths")
    norm = np.linalg.norm(cal.apply(rec.mag), axis=1)
    assert norm.std() / norm.mean() < 0.01


def test_ill_conditioned_design_still_an_ellipsoid():
    # nearly planar ring (thickness 1e-4 of the radius): the stacked-QR branch is used and
    # the constraint still forces an ellipsoid (quadric returns a hyperboloid here)
    rng = np.random.default_rng(0)
    ang = rng.uniform(0, 2 * np.pi, 500)
    y = np.c_[np.cos(ang), np.sin(ang), 1e-4 * rng.normal(size=500)] * 50 + [1.0, 2.0, 3.0]
    with pytest.warns(magfit.MagfitWarning, match="near-planar"):
        assert "hyperboloid" in magfit.fit(y, "quadric").message
    with pytest.warns(magfit.MagfitWarning, match="near-planar"):
        cal = magfit.fit(y, "li-griffiths")
    assert cal.diagnostics["condition_number"] > 1e5
    assert cal.success, cal.message
    assert np.all(np.linalg.eigvalsh(cal.soft_iron_matrix) > 0)


def test_no_admissible_eigenvector_gives_none():
    # pencil (−C1, C1): every eigenvector is a basis vector e_i with e_iᵀC1e_i < 0
    from magfit.methods.ligriffiths import li_griffiths_vector

    c1 = constraint_matrix(4.0)
    assert li_griffiths_vector(-c1, np.zeros((4, 6)), 4.0) is None


@pytest.mark.parametrize("offset", [0.0, 20.0])
def test_weights_leave_out_and_repeat_samples(offset):
    # weight 0 leaves a sample out, weight 2 counts it twice, a common factor changes
    # nothing: on the Gram path and, with the samples far from the origin (condition
    # > 1e5), on the stacked-QR path
    from magfit.methods.ligriffiths import li_griffiths_solve

    rng = np.random.default_rng(3)
    u = ellipsoid_data(400, T=T_SYM, noise=3.0, seed=2) / F_MG
    u = u - u.mean(axis=0) + offset
    w = rng.integers(0, 3, len(u)).astype(float)
    weighted = li_griffiths_solve(u, weights=w)
    repeated = li_griffiths_solve(np.repeat(u, w.astype(int), axis=0))
    scaled = li_griffiths_solve(u, weights=7.0 * w)
    assert weighted[2] == "" and (weighted[3]["condition_number"] > 1e5) == bool(offset)
    for other in (repeated, scaled):
        np.testing.assert_allclose(weighted[0], other[0], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(weighted[1], other[1], rtol=1e-9, atol=1e-10)
    plain = li_griffiths_solve(u)
    ones = li_griffiths_solve(u, weights=np.ones(len(u)))
    np.testing.assert_allclose(plain[1], ones[1], rtol=1e-10, atol=1e-12)
