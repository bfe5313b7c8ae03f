"""magfit.methods.online.rls: the RLS kernel, check_forgetting and the calibrator.

Oracles: the weighted normal equations ``(ΦᵀΛΦ)θ = −ΦᵀΛ1`` solved with numpy for the
``rls_update`` recursion, literal bounds of the forgetting factor, the model data of
tests/helpers.py and the batch ``quadric`` fit. (Forgetting/gating behaviour of the
calibrator and the noisy rls = quadric case are in test_streaming.py.)
"""

from __future__ import annotations

import numpy as np
import pytest

import magfit
from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data
from magfit.core.errors import InputError
from magfit.methods.online.rls import RLSCalibrator, check_forgetting, rls_update


def _rows(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 9))


def _weighted_solution(phi: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    w = lam ** np.arange(len(phi) - 1, -1, -1.0)
    a = (phi * w[:, None]).T @ phi
    return np.linalg.solve(a, -(phi * w[:, None]).sum(axis=0)), np.linalg.inv(a)


@pytest.mark.parametrize("lam", [1.0, 0.97])
def test_rls_update_solves_the_weighted_normal_equations(lam):
    phi = _rows(60, seed=0)
    start = 20
    theta, cov = _weighted_solution(phi[:start], lam)  # exact start from batch
    for row in phi[start:]:
        theta, cov = rls_update(theta, cov, row, lam)
    want_theta, want_cov = _weighted_solution(phi, lam)
    np.testing.assert_allclose(theta, want_theta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cov, want_cov, rtol=1e-8, atol=1e-12)


def test_rls_update_one_step_by_hand():
    # θ = 0, P = I, φ = e₁, λ = 1: gain = e₁/2, θ₁ = −1/2, P₁₁ = 1/2
    theta, cov = rls_update(np.zeros(9), np.eye(9), np.eye(9)[0], 1.0)
    np.testing.assert_allclose(theta, np.r_[-0.5, np.zeros(8)])
    np.testing.assert_allclose(cov, np.diag(np.r_[0.5, np.ones(8)]))
    # with λ = 0.5 the gain is e₁/1.5 and P is divided by λ
    theta, cov = rls_update(np.zeros(9), np.eye(9), np.eye(9)[0], 0.5)
    np.testing.assert_allclose(theta[0], -1 / 1.5)
    np.testing.assert_allclose(cov, np.diag(np.r_[(1 - 1 / 1.5) / 0.5, 2 * np.ones(8)]))


def test_rls_update_does_not_modify_its_inputs():
    theta, cov, phi = np.ones(9), np.eye(9), _rows(1, seed=1)[0]
    before = (theta.copy(), cov.copy())
    rls_update(theta, cov, phi, 0.9)
    np.testing.assert_array_equal(theta, before[0])
    np.testing.assert_array_equal(cov, before[1])


@pytest.mark.parametrize("good", [1.0, 1, 0.5, 1e-9, np.float32(0.75)])
def test_check_forgetting_accepts_the_half_open_interval(good):
    got = check_forgetting(good)
    assert isinstance(got, float) and got == float(good)


@pytest.mark.parametrize(
    "bad", [0.0, 0, -0.1, 1.0 + 1e-12, float("inf"), float("nan"), True, "0.9", None]
)
def test_check_forgetting_rejects_the_rest_naming_the_option(bad):
    with pytest.raises(
        InputError, match=r"option 'forgetting' of the calibrator must be a number > 0 and <= 1"
    ):
        check_forgetting(bad)


def test_calibrator_life_cycle_on_noise_free_data():
    y = ellipsoid_data(300, seed=2)
    rls = RLSCalibrator(F_MG, warmup=30, unit="mG")
    assert not rls.ready and np.isnan(rls.covariance).all()
    rls.update(y[:10])
    assert not rls.ready and rls.n_seen == 0
    cal_early = rls.solution()  # ends the warm-up with the 10 buffered samples
    assert rls.ready and rls.n_seen == 10
    rls.update(y[10:100])
    for row in y[100:]:
        rls.update(row)
    assert rls.n_seen == 300 and rls.n_used == 300
    cal = rls.solution()
    assert cal.success and cal.method == "rls" and cal.frame == "spd" and cal.unit == "mG"
    assert cal.n_samples == 300 and np.isnan(cal.residual_rms)
    np.testing.assert_allclose(cal.hard_iron_offset, O_GEN, atol=1e-9 * F_MG)
    np.testing.assert_allclose(
        np.linalg.svd(cal.soft_iron_matrix @ T_GEN, compute_uv=False), 1.0, atol=1e-9
    )
    assert np.all(np.asarray(cal.diagnostics["lambda_over_q"]) > 0)
    # 10 noise-free samples already determine the 9 coefficients
    np.testing.assert_allclose(cal_early.hard_iron_offset, O_GEN, atol=1e-6 * F_MG)


def test_solution_reports_a_non_ellipsoid():
    # points of a hyperboloid x² + y² − z² = 1
    rng = np.random.default_rng(3)
    t, phi = rng.uniform(-1, 1, 200), rng.uniform(0, 2 * np.pi, 200)
    y = np.c_[np.cosh(t) * np.cos(phi), np.cosh(t) * np.sin(phi), np.sinh(t)] * 100 + 500
    cal = RLSCalibrator(1.0).update(y).solution()
    assert not cal.success and "hyperboloid" in cal.message


def test_registered_rls_equals_quadric_with_default_options():
    y = ellipsoid_data(1500, seed=7, noise=5.0)
    quad = magfit.fit(y, "quadric", field_strength=F_MG)
    rls = magfit.fit(y, "rls", field_strength=F_MG)
    assert rls.success and rls.method == "rls"
    np.testing.assert_allclose(rls.hard_iron_offset, quad.hard_iron_offset, atol=1e-9 * F_MG)
    np.testing.assert_allclose(rls.soft_iron_matrix, quad.soft_iron_matrix, atol=1e-9 / F_MG)
    assert rls.residual_rms == pytest.approx(quad.residual_rms, rel=1e-7)
    assert rls.n_samples == quad.n_samples == 1500


@pytest.mark.parametrize("lam", [1.0, 0.97])
def test_rls_block_update_equals_the_recursion(lam):
    from magfit.methods.online.rls import rls_block_update

    phi = _rows(80, seed=3)
    theta0, cov0 = _weighted_solution(phi[:20], lam)
    theta, cov = theta0, cov0
    for row in phi[20:]:
        theta, cov = rls_update(theta, cov, row, lam)
    got_theta, got_cov = rls_block_update(theta0, cov0, phi[20:], lam)
    np.testing.assert_allclose(got_theta, theta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got_cov, cov, rtol=1e-8, atol=1e-12)
    same = rls_block_update(theta0, cov0, phi[:0], lam)
    assert same[0] is theta0 and same[1] is cov0


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("lam", [1.0, 0.995])
@pytest.mark.parametrize("gating", [False, True])
def test_batch_rls_equals_the_streaming_calibrator(seed, lam, gating):
    """fit_rls (block form) against RLSCalibrator fed one sample at a time."""
    from magfit.methods.online.ekf import reference_sphere
    from magfit.methods.problem import FitProblem

    rng = np.random.default_rng(seed)
    y = ellipsoid_data(1500, noise=3.0, seed=seed)
    y = y[rng.permutation(len(y))]
    got = magfit.fit(y, "rls", forgetting=lam, gating=gating, field_strength=F_MG)
    problem = FitProblem(mag=y, field_strength=F_MG)
    centre, scale = reference_sphere(y) if gating else problem.precondition()
    ref = RLSCalibrator(F_MG, forgetting=lam, gating=gating, centre=centre, scale=scale)
    for sample in y:
        ref.update(sample)
    want = ref.solution()
    assert got.success == want.success
    assert got.diagnostics["samples_used"] == want.diagnostics["samples_used"]
    for a, b in [
        (got.hard_iron_offset, want.hard_iron_offset),
        (got.soft_iron_matrix, want.soft_iron_matrix),
    ]:
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max()
