"""Coverage and quality diagnostics (magfit.analysis.diagnostics) and the `magfit fit` verdict."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

import magfit
from helpers import (
    F_MG,
    O_GEN,
    T_GEN,
    ellipsoid_data,
    inertial_data,
    near_planar_data,
    unit_vectors,
)
from magfit.analysis.diagnostics import (
    assess,
    condition_number,
    coverage_fraction,
    hemisphere_shares,
    motioncal_metrics,
    planarity_index,
)
from magfit.cli.main import main
from magfit.core.errors import InputError


def test_planarity_closed_forms():
    circle = np.c_[np.cos(np.linspace(0, 6, 50)), np.sin(np.linspace(0, 6, 50)), np.zeros(50)]
    assert planarity_index(circle) == 0.0
    # axis-aligned box corners: covariance diag(1, 4, 9)·const → sqrt(1/9)
    corners = np.array([[x, 2 * y, 3 * z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    assert planarity_index(corners) == pytest.approx(1 / 3, rel=1e-12)


def test_coverage_and_hemispheres_hand_computed():
    up = np.tile([0.0, 0.0, 1.0], (10, 1))
    assert coverage_fraction(up) == pytest.approx(1 / 288)
    shares = hemisphere_shares(np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, 1.0]]))
    assert shares == {"+x": 0.25, "-x": 0.0, "+y": 0.0, "-y": 0.25, "+z": 0.5, "-z": 0.0}
    u = unit_vectors(20000, np.random.default_rng(0))
    assert coverage_fraction(u) == 1.0
    with pytest.raises(InputError, match="grid"):
        coverage_fraction(u, n_lat=0)


def test_condition_number_matches_numpy():
    y = ellipsoid_data(500, noise=1.0)
    u = (y - y.mean(0)) / np.sqrt(np.mean(np.sum((y - y.mean(0)) ** 2, axis=1)))
    x, yy, z = u.T
    a = np.column_stack([x * x, yy * yy, z * z, x * yy, x * z, yy * z, x, yy, z])
    assert condition_number(y) == pytest.approx(np.linalg.cond(a), rel=1e-9)
    assert condition_number(near_planar_data()[0]) > 20 * condition_number(ellipsoid_data(2300))


def test_motioncal_metrics_of_a_perfect_sphere():
    u = unit_vectors(5000, np.random.default_rng(1))
    cal = magfit.Calibration(np.zeros(3), np.eye(3) * 2.0, field_strength=2.0)
    m = motioncal_metrics(cal, u)
    assert m["gaps_percent"] == 0.0
    assert m["variance_percent"] == pytest.approx(0.0, abs=1e-9)
    assert m["fit_error_percent"] == pytest.approx(0.0, abs=1e-9)
    assert m["wobble_percent"] < 2.0
    half = u[u[:, 2] > 0]
    assert 30 < motioncal_metrics(cal, half)["gaps_percent"] < 60  # boundary regions count


def test_full_sphere_is_good():
    d = inertial_data(2300, noise=2.0)
    rec = magfit.Recording(mag=d["mag"], acc=d["acc"])
    q = assess(magfit.fit(rec, "auto", field_strength=F_MG), rec)
    assert q.verdict == "good", q.reasons
    assert q.metrics["frame_determined"] and q.metrics["frame"]["source"] == "accelerometer"
    assert q.metrics["planarity_index"] > 0.3 and q.metrics["coverage_fraction"] > 0.9
    assert q.success and not q.failures
    assert 0 < q.predicted_heading_error_deg < q.target_deg
    doc = q.to_dict()
    assert doc["verdict"] == "good" and doc["success"] is True
    assert doc["predicted_heading_error_deg"] == q.predicted_heading_error_deg
    json.dumps(doc)


def test_near_planar_is_insufficient_with_advice():
    y = near_planar_data()[0]
    with pytest.warns(magfit.MagfitWarning):
        cal = magfit.fit(y, "quadric", field_strength=F_MG)
    q = assess(cal, y)
    assert q.verdict == "insufficient"
    assert q.metrics["planarity_index"] < 0.1
    assert any("x and y axes" in a for a in q.advice)
    assert q.predicted_heading_error_deg > 1.0


def test_near_planar_tilt_aided_fit_is_judged_by_its_prediction():
    # the tilt-aided fit takes the out-of-plane terms from the accelerometer, so near-planar
    # data do not make it "insufficient": its predicted error decides (here 0.6-0.7°, and
    # the heading difference to the truth is 0.7°). The same fit judged without its
    # accelerometer rows, and a magnitude-only fit of the same data, stay insufficient.
    from magfit.analysis.diagnostics import heading_difference_deg
    from magfit.core.calibration import Calibration

    inc = math.radians(53.7)
    mag, acc = near_planar_data(tau_deg=4.0, n=600, seed=1)
    rec = magfit.Recording(mag=mag, acc=acc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = magfit.fit(rec, "auto", field_strength=F_MG, inclination=inc)
        quad = magfit.fit(mag, "quadric", field_strength=F_MG)
    assert cal.diagnostics["auto"]["choice"]["model"] == "tilt-aided"
    q = assess(cal, rec, inclination=inc)
    assert q.metrics["planarity_index"] < 0.1
    assert q.verdict == "good", q.reasons
    truth = Calibration(O_GEN, np.linalg.inv(T_GEN), field_strength=F_MG)
    measured = heading_difference_deg(cal, truth, inc)
    assert 0.5 < q.predicted_heading_error_deg / measured < 2.0
    assert assess(cal, mag, inclination=inc).verdict == "insufficient"
    assert assess(quad, rec, inclination=inc).verdict == "insufficient"


def test_xio_partial_coverage(data_dir):
    rec = magfit.read_csv(data_dir / "xio/sensor_data.csv.gz")
    for method in ("quadric", "sphere"):
        q = assess(magfit.fit(rec, method), rec)
        assert q.verdict != "good"
        assert q.metrics["hemispheres"]["+z"] < 0.01
        assert any("+z hemisphere" in a for a in q.advice)


def test_assess_errors():
    with pytest.raises(InputError, match="`calibration`"):
        assess("cal.json", np.zeros((10, 3)))
    cal = magfit.Calibration(np.zeros(3), np.eye(3))
    with pytest.raises(InputError, match="`data`"):
        assess(cal, np.zeros((10, 2)))


def test_cli_fit_prints_verdict_and_stores_quality(tmp_path, capsys):
    y = ellipsoid_data(600, noise=2.0)
    path = tmp_path / "d.csv"
    magfit.write_csv(magfit.Recording(mag=y), path)
    assert main(["fit", str(path)]) == 0
    out = capsys.readouterr().out
    # magnetometer only: the frame is not determined, so never "good" (docs/verdict.md)
    assert "quality         poor" in out and "do not determine" in out
    assert main(["fit", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["diagnostics"]["quality"]["verdict"] == "poor"
    assert doc["diagnostics"]["quality"]["frame_determined"] is False
    assert doc["diagnostics"]["quality"]["coverage_fraction"] > 0.5


def test_magnetometer_only_prediction_carries_the_frame_prior():
    from magfit.analysis.diagnostics import FRAME_PRIOR_STD_DEG, rotation_heading_error_deg

    y = ellipsoid_data(2300, noise=2.0)
    q = assess(magfit.fit(y, "quadric", field_strength=F_MG), y)
    terms = q.metrics["predicted_heading_error_terms_deg"]
    inc = math.radians(q.metrics["inclination_deg"])
    prior = rotation_heading_error_deg(np.zeros(3), inc, np.full(3, FRAME_PRIOR_STD_DEG))
    assert terms["frame"] == pytest.approx(prior)
    assert q.verdict == "poor" and not q.metrics["frame_determined"]
    rest = math.sqrt(terms["parameters"] ** 2 + terms["noise_floor"] ** 2 + terms["model"] ** 2)
    assert q.predicted_heading_error_deg == pytest.approx(math.hypot(rest, prior))


def test_rotation_heading_error_matches_a_direct_computation():
    # independent oracle: headings of the rotated field by atan2 of east/north components
    from scipy.spatial.transform import Rotation

    from magfit.analysis.diagnostics import rotation_heading_error_deg
    from magfit.analysis.uncertainty import attitude_set

    inc = math.radians(60.0)
    vec = np.array([1.0, -2.0, 0.5])
    rots = attitude_set("random")
    world = rots.apply(
        Rotation.from_rotvec(np.radians(vec))
        .inv()
        .apply(rots.inv().apply([math.cos(inc), 0.0, math.sin(inc)]))
    )
    err = np.arctan2(world[:, 1], world[:, 0])  # NED: heading of the horizontal part
    err = np.angle(np.exp(1j * (err - np.angle(np.mean(np.exp(1j * err))))))
    direct = math.degrees(float(np.sqrt(np.mean(err * err))))
    assert rotation_heading_error_deg(vec, inc) == pytest.approx(direct, rel=1e-9)
    # the first-order uncertainty term: a small std behaves as random small rotations
    std = np.array([0.3, 0.2, 0.4])
    lin = rotation_heading_error_deg(np.zeros(3), inc, std)
    rng = np.random.default_rng(0)
    mc = [rotation_heading_error_deg(rng.normal(scale=std), inc) for _ in range(400)]
    assert lin == pytest.approx(float(np.sqrt(np.mean(np.square(mc)))), rel=0.1)


def test_a_measured_frame_is_combined_with_the_prior_per_axis():
    # Gaussian posterior of a measured rotation θ̂ ± σ under the prior N(0, τ²), by hand:
    # σ = 0 keeps θ̂ exactly, σ = τ halves it with std τ/√2, σ ≫ τ gives the prior alone
    from magfit.analysis.diagnostics import (
        FRAME_PRIOR_STD_DEG,
        _measured_frame,
        rotation_heading_error_deg,
    )
    from magfit.attitude.align import Alignment

    tau, inc = FRAME_PRIOR_STD_DEG, math.radians(55.0)
    theta = np.array([2.0, -1.0, 3.0])

    def frame(std):
        al = Alignment(
            rotation=np.eye(3),
            rotation_vector_deg=theta,
            rotation_std_deg=np.asarray(std, dtype=float),
        )
        return _measured_frame(al, inc, "gyro")

    exact = frame([0.0, 0.0, 0.0])
    assert exact["frame"] == pytest.approx(rotation_heading_error_deg(theta, inc))
    half = frame([tau, tau, tau])
    assert half["frame"] == pytest.approx(
        rotation_heading_error_deg(theta / 2, inc, np.full(3, tau / math.sqrt(2)))
    )
    assert half["posterior_rotation_deg"] == pytest.approx(np.linalg.norm(theta) / 2)
    vague = frame([np.inf, 1e6, np.inf])
    prior = rotation_heading_error_deg(np.zeros(3), inc, np.full(3, tau))
    assert vague["frame"] == pytest.approx(prior, rel=1e-3)
    # one axis well measured, the others not: only that axis keeps its value
    mixed = frame([0.0, np.inf, np.inf])
    assert mixed["frame"] == pytest.approx(
        rotation_heading_error_deg([2.0, 0.0, 0.0], inc, [0.0, tau, tau]), rel=1e-3
    )


def test_rotation_advice_names_an_axis_only_when_one_is_missing():
    from magfit.analysis.diagnostics import _rotation_advice

    rng = np.random.default_rng(0)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    tip, _ = _rotation_advice(u)
    assert tip.startswith("fill the gaps")
    flat = u * [1.0, 1.0, 0.05]
    tip, normal = _rotation_advice(flat / np.linalg.norm(flat, axis=1, keepdims=True))
    assert "sensor z axis" in tip and "x and y axes" in tip and abs(normal[2]) > 0.9


# ---------------------------------------------------------------------- verdict, prediction
def _hand(seed: int = 1):
    from magfit.studies.simulate import simulate_scenario

    return simulate_scenario("paper-cb", seed=seed)


def test_predicted_error_tracks_the_measured_error_of_good_and_too_simple_models():
    import math

    from magfit.analysis.diagnostics import heading_difference_deg

    sc = _hand()
    calib = sc.recordings["calib"]
    inc = math.radians(53.7)
    truth = sc.truth.calibration()
    for method in ("quadric", "sphere", "auto"):
        cal = magfit.fit(calib, method)
        q = assess(cal, calib, inclination=inc)
        # measured in the body frame: noise-free raw samples of the truth at random
        # attitudes, headings of the calibrated field (its own frame) against the truth's
        measured = _body_frame_heading_rmse(cal, truth, inc)
        # the measured error adds the test noise floor, the prediction includes it
        floor = q.metrics["predicted_heading_error_terms_deg"]["noise_floor"]
        measured = math.hypot(measured, floor)
        assert 0.5 < q.predicted_heading_error_deg / measured < 2.0, (method, measured, q)
    assert assess(magfit.fit(calib, "sphere"), calib, inclination=inc).verdict == "poor"
    # the frame-free part still tracks the SPD-frame difference
    cal = magfit.fit(calib, "sphere")
    terms = assess(cal, calib, inclination=inc).metrics["predicted_heading_error_terms_deg"]
    spd = math.hypot(heading_difference_deg(cal, truth, inc), terms["noise_floor"])
    part = math.sqrt(terms["parameters"] ** 2 + terms["noise_floor"] ** 2 + terms["model"] ** 2)
    assert 0.5 < part / spd < 2.0


def _body_frame_heading_rmse(cal, truth, inc):
    from scipy.spatial.transform import Rotation

    rots = Rotation.random(400, random_state=np.random.default_rng(5))
    h = rots.inv().apply([math.cos(inc), 0.0, math.sin(inc)])
    y = truth.hard_iron_offset + np.linalg.solve(truth.soft_iron_matrix, h.T).T
    m = rots.apply(cal.apply(y))  # back to NED with the true attitude
    err = np.arctan2(m[:, 1], m[:, 0])
    err = np.angle(np.exp(1j * (err - np.angle(np.mean(np.exp(1j * err))))))
    return math.degrees(float(np.sqrt(np.mean(err * err))))


def test_readme_demo_verdict_and_motioncal_figures_are_advice_only():
    calib = _hand().recordings["calib"]
    # quadric leaves the soft iron's 3.2° rotation in the SPD frame: the gyro measures it
    q = assess(magfit.fit(calib, "quadric"), calib)
    assert q.verdict == "poor", q.reasons
    assert q.metrics["frame"]["source"] == "gyro" and 2.5 < q.metrics["frame"]["rotation_deg"]
    assert any("`aligned`" in a for a in q.advice)
    q = assess(magfit.fit(calib, "auto"), calib)
    assert q.verdict == "good", q.reasons
    assert not any("wobble" in r for r in q.reasons)


def test_target_sets_the_verdict():
    calib = _hand().recordings["calib"]
    cal = magfit.fit(calib, "auto")
    pred = assess(cal, calib).predicted_heading_error_deg
    assert assess(cal, calib, target_deg=pred * 1.01).verdict == "good"
    q = assess(cal, calib, target_deg=pred * 0.99)
    assert q.verdict == "poor" and any("target" in r for r in q.reasons)
    for bad in (0, -1.0, "2", True):
        with pytest.raises(InputError, match="target_deg"):
            assess(cal, calib, target_deg=bad)


def test_never_rotated_and_noise_only_are_hard_failures():
    rng = np.random.default_rng(3)
    still = np.array([210.0, -120.0, 380.0]) + rng.normal(scale=2.0, size=(1500, 3))
    noise = rng.normal(scale=2.0, size=(1500, 3))
    for y in (still, noise):
        cal = magfit.fit(y, "quadric")
        q = assess(cal, y)
        assert not q.success and q.verdict == "insufficient"
        assert any("not rotated" in f for f in q.failures), q.failures
    rotated = ellipsoid_data(1500, noise=2.0)
    assert not any("rotated" in f for f in assess(magfit.fit(rotated, "quadric"), rotated).failures)


def test_hardly_rotated_is_a_hard_failure():
    from magfit.analysis.diagnostics import not_rotated

    rng = np.random.default_rng(4)
    a = np.radians(3.0) * np.sin(np.linspace(0, 6 * np.pi, 800))  # a slow ±3° wobble
    d = np.c_[np.sin(a), np.zeros(800), np.cos(a)]
    y = F_MG * d + rng.normal(scale=0.5, size=(800, 3))
    assert "hardly rotated" in not_rotated(y, radius=F_MG)
    assert not_rotated(ellipsoid_data(800, noise=2.0), radius=F_MG) == ""


def test_clipping_dead_and_stuck_axes():
    from magfit.analysis.diagnostics import clipped_axes, dead_axes

    sc = _hand()
    y = sc.recordings["calib"].mag.copy()
    assert clipped_axes(y) == [] and dead_axes(y) == []
    clipped = y.copy()
    top = np.quantile(y[:, 1], 0.9)
    clipped[:, 1] = np.minimum(clipped[:, 1], top)
    reasons = clipped_axes(clipped)
    assert len(reasons) == 1 and "y axis is saturated" in reasons[0] and "maximum" in reasons[0]
    dead = y.copy()
    dead[:, 2] = 0.0
    assert any("z axis is dead" in r for r in dead_axes(dead))
    stuck = y.copy()
    stuck[500:900, 0] = stuck[500, 0]
    assert any("x axis is stuck" in r and "500" in r for r in dead_axes(stuck))
    q = assess(magfit.fit(clipped, "quadric"), clipped)
    assert not q.success and q.verdict == "insufficient"


def test_disturbance_bursts_are_listed_isolated_outliers_are_not():
    from magfit.analysis.diagnostics import disturbance_events

    rec = _hand().recordings["calib"]
    cal = magfit.fit(rec, "quadric")
    assert disturbance_events(cal, rec.mag, rec.t) == []
    rng = np.random.default_rng(5)
    spiky = rec.mag.copy()
    idx = rng.choice(len(spiky), 60, replace=False)
    spiky[idx] += 0.2 * F_MG * rng.choice([-1.0, 1.0], size=(60, 1))
    assert disturbance_events(magfit.fit(spiky, "quadric"), spiky, rec.t) == []
    burst = rec.mag.copy()
    burst[1000:1100] += [60.0, -40.0, 30.0]  # a magnet nearby for one second
    events = disturbance_events(magfit.fit(burst, "quadric"), burst, rec.t)
    assert len(events) >= 1
    assert all(9.9 <= a and b <= 11.1 for a, b in events), events
    rb = magfit.Recording(mag=burst, t=rec.t, acc=rec.acc)
    q = assess(magfit.fit(rb, "quadric"), rb)
    assert not q.success and any("disturbance event" in f and " s" in f for f in q.failures)


def test_runs_test_z_hand_computed():
    from magfit.analysis.diagnostics import runs_test_z

    # median 0.5: signs ++--+-++-- are 6 runs of 5 and 5, exactly the mean 2·25/10 + 1
    assert runs_test_z(np.array([2, 3, -1, -2, 4, -3, 5, 6, -4, -5.0])) == pytest.approx(0.0)
    # two runs: z = (2 − 6)/sqrt(2·25·(50 − 10)/(100·9))
    z = runs_test_z(np.array([1, 2, 3, 4, 5, -1, -2, -3, -4, -5.0]))
    assert z == pytest.approx(-4.0 / math.sqrt(2000.0 / 900.0))
    assert runs_test_z(np.ones(5)) == 0.0


def _burst_recording():
    rec = _hand().recordings["calib"]
    burst = rec.mag.copy()
    burst[1000:1100] += [60.0, -40.0, 30.0]  # a magnet nearby for one second (10-11 s)
    return magfit.Recording(mag=burst, t=rec.t, acc=rec.acc, gyr=rec.gyr)


@pytest.mark.parametrize("method", ["robust-quadric", "auto"])
def test_a_burst_the_robust_fit_left_out_is_a_warning_with_its_time_range(method):
    rb = _burst_recording()
    cal = magfit.fit(rb, method)
    q = assess(cal, rb)
    assert q.success and q.verdict != "insufficient"
    test = q.metrics["disturbance_test"]
    assert test["excluded"] and test["runs_z"] >= test["z_limit"]
    assert 100 <= test["n_event_samples"] <= 130
    warning = next(r for r in q.reasons if r.startswith("warning: 1 disturbance event"))
    assert "10–10.99 s" in warning and "left out of the fit" in warning
    # the prediction is judged on the samples outside the event: its parameter and model
    # terms are those of the same calibration judged on the recording without the burst
    clean = _hand().recordings["calib"]
    terms = q.metrics["predicted_heading_error_terms_deg"]
    terms0 = assess(cal, clean).metrics["predicted_heading_error_terms_deg"]
    for name in ("parameters", "model", "noise_floor"):
        assert terms[name] == pytest.approx(terms0[name], rel=0.2, abs=0.05), name


def test_a_burst_left_in_the_fit_stays_a_hard_failure():
    from magfit.analysis.diagnostics import event_exclusion

    rb = _burst_recording()
    cal = magfit.fit(rb, "quadric")  # least squares: the burst pulls the ellipsoid
    q = assess(cal, rb)
    assert not q.success and q.verdict == "insufficient"
    assert "disturbance is in the fit" in q.failures[0] and "10–10.99 s" in q.failures[0]
    assert q.metrics["disturbance_test"]["runs_z"] < q.metrics["disturbance_test"]["z_limit"]
    # events over more than half the samples leave nothing a robust fit can rely on
    mask = np.zeros(len(rb.mag), bool)
    mask[: int(0.6 * len(mask))] = True
    out = event_exclusion(magfit.fit(rb, "robust-quadric"), rb.mag, mask)
    assert not out["excluded"] and "40 %" in out["reason"]


def test_real_recordings_burst_left_out_or_magnet_in_the_fit(data_dir):
    from magfit.io.tables import read_any

    rec = read_any(data_dir / "tyrex/calib_mag_Nexus5_d1.csv.gz")
    mag = rec.mag.copy()
    i = len(mag) // 2
    mag[i : i + 40] += [12.0, -8.0, 6.0]  # a 0.8 s, 15.6 µT burst injected into the hand tumble
    rb = magfit.Recording(mag=mag, t=rec.t, acc=rec.acc, gyr=rec.gyr)
    bad = assess(magfit.fit(rb, "quadric"), rb)
    assert not bad.success and "disturbance is in the fit" in bad.failures[0]
    cal = magfit.fit(rb, "auto")
    q = assess(cal, rb)
    assert q.success, q.failures
    ((a, b),) = q.metrics["disturbance_events"]
    assert rec.t[i] - 0.1 <= a and b <= rec.t[i + 39] + 0.1
    assert q.metrics["disturbance_test"]["excluded"]
    # a magnet attached 1 cm from the sensor moves the ellipsoid: the fit holds it
    broad = read_any(data_dir / "broad/32_disturbed_attached_magnet_1cm.csv.gz")
    q32 = assess(magfit.fit(broad, "quadric"), broad)
    assert not q32.success
    assert "disturbance is in the fit" in q32.failures[0]


def test_field_far_from_the_model_is_a_hard_failure():
    from magfit.analysis.diagnostics import field_mismatch

    y = ellipsoid_data(1000, noise=2.0)
    cal = magfit.fit(y, "quadric", field_strength=F_MG)
    radius = F_MG / np.linalg.det(cal.as_frame("spd").soft_iron_matrix) ** (1 / 3)
    assert field_mismatch(cal, radius * 1.3) == field_mismatch(cal, radius / 1.3) == ""
    assert "wrong unit" in field_mismatch(cal, radius / 10.0)
    q = assess(cal, y, expected_field=radius * 10.0)
    assert not q.success and any("World Magnetic Model" in f for f in q.failures)


def test_cli_fit_prints_the_prediction_and_exits_1_on_a_still_sensor(tmp_path, capsys):
    rng = np.random.default_rng(6)
    still = np.array([210.0, -120.0, 380.0]) + rng.normal(scale=2.0, size=(1500, 3))
    path = tmp_path / "still.csv"
    magfit.write_csv(magfit.Recording(mag=still, t=np.arange(1500) / 100.0), path)
    assert main(["fit", str(path), "-o", str(tmp_path / "c.json")]) == 1
    out = capsys.readouterr().out
    assert "success         NO - the sensor was not rotated" in out
    assert not (tmp_path / "c.json").exists()
    good = tmp_path / "good.csv"
    magfit.write_csv(magfit.Recording(mag=ellipsoid_data(800, noise=2.0)), good)
    assert main(["fit", str(good), "--target-deg", "5"]) == 0
    out = capsys.readouterr().out
    assert "predicted error" in out and "target 5 deg" in out
    with pytest.raises(SystemExit) as exc:
        main(["fit", str(good), "--target-deg", "0"])
    assert exc.value.code == 2


def test_judge_records_quality_and_fails_a_sensor_that_was_not_rotated():
    from magfit.analysis.diagnostics import judge

    rng = np.random.default_rng(5)
    still = np.array([200.0, -40.0, 310.0]) + rng.normal(scale=1.0, size=(400, 3))
    cal = magfit.fit(still, "sphere")  # noise about one attitude: a sphere "fits"
    assert cal.success
    judged, quality = judge(cal, still)
    assert quality.failures and not judged.success
    assert judged.message == "; ".join(quality.failures)
    assert judged.diagnostics["quality"]["verdict"] == quality.verdict
    assert cal.success  # the input result is not modified

    good = ellipsoid_data(2000, noise=1.0, seed=4)
    fitted = magfit.fit(good, "quadric")
    judged, quality = judge(fitted, good)
    assert judged.success and not quality.failures
    assert judged.diagnostics["quality"]["predicted_heading_error_deg"] == pytest.approx(
        quality.predicted_heading_error_deg
    )


def test_tilt_aided_parameter_term_matches_monte_carlo_on_near_planar_data():
    # the tilt-aided fit's parameter term comes from its own residuals (the accelerometer
    # determines the out-of-plane terms); the magnitude-only Fisher information made it
    # 10-60x too large on the benchmark's near-planar scenarios. Oracle: the scatter of
    # repeated fits on fresh noise, as heading differences to the truth.
    from magfit.analysis.diagnostics import heading_difference_deg, predicted_error
    from magfit.analysis.uncertainty import tilt_aided_residuals
    from magfit.attitude.align import down_vectors
    from magfit.core.calibration import Calibration
    from magfit.methods.auto import tilt_aided_fit

    inc = math.radians(53.7)
    truth = Calibration(O_GEN, np.linalg.inv(T_GEN), field_strength=F_MG)
    sq, preds, magnitude_only = [], [], []
    for seed in range(24):
        mag, acc = near_planar_data(tau_deg=4.0, n=600, seed=seed)
        cal = tilt_aided_fit(mag, acc, F_MG, inc)
        assert cal.success
        down = down_vectors(acc)
        r_v, r_h, _ = tilt_aided_residuals(cal, mag, down, math.sin(inc))
        sigma = (1.4826 * np.median(np.abs(r_v)), 1.4826 * np.median(np.abs(r_h)))
        tilt = {"mag": mag, "down": down, "sigma": sigma, "kappa": math.sin(inc)}
        preds.append(predicted_error(cal, mag, 2.0, inc, "random", "tilt", tilt=tilt))
        magnitude_only.append(predicted_error(cal, mag, 2.0, inc, "random"))
        sq.append(heading_difference_deg(cal, truth, inc) ** 2)
    measured = math.sqrt(np.mean(sq))
    predicted = math.sqrt(np.mean(np.square(preds)))
    assert 0.5 < predicted / measured < 2.0, (predicted, measured)  # the ×2 of the target
    assert np.median(magnitude_only) > 3 * predicted


def test_a_gyro_aligned_frame_carries_the_gyro_rotations_jackknife_std():
    # measured again by the same gyro form, a calibration that form aligned shows no
    # rotation by construction; its remaining error is the rotation's sampling error (the
    # block jackknife), not the agreement between two lags, which the spd fit keeps
    from magfit.analysis.diagnostics import frame_error
    from magfit.attitude.align import gyro_alignment
    from magfit.studies.simulate import simulate_scenario

    rec = simulate_scenario("paper-cb", seed=1).recordings["calib"]
    data = magfit.Recording(mag=rec.mag, gyr=rec.gyr, t=rec.t)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        aligned = magfit.fit(data, "aligned", source="gyro")
        spd = magfit.fit(data, "quadric")
    assert aligned.frame == "aligned" and aligned.diagnostics["alignment"]["source"] == "gyro"
    lags = gyro_alignment(aligned, data.mag, data.gyr, data.t)
    full = gyro_alignment(aligned, data.mag, data.gyr, data.t, jackknife_rotation=True)
    assert "rotation_jackknife_std_deg" not in lags.extra  # below 1 %: not computed
    assert "shape_test" not in full.extra  # the jackknife alone, without the shape test
    jack = np.asarray(full.extra["rotation_jackknife_std_deg"])
    want = np.maximum(np.asarray(lags.rotation_std_deg), jack)
    np.testing.assert_allclose(frame_error(aligned, data, 1.0)["rotation_std_deg"], want)
    assert np.any(jack > np.asarray(lags.rotation_std_deg))  # so the two cases differ
    spd_lags = gyro_alignment(spd, data.mag, data.gyr, data.t).rotation_std_deg
    np.testing.assert_allclose(frame_error(spd, data, 1.0)["rotation_std_deg"], spd_lags)


def test_the_frame_is_measured_outside_the_disturbance_events():
    # an already calibrated tumble with a 60-sample burst: the gyro form through the burst
    # measures a rotation that is not there; assess leaves the event's samples out
    from magfit.analysis.diagnostics import frame_error
    from magfit.methods.auto import identity_calibration
    from magfit.studies.simulate import simulate_scenario

    rec = simulate_scenario("paper-cb", seed=1).recordings["calib"]
    clean_cal = magfit.fit(rec, "aligned", source="gyro")
    assert clean_cal.frame == "aligned"
    y = clean_cal.apply(rec.mag)  # calibrated, in the gyro's frame: the identity is right
    cal = identity_calibration(y, clean_cal.field_strength)
    burst = np.zeros(len(y), bool)
    burst[500:560] = True
    z = y.copy()
    z[burst] += np.array([0.2, -0.15, 0.1]) * clean_cal.field_strength
    data = magfit.Recording(mag=z, gyr=rec.gyr, t=rec.t)
    clean = frame_error(cal, magfit.Recording(mag=y, gyr=rec.gyr, t=rec.t), 1.0)
    through = frame_error(cal, data, 1.0)
    outside = frame_error(cal, data, 1.0, exclude=burst)
    assert through["rotation_deg"] > 2 * clean["rotation_deg"] + 0.1
    assert abs(outside["rotation_deg"] - clean["rotation_deg"]) < 0.05
    q = assess(cal, data, inclination=1.0)
    assert q.metrics["disturbance_events"]
    assert abs(q.metrics["frame"]["rotation_deg"] - outside["rotation_deg"]) < 0.05
    with pytest.raises(InputError, match="`exclude`"):
        frame_error(cal, data, 1.0, exclude=burst[:-1])


def test_the_model_term_counts_only_a_difference_beyond_the_references_spread():
    # already calibrated near-planar turns: the identity is right, and the reference
    # ellipsoid's out-of-plane terms are not determined; its heading difference to the
    # identity is within its block-jackknife spread, so it is no model inadequacy
    from scipy.spatial.transform import Rotation

    from magfit.analysis.diagnostics import (
        MODEL_TEST_Z,
        _reference_jackknife_deg,
        heading_difference_deg,
        predict_heading_error,
        reference_ellipsoid,
    )
    from magfit.core.calibration import Calibration
    from magfit.methods.auto import identity_calibration

    rng = np.random.default_rng(4)
    n = 1500
    rot = Rotation.from_euler("z", np.linspace(0, 6 * np.pi, n)[:, None]) * Rotation.from_euler(
        "xy", rng.normal(scale=np.radians(3.0), size=(n, 2))
    )
    inc = np.radians(53.7)
    y = rot.inv().apply(F_MG * np.array([np.cos(inc), 0, np.sin(inc)]))
    y = y + rng.normal(scale=3.0, size=y.shape)
    cal = identity_calibration(y, F_MG)
    ref = reference_ellipsoid(y)
    diff = heading_difference_deg(cal, Calibration(ref[0], ref[1], 1.0), inc)
    spread = _reference_jackknife_deg(cal, y, inc)
    assert diff > 0.5 and diff < MODEL_TEST_Z * spread
    assert predict_heading_error(cal, y, inclination=inc)["model"] == 0.0
    # a sphere on a tumble with soft iron: the difference is far beyond the spread
    y = ellipsoid_data(2000, noise=2.0, seed=1)
    sphere = magfit.fit(y, "sphere", field_strength=F_MG)
    ref = reference_ellipsoid(y)
    diff = heading_difference_deg(sphere, Calibration(ref[0], ref[1], 1.0), inc)
    spread = _reference_jackknife_deg(sphere, y, inc)
    assert diff > 10 * spread
    model = predict_heading_error(sphere, y, inclination=inc)["model"]
    assert 0.9 * diff < model <= diff
