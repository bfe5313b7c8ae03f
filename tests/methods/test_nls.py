"""Tests of the nonlinear least-squares fits: nls-full (B), nls-tri, nls-sum (D), D′.

Oracles: the model equation written out directly (tests/helpers.py), central finite
differences for every analytic Jacobian, the gauge theorem of docs/theory.md §2 (the null
space of JᵀJ is δD = [ω]× D), the paper's finding for Method D (§3.4.3), and the real
Nexus 5 calibration recording against the closed-form quadric fit.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import magfit
from helpers import (
    F_MG,
    O_GEN,
    T_GEN,
    assert_recovers,
    ellipsoid_data,
    ring_data,
    unit_vectors,
)
from magfit.cli.main import main
from magfit.core import linear as core_linear
from magfit.core.errors import DegenerateDataError, InputError, MagfitWarning
from magfit.core.recording import Recording
from magfit.io import write_csv
from magfit.methods import lsq, nls
from magfit.methods.problem import FitProblem

TIGHT = 1e-8


def _central_jacobian(fun, p, h=1e-6):
    cols = []
    for j in range(len(p)):
        e = np.zeros_like(p)
        e[j] = h
        cols.append((fun(p + e) - fun(p - e)) / (2 * h))
    return np.array(cols).T


# ---------------------------------------------------------------------- recovery
@pytest.mark.parametrize(
    "method, options",
    [
        ("B", {}),
        ("nls-full", {}),
        ("nls-full", {"residual": "distance"}),
        ("nls-full", {"init": "sphere"}),
        ("nls-tri", {}),
        ("nls-tri", {"residual": "distance", "init": "mean"}),
        ("nls-tri", {"init": "sphere"}),
    ],
)
def test_noise_free_recovery(method, options):
    cal = magfit.fit(ellipsoid_data(800), method, **options)
    assert_recovers(cal)
    assert cal.residual_rms < 1e-10


def test_frames_and_field_strength():
    y = ellipsoid_data(600)
    full = magfit.fit(y, "B", field_strength=F_MG)
    tri = magfit.fit(y, "nls-tri", field_strength=F_MG)
    assert full.frame == "full" and tri.frame == "sensor"
    assert full.field_strength == F_MG
    assert_recovers(full)
    # sensor frame: lower triangular with a positive diagonal, same ellipsoid as B
    w = tri.soft_iron_matrix
    assert np.all(np.triu(w, 1) == 0) and np.all(np.diag(w) > 0)
    np.testing.assert_allclose(w.T @ w, full.soft_iron_matrix.T @ full.soft_iron_matrix, rtol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(full.apply(y), axis=1), F_MG, rtol=1e-10)


def test_reference_magnitude_per_sample():
    rng = np.random.default_rng(3)
    mags = F_MG * (1 + 0.2 * rng.uniform(-1, 1, 700))
    y = (unit_vectors(700, rng) * mags[:, None]) @ T_GEN.T + O_GEN
    for method in ("B", "nls-tri", "nls-full"):
        cal = magfit.fit(y, method, reference_magnitude=mags)
        assert_recovers(cal, field=cal.field_strength)
        np.testing.assert_allclose(np.linalg.norm(cal.apply(y), axis=1), mags, rtol=1e-9)
        assert cal.field_strength == pytest.approx(mags.mean())
    # without the references the same data do not lie on one ellipsoid
    assert magfit.fit(y, "nls-tri").residual_rms > 0.01


# ---------------------------------------------------------------------- Jacobians
@pytest.mark.parametrize("squared", [True, False])
def test_full_jacobian_matches_central_differences(squared):
    rng = np.random.default_rng(1)
    mag = ellipsoid_data(40, seed=2) / F_MG
    p = np.r_[(np.eye(3) + 0.2 * rng.normal(size=(3, 3))).ravel(), O_GEN / F_MG + 0.1]
    field = 1.0 + 0.1 * rng.uniform(size=40)
    analytic = nls.full_jacobian(p, mag, field, squared)
    numeric = _central_jacobian(lambda q: nls.full_residual(q, mag, field, squared), p)
    assert analytic.shape == (40, 12)
    np.testing.assert_allclose(analytic, numeric, atol=1e-7 * np.abs(analytic).max())


@pytest.mark.parametrize("squared", [True, False])
def test_tri_jacobian_matches_central_differences(squared):
    rng = np.random.default_rng(4)
    mag = ellipsoid_data(40, seed=5) / F_MG
    p = np.r_[1.1, 0.1, 0.9, -0.05, 0.2, 1.2, O_GEN / F_MG + rng.normal(size=3) * 0.1]
    analytic = nls.tri_jacobian(p, mag, 1.0, squared)
    numeric = _central_jacobian(lambda q: nls.tri_residual(q, mag, 1.0, squared), p)
    np.testing.assert_allclose(analytic, numeric, atol=1e-7 * np.abs(analytic).max())


def test_full_residual_hand_computed():
    # D = diag(2, 1, 1), b = (1, 0, 0), y = (2, 1, 0): v = (2, 1, 0), |v|² = 5
    p = np.r_[np.diag([2.0, 1.0, 1.0]).ravel(), 1.0, 0.0, 0.0]
    y = np.array([[2.0, 1.0, 0.0]])
    assert nls.full_residual(p, y, 1.0, True)[0] == pytest.approx(4.0)
    assert nls.full_residual(p, y, 1.0, False)[0] == pytest.approx(np.sqrt(5.0) - 1.0)
    # ∂r/∂d_00 = 2 v_0 u_0 = 4, ∂r/∂b = −2 Dᵀ v = (−8, −2, 0)
    jac = nls.full_jacobian(p, y, 1.0, True)[0]
    assert jac[0] == pytest.approx(4.0)
    np.testing.assert_allclose(jac[9:], [-8.0, -2.0, 0.0])


@pytest.mark.parametrize("basis, n", [(lsq.FULL_BASIS, 12), (nls._TRI_BASIS, 9)])
def test_compressed_problem_equals_n_row_problem(basis, n):
    """R[θ(p); −1] has the N-row problem's cost, gradient and Gauss–Newton matrix."""
    rng = np.random.default_rng(6)
    u = ellipsoid_data(500, noise=3.0) / F_MG
    ref = 1.0 + 0.1 * rng.uniform(size=500)
    p = np.r_[rng.normal(size=n - 3), rng.normal(size=3)]
    fun, jac = lsq.compressed_problem(lsq.design_r(u, ref * ref), basis, n)
    if n == 12:
        r, j = nls.full_residual(p, u, ref), nls.full_jacobian(p, u, ref)
    else:
        r, j = nls.tri_residual(p, u, ref), nls.tri_jacobian(p, u, ref)
    assert fun(p) @ fun(p) == pytest.approx(r @ r, rel=1e-11)
    np.testing.assert_allclose(jac(p).T @ fun(p), j.T @ r, atol=1e-10 * np.abs(j.T @ r).max())
    np.testing.assert_allclose(jac(p).T @ jac(p), j.T @ j, atol=1e-10 * np.abs(j.T @ j).max())
    np.testing.assert_allclose(jac(p), _central_jacobian(fun, p), atol=1e-7 * np.abs(jac(p)).max())


