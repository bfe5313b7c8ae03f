"""magfit.core.linear: pre-conditioning, quadric design rows, least squares, extraction.

Oracles: a hand-written design row for one point, numpy.linalg.lstsq on the same design,
closed-form ellipsoids and spheres. (The design's column order on random data, the
chunk independence of the Gram/R factor and the pre-conditioning against FitProblem are
in tests/methods/test_lsq.py and not repeated here.)
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers import unit_vectors
from magfit.core import numeric
from magfit.core.linear import (
    SYMMETRIC_FORM,
    QuadricDesign,
    chunked_gram,
    gram_lstsq,
    lstsq_rows,
    precondition,
    quadric_design,
    quadric_parts,
    quadric_to_ellipsoid,
    sphere_lstsq,
)


def _ellipsoid(n: int = 500, seed: int = 0):
    """Points with |W (y − o)| = 1 for a known SPD W and offset."""
    rot = Rotation.from_rotvec([0.3, -0.5, 0.8]).as_matrix()
    w = rot @ np.diag([0.5, 2.0, 1.25]) @ rot.T
    offset = np.array([3.0, -1.0, 2.0])
    y = unit_vectors(n, np.random.default_rng(seed)) @ np.linalg.inv(w).T + offset
    return y, offset, w


# ---------------------------------------------------------------------- precondition
def test_precondition_is_mean_and_rms_radius_by_hand():
    # four points of a square of half-side 1 about (10, 20, 30): radius √2 each
    y = np.array([[11, 21, 30], [9, 21, 30], [9, 19, 30], [11, 19, 30]], dtype=float)
    mu, s = precondition(y)
    np.testing.assert_allclose(mu, [10.0, 20.0, 30.0], rtol=1e-15)
    assert s == pytest.approx(np.sqrt(2.0), rel=1e-14)
    # radii 1 and 3 → RMS √5
    mu, s = precondition(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 3.0, 0], [0, -3.0, 0]]))
    np.testing.assert_allclose(mu, 0.0, atol=1e-15)
    assert s == pytest.approx(np.sqrt(5.0), rel=1e-14)


def test_precondition_of_identical_samples_and_given_stats():
    mu, s = precondition(np.tile([1.0, 2.0, 3.0], (7, 1)))
    np.testing.assert_allclose(mu, [1, 2, 3])
    assert s == 0.0
    # the scale comes from the given scatter's trace: sqrt(trace / N)
    y = np.zeros((4, 3))
    mu, s = precondition(y, stats=(np.array([5.0, 5.0, 5.0]), np.diag([4.0, 8.0, 4.0])))
    np.testing.assert_array_equal(mu, [5.0, 5.0, 5.0])
    assert s == pytest.approx(2.0)


# ---------------------------------------------------------------------- quadric_design
def test_quadric_design_row_of_one_point_by_hand():
    u = np.array([[2.0, -3.0, 5.0]])
    #                      x²   y²   z²   xy   xz  yz   x    y   z   1
    np.testing.assert_array_equal(
        quadric_design(u), [[4.0, 9.0, 25.0, -6.0, 10.0, -15.0, 2.0, -3.0, 5.0, 1.0]]
    )
    np.testing.assert_array_equal(
        quadric_design(u, scale=SYMMETRIC_FORM),
        [[4.0, 9.0, 25.0, -12.0, 20.0, -30.0, 2.0, -3.0, 5.0, 1.0]],
    )
    np.testing.assert_array_equal(quadric_design(u, columns=(9, 8, 5)), [[1.0, 5.0, -15.0]])


def test_quadric_design_fills_out_in_place():
    u = np.array([[1.0, 2.0, 3.0], [0.5, 0.0, -1.0]])
    big = np.full((4, 12), np.nan)
    got = quadric_design(u, columns=(0, 3, 9), out=big[1:3, 2:5])
    np.testing.assert_array_equal(big[1:3, 2:5], [[1.0, 2.0, 1.0], [0.25, 0.0, 1.0]])
    assert np.isnan(big[0]).all() and np.isnan(big[:, :2]).all()
    assert np.shares_memory(got, big)


def test_quadric_parts_halves_the_cross_terms():
    theta = np.array([1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 7.0, 8.0, 9.0])
    a_q, s = quadric_parts(theta)
    np.testing.assert_array_equal(a_q, [[1, 2, 3], [2, 2, 4], [3, 4, 3]])
    np.testing.assert_array_equal(s, [7, 8, 9])
    # uᵀA_q u + s·u equals the design row times θ
    u = np.array([0.3, -1.2, 0.7])
    row = quadric_design(u[None])[0, :9]
    assert u @ a_q @ u + s @ u == pytest.approx(row @ theta, rel=1e-14)


# ---------------------------------------------------------------------- least squares
def _sphere_cols(ut, out):
    out[:3] = ut
    out[3] = 1.0
    out[4] = np.einsum("ij,ij->j", ut, ut)


def _sphere_rows(u):
    return np.c_[u, np.ones(len(u)), np.einsum("ij,ij->i", u, u)]


def test_gram_lstsq_matches_numpy_lstsq():
    rng = np.random.default_rng(1)
    y = unit_vectors(300, rng) * 4.0 + [1.0, 2.0, 3.0] + rng.normal(scale=0.05, size=(300, 3))
    mu, s = precondition(y)
    u = (y - mu) / s
    aug = _sphere_rows(u)
    want = np.linalg.lstsq(aug[:, :4], aug[:, 4], rcond=None)[0]
    theta, cond = gram_lstsq(y, mu, s, _sphere_cols, 4, _sphere_rows)
    np.testing.assert_allclose(theta, want, rtol=1e-10, atol=1e-12)
    assert cond == pytest.approx(np.linalg.cond(aug[:, :4]), rel=1e-8)
    # the pre-computed centred samples give the same result
    theta_c, _ = gram_lstsq(y, mu, s, _sphere_cols, 4, _sphere_rows, centred_t=(y - mu).T)
    np.testing.assert_allclose(theta_c, theta, rtol=1e-12)


@pytest.mark.parametrize("chunk", [7, 64, 1000])
def test_chunked_gram_is_the_gram_of_the_whole_design(monkeypatch, chunk):
    # chunks of 7 and 64 rows (the last one short), or one chunk: the pre-conditioned
    # design built chunk by chunk into work arrays sums to the one built at once
    monkeypatch.setattr(numeric, "CHUNK", chunk)
    y, _, _ = _ellipsoid(333, seed=4)
    before = y.copy()
    mu, s = precondition(y)
    design = quadric_design((y - mu) / s)
    got = chunked_gram(
        y, lambda ut, out: quadric_design(ut, out=out, transposed=True), 10, mu=mu, scale=s
    )
    np.testing.assert_allclose(got, design.T @ design, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(y, before)  # the input is never a work array


def test_gram_lstsq_falls_back_to_qr_when_ill_conditioned():
    # a design with two nearly equal columns (x and x + 1e-7·z): cond ≈ 1e7 > 1e5
    rng = np.random.default_rng(2)
    y = rng.normal(size=(200, 3))
    eps = 1e-7

    def cols(ut, out):
        out[0] = ut[0]
        out[1] = ut[0] + eps * ut[2]
        out[2] = 1.0
        out[3] = 3.0 * ut[0] - 2.0 * ut[2] + 0.5 + 1e-3 * np.sin(7 * ut[1])

    def rows(u):
        out = np.empty((4, len(u)))
        cols(u.T, out)
        return out.T

    aug = rows(y)
    want = np.linalg.lstsq(aug[:, :3], aug[:, 3], rcond=None)[0]
    theta, cond = gram_lstsq(y, np.zeros(3), 1.0, cols, 3, rows)
    assert cond > 1e5
    assert cond == pytest.approx(np.linalg.cond(aug[:, :3]), rel=1e-6)
    # QR keeps the accuracy the normal equations would lose (cond² ≈ 1e14)
    np.testing.assert_allclose(theta, want, rtol=1e-6)
    np.testing.assert_allclose(theta, [3.0 + 2.0 / eps, -2.0 / eps, 0.5], rtol=1e-3)
    theta_r, _, cond_r = lstsq_rows(y, rows, 3)
    np.testing.assert_allclose(theta_r, theta, rtol=1e-12)
    assert cond_r == pytest.approx(cond)


def test_lstsq_rows_residual_norm():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 2))
    b = rng.normal(size=50)
    u = np.c_[a, b]  # the "samples" are the augmented rows themselves
    theta, resid, _ = lstsq_rows(u, lambda x: x, 2)
    want, res2 = np.linalg.lstsq(a, b, rcond=None)[:2]
    np.testing.assert_allclose(theta, want, rtol=1e-12)
    assert resid == pytest.approx(np.sqrt(res2[0]), rel=1e-12)


# ---------------------------------------------------------------------- extraction
def test_quadric_to_ellipsoid_recovers_a_known_ellipsoid():
    _, offset, w = _ellipsoid()
    # |W(y − o)|² = 1  ⇔  yᵀ(WᵀW)y − 2oᵀWᵀW y + oᵀWᵀW o − 1 = 0; scale it by 3 (any scale works)
    a = w.T @ w
    k = 3.0
    got_o, got_w, ratios, message = quadric_to_ellipsoid(
        k * a, k * (-2.0 * a @ offset), k * (offset @ a @ offset - 1)
    )
    assert message == ""
    np.testing.assert_allclose(got_o, offset, rtol=1e-12)
    np.testing.assert_allclose(got_w.T @ got_w, a, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got_w, got_w.T, atol=0)  # the SPD representative
    assert np.all(np.linalg.eigvalsh(got_w) > 0)
    np.testing.assert_allclose(np.sort(ratios), np.sort(np.linalg.eigvalsh(a)), rtol=1e-12)


def test_quadric_to_ellipsoid_on_fitted_coefficients_of_ellipsoid_points():
    y, offset, w = _ellipsoid(400, seed=4)
    rows = quadric_design(y)
    theta = np.linalg.lstsq(rows[:, :9], -rows[:, 9], rcond=None)[0]  # j = 1
    got_o, got_w, _, message = quadric_to_ellipsoid(*quadric_parts(theta), 1.0)
    assert message == ""
    np.testing.assert_allclose(got_o, offset, rtol=1e-9)
    np.testing.assert_allclose(got_w.T @ got_w, w.T @ w, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm((y - got_o) @ got_w.T, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize(
    "lam, j, kind",
    [((1.0, 1.0, -1.0), -1.0, "a hyperboloid"), ((1.0, 1.0, 1.0), 1.0, "an imaginary ellipsoid")],
)
def test_quadric_to_ellipsoid_names_non_ellipsoids(lam, j, kind):
    offset, matrix, ratios, message = quadric_to_ellipsoid(np.diag(lam), np.zeros(3), j)
    assert kind in message and "not an ellipsoid" in message
    assert np.isnan(matrix).all()
    np.testing.assert_allclose(np.sort(ratios), np.sort(np.array(lam) / -j))  # eigen order
    np.testing.assert_allclose(offset, 0.0)


def test_quadric_to_ellipsoid_degenerate():
    offset, matrix, ratios, message = quadric_to_ellipsoid(np.diag([1.0, 1.0, 0.0]), np.zeros(3))
    assert "degenerate" in message
    assert np.isnan(offset).all() and np.isnan(matrix).all() and np.isnan(ratios).all()


# ---------------------------------------------------------------------- sphere_lstsq
def test_sphere_lstsq_recovers_a_known_sphere():
    centre, radius = np.array([10.0, -20.0, 5.0]), 7.0
    y = unit_vectors(200, np.random.default_rng(5)) * radius + centre
    c, r2, cond = sphere_lstsq(y, np.zeros(3), 1.0)
    np.testing.assert_allclose(c, centre, rtol=1e-10)
    assert r2 == pytest.approx(radius**2, rel=1e-10)
    assert np.isfinite(cond) and cond > 1
    # pre-conditioned: the centre and r² come back in units of s about μ
    mu, s = precondition(y)
    c, r2, _ = sphere_lstsq(y, mu, s, centred_t=(y - mu).T)
    np.testing.assert_allclose(mu + s * c, centre, rtol=1e-10)
    assert r2 * s**2 == pytest.approx(radius**2, rel=1e-10)


def test_sphere_lstsq_by_hand_on_six_axis_points():
    # ± r on each axis about c: the exact centre and radius
    c0, r = np.array([1.0, 2.0, 3.0]), 2.0
    pts = c0 + r * np.vstack((np.eye(3), -np.eye(3)))
    c, r2, _ = sphere_lstsq(pts, np.zeros(3), 1.0)
    np.testing.assert_allclose(c, c0, atol=1e-12)
    assert r2 == pytest.approx(4.0, rel=1e-12)


def test_quadric_design_class_rows_match_the_function():
    u = np.array([[1.0, 2.0, 3.0]])
    d = QuadricDesign(columns=(2, 6), scale=(2.0, -1.0))
    assert d.size == 2
    np.testing.assert_array_equal(d.rows(u), [[18.0, -1.0]])
    np.testing.assert_array_equal(d.rows_t(u.T), [[18.0], [-1.0]])
