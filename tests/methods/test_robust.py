"""Robust IRLS quadric fit ``robust-quadric`` and the generic :func:`irls` loop.

Oracles: hand-computed weight values; 5 % magnetically disturbed samples (25 % of the
field) whose indices are known; the weighted-median fixed point of a location problem;
noise-free exact recovery; the real recordings (clean and with a magnet).
"""

from __future__ import annotations

import numpy as np
import pytest

import magfit
from helpers import F_MG, O_GEN, T_GEN, T_SYM, disturbed_data, ellipsoid_data, hyperboloid_data
from magfit.core.errors import InputError
from magfit.methods.robust import irls, weight_function


def test_weight_function_values():
    c = 4.685
    np.testing.assert_allclose(
        weight_function(np.array([0.0, c / 2, -c / 2, c, 2 * c]), "tukey"),
        [1.0, 0.5625, 0.5625, 0.0, 0.0],
    )
    np.testing.assert_allclose(
        weight_function(np.array([0.0, 1.0, 2 * 1.345, -4 * 1.345]), "huber"),
        [1.0, 1.0, 0.5, 0.25],
    )
    np.testing.assert_allclose(weight_function(np.array([1.0]), "tukey", tuning=2.0), [0.5625])
    with pytest.raises(InputError, match="`loss` must be one of"):
        weight_function(np.zeros(2), "cauchy")


def test_noise_free_recovery():
    cal = magfit.fit(ellipsoid_data(2300), "robust-quadric", field_strength=F_MG)
    assert cal.success, cal.message
    assert cal.diagnostics["n_downweighted"] == 0
    assert np.abs(cal.hard_iron_offset - O_GEN).max() / np.linalg.norm(O_GEN) < 1e-9
    sv = np.linalg.svd(cal.soft_iron_matrix @ T_GEN * F_MG, compute_uv=False) / F_MG
    np.testing.assert_allclose(sv, 1.0, atol=1e-9)


@pytest.mark.parametrize("loss", ["tukey", "huber"])
@pytest.mark.parametrize("seed", [5, 6])
def test_disturbed_samples_do_not_bend_the_fit(loss, seed):
    y, bad, dev = disturbed_data(seed)
    plain = magfit.fit(y, "quadric", field_strength=F_MG)
    cal = magfit.fit(y, "robust-quadric", field_strength=F_MG, loss=loss)
    assert cal.success, cal.message
    assert cal.diagnostics["converged"]
    err_plain = np.linalg.norm(plain.hard_iron_offset - O_GEN)
    err_robust = np.linalg.norm(cal.hard_iron_offset - O_GEN)
    assert err_robust < err_plain / 10
    sv = np.linalg.svd(cal.soft_iron_matrix @ T_SYM, compute_uv=False)  # W = T⁻¹: all 1
    sv_plain = np.linalg.svd(plain.soft_iron_matrix @ T_SYM, compute_uv=False)
    assert np.abs(sv - 1).max() < np.abs(sv_plain - 1).max() / 10
    reported = set(cal.diagnostics["downweighted_indices"])
    assert reported <= set(bad.tolist())  # no clean sample reported
    clear = {int(i) for i in bad if dev[i] > 0.05 * F_MG}  # ≥ 25 σ off the sphere
    assert clear <= reported
    assert cal.diagnostics["n_downweighted"] == len(reported)
    assert cal.diagnostics["scale"] == pytest.approx(1.0, rel=0.25)  # σ in raw units
    assert cal.residual_rms < plain.residual_rms / 3


def test_clean_data_match_quadric():
    y = ellipsoid_data(2300, T=T_SYM, noise=2.0, seed=7)
    plain = magfit.fit(y, "quadric", field_strength=F_MG)
    cal = magfit.fit(y, "robust-quadric", field_strength=F_MG)
    ml = magfit.fit(y, "ml", field_strength=F_MG)
    std = np.array(ml.diagnostics["offset_std"])
    assert np.all(np.abs(cal.hard_iron_offset - plain.hard_iron_offset) < std)
    assert cal.diagnostics["n_downweighted"] <= 0.002 * len(y)


def test_irls_location_fixed_point():
    # robust location: weighted mean with Huber weights is the Huber M-estimate; at the
    # fixed point Σ ψ(r/s) = Σ w r = 0, and the outliers do not move it
    rng = np.random.default_rng(0)
    x = np.r_[rng.normal(10.0, 1.0, 200), np.full(20, 60.0)]
    out = irls(lambda w: float(np.sum(w * x) / np.sum(w)), lambda m: x - m, len(x), loss="huber")
    assert out.converged
    assert abs(np.sum(out.weights * (x - out.params))) < 1e-6 * len(x)
    assert abs(out.params - 10.0) < 0.5 < abs(np.mean(x) - 10.0)
    tukey = irls(lambda w: float(np.sum(w * x) / np.sum(w)), lambda m: x - m, len(x))
    assert np.all(tukey.weights[200:] == 0)
    assert abs(tukey.params - np.mean(x[:200])) < 0.1