def test_compressed_factor_is_chunk_independent(monkeypatch):
    u = ellipsoid_data(700, noise=2.0) / F_MG
    whole = lsq.design_r(u, 1.0)
    monkeypatch.setattr(core_linear, "CHUNK", 64)
    chunked = lsq.design_r(u, 1.0)
    np.testing.assert_allclose(chunked.T @ chunked, whole.T @ whole, rtol=1e-12, atol=1e-12)


def test_angle_model_jacobian_matches_central_differences():
    u = ellipsoid_data(60, seed=7) / F_MG - O_GEN / F_MG
    p = np.r_[1.1, 0.9, 1.2, 0.1, -0.2, 0.15, 0.05, -0.02, 0.03]
    analytic = nls._angle_sum_jacobian(p, u, 1.0)
    numeric = _central_jacobian(lambda q: nls._angle_sum(q, u, 1.0), p)
    np.testing.assert_allclose(analytic, numeric, atol=1e-7 * np.abs(analytic).max())


# ---------------------------------------------------------------------- gauge
def test_rotation_gauge_three_null_directions():
    y = ellipsoid_data(1000, noise=2.0)
    cal = magfit.fit(y, "B")
    sv = np.array(cal.diagnostics["jtj_singular_values"])
    assert cal.diagnostics["jtj_rank"] == 9
    assert np.all(sv[-3:] < 1e-10 * sv[0]) and sv[-4] > 1e-6 * sv[0]
    # independently, in raw units: δD = [ω]× D, δb = 0 is in the null space of J
    d, b = cal.soft_iron_matrix, cal.hard_iron_offset
    p = np.r_[d.ravel(), b]
    jac = nls.full_jacobian(p, y, cal.field_strength)
    for omega in np.eye(3):
        skew = np.cross(np.eye(3), omega) * -1.0  # [ω]×
        direction = np.r_[(skew @ d).ravel(), 0.0, 0.0, 0.0]
        assert np.linalg.norm(jac @ direction) < 1e-9 * np.linalg.norm(jac[:, :9], 2)


