"""Tests of TWOSTEP (Method C, ``twostep``) and Method C′ (``twostep-full``).

Oracles: the intermediate-parameter identity (C2) checked on hand-built (Q, b), central
finite differences for ∂β/∂θ′, ``scipy.linalg.sqrtm`` for the extraction (C5), the
constant-|H| degeneracy of docs/theory.md §3.3.5 (cond F̃ ≫ 1e8 yet step 2 converges), data
with a known per-sample reference magnitude, and the real Nexus 5 calibration recording.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.linalg import sqrtm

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
from magfit.core.errors import DegenerateDataError, MagfitWarning
from magfit.core.recording import Recording
from magfit.io import write_csv
from magfit.methods import twostep

TIGHT = 1e-8
Q_TRUE = np.array([[1.2, 0.1, -0.05], [0.1, 0.9, 0.08], [-0.05, 0.08, 1.1]])
B_TRUE = np.array([0.3, -0.2, 0.5])


def _theta(q, b):
    q2 = q @ q
    e = q2 - np.eye(3)
    return np.r_[q2 @ b, e[0, 0], e[1, 1], e[2, 2], e[0, 1], e[0, 2], e[1, 2]]


def _varying(n=900, noise=0.0, seed=3, spread=0.2):
    rng = np.random.default_rng(seed)
    mags = F_MG * (1 + spread * rng.uniform(-1, 1, n))
    y = (unit_vectors(n, rng) * mags[:, None]) @ T_GEN.T + O_GEN
    if noise:
        y = y + rng.normal(scale=noise, size=y.shape)
    return y, mags


# ---------------------------------------------------------------------- building blocks
def test_linear_rows_hand_computed():
    rows = twostep.linear_rows(np.array([[1.0, 2.0, 3.0]]))
    np.testing.assert_array_equal(rows, [[2, 4, 6, -1, -4, -9, -4, -6, -12]])


def test_intermediate_model_identity_c2():
    """z_k = |y_k|² − |H_k|² = L_k θ′ − β exactly on noise-free data (C1, C2)."""
    rng = np.random.default_rng(0)
    h = unit_vectors(50, rng) * 1.3
    y = h @ np.linalg.inv(Q_TRUE).T + B_TRUE  # h = Q (y − b)
    theta = _theta(Q_TRUE, B_TRUE)
    beta, _ = twostep.beta_and_gradient(theta)
    assert beta == pytest.approx(B_TRUE @ Q_TRUE @ Q_TRUE @ B_TRUE)
    z = np.sum(y * y, axis=1) - 1.3**2
    np.testing.assert_allclose(z, twostep.linear_rows(y) @ theta - beta, atol=1e-12)


def test_beta_gradient_matches_central_differences():
    theta = _theta(Q_TRUE, B_TRUE)
    _, grad = twostep.beta_and_gradient(theta)
    h = 1e-6
    numeric = [
        (twostep.beta_and_gradient(theta + h * e)[0] - twostep.beta_and_gradient(theta - h * e)[0])
        / (2 * h)
        for e in np.eye(9)
    ]
    np.testing.assert_allclose(grad, numeric, rtol=1e-8, atol=1e-10)


def test_extract_uses_the_exact_square_root():
    offset, q, ok = twostep.extract(_theta(Q_TRUE, B_TRUE))
    assert ok
    np.testing.assert_allclose(q, Q_TRUE, atol=1e-12)
    np.testing.assert_allclose(q, np.real(sqrtm(Q_TRUE @ Q_TRUE)), atol=1e-12)
    np.testing.assert_allclose(offset, B_TRUE, atol=1e-12)


def test_extract_rejects_non_positive_definite():
    theta = np.r_[0.1, 0.2, 0.3, -1.5, 0.0, 0.0, 0.0, 0.0, 0.0]  # I + E = diag(−0.5, 1, 1)
    offset, q, ok = twostep.extract(theta)
    assert not ok and np.all(np.isnan(q))
    np.testing.assert_allclose(offset, [-0.2, 0.2, 0.3])
    assert not twostep.extract(np.full(9, np.nan))[2]
    singular = np.r_[0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert not twostep.extract(singular)[2]


# ---------------------------------------------------------------------- recovery
@pytest.mark.parametrize(
    "method, options",
    [
        ("C", {}),
        ("twostep", {"init": "centred"}),
        ("Cp", {}),
        ("C'", {}),
        ("twostep-full", {"twostep_init": "centred", "residual": "distance"}),
    ],
)
def test_noise_free_recovery(method, options):
    cal = magfit.fit(ellipsoid_data(800), method, **options)
    assert_recovers(cal)
    assert cal.residual_rms < 1e-10


def test_frames():
    y = ellipsoid_data(600)
    c = magfit.fit(y, "C", field_strength=F_MG)
    cp = magfit.fit(y, "Cp", field_strength=F_MG)
    assert c.frame == "spd" and cp.frame == "full"
    np.testing.assert_allclose(c.soft_iron_matrix, c.soft_iron_matrix.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(c.soft_iron_matrix) > 0)
    assert_recovers(c)
    assert cp.diagnostics["init_used"] == "twostep"
    assert cp.diagnostics["twostep"]["converged"] is True
    assert cp.diagnostics["jtj_rank"] == 9  # B's gauge


def test_noisy_fit_close_to_quadric_and_noise_estimated():
    y = ellipsoid_data(2300, noise=2.0)
    c = magfit.fit(y, "C")
    a = magfit.fit(y, "quadric")
    assert c.success
    assert np.abs(c.hard_iron_offset - a.hard_iron_offset).max() < 0.5  # mG, σ = 2 mG
    assert c.diagnostics["noise_std"] == pytest.approx(2.0, rel=0.1)
    given = magfit.fit(y, "C", noise=2.0)
    np.testing.assert_allclose(given.hard_iron_offset, c.hard_iron_offset, atol=1e-3)


# ---------------------------------------------------------------------- §3.3.5 degeneracy
def test_constant_field_degeneracy_is_handled():
    y = ellipsoid_data(900)
    for init in ("quadric", "centred"):
        cal = magfit.fit(y, "C", init=init)
        assert cal.diagnostics["condition_number_step1"] > 1e8
        assert cal.diagnostics["converged"] is True
        assert_recovers(cal)


def test_varying_field_centred_estimate_alone_is_close():
    y, mags = _varying(noise=2.0)
    cal = magfit.fit(y, "C", reference_magnitude=mags, init="centred")
    d = cal.diagnostics
    assert d["condition_number_step1"] < 1e8
    assert d["centred_estimate_pd"] is True
    assert np.abs(np.array(d["centred_estimate_offset"]) - O_GEN).max() < 1.0  # mG
    assert np.abs(cal.hard_iron_offset - O_GEN).max() < 1.0


def test_reference_magnitude_per_sample_recovery():
    y, mags = _varying()
    for method in ("C", "Cp"):
        cal = magfit.fit(y, method, reference_magnitude=mags)
        assert_recovers(cal, field=cal.field_strength)
        np.testing.assert_allclose(np.linalg.norm(cal.apply(y), axis=1), mags, rtol=1e-9)
    # ignoring the references, no ellipsoid fits these data
    assert magfit.fit(y, "C").residual_rms > 0.01


def test_chunked_statistics_equal_single_pass(monkeypatch):
    y = ellipsoid_data(1000, noise=2.0)
    whole = magfit.fit(y, "C")
    monkeypatch.setattr(twostep, "CHUNK", 128)
    chunked = magfit.fit(y, "C")
    np.testing.assert_allclose(chunked.hard_iron_offset, whole.hard_iron_offset, atol=1e-9)
    np.testing.assert_allclose(chunked.soft_iron_matrix, whole.soft_iron_matrix, rtol=1e-10)
    assert chunked.diagnostics["noise_std"] == pytest.approx(whole.diagnostics["noise_std"])


# ---------------------------------------------------------------------- failures
def test_non_convergence_is_a_failure():
    cal = magfit.fit(ellipsoid_data(900, noise=2.0), "C", max_iter=1, tol=1e-30)
    assert not cal.success
    assert "did not converge" in cal.message


@pytest.mark.parametrize("method", ["C", "Cp"])
def test_linear_algebra_failure_becomes_message(method, monkeypatch):
    def broken(problem):
        raise np.linalg.LinAlgError("injected")

    monkeypatch.setattr(twostep, "normalise", broken)
    cal = magfit.fit(ellipsoid_data(100), method)
    assert not cal.success and "injected" in cal.message


def test_step2_singular_start_is_reported():
    """A start with I + E singular stops step 2 with a message instead of raising."""
    from magfit.methods.lsq import normalise
    from magfit.methods.problem import FitProblem

    norm = normalise(FitProblem(mag=ellipsoid_data(200)))
    stats = twostep._Step1(norm.u, 1.0, np.ones(200))
    theta = np.r_[0.0, 0.0, 0.0, -1.0, -1.0, -1.0, 0.0, 0.0, 0.0]
    _, converged, _, _, error = twostep._gauss_newton(theta, stats, 0.0, 5, 1e-12)
    assert not converged and "singular" in error


@pytest.mark.parametrize("method", ["C", "Cp"])
def test_planar_and_near_planar(method):
    with pytest.raises(DegenerateDataError, match="plane"):
        magfit.fit(ring_data(), method)
    for tilt in (1e-7, 2.0):
        with pytest.warns(MagfitWarning, match="planar"):
            cal = magfit.fit(ring_data(tilt_deg=tilt, noise=0.5), method)
        assert isinstance(cal, magfit.Calibration)
        if not cal.success:
            assert cal.message


@pytest.mark.parametrize("tilt", [0.0, 1e-7, 2.0])
def test_planar_through_the_cli(tilt, tmp_path, capsys):
    path = tmp_path / "ring.csv"
    write_csv(Recording(mag=ring_data(tilt_deg=tilt, noise=0.5 if tilt else 0.0)), path)
    for method in ("C", "Cp"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            code = main(["fit", str(path), "--method", method])
        captured = capsys.readouterr()
        assert "Traceback" not in captured.err
        if tilt == 0.0:
            assert code == 2 and "plane" in captured.err
        else:
            assert code in (0, 1) and "planar" in captured.err
            assert captured.out  # the fit is reported, failed or not


# ---------------------------------------------------------------------- real data
@pytest.mark.parametrize("method", ["C", "Cp"])
def test_real_nexus5_agrees_with_quadric(method, data_dir):
    rec = magfit.read_csv(data_dir / "tyrex" / "calib_mag_Nexus5_d1.csv.gz", unit="uT")
    ref = magfit.fit(rec, "quadric")
    cal = magfit.fit(rec, method, field_strength=47.0)
    assert cal.success, cal.message
    assert np.abs(cal.hard_iron_offset - ref.hard_iron_offset).max() < 1.0
    assert cal.residual_rms < 0.05 * 47.0


def test_small_distortion_shortcut_is_half_of_e():
    # extraction="small" keeps the offset and replaces Q by I + E/2 = (I + Q²)/2 (in the
    # pre-conditioned coordinates); it is exact only without distortion
    from magfit.studies.simulate import simulate_scenario

    calib = simulate_scenario("paper-cb", seed=2).recordings["calib"]
    exact = magfit.fit(calib, "twostep")
    small = magfit.fit(calib, "twostep", extraction="small")
    assert small.success and small.diagnostics["extraction"] == "small"
    np.testing.assert_allclose(small.hard_iron_offset, exact.hard_iron_offset, rtol=1e-12)
    q, qs = exact.soft_iron_matrix, small.soft_iron_matrix
    s = np.sqrt(np.trace(np.cov(calib.mag.T)) * (len(calib.mag) - 1) / len(calib.mag))
    np.testing.assert_allclose(qs * s, 0.5 * (np.eye(3) + (q * s) @ (q * s)), atol=1e-9)
    assert not np.allclose(qs, q, rtol=1e-3)
