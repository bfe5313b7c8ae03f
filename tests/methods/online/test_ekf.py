"""magfit.methods.online.ekf: the EKF kernels and the calibrator's life cycle.

Oracles: a textbook scalar EKF step written here with numpy (β from its definition,
the Jacobian by central finite differences, Joseph-form covariance), closed-form state
round trips, and the model data of tests/helpers.py. Convergence, process noise,
offset covariance, passes and settings validation are in test_streaming.py.
"""

from __future__ import annotations

import numpy as np
import pytest

import magfit
from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data
from magfit.methods.online.ekf import (
    EKFCalibrator,
    beta_and_gradient,
    ekf_update,
    extract,
    linear_rows,
    start_covariance,
    state_from_ellipsoid,
    symmetric_from_state,
)


def _e(theta):
    e11, e22, e33, e12, e13, e23 = theta[3:9]
    return np.array([[e11, e12, e13], [e12, e22, e23], [e13, e23, e33]])


def _predicted(theta, u):
    """h(θ') = 2uᵀc − uᵀEu − cᵀ(I + E)⁻¹c, written out from the model."""
    c, e = theta[:3], _e(theta)
    return 2 * u @ c - u @ e @ u - c @ np.linalg.solve(np.eye(3) + e, c)


def _textbook_step(theta, cov, u, sigma, q):
    z = u @ u - 1.0
    eps = 1e-6
    h = np.array(
        [
            (_predicted(theta + eps * d, u) - _predicted(theta - eps * d, u)) / (2 * eps)
            for d in np.eye(9)
        ]
    )
    b = np.linalg.solve(np.eye(3) + _e(theta), theta[:3])
    r = 4 * sigma**2 * np.sum((u - b) ** 2) + 6 * sigma**4
    s = h @ cov @ h + r
    k = cov @ h / s
    innov = z - _predicted(theta, u)
    a = np.eye(9) - np.outer(k, h)
    return theta + k * innov, a @ cov @ a.T + r * np.outer(k, k) + q * np.eye(9), innov


@pytest.fixture
def small_case():
    rng = np.random.default_rng(0)
    theta = np.r_[0.1, -0.05, 0.2, 0.1, -0.2, 0.05, 0.03, -0.02, 0.04]
    m = rng.normal(size=(9, 9))
    cov = m @ m.T / 9 + 0.1 * np.eye(9)
    u = np.array([0.9, -0.4, 0.3])
    return theta, cov, u


def test_linear_rows_by_hand():
    u = np.array([[1.0, 2.0, -1.0]])
    np.testing.assert_array_equal(
        linear_rows(u), [[2.0, 4.0, -2.0, -1.0, -4.0, -1.0, -4.0, 2.0, 4.0]]
    )