def test_pinned_gauge_changes_nothing_but_the_rotation():
    """Gauge rows vanish on the solution set: same ellipsoid and cost as the free problem."""
    y = ellipsoid_data(1000, noise=2.0)
    pinned, free = magfit.fit(y, "B"), magfit.fit(y, "B", gauge="free")
    assert pinned.success and free.success
    np.testing.assert_allclose(pinned.hard_iron_offset, free.hard_iron_offset, atol=1e-6)
    mp = pinned.soft_iron_matrix.T @ pinned.soft_iron_matrix
    mf = free.soft_iron_matrix.T @ free.soft_iron_matrix
    np.testing.assert_allclose(mp, mf, rtol=1e-7)
    assert pinned.diagnostics["cost"] == pytest.approx(free.diagnostics["cost"], rel=1e-9)
    # the crude start is the identity, so the pinned result is the SPD representative
    assert pinned.diagnostics["rotation_from_spd_deg"] < 1e-6
    np.testing.assert_allclose(pinned.soft_iron_matrix, pinned.soft_iron_matrix.T, atol=1e-12)


@pytest.mark.parametrize("method", ["B", "nls-full"])
def test_pinned_gauge_is_insensitive_to_rounding(method):
    y = ellipsoid_data(600, noise=2.0)
    rng = np.random.default_rng(2)
    a = magfit.fit(y, method)
    b = magfit.fit(y * (1 + 1e-15 * rng.normal(size=y.shape)), method)
    np.testing.assert_allclose(b.soft_iron_matrix, a.soft_iron_matrix, rtol=0, atol=1e-10)


def test_gauge_rows_vanish_on_rotated_symmetric_matrices():
    rng = np.random.default_rng(3)
    r0, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    r0 *= np.sign(np.linalg.det(r0))
    s0 = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    jac = lsq.gauge_rows(r0 @ (s0 @ s0.T))  # start D0 = R0 P0
    sym = rng.normal(size=(3, 3))
    p = np.r_[(r0 @ (sym + sym.T)).ravel(), rng.normal(size=3)]
    np.testing.assert_allclose(jac @ p, 0.0, atol=1e-12)
    skew = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert abs((jac @ np.r_[(r0 @ skew).ravel(), 0, 0, 0])[0]) == pytest.approx(2.0)


# ---------------------------------------------------------------------- Method D, D′
@pytest.mark.parametrize("method", ["D", "Dp", "D'"])
def test_published_d_returns_its_crude_initial_guess(method):
    y = ellipsoid_data(2300, noise=2.0)
    cal = magfit.fit(y, method)
    mean = y.mean(axis=0)
    rms = np.sqrt(np.mean(np.sum((y - mean) ** 2, axis=1)))
    np.testing.assert_allclose(cal.hard_iron_offset, mean, atol=1e-9 * rms)
    np.testing.assert_allclose(cal.soft_iron_matrix, np.eye(3) / rms, atol=1e-9 / rms)
    assert cal.diagnostics["returned_initial_guess"] is True
    assert abs(cal.diagnostics["summed_error_initial"]) < 1e-8 * len(y)
    assert "ill" in cal.message or "initial guess" in cal.message
    # the paper's finding: per-sample errors several times larger than Method B's
    b = magfit.fit(y, "B")
    assert cal.residual_rms > 5 * b.residual_rms
    b_sq = np.sqrt(np.mean((np.linalg.norm(b.apply(y), axis=1) ** 2 - 1.0) ** 2))
    assert cal.diagnostics["per_sample_rms"] > 5 * b_sq


