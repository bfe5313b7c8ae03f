"""Method ``auto``: model choice from the data, recorded in diagnostics."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magfit
from helpers import (
    F_MG,
    O_GEN,
    T_GEN,
    ellipsoid_data,
    hyperboloid_data,
    inertial_data,
    near_planar_data,
)
from magfit.methods.auto import plane_ellipse_fit, tilt_aided_fit
from magfit.studies.generalisation import heading_rmse, random_scenario

INC = math.radians(53.7)


def _max_tilted_heading_error(
    cal, seed=9, level=False, *, field=F_MG, inc=INC, T=T_GEN, offset=O_GEN
):
    """Heading RMSE (deg, offset removed) of ``cal`` against the truth at test attitudes."""
    rot = Rotation.random(300, random_state=np.random.default_rng(seed))
    if level:
        rot = Rotation.from_euler("z", np.linspace(0, 2 * np.pi, 36, endpoint=False)[:, None])
    h = rot.inv().apply(field * np.array([math.cos(inc), 0, math.sin(inc)]))
    y = h @ np.asarray(T).T + offset
    d = rot.inv().apply([0, 0, 1.0])
    m = cal.apply(y)

    def az(v):
        e = np.cross(d, v)
        n = np.cross(e, d)
        return np.arctan2(e[:, 0], n[:, 0])

    err = np.degrees(np.angle(np.exp(1j * (az(m) - az(h)))))
    err -= np.degrees(np.angle(np.mean(np.exp(1j * np.radians(err)))))
    return float(np.sqrt(np.mean(err**2)))


def test_near_planar_with_acc_is_constrained_not_full():
    y, acc = near_planar_data()
    cal = magfit.fit(y, "auto", acc=acc, inclination=INC, field_strength=F_MG)
    info = cal.diagnostics["auto"]
    assert info["choice"]["model"] == "tilt-aided"
    assert cal.frame == "aligned"
    assert info["unconstrained_predicted_heading_error_deg"] > 1.0
    assert "not determined" in cal.message
    assert np.max(np.abs(cal.hard_iron_offset - O_GEN)) < 15.0
    with pytest.warns(magfit.MagfitWarning):
        quad = magfit.fit(y, "quadric", field_strength=F_MG)
    assert _max_tilted_heading_error(cal) < 0.5 * _max_tilted_heading_error(quad)


def test_near_planar_without_acc_says_out_of_plane_not_determined():
    y, _ = near_planar_data(tau_deg=1.0)
    cal = magfit.fit(y, "auto", field_strength=F_MG)
    info = cal.diagnostics["auto"]
    assert "not determined" in cal.message
    names = {c["name"] for c in info["candidates"]}
    assert {"plane-ellipse", "ellipsoid", "sphere"} <= names
    # the magnitude residual cannot see the out-of-plane terms: the cross-validated choice
    # is no worse than quadric on level headings (docs/model-choice.md, limits)
    with pytest.warns(magfit.MagfitWarning):
        quad = magfit.fit(y, "quadric", field_strength=F_MG)
    assert _max_tilted_heading_error(cal, level=True) <= 1.05 * _max_tilted_heading_error(
        quad, level=True
    )


def test_exactly_planar_runs():
    y, _ = near_planar_data(tau_deg=0.0, n=400)
    y = y - np.outer((y - y.mean(0)) @ np.array([0, 0, 1.0]), [0, 0, 1.0])  # flatten exactly
    cal = magfit.fit(y, "auto")
    assert cal.success and cal.diagnostics["auto"]["choice"]["model"] == "plane-ellipse"


def test_full_coverage_with_acc_is_aligned_quadric():
    d = inertial_data(2300, noise=2.0, seed=1)
    cal = magfit.fit(d["mag"], "auto", acc=d["acc"], inclination=INC)
    choice = cal.diagnostics["auto"]["choice"]
    assert choice == {"model": "quadric", "robust": False, "aligned": True}
    assert cal.frame == "aligned"


def test_outliers_trigger_robust_refit():
    y = ellipsoid_data(2300, noise=2.0, seed=2)
    rng = np.random.default_rng(3)
    idx = rng.choice(2300, 115, replace=False)
    kick = rng.normal(size=(115, 3))
    y[idx] += 0.25 * F_MG * kick / np.linalg.norm(kick, axis=1, keepdims=True)
    cal = magfit.fit(y, "auto", field_strength=F_MG)
    quad = magfit.fit(y, "quadric", field_strength=F_MG)
    assert cal.diagnostics["auto"]["choice"]["robust"] is True
    assert np.max(np.abs(cal.hard_iron_offset - O_GEN)) < 0.3 * np.max(
        np.abs(quad.hard_iron_offset - O_GEN)
    )


def test_clean_data_no_robust_and_same_as_quadric():
    y = ellipsoid_data(1000, noise=2.0)
    cal = magfit.fit(y, "auto")
    assert cal.diagnostics["auto"]["choice"] == {
        "model": "quadric",
        "robust": False,
        "aligned": False,
    }
    np.testing.assert_allclose(cal.soft_iron_matrix, magfit.fit(y, "quadric").soft_iron_matrix)


def test_tilt_aided_estimates_inclination_when_unknown():
    y, acc = near_planar_data(tau_deg=5.0, seed=4)
    cal = tilt_aided_fit(y, acc, F_MG, None, initial=plane_ellipse_fit(y, F_MG))
    assert cal.success and cal.diagnostics["inclination_estimated"]
    assert abs(cal.diagnostics["inclination_deg"] - 53.7) < 1.0


def test_partial_coverage_chooses_hard_iron_by_cross_validation(data_dir):
    # x-io's recording never turned upside down: quadric makes a hyperboloid there, and
    # the full ellipsoid (li-griffiths) predicts held-out blocks worse than the sphere. The
    # device calibrated its magnetometer itself (SOURCE.md): "no change" predicts the
    # held-out blocks best, the sphere ties with it and fits its samples better (BIC)
    rec = magfit.read_csv(data_dir / "xio" / "sensor_data.csv.gz", unit="uT")
    assert not magfit.fit(rec, "quadric").success
    cal = magfit.fit(rec, "auto")
    assert cal.success
    auto = cal.diagnostics["auto"]
    assert auto["choice"]["model"] == "sphere"
    assert set(auto["tied"]) == {"identity", "sphere"}
    scores = {c["name"]: c["cv_score"] for c in auto["candidates"]}
    assert scores["sphere"] < scores["ellipsoid"]
    assert any("lowest BIC" in r for r in auto["reasons"])
    quality = magfit.assess(cal, rec)
    assert quality.verdict == "insufficient"


# ------------------------------------------------------------ model choice by evidence
def test_every_candidate_score_is_recorded():
    y = ellipsoid_data(1200, noise=2.0, seed=11)
    cal = magfit.fit(y, "auto", field_strength=F_MG)
    info = cal.diagnostics["auto"]
    cands = {c["name"]: c for c in info["candidates"]}
    assert set(cands) == {"identity", "sphere", "nxp7", "ellipsoid", "robust-quadric"}
    assert cands["ellipsoid"]["cv_score"] < cands["sphere"]["cv_score"]
    assert cands["sphere"]["cv_score"] < cands["identity"]["cv_score"]
    for c in cands.values():
        assert {
            "cv_score",
            "cv_se",
            "bic",
            "n_params",
            "skipped",
            "paired_diff",
            "paired_se",
        } <= set(c)
    # the recorded tie set is the one the recorded paired differences imply
    implied = {n for n, c in cands.items() if c["paired_diff"] <= c["paired_se"]}
    assert set(info["tied"]) == implied
    assert all(cands[n]["nested"] for n in cands)
    expected = min(info["tied"], key=lambda n: cands[n]["bic"])
    model = info["choice"]["model"]
    assert model == expected or (expected == "ellipsoid" and model in ("quadric", "li-griffiths"))


def test_ellipsoid_on_a_small_cap_is_chosen_when_cross_validation_supports_it():
    # a 90°-tilt cap of a strongly distorted sensor: the old coverage rule fell back to the
    # sphere; the held-out blocks say the ellipsoid is determined and much better
    rng = np.random.default_rng(12)
    n = 1500
    u = unit_vectors_cap(n, rng, max_angle_deg=70.0)
    y = F_MG * u @ T_GEN.T + O_GEN + rng.normal(scale=2.0, size=(n, 3))
    cal = magfit.fit(y, "auto", field_strength=F_MG)
    assert cal.diagnostics["auto"]["choice"]["model"] in ("quadric", "robust-quadric")
    sphere = magfit.fit(y, "sphere", field_strength=F_MG)
    h = F_MG * unit_vectors_cap(500, np.random.default_rng(13), max_angle_deg=70.0)
    raw = h @ T_GEN.T + O_GEN

    def magnitude_err(c):
        m = c.apply(raw)
        # the spd frame leaves a constant rotation: compare the magnitudes
        return float(np.sqrt(np.mean((np.linalg.norm(m, axis=1) / F_MG - 1) ** 2)))

    assert magnitude_err(cal) < 0.2 * magnitude_err(sphere)


def unit_vectors_cap(n, rng, max_angle_deg):
    """Directions within ``max_angle_deg`` of +z (uniform on the cap), shape (n, 3)."""
    c = rng.uniform(math.cos(math.radians(max_angle_deg)), 1.0, n)
    phi = rng.uniform(0, 2 * math.pi, n)
    s = np.sqrt(1 - c * c)
    return np.c_[s * np.cos(phi), s * np.sin(phi), c]


def test_already_calibrated_data_keep_the_raw_data():
    rng = np.random.default_rng(14)
    h = unit_vectors_cap(1000, rng, 180.0) * 50.0
    y = h + rng.normal(scale=0.4, size=h.shape)
    cal = magfit.fit(y, "auto", field_strength=50.0)
    assert cal.success
    assert cal.diagnostics["auto"]["choice"]["model"] in ("identity", "sphere")
    assert np.max(np.abs(cal.hard_iron_offset)) < 0.3


def _calibrated_planar_turns_with_a_burst(seed, n=525, field=250.0, inc=-0.855):
    """Already-calibrated slow level turns (2° tilt wobble, noise 1.2 % of F) with a 2 %
    disturbance burst in the middle, and the accelerometer; returns ``(mag, acc)``."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0.05, 0.02, n))
    rot = Rotation.from_euler("z", yaw[:, None]) * Rotation.from_euler(
        "xy", rng.normal(scale=math.radians(2.0), size=(n, 2))
    )
    h = rot.inv().apply(field * np.array([math.cos(inc), 0, math.sin(inc)]))
    y = h + rng.normal(scale=0.012 * field, size=h.shape)
    y[n // 2 : n // 2 + n // 50] += rng.normal(size=3) * 0.2 * field
    acc = rot.inv().apply([0, 0, -9.81]) + rng.normal(scale=0.03, size=(n, 3))
    return y, acc


@pytest.mark.parametrize("seed", [1, 4, 5])
def test_a_tilt_aided_fit_that_only_ties_on_cv_does_not_win_by_its_in_sample_fit(seed):
    # the failure of benchmark scenario 0:173: on calibrated near-planar data with a burst,
    # the tilt-aided fit ties with "no change" on the held-out blocks but fits its own
    # samples much better (lower BIC). The BIC tie-break over every candidate chose it
    # (11-66 deg on these seeds); its in-sample fit is not comparable (static rows, the
    # accelerometer), so the tied nested model, the raw data, is kept.
    y, acc = _calibrated_planar_turns_with_a_burst(seed)
    cal = magfit.fit(y, "auto", acc=acc, inclination=-0.855, field_strength=250.0)
    info = cal.diagnostics["auto"]
    cands = {c["name"]: c for c in info["candidates"]}
    assert set(info["tied"]) == {"identity", "tilt-aided"}
    assert cands["tilt-aided"]["bic"] < cands["identity"]["bic"]
    ta = cands["tilt-aided"]
    assert ta["paired_diff"] <= ta["paired_se"]  # not significantly worse
    assert info["choice"]["model"] == "identity"
    assert "one-standard-error" in info["tie_rule"]
    assert cands["tilt-aided"]["nested"] is False and cands["identity"]["nested"] is True
    err = _max_tilted_heading_error(cal, field=250.0, inc=-0.855, T=np.eye(3), offset=np.zeros(3))
    assert err < 0.5


@pytest.mark.parametrize("kind", ["hyperboloid", "line", "still"])
def test_data_that_determine_no_model_fail_with_the_reason(kind):
    rng = np.random.default_rng(15)
    if kind == "hyperboloid":
        y = hyperboloid_data(900) + rng.normal(scale=0.05, size=(900, 3))
        words = "not an ellipsoid"
    elif kind == "line":
        t = rng.uniform(-1, 1, 500)
        y = np.outer(t, [1.0, 2.0, 3.0]) * 100 + rng.normal(scale=0.5, size=(500, 3))
        words = "line"
    else:
        y = np.tile([100.0, 200.0, 300.0], (500, 1)) + rng.normal(scale=1.0, size=(500, 3))
        words = "not rotated"
    cal = magfit.fit(y, "auto")
    assert not cal.success
    assert words in cal.message
    assert cal.diagnostics["auto"]["choice"]["model"] == "none"
    if kind == "hyperboloid":  # no constrained stand-in where all the data are no ellipsoid
        scores = {c["name"]: c for c in cal.diagnostics["auto"]["candidates"]}
        assert scores["robust-quadric"]["cv_score"] is None
    # the reason is said once, not again among auto's notes
    reasons = [part.strip() for part in cal.message.replace("auto:", ";").split(";")]
    assert len(reasons) == len(set(reasons)), cal.message


def test_robust_step_keeps_the_samples_of_clean_partial_coverage():
    # partial coverage: extrapolation errors of the held-out blocks are not outliers
    rng = np.random.default_rng(16)
    u = unit_vectors_cap(1200, rng, 80.0)
    y = F_MG * u @ T_GEN.T + O_GEN + rng.normal(scale=2.0, size=(1200, 3))
    cal = magfit.fit(y, "auto", field_strength=F_MG)
    assert cal.diagnostics["auto"]["choice"]["robust"] is False
    assert "n_inliers" not in cal.diagnostics["auto"]


REAL_FIXED = ("sphere", "nxp7", "quadric", "li-griffiths", "robust-quadric", "ml", "aligned")


@pytest.mark.parametrize("name", ["tyrex-d1", "broad-32", "broad-34"])
def test_real_walks_auto_within_0p3_deg_of_the_best_fixed_method(data_dir, name):
    from magfit.io import datasets
    from magfit.studies.compare import compare

    pairing = datasets.PAIRINGS[name]
    calib, tests = pairing.paths(data_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = compare(calib, tests, methods=["auto", *REAL_FIXED], **pairing.options())
    for i in range(len(tests)):
        best = min(
            res[m].tests[i].azimuth_rmse_deg
            for m in REAL_FIXED
            if res[m].tests[i].azimuth_rmse_deg is not None
        )
        assert res["auto"].tests[i].azimuth_rmse_deg <= best + 0.3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_tilt_aided_fit_is_not_pulled_by_a_disturbance_burst(seed):
    # near-planar turns with a 5 % burst of 0.3 F: the least-squares tilt-aided fit was
    # pulled by it (15.9, 66.6 and, as robust-quadric won instead, 3.9 deg on these seeds);
    # the robust loss and the refit without its outliers keep it near the clean fit
    y, acc = near_planar_data(tau_deg=3.0, n=900, seed=seed)
    clean = magfit.fit(y, "auto", acc=acc, inclination=INC, field_strength=F_MG)
    rng = np.random.default_rng(100 + seed)
    y = y.copy()
    y[400:445] += rng.normal(size=3) * 0.3 * F_MG / math.sqrt(3)
    cal = magfit.fit(y, "auto", acc=acc, inclination=INC, field_strength=F_MG)
    assert cal.diagnostics["auto"]["choice"]["model"] == "tilt-aided"
    assert _max_tilted_heading_error(cal) < max(1.5, 2.0 * _max_tilted_heading_error(clean))


def test_the_tilt_aided_fit_restarts_from_the_reflection_of_a_mirror_image():
    # near-planar data hardly see a mirror image across a vertical plane, and a start on
    # the mirror side converges to it (det W < 0); the fit then starts again from its
    # reflection and ends where a start on the right side ends
    y, acc = near_planar_data(tau_deg=3.0, n=900, seed=0)
    inc = INC
    plane = plane_ellipse_fit(y, F_MG)
    flip = np.diag([1.0, -1.0, 1.0])
    mirror = plane.replace(soft_iron_matrix=plane.soft_iron_matrix @ flip, success=False)
    plain = tilt_aided_fit(y, acc, F_MG, inc, initial=plane)
    again = tilt_aided_fit(y, acc, F_MG, inc, initial=mirror)
    assert plain.success and not plain.diagnostics["restarted_from_reflection"]
    assert again.success and again.diagnostics["restarted_from_reflection"]
    np.testing.assert_allclose(again.soft_iron_matrix, plain.soft_iron_matrix, rtol=1e-5)
    np.testing.assert_allclose(again.hard_iron_offset, plain.hard_iron_offset, atol=1e-3)


def test_a_robust_fit_is_scored_where_a_training_fold_tips_its_quadric_over():
    # the benchmark generator's seed 3, scenario 26: a cap with 4.8 % of the samples
    # disturbed. Its robust quadric is an ellipsoid, but one training fold's is a
    # hyperboloid, so the candidate was not scored and the unweighted quadric was chosen.
    # The reweighted Li-Griffiths form now stands in on that fold.
    gen, test = np.random.SeedSequence([3, 26]).spawn(2)
    rec, sensor, params = random_scenario(np.random.default_rng(gen), 26)
    assert params["coverage"] == "cap" and params["disturbed_percent"] > 4
    field = {
        "field_strength": sensor.field_strength,
        "inclination": math.radians(sensor.inclination_deg),
    }
    edges = np.linspace(0, len(rec), 6).astype(int)
    fold = np.r_[0 : edges[4], edges[5] : len(rec)]
    assert not magfit.fit(rec.mag[fold], "robust-quadric", **field).success  # the premise
    cal = magfit.fit(rec, "auto", **field)
    scores = {c["name"]: c for c in cal.diagnostics["auto"]["candidates"]}
    assert scores["robust-quadric"]["cv_score"] is not None
    assert cal.diagnostics["auto"]["choice"]["model"] == "robust-quadric"
    quadric = magfit.fit(rec, "quadric", **field)

    def err(c):
        return heading_rmse(c, sensor, np.random.default_rng(test))

    assert err(cal) < 0.5 * err(quadric)
