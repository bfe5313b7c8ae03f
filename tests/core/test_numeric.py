"""magfit.core.numeric: mean/scatter, norms, planarity index, symmetric-matrix helpers.

Oracles: numpy's mean/cov/linalg.norm computed independently, closed-form planarity
indices (sphere ≈ 1, plane 0, axis-aligned ellipsoid sqrt(λ_min/λ_max) from its semi-axes),
and hand-written 3×3 matrices for the SYM_PAIRS tables. (The table constants themselves
are pinned in tests/methods/test_lsq.py::test_one_symmetric_table.)
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import unit_vectors
from magfit.core import numeric
from magfit.core.numeric import (
    SYM_PAIRS,
    UPPER_PAIRS,
    all_finite,
    calibrated_norms,
    centre_and_scatter,
    magnitude_rms,
    planarity_index,
    robust_sigma,
    row_norms,
    symmetric_basis,
    symmetric_matrix,
    symmetric_values,
)


def _data(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) @ np.array([[3.0, 0, 0], [1.0, 2.0, 0], [0.5, -1.0, 0.7]]) + [
        100.0,
        -40.0,
        7.0,
    ]


# ---------------------------------------------------------------------- centre_and_scatter
@pytest.mark.parametrize("n", [1, 2, 37, 1000])
def test_centre_and_scatter_is_mean_and_n_minus_1_times_cov(n):
    y = _data(n)
    mean, want = y.mean(axis=0), (y - y.mean(axis=0)).T @ (y - y.mean(axis=0))
    cov = np.cov(y.T) if n > 1 else None
    mu, scatter = centre_and_scatter(y.copy())  # copy: see the in-place test below
    np.testing.assert_allclose(mu, mean, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(scatter, want, rtol=1e-10, atol=1e-9)
    if n > 1:
        np.testing.assert_allclose(scatter, (n - 1) * cov, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("n", [1, 2])
def test_kernels_do_not_modify_their_input(monkeypatch, n):
    monkeypatch.setattr(numeric, "CHUNK", 1)  # every chunk one row: the failing layout
    y = _data(n, seed=11)
    before = y.copy()
    centre_and_scatter(y)
    calibrated_norms(y, np.array([1.0, 2.0, 3.0]), np.eye(3))
    np.testing.assert_array_equal(y, before)


def test_centre_and_scatter_chunked_equals_unchunked(monkeypatch):
    y = _data(1003, seed=1)
    mu, scatter = centre_and_scatter(y)
    monkeypatch.setattr(numeric, "CHUNK", 100)  # 11 chunks, the last one short
    mu_c, scatter_c = centre_and_scatter(y)
    np.testing.assert_allclose(mu_c, mu, rtol=1e-14)
    np.testing.assert_allclose(scatter_c, scatter, rtol=1e-12)
    np.testing.assert_allclose(scatter_c, 1002 * np.cov(y.T), rtol=1e-10)


def test_centre_and_scatter_one_pass_survives_an_unrepresentative_first_chunk(monkeypatch):
    # beyond one chunk the scatter is summed about the first chunk's mean and corrected;
    # a first chunk far from the rest (a drift), on a large offset, must not cost accuracy
    y = _data(2000, seed=3) + 1e6
    y[:100] += [40.0, -25.0, 60.0]
    monkeypatch.setattr(numeric, "CHUNK", 100)
    mu, scatter = centre_and_scatter(y)
    np.testing.assert_allclose(mu, y.mean(axis=0), rtol=1e-15)
    np.testing.assert_allclose(scatter, 1999 * np.cov(y.T), rtol=1e-9)


def test_centre_and_scatter_keep_centred(monkeypatch):
    y = _data(50, seed=2)
    mu, scatter, d = centre_and_scatter(y, keep_centred=True)
    assert d.shape == (3, 50)
    np.testing.assert_allclose(mu, y.mean(axis=0), rtol=1e-13)
    np.testing.assert_allclose(d, (y - y.mean(axis=0)).T, atol=1e-12)
    monkeypatch.setattr(numeric, "CHUNK", 20)
    mu2, scatter2, d2 = centre_and_scatter(y, keep_centred=True)
    assert d2 is None  # does not fit in one chunk
    np.testing.assert_allclose(mu2, mu, rtol=1e-14)
    np.testing.assert_allclose(scatter2, scatter, rtol=1e-12)


# ---------------------------------------------------------------------- norms
def test_row_norms_is_the_euclidean_norm_of_each_row():
    x = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 2.0, 2.0], [-6.0, 0.0, 8.0]])
    np.testing.assert_array_equal(row_norms(x), [5.0, 0.0, 3.0, 10.0])
    y = _data(200, seed=3)
    np.testing.assert_allclose(row_norms(y), np.linalg.norm(y, axis=1), rtol=1e-15)


def test_calibrated_norms_is_the_direct_formula(monkeypatch):
    y = _data(257, seed=4)
    offset = np.array([90.0, -30.0, 5.0])
    w = np.array([[0.5, 0.1, 0.0], [0.1, 0.8, -0.2], [0.0, -0.2, 1.1]])
    want = np.linalg.norm((y - offset) @ w.T, axis=1)
    np.testing.assert_allclose(calibrated_norms(y, offset, w), want, rtol=1e-13)
    # a hand case: W = diag(2, 1, 1), o = (1, 0, 0), y = (2, 0, 0) → |(2, 0, 0)| = 2
    got = calibrated_norms(np.array([[2.0, 0.0, 0.0]]), np.array([1.0, 0, 0]), np.diag([2.0, 1, 1]))
    np.testing.assert_array_equal(got, [2.0])
    monkeypatch.setattr(numeric, "CHUNK", 50)
    np.testing.assert_allclose(calibrated_norms(y, offset, w), want, rtol=1e-13)


def test_magnitude_rms_is_the_rms_of_the_direct_formula(monkeypatch):
    y = _data(301, seed=5)
    offset = np.array([90.0, -30.0, 5.0])
    w = np.array([[0.5, 0.1, 0.0], [0.1, 0.8, -0.2], [0.0, -0.2, 1.1]])
    want = np.sqrt(np.mean((np.linalg.norm((y - offset) @ w.T, axis=1) - 2.5) ** 2))
    monkeypatch.setattr(numeric, "CHUNK", 64)  # 301 rows: four whole chunks and a part
    assert magnitude_rms(y, offset, w, 2.5) == pytest.approx(want, rel=1e-13)
    # by hand: norms 2 and 4 about 3 → rms 1
    y2 = np.array([[2.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    assert magnitude_rms(y2, np.zeros(3), np.eye(3), 3.0) == 1.0
    assert np.isnan(magnitude_rms(np.empty((0, 3)), np.zeros(3), np.eye(3), 1.0))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_all_finite_finds_one_bad_value_and_survives_an_overflowing_sum(monkeypatch, bad):
    monkeypatch.setattr(numeric, "CHUNK", 7)
    x = np.full((40, 3), 1e308)  # the sum overflows, yet every value is finite
    assert all_finite(x)
    x[33, 2] = bad
    assert not all_finite(x)
    x = np.ones((40, 3))
    x[0, 0] = bad
    assert not all_finite(x)
    assert all_finite(np.empty((0, 3)))


def test_calibrated_norms_uses_w_not_its_transpose():
    w = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    y = np.array([[0.0, 1.0, 0.0]])
    # W y = (1, 1, 0) → √2, Wᵀ y = (0, 1, 0) → 1
    np.testing.assert_allclose(calibrated_norms(y, np.zeros(3), w), [np.sqrt(2.0)])


# ---------------------------------------------------------------------- planarity_index
def test_planarity_index_of_a_sphere_is_near_one():
    u = unit_vectors(20000, np.random.default_rng(5)) * 50 + [10.0, 20.0, 30.0]
    assert planarity_index(u) == pytest.approx(1.0, abs=0.03)


def test_planarity_index_of_a_plane_is_zero():
    rng = np.random.default_rng(6)
    a = rng.normal(size=(500, 2))
    # any plane through a point: span of two vectors
    plane = a @ np.array([[1.0, 2.0, 0.5], [0.0, -1.0, 3.0]]) + [5.0, 5.0, 5.0]
    assert planarity_index(plane) < 1e-6
    assert planarity_index(np.tile([1.0, 2.0, 3.0], (10, 1))) == 0.0


def test_planarity_index_of_a_flat_ellipsoid_is_the_axis_ratio():
    # uniform directions on an ellipsoid with semi-axes (a, b, c): covariance → diag(a², b², c²)/3,
    # so the index is c/a. Use a symmetric point set so the covariance is exact:
    # the 6 axis points ± a e_x, ± b e_y, ± c e_z give scatter diag(2a², 2b², 2c²).
    a, b, c = 4.0, 2.0, 0.5
    pts = np.array([[a, 0, 0], [-a, 0, 0], [0, b, 0], [0, -b, 0], [0, 0, c], [0, 0, -c]])
    assert planarity_index(pts) == pytest.approx(c / a, rel=1e-12)
    rot = np.linalg.qr(np.random.default_rng(7).normal(size=(3, 3)))[0]
    assert planarity_index(pts @ rot.T + 3.0) == pytest.approx(c / a, rel=1e-10)
    # the sampled surface, against numpy's eigenvalues of the covariance
    h = unit_vectors(5000, np.random.default_rng(8)) * [a, b, c]
    lam = np.linalg.eigvalsh(np.cov(h.T))
    assert planarity_index(h) == pytest.approx(np.sqrt(lam[0] / lam[-1]), rel=1e-10)
    assert planarity_index(h) == pytest.approx(c / a, rel=0.05)


def test_planarity_index_uses_a_given_scatter():
    y = _data(100, seed=9)
    assert planarity_index(y, scatter=np.diag([1.0, 4.0, 16.0])) == pytest.approx(0.25)


# ---------------------------------------------------------------------- symmetric helpers
def test_symmetric_matrix_by_hand():
    m = symmetric_matrix([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    np.testing.assert_array_equal(m, [[1, 4, 5], [4, 2, 6], [5, 6, 3]])
    u = symmetric_matrix([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], UPPER_PAIRS)
    np.testing.assert_array_equal(u, [[1, 2, 3], [2, 4, 5], [3, 5, 6]])


@pytest.mark.parametrize("pairs", [SYM_PAIRS, UPPER_PAIRS])
def test_symmetric_round_trip_on_random_matrices(pairs):
    rng = np.random.default_rng(10)
    a = rng.normal(size=(4, 3, 3))
    sym = a + np.swapaxes(a, -1, -2)
    values = symmetric_values(sym, pairs)
    assert values.shape == (4, 6)
    np.testing.assert_array_equal(symmetric_matrix(values, pairs), sym)
    v = rng.normal(size=(2, 5, 6))
    np.testing.assert_array_equal(symmetric_values(symmetric_matrix(v, pairs), pairs), v)
    # basis expansion M = Σ m_l B_l, and trace(B_l M) recovers the entries (doubled off-diagonal)
    basis = symmetric_basis(pairs)
    np.testing.assert_allclose(np.einsum("kl,lij->kij", values, basis), sym, atol=1e-15)
    weights = np.array([1.0 if i == j else 2.0 for i, j in pairs])
    np.testing.assert_allclose(np.einsum("lij,kij->kl", basis, sym), values * weights, atol=1e-14)


def test_symmetric_values_reads_only_the_named_entries():
    m = np.arange(9.0).reshape(3, 3)  # not symmetric: the lower triangle must be ignored
    np.testing.assert_array_equal(symmetric_values(m), [0, 4, 8, 1, 2, 5])
    np.testing.assert_array_equal(symmetric_values(m, UPPER_PAIRS), [0, 1, 2, 4, 5, 8])


def test_robust_sigma_by_hand():
    # median 3, absolute deviations (2, 1, 0, 1, 97): their median is 1
    assert robust_sigma(np.array([1.0, 2.0, 3.0, 4.0, 100.0])) == pytest.approx(1.4826)
    assert robust_sigma(np.full(5, 2.0)) == 0.0


def test_golden_minimum_finds_a_parabola_vertex_and_an_end():
    calls = []

    def parabola(x: float) -> float:
        calls.append(x)
        return (x - 0.3) ** 2 + 1.0

    x, fx, n = numeric.golden_minimum(parabola, -1.0, 1.0, 1e-6)
    assert abs(x - 0.3) < 1e-6 and abs(fx - 1.0) < 1e-12
    assert n == len(calls)
    # 2/0.618^k < 1e-6 after k = 31 shrinks: the 2 first interior points and 31 more
    assert n == 2 + 31
    # the parabolic step is exact on a parabola: a coarse bracket then suffices
    calls.clear()
    x, fx, n = numeric.golden_minimum(parabola, -1.0, 1.0, 0.1, parabolic=True)
    assert abs(x - 0.3) < 1e-12 and n == len(calls) == 2 + 7 + 1
    # a minimum at an end of the bracket is found within xtol of it
    x, fx, _ = numeric.golden_minimum(lambda v: v, 2.0, 5.0, 1e-3)
    assert 2.0 <= x < 2.0 + 1e-3 and fx == x
    with pytest.raises(ValueError, match="lo < hi"):
        numeric.golden_minimum(parabola, 1.0, 1.0, 1e-3)
    with pytest.raises(ValueError, match="xtol"):
        numeric.golden_minimum(parabola, 0.0, 1.0, 0.0)