def test_published_d_moves_onto_the_constraint_from_another_start():
    """From the quadric start E ≠ 0; the solver only moves onto E = 0, not to the optimum."""
    y = ellipsoid_data(1000, noise=2.0)
    cal = magfit.fit(y, "D", init="quadric", solver="dogbox")
    d = cal.diagnostics
    assert abs(d["summed_error_initial"]) > 1e-2
    assert abs(d["summed_error_final"]) < 1e-6 * abs(d["summed_error_initial"])
    assert d["returned_initial_guess"] is False and d["step_norm"] < 1e-3
    assert cal.frame == "sensor"
    assert np.all(np.triu(cal.soft_iron_matrix, 1) == 0)


def test_published_d_rejects_lm():
    with pytest.raises(InputError, match="'solver'"):
        magfit.fit(ellipsoid_data(100), "D", solver="lm")


# ---------------------------------------------------------------------- robust loss
@pytest.mark.parametrize("method", ["nls-full", "nls-tri"])
@pytest.mark.parametrize("loss", ["huber", "cauchy", "soft_l1"])
def test_robust_loss_beats_linear_with_outliers(method, loss):
    rng = np.random.default_rng(11)
    y = ellipsoid_data(1000, noise=1.0, seed=12)
    bad = rng.choice(len(y), size=50, replace=False)  # 5 %
    y[bad] += unit_vectors(50, rng) * rng.uniform(100.0, 250.0, size=(50, 1))
    linear = magfit.fit(y, method)
    robust = magfit.fit(y, method, loss=loss, f_scale=0.02)
    err_lin = np.linalg.norm(linear.hard_iron_offset - O_GEN)
    err_rob = np.linalg.norm(robust.hard_iron_offset - O_GEN)
    assert robust.success, robust.message
    assert err_rob < 0.25 * err_lin
    d = robust.diagnostics
    assert d["solver"] == "trf" and linear.diagnostics["n_downweighted"] == 0
    flagged = set(d["downweighted_indices"])
    assert len(flagged & set(bad.tolist())) >= 45
    assert d["n_downweighted"] == len(flagged) < 0.2 * len(y)
    assert 0 < d["robust_weights_min"] < 1


# ---------------------------------------------------------------------- diagnostics
def test_solver_diagnostics_present():
    cal = magfit.fit(ellipsoid_data(500, noise=1.0), "B")
    d = cal.diagnostics
    for key in ("iterations", "nfev", "njev", "cost", "status", "solver_message", "init_used"):
        assert key in d
    assert d["solver"] == "lm" and d["init_used"] == "mean" and d["compressed"] is True
    assert d["status"] > 0 and d["iterations"] >= 1
    res = np.linalg.norm(cal.apply(ellipsoid_data(500, noise=1.0)), axis=1) ** 2 - 1.0
    assert d["cost"] == pytest.approx(0.5 * res @ res, rel=1e-8)


def test_non_convergence_is_a_failure_not_an_exception():
    cal = magfit.fit(ellipsoid_data(500, noise=2.0), "nls-full", init="mean", max_nfev=1)
    assert not cal.success
    assert "did not converge" in cal.message


def test_paper_b_keeps_the_iterate_but_reports_it_not_converged():
    # fsolve returns its last iterate with exit flag 0; the paper used that result, so B
    # keeps it (for `reproduce`), but a non-converged iterate is no success (exit 1)
    y = ellipsoid_data(500, noise=2.0)
    with pytest.warns(MagfitWarning, match="evaluation limit"):
        cal = magfit.fit(y, "B", max_nfev=1)
    assert not cal.success and cal.diagnostics["converged"] is False
    assert cal.diagnostics["fsolve_last_iterate"] is True
    assert cal.message.startswith("not converged") and "reproduce" in cal.message
    assert np.all(np.isfinite(cal.soft_iron_matrix))
    done = magfit.fit(y, "B")
    assert done.success and "fsolve_last_iterate" not in done.diagnostics
    assert done.diagnostics["final_cost"] <= done.diagnostics["start_cost"]