def test_irls_failure_branches():
    x = np.arange(10.0)
    bad_start = irls(lambda w: 0.0, lambda m: None, 10)
    assert not bad_start.converged and bad_start.message == "invalid start"
    calls = []

    def resid(m):
        calls.append(m)
        return None if len(calls) > 1 else x - m

    bad_fit = irls(lambda w: 0.0, resid, 10)
    assert not bad_fit.converged and bad_fit.message == "invalid fit"
    slow = irls(lambda w: float(np.sum(w * x) / np.sum(w)), lambda m: x - m, 10, max_iter=1)
    assert not slow.converged and slow.message == "no fixed point reached"
    with pytest.raises(InputError, match="`loss` must be one of"):
        irls(lambda w: 0.0, lambda m: x, 10, loss="l1")


def test_zero_scale_keeps_exact_samples():
    # more than half the residuals exactly zero: scale 0, the others get weight 0, no NaN
    x = np.r_[np.zeros(60), np.arange(1.0, 41.0)]
    out = irls(lambda w: 0.0, lambda m: x - m, len(x))
    assert out.converged and out.scale == 0.0
    np.testing.assert_array_equal(out.weights, np.r_[np.ones(60), np.zeros(40)])


def test_not_converged_is_reported():
    y, _, _ = disturbed_data()
    cal = magfit.fit(y, "robust-quadric", max_iter=1)
    assert not cal.success
    assert "no fixed point" in cal.message


def test_hyperboloid_is_reported():
    rng = np.random.default_rng(0)
    z = rng.uniform(-0.5, 0.5, 600)
    ang = rng.uniform(0, 2 * np.pi, 600)
    r = np.sqrt(1 + z**2 / 4)
    y = np.c_[r * np.cos(ang), r * np.sin(ang), z] * 50
    cal = magfit.fit(y, "robust-quadric")
    assert not cal.success and "hyperboloid" in cal.message


def test_real_recording_tyrex(data_dir):
    rec = magfit.read_csv(data_dir / "tyrex/calib_mag_Nexus5_d1.csv.gz", unit="uT")
    q = magfit.fit(rec, "quadric")
    cal = magfit.fit(rec, "robust-quadric")
    assert cal.success and cal.unit == "uT"
    np.testing.assert_allclose(cal.hard_iron_offset, q.hard_iron_offset, atol=2.0)


def test_real_recording_full_sphere(data_dir):
    rec = magfit.read_csv(data_dir / "sunsided/full-sphere.csv.gz")
    cal = magfit.fit(rec, "robust-quadric")
    assert cal.success, cal.message
    norm = np.linalg.norm(cal.apply(rec.mag), axis=1)
    assert norm.std() / norm.mean() < 0.01
    assert cal.diagnostics["n_downweighted"] < 0.01 * len(norm)


@pytest.mark.parametrize("seed", [0, 1])
def test_ellipsoid_constraint_where_the_quadric_is_a_hyperboloid(seed):
    y = hyperboloid_data(seed=seed)
    assert not magfit.fit(y, "robust-quadric").success  # the premise
    cal = magfit.fit(y, "robust-quadric", constraint="ellipsoid")
    assert cal.success, cal.message
    assert cal.diagnostics["constraint"] == "ellipsoid"
    assert np.all(np.linalg.eigvalsh(cal.soft_iron_matrix) > 0)


@pytest.mark.parametrize("seed", [5, 6])
def test_ellipsoid_constraint_still_rejects_disturbed_samples(seed):
    y, bad, dev = disturbed_data(seed)
    plain = magfit.fit(y, "li-griffiths", field_strength=F_MG)
    cal = magfit.fit(y, "robust-quadric", field_strength=F_MG, constraint="ellipsoid")
    free = magfit.fit(y, "robust-quadric", field_strength=F_MG)
    assert cal.success and cal.diagnostics["converged"], cal.message
    err = np.linalg.norm(cal.hard_iron_offset - O_GEN)
    assert err < np.linalg.norm(plain.hard_iron_offset - O_GEN) / 10
    reported = set(cal.diagnostics["downweighted_indices"])
    assert reported <= set(bad.tolist())
    assert {int(i) for i in bad if dev[i] > 0.05 * F_MG} <= reported
    # the data's ellipsoid is inside the constraint: both forms find it
    assert np.linalg.norm(cal.hard_iron_offset - free.hard_iron_offset) < 0.2  # mG, σ = 1
    assert free.diagnostics["constraint"] == "none"


def test_unknown_constraint_is_refused():
    with pytest.raises(InputError, match="constraint"):
        magfit.fit(ellipsoid_data(200), "robust-quadric", constraint="sphere")
