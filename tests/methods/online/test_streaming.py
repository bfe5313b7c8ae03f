"""Streaming calibration: the EKF (docs/theory.md §10.3), recursive least squares (§10.4),
progress reporting and ``magfit fit --progress``.

Oracles: the closed-form model data of tests/helpers.py, numpy's least squares for the
weighted RLS problem, finite differences for the offset covariance, the batch
``quadric`` fit, and the real Nexus 5 calibration recording.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

import magfit
from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data, unit_vectors
from magfit.cli import main as cli
from magfit.core.errors import DegenerateDataError, InputError, MagfitWarning
from magfit.core.linear import precondition
from magfit.methods.online.ekf import (
    EKFCalibrator,
    ekf_update,
    extract,
    linear_rows,
    reference_sphere,
    state_from_ellipsoid,
)
from magfit.methods.online.rls import RLSCalibrator
from magfit.methods.online.streaming import Progress, reporting, track
from magfit.methods.quadric import quadric_rows

STEP = np.array([0.2, -0.1, 0.05]) * F_MG


def _errors(cal, T=T_GEN, offset=O_GEN, field=F_MG):
    """(offset error / F, max |singular value of W·T·F/F_cal − 1|)."""
    sv = np.linalg.svd(cal.soft_iron_matrix @ T * field / cal.field_strength, compute_uv=False)
    return np.abs(cal.hard_iron_offset - offset).max() / field, np.abs(sv - 1).max()


def _step_data(n: int = 3000, at: int = 1500, seed: int = 3) -> np.ndarray:
    y = ellipsoid_data(n, seed=seed, noise=2.0)
    y[at:] += STEP
    return y


# ---------------------------------------------------------------------- EKF
def test_ekf_one_pass_recovers_truth():
    cal = magfit.fit(ellipsoid_data(2300, seed=2), "ekf", field_strength=F_MG)
    assert cal.success and cal.frame == "spd"
    off, sv = _errors(cal)
    assert off < 1e-4 and sv < 1e-4
    assert cal.diagnostics["passes"] == 1
    assert cal.diagnostics["start"] == "quadric"
    assert cal.n_samples == 2300


def test_ekf_recursion_converges_from_a_perturbed_state():
    # the filter itself, without the warm-up start: 5 % off in every state
    y = ellipsoid_data(2300, seed=4)
    centre, radius = reference_sphere(y)
    u = (y - centre) / radius
    w_true = np.linalg.inv(T_GEN) * radius / F_MG  # |W (u − b)| = 1 in normalised units
    truth = state_from_ellipsoid((O_GEN - centre) / radius, w_true)
    theta = truth + 0.05 * np.random.default_rng(0).normal(size=9)
    cov = np.eye(9)
    for row, uk in zip(linear_rows(u), u, strict=True):
        theta, cov, _, step = ekf_update(theta, cov, row, uk, 0.01, 0.0)
        assert step == 1.0
    offset, q, ok = extract(theta)
    assert ok
    assert np.abs(centre + radius * offset - O_GEN).max() / F_MG < 1e-4
    sv = np.linalg.svd(q / radius * F_MG @ T_GEN, compute_uv=False)
    assert np.abs(sv - 1).max() < 1e-4


def test_ekf_process_noise_tracks_a_hard_iron_step():
    y = _step_data()
    final = {}
    for q in (0.0, 1e-6):
        ekf = EKFCalibrator(F_MG, process_noise=q)
        for p in track(ekf, y, every=100):
            if p.n_seen == 2000:  # 500 samples after the step
                final[q] = np.abs(p.hard_iron_offset - (O_GEN + STEP)).max() / F_MG
    assert final[1e-6] < 0.01
    assert final[0.0] > 0.05  # a constant-state filter keeps most of the old offset


def test_ekf_offset_std_matches_its_errors():
    z = []
    for seed in range(6):
        y = ellipsoid_data(800, seed=20 + seed, noise=2.0)
        radius = reference_sphere(y)[1]
        cal = magfit.fit(y, "ekf", field_strength=F_MG, noise_fraction=2.0 / radius)
        z.append((cal.hard_iron_offset - O_GEN) / np.array(cal.diagnostics["offset_std"]))
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.5 < rms < 2.0


def test_ekf_offset_covariance_is_the_propagated_state_covariance():
    ekf = EKFCalibrator(F_MG).update(ellipsoid_data(300, seed=5, noise=2.0))
    theta = ekf.state.copy()
    rng = np.random.default_rng(1)
    a = rng.normal(size=(9, 9))
    ekf.covariance = a @ a.T * 1e-4
    jac = np.empty((3, 9))  # central differences of b = (I + E)⁻¹ c
    for k in range(9):
        d = np.zeros(9)
        d[k] = 1e-6
        jac[:, k] = (extract(theta + d)[0] - extract(theta - d)[0]) / 2e-6
    expected = jac @ ekf.covariance @ jac.T * ekf.scale**2
    np.testing.assert_allclose(ekf.offset_covariance, expected, rtol=1e-6, atol=1e-12)


def test_ekf_blocks_and_single_samples_agree_with_the_batch_method():
    y = ellipsoid_data(400, seed=6, noise=2.0)
    batch = magfit.fit(y, "ekf", field_strength=F_MG)
    centre, radius = reference_sphere(y)
    one = EKFCalibrator(F_MG, centre=centre, scale=radius)
    for row in y:
        one.update(row)
    blocks = EKFCalibrator(F_MG, centre=centre, scale=radius)
    for part in np.array_split(y, 7):
        blocks.update(part)
    for s in (one.solution(), blocks.solution()):
        np.testing.assert_allclose(s.hard_iron_offset, batch.hard_iron_offset, rtol=1e-12)
        np.testing.assert_allclose(s.soft_iron_matrix, batch.soft_iron_matrix, rtol=1e-10)
    assert one.n_seen == blocks.n_seen == 400


def test_ekf_streaming_buffers_a_planar_start():
    # 300 samples turning about z first (planar), then tumbling: the warm-up waits
    rng = np.random.default_rng(7)
    ang = np.linspace(0, 2 * np.pi, 300)
    flat = np.c_[np.cos(ang), np.sin(ang), np.zeros(300)]
    h = np.vstack((flat, unit_vectors(1500, rng)))
    y = F_MG * h @ T_GEN.T + O_GEN
    ekf = EKFCalibrator(F_MG)
    ekf.update(y[:250])
    assert not ekf.ready and ekf.n_seen == 0
    ekf.update(y[250:])
    assert ekf.ready and ekf.n_seen == 1800
    off, sv = _errors(ekf.solution())
    assert off < 1e-4 and sv < 1e-4


def test_ekf_forced_start_on_inadequate_data_warns():
    rng = np.random.default_rng(8)
    ang = rng.uniform(0, 2 * np.pi, 30)
    y = F_MG * np.c_[np.cos(ang), np.sin(ang), 1e-3 * rng.normal(size=30)] + O_GEN
    ekf = EKFCalibrator(F_MG).update(y)
    with pytest.warns(MagfitWarning, match="ekf: the first"):
        ekf.solution()


def test_ekf_passes_restart_the_covariance():
    y = ellipsoid_data(600, seed=9, noise=2.0)
    one = magfit.fit(y, "ekf", field_strength=F_MG)
    two = magfit.fit(y, "ekf", field_strength=F_MG, passes=2)
    assert two.diagnostics["passes"] == 2 and two.diagnostics["samples_used"] == 1200
    assert two.n_samples == 600
    # the same data do not count twice: the stated uncertainty does not shrink by √2
    ratio = np.array(two.diagnostics["offset_std"]) / np.array(one.diagnostics["offset_std"])
    assert np.all(ratio > 0.85)
    assert np.abs(two.hard_iron_offset - one.hard_iron_offset).max() < 0.01 * F_MG


def test_ekf_solution_survives_json():
    cal = EKFCalibrator(F_MG, unit="mG").update(ellipsoid_data(200, noise=2.0)).solution()
    back = magfit.Calibration.from_json_text(cal.to_json())
    np.testing.assert_array_equal(back.soft_iron_matrix, cal.soft_iron_matrix)
    assert back.method == "ekf" and back.unit == "mG"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"noise": 0.0}, "noise"),
        ({"noise": -1.0}, "noise"),
        ({"process_noise": -1e-6}, "process_noise"),
        ({"warmup": 5}, "warmup"),
        ({"centre": [0.0, 0.0, 0.0]}, "both `centre` and `scale`"),
        ({"centre": [0.0, 0.0], "scale": 1.0}, "centre"),
        ({"centre": [0.0, 0.0, 0.0], "scale": 0.0}, "scale"),
        ({"field_strength": 0.0}, "field_strength"),
    ],
)
def test_ekf_rejects_bad_settings(kwargs, match):
    with pytest.raises(InputError, match=match):
        EKFCalibrator(**kwargs)


def test_ekf_registry_rejects_bad_passes():
    with pytest.raises(InputError, match="passes"):
        magfit.fit(ellipsoid_data(100), "ekf", passes=0)


@pytest.mark.parametrize("cls", [EKFCalibrator, RLSCalibrator])
def test_streaming_rejects_bad_samples_and_early_solutions(cls):
    c = cls()
    with pytest.raises(InputError, match=r"shape \(3,\) or \(n, 3\)"):
        c.update(np.ones((4, 2)))
    with pytest.raises(InputError, match="NaN"):
        c.update([1.0, np.nan, 2.0])
    c.update(np.ones((5, 3)))
    with pytest.raises(DegenerateDataError, match="at least 9"):
        c.solution()


# ---------------------------------------------------------------------- RLS
def test_rls_equals_batch_quadric():
    y = ellipsoid_data(2300, seed=1, noise=2.0)
    quad = magfit.fit(y, "quadric", field_strength=F_MG)
    rls = magfit.fit(y, "rls", field_strength=F_MG)
    np.testing.assert_allclose(rls.hard_iron_offset, quad.hard_iron_offset, atol=1e-9 * F_MG)
    np.testing.assert_allclose(rls.soft_iron_matrix, quad.soft_iron_matrix, atol=1e-9 / F_MG)
    # the streaming object, one sample at a time, with quadric's pre-conditioning
    mu, scale = precondition(y)
    stream = RLSCalibrator(F_MG, centre=mu, scale=scale)
    for row in y:
        stream.update(row)
    s = stream.solution()
    np.testing.assert_allclose(s.hard_iron_offset, quad.hard_iron_offset, atol=1e-9 * F_MG)
    np.testing.assert_allclose(s.soft_iron_matrix, quad.soft_iron_matrix, atol=1e-9 / F_MG)


def test_rls_streaming_default_preconditioning_is_exact_on_noise_free_data():
    s = RLSCalibrator(F_MG).update(ellipsoid_data(1000, seed=2)).solution()
    off, sv = _errors(s)
    assert off < 1e-10 and sv < 1e-10
    assert s.diagnostics["samples_used"] == 1000


def test_rls_forgetting_solves_the_weighted_problem():
    y = ellipsoid_data(800, seed=3, noise=2.0)
    lam = 0.99
    mu, scale = precondition(y)
    rls = RLSCalibrator(F_MG, forgetting=lam, centre=mu, scale=scale).update(y)
    rows = quadric_rows((y - mu) / scale)
    w = np.sqrt(lam ** np.arange(len(y) - 1, -1, -1))
    theta = np.linalg.lstsq(rows[:, :9] * w[:, None], rows[:, 9] * w, rcond=None)[0]
    np.testing.assert_allclose(rls.coefficients, theta, rtol=1e-8, atol=1e-10)


def test_rls_forgetting_tracks_a_hard_iron_step():
    y = _step_data(4000, 2000)
    errs = {}
    for lam in (1.0, 0.995):
        p = list(track(RLSCalibrator(F_MG, forgetting=lam), y[:3000], every=1000))[-1]
        errs[lam] = np.abs(p.hard_iron_offset - (O_GEN + STEP)).max() / F_MG
    assert errs[0.995] < 0.005 < 0.05 < errs[1.0]


def test_rls_gating_keeps_one_sample_per_bin_and_stays_exact():
    tumble = ellipsoid_data(1500, seed=4)
    hold = np.repeat(tumble[:1], 20000, axis=0)
    y = np.vstack((tumble[:700], hold, tumble[700:]))
    gated = magfit.fit(y, "rls", field_strength=F_MG, gating=True)
    d = gated.diagnostics
    assert d["samples_used"] == d["bins_filled"] <= 12 * 24
    assert d["samples_seen"] == len(y)
    off, sv = _errors(gated)
    assert off < 1e-9 and sv < 1e-9


def test_rls_gating_removes_dwell_bias():
    # a 10 000-sample hold where the field is 5 % stronger (a steel desk): the hold
    # dominates the algebraic sums of quadric; gating lets it count once
    tumble = ellipsoid_data(2000, seed=5, noise=1.0)
    d = tumble[0] - O_GEN
    hold = O_GEN + 1.05 * d + np.random.default_rng(6).normal(scale=1.0, size=(10000, 3))
    y = np.vstack((tumble[:1000], hold, tumble[1000:]))
    quad = magfit.fit(y, "quadric", field_strength=F_MG)
    gated = magfit.fit(y, "rls", field_strength=F_MG, gating=True)
    err_q = np.abs(quad.hard_iron_offset - O_GEN).max()
    err_g = np.abs(gated.hard_iron_offset - O_GEN).max()
    assert err_g < err_q / 5


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5, float("nan")])
def test_rls_rejects_bad_forgetting(bad):
    with pytest.raises(InputError, match="forgetting"):
        magfit.fit(ellipsoid_data(50), "rls", forgetting=bad)
    with pytest.raises(InputError, match="forgetting"):
        RLSCalibrator(forgetting=bad)


def test_rls_rejects_non_boolean_gating():
    with pytest.raises(InputError, match="gating"):
        RLSCalibrator(gating="yes")


# ---------------------------------------------------------------------- progress, CLI
def test_reporting_calls_back_and_prints_nothing(capsys):
    seen: list[Progress] = []
    y = ellipsoid_data(1000, seed=7, noise=2.0)
    with reporting(seen.append, every=200):
        cal = magfit.fit(y, "ekf", field_strength=F_MG, unit="mG")
    assert [p.n_seen for p in seen] == [200, 400, 600, 800, 1000]
    assert all(p.method == "ekf" and p.n_total == 1000 and p.unit == "mG" for p in seen)
    np.testing.assert_allclose(seen[-1].hard_iron_offset, cal.hard_iron_offset)
    assert all(p.residual_rms < 0.01 * F_MG for p in seen)
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
    seen.clear()
    magfit.fit(y, "ekf", field_strength=F_MG)  # outside the block: no callback
    assert seen == []


def test_track_validates():
    with pytest.raises(InputError, match="every"):
        list(track(EKFCalibrator(), ellipsoid_data(50), every=0))
    with pytest.raises(InputError, match="passes"):
        list(track(RLSCalibrator(), ellipsoid_data(50), passes=2))
    with pytest.raises(InputError, match="every"):
        with reporting(print, every=0):
            pass


@pytest.fixture
def csv_file(tmp_path):
    path = tmp_path / "cal.csv"
    y = ellipsoid_data(600, seed=8, noise=2.0)
    path.write_text("mx,my,mz\n" + "\n".join(",".join(f"{v:.6f}" for v in r) for r in y))
    return path


def test_cli_progress_goes_to_stderr_and_json_stays_clean(csv_file, capsys):
    code = cli.main(["fit", str(csv_file), "--method", "rls", "--progress", "--json"])
    out = capsys.readouterr()
    assert code == 0
    doc = json.loads(out.out)  # stdout is one JSON document, nothing else
    assert doc["method"] == "rls"
    lines = [ln for ln in out.err.splitlines() if ln.startswith("magfit: rls")]
    # every 30 samples once the 50-sample warm-up is over
    assert len(lines) == 19 and lines[0].startswith("magfit: rls  60/600")
    assert lines[-1].startswith("magfit: rls 600/600")
    assert "offset" in lines[0] and "residual" in lines[0]


def test_cli_without_progress_prints_no_progress(csv_file, capsys):
    assert cli.main(["fit", str(csv_file), "--method", "ekf", "--json"]) == 0
    assert "magfit: ekf" not in capsys.readouterr().err


# ---------------------------------------------------------------------- real recording
@pytest.mark.parametrize("method", ["ekf", "rls"])
def test_real_recording_near_quadric(data_dir, method):
    rec = magfit.read_csv(data_dir / "tyrex" / "calib_mag_Nexus5_d1.csv.gz", unit="uT")
    quad = magfit.fit(rec, "quadric", field_strength=47.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MagfitWarning)
        cal = magfit.fit(rec, method, field_strength=47.0)
    assert cal.success and cal.unit == "uT"
    assert np.abs(cal.hard_iron_offset - quad.hard_iron_offset).max() < 1.0  # µT
    assert cal.residual_rms < 1.1 * quad.residual_rms


def _broad(data_dir, trial):
    rec = magfit.read_csv(data_dir / "broad" / f"{trial}.csv.gz", unit="uT", time_range="45:70")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return magfit.fit(rec, "ekf"), magfit.fit(rec, "quadric")


def test_batch_ekf_waits_for_spread_samples_on_slow_real_motion(data_dir):
    # BROAD 32's magnet window (285 Hz, slow turns): started from its first 50 samples the
    # filter diverged (|m| off by ~300 %); it now waits for samples spread over the sphere
    ekf, quadric = _broad(data_dir, "32_disturbed_attached_magnet_1cm")
    assert ekf.success, ekf.message
    assert np.abs(ekf.hard_iron_offset - quadric.hard_iron_offset).max() < 5.0  # µT
    assert ekf.diagnostics["relative_residual"] < 1.05 * ekf.diagnostics["batch_relative_residual"]


def test_batch_ekf_non_convergence_is_reported_not_returned(data_dir):
    # on BROAD 34 the filter settles on another ellipsoid (offset ~40 µT off): said, not hidden
    ekf, _ = _broad(data_dir, "34_disturbed_attached_magnet_3cm")
    assert not ekf.success and "not converged" in ekf.message
    assert ekf.diagnostics["relative_residual"] > 1.25 * ekf.diagnostics["batch_relative_residual"]