def test_fsolve_status_rejects_an_iterate_worse_than_its_start():
    y = ellipsoid_data(500, noise=2.0)
    good = magfit.fit(y, "nls-full")
    start = good.replace(hard_iron_offset=good.hard_iron_offset + 30.0)
    assert nls.fsolve_status(good, start, y, "squared", "accept").success
    worse = nls.fsolve_status(start, good, y, "squared", "accept")
    assert not worse.success and "worse than its start" in worse.message
    assert nls.fsolve_status(start, good, y, "squared", "fail") is start


def test_solver_error_becomes_message():
    result = lsq.solve(
        lambda p: np.full(20, np.nan), np.zeros(2), lambda p: np.ones((20, 2)), method="lm"
    )
    assert not result.ok and result.message.startswith("solver failed")


@pytest.mark.parametrize("method", ["B", "nls-tri", "D", "Dp"])
def test_linear_algebra_failure_becomes_message(method, monkeypatch):
    def broken(problem):
        raise np.linalg.LinAlgError("injected")

    monkeypatch.setattr(nls, "normalise", broken)
    cal = magfit.fit(ellipsoid_data(100), method)
    assert not cal.success and "injected" in cal.message


def test_quadric_start_falls_back_to_sphere():
    rng = np.random.default_rng(0)
    # a one-sheet hyperboloid x² + y² − z²/4 = 1: the quadric fit is not an ellipsoid
    t, z = rng.uniform(0, 2 * np.pi, 300), rng.uniform(-0.5, 0.5, 300)
    r = np.sqrt(1 + z * z / 4)
    u = np.c_[r * np.cos(t), r * np.sin(t), z]
    norm = lsq.normalise(FitProblem(mag=u))
    _, _, used = lsq.initial_guess(norm, "quadric")
    assert used == "sphere"


# ---------------------------------------------------------------------- planar data
@pytest.mark.parametrize("method", ["B", "nls-tri", "D", "Dp"])
def test_exactly_planar_data_is_refused(method):
    with pytest.raises(DegenerateDataError, match="plane"):
        magfit.fit(ring_data(), method)


@pytest.mark.parametrize("method", ["B", "nls-full", "nls-tri"])
@pytest.mark.parametrize("tilt", [1e-7, 2.0])
def test_near_planar_data_warns_or_fails(method, tilt):
    with pytest.warns(MagfitWarning, match="planar"):
        cal = magfit.fit(ring_data(tilt_deg=tilt, noise=0.5), method)
    assert isinstance(cal, magfit.Calibration)


@pytest.mark.parametrize("method", ["B", "nls-tri", "D"])
@pytest.mark.parametrize("tilt", [0.0, 2.0])
def test_planar_data_through_the_cli(method, tilt, tmp_path, capsys):
    path = tmp_path / "ring.csv"
    write_csv(Recording(mag=ring_data(tilt_deg=tilt, noise=0.5 if tilt else 0.0)), path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["fit", str(path), "--method", method, "--json"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if tilt == 0.0:
        assert code == 2 and "plane" in err
    else:
        assert code in (0, 1) and "planar" in err


# ---------------------------------------------------------------------- real data
@pytest.mark.parametrize("method", ["B", "nls-full", "nls-tri"])
def test_real_nexus5_agrees_with_quadric(method, data_dir):
    rec = magfit.read_csv(data_dir / "tyrex" / "calib_mag_Nexus5_d1.csv.gz", unit="uT")
    ref = magfit.fit(rec, "quadric")
    cal = magfit.fit(rec, method, field_strength=47.0)
    assert cal.success, cal.message
    assert np.abs(cal.hard_iron_offset - ref.hard_iron_offset).max() < 1.0
    assert cal.unit == "uT"
    assert cal.residual_rms < 0.05 * 47.0