def test_beta_and_gradient_against_definition_and_finite_differences(small_case):
    theta, _, _ = small_case
    beta, grad = beta_and_gradient(theta)
    c = theta[:3]
    assert beta == pytest.approx(c @ np.linalg.inv(np.eye(3) + _e(theta)) @ c, rel=1e-13)

    def b(t):
        return t[:3] @ np.linalg.solve(np.eye(3) + _e(t), t[:3])

    fd = np.array([(b(theta + 1e-6 * d) - b(theta - 1e-6 * d)) / 2e-6 for d in np.eye(9)])
    np.testing.assert_allclose(grad, fd, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("q", [0.0, 1e-4])
def test_ekf_update_is_the_textbook_step(small_case, q):
    theta, cov, u = small_case
    sigma = 0.05
    row = linear_rows(u[None])[0]
    new, new_cov, innov, step = ekf_update(theta, cov, row, u, sigma, q)
    want, want_cov, want_innov = _textbook_step(theta, cov, u, sigma, q)
    assert step == 1.0
    assert innov == pytest.approx(want_innov, rel=1e-12)
    np.testing.assert_allclose(new, want, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(new_cov, want_cov, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(new_cov, new_cov.T, atol=1e-14)


def test_ekf_update_innovation_is_the_calibrated_magnitude_error(small_case):
    theta, cov, u = small_case
    offset, q, ok = extract(theta)
    assert ok
    row = linear_rows(u[None])[0]
    innov = ekf_update(theta, cov, row, u, 0.01, 0.0)[2]
    # z − h(θ') = |Q(u − b)|² − 1 at the prior state (the docstring's contract)
    assert innov == pytest.approx(np.sum((q @ (u - offset)) ** 2) - 1.0, rel=1e-12)
    assert innov != pytest.approx(u @ u - 1.0, rel=1e-3)  # not the raw |u|² − 1


def test_ekf_update_halves_a_step_that_leaves_the_ellipsoids():
    # E near −I: a full step along −E would make I + E indefinite
    theta = np.r_[0.0, 0.0, 0.0, -0.99, 0.0, 0.0, 0.0, 0.0, 0.0]
    cov = 10.0 * np.eye(9)
    u = np.array([100.0, 0.0, 0.0])  # |Q u|² − 1 = 99: a huge innovation
    row = linear_rows(u[None])[0]
    new, new_cov, _, step = ekf_update(theta, cov, row, u, 0.01, 0.0)
    assert step == 0.5  # one halving: the full step leaves I + E below the margin
    full = theta + (new - theta) / step
    assert np.linalg.eigvalsh(np.eye(3) + symmetric_from_state(full))[0] < 1e-3
    assert np.all(np.linalg.eigvalsh(np.eye(3) + symmetric_from_state(new)) > 1e-3 - 1e-12)
    assert np.all(np.linalg.eigvalsh(new_cov) > 0)


def test_state_ellipsoid_round_trip():
    rot = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    w = rot @ np.diag([0.7, 1.1, 1.6]) @ rot.T  # SPD
    b = np.array([0.2, -0.3, 0.1])
    theta = state_from_ellipsoid(b, w)
    # c = WᵀW b, E = WᵀW − I in SYM_PAIRS order
    np.testing.assert_allclose(theta[:3], w.T @ w @ b, rtol=1e-13)
    np.testing.assert_allclose(symmetric_from_state(theta), w.T @ w - np.eye(3), atol=1e-14)
    offset, q, ok = extract(theta)
    assert ok
    np.testing.assert_allclose(offset, b, rtol=1e-12)
    np.testing.assert_allclose(q, w, rtol=1e-12, atol=1e-14)
    # a non-symmetric W of the same ellipsoid (R W) gives the same state
    np.testing.assert_allclose(state_from_ellipsoid(b, rot @ w), theta, atol=1e-13)


def test_extract_refuses_a_non_ellipsoid():
    theta = np.r_[0.0, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # I + E = diag(−1, 1, 1)
    _, q, ok = extract(theta)
    assert not ok and np.isnan(q).all()
    assert not extract(np.full(9, np.nan))[2]


def test_start_covariance_is_the_information_inverse():
    y = ellipsoid_data(60, seed=2)
    u = (y - O_GEN) / F_MG
    theta = state_from_ellipsoid(np.zeros(3), np.linalg.inv(T_GEN))
    rows = linear_rows(u)
    sigma = 0.01
    _, grad = beta_and_gradient(theta)
    b = np.linalg.solve(np.eye(3) + _e(theta), theta[:3])
    info = np.eye(9)
    for row, uk in zip(rows, u, strict=True):
        h = row - grad
        info += np.outer(h, h) / (4 * sigma**2 * np.sum((uk - b) ** 2) + 6 * sigma**4)
    np.testing.assert_allclose(
        start_covariance(theta, rows, u, sigma), np.linalg.inv(info), rtol=1e-8, atol=1e-14
    )


def test_calibrator_life_cycle_on_noise_free_data():
    y = ellipsoid_data(400, seed=3)
    ekf = EKFCalibrator(F_MG, warmup=50, unit="mG")
    assert not ekf.ready and ekf.n_seen == 0
    ekf.update(y[:20])
    assert not ekf.ready and ekf.n_seen == 0  # buffered
    assert np.isnan(ekf.offset_covariance).all()
    ekf.update(y[20:200])
    assert ekf.ready and ekf.start == "quadric"
    for row in y[200:]:
        ekf.update(row)
    assert ekf.n_seen == 400 and ekf.n_used == 400
    cal = ekf.solution()
    assert cal.success and cal.method == "ekf" and cal.frame == "spd" and cal.unit == "mG"
    assert cal.field_strength == F_MG and cal.n_samples == 400
    assert np.isnan(cal.residual_rms)
    np.testing.assert_allclose(cal.hard_iron_offset, O_GEN, atol=1e-6 * F_MG)
    sv = np.linalg.svd(cal.soft_iron_matrix @ T_GEN, compute_uv=False)
    np.testing.assert_allclose(sv, 1.0, atol=1e-6)
    d = cal.diagnostics
    assert d["samples_seen"] == 400 and d["passes"] == 1 and d["samples_skipped"] == 0


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize(
    "options",
    [{}, {"process_noise": 1e-7}, {"passes": 2}, {"noise_fraction": 0.003, "warmup": 30}],
)
def test_batch_ekf_equals_the_per_sample_filter(seed, options):
    """fit_ekf (scalar ekf_pass) against EKFCalibrator's per-sample ekf_update."""
    from magfit.methods.online.ekf import EKFCalibrator, reference_sphere
    from magfit.methods.online.streaming import run_batch

    y = ellipsoid_data(1200, noise=3.0, seed=seed)
    got = magfit.fit(y, "ekf", field_strength=F_MG, **options)
    centre, radius = reference_sphere(y)
    ref = EKFCalibrator(
        F_MG,
        noise=options.get("noise_fraction", 0.01),
        process_noise=options.get("process_noise", 0.0),
        warmup=options.get("warmup", 50),
        centre=centre,
        scale=radius,
    )
    run_batch(ref, y, passes=options.get("passes", 1))
    want = ref.solution()
    assert got.success == want.success
    for key in ("iterations", "samples_used", "samples_skipped", "steps_shrunk", "passes"):
        assert got.diagnostics[key] == want.diagnostics[key], key
    for a, b in [
        (got.hard_iron_offset, want.hard_iron_offset),
        (got.soft_iron_matrix, want.soft_iron_matrix),
        (np.array(got.diagnostics["offset_std"]), np.array(want.diagnostics["offset_std"])),
    ]:
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max()


def test_ekf_pass_shrinks_and_skips_like_ekf_update():
    """A far-off state forces step halving; I + E singular forces a skip."""
    from magfit.methods.online.ekf import ekf_pass, ekf_update, linear_rows

    rng = np.random.default_rng(4)
    u = rng.normal(size=(40, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    rows = linear_rows(u)
    theta = np.r_[0.3, -0.2, 0.1, -0.9, 0.5, 0.2, 0.05, 0.0, -0.05]
    cov = np.eye(9)
    want_theta, want_cov, shrunk = theta, cov, 0
    for row, uk in zip(rows, u, strict=True):
        want_theta, want_cov, _, step = ekf_update(want_theta, want_cov, row, uk, 0.01, 0.0)
        shrunk += step < 1.0
    got_theta, got_cov, updates, skipped, got_shrunk = ekf_pass(theta, cov, rows, u, 0.01, 0.0)
    assert shrunk > 0 and got_shrunk == shrunk and (updates, skipped) == (40, 0)
    np.testing.assert_allclose(got_theta, want_theta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got_cov, want_cov, rtol=1e-7, atol=1e-12)
    singular = np.r_[0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # I + E has a zero row
    out = ekf_pass(singular, cov, rows[:3], u[:3], 0.01, 0.0)
    assert out[2:] == (0, 3, 0)
    np.testing.assert_array_equal(out[0], singular)
