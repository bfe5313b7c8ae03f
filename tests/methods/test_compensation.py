"""The joint fit of a calibration and compass–motor interference (methods.compensation).

A simulated flight (magfit.studies.flight): the calibration dance of
magfit.studies.simulate gives the attitude and the sensor's own distortion; on top,
throttle ramps, four motors, a battery current that follows them, and an interference
field ``k · current(t − Δt)`` (or ``Σ k_j motor_j(t − Δt)``) added to the raw samples.
The truth is known, so the recovered ``k`` and ``Δt`` are checked against it; the heading
check compares with a calibration of the same dance flown without interference.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import magfit
from magfit.core.errors import DegenerateDataError, InputError
from magfit.methods.compensation import correlated_residual, parse_compensate
from magfit.studies.flight import simulate_flight
from magfit.studies.simulate import SensorModel, hand_trajectory, record, yaw_steps_trajectory

K_TRUE = np.array([0.9, -0.6, 1.3])  # mG per ampere: 30 A gives about 8 % of the field
DELAY = 0.035  # s


SENSOR = SensorModel().with_distortion("Cb")


def _flight(seed=0, n=6000, trajectory=None, **vectors):
    """(flight with interference, the same samples without it, sensor)."""
    rng = np.random.default_rng(seed)
    tr = trajectory if trajectory is not None else hand_trajectory(rng, n)
    clean = record(tr, SENSOR, rng)
    vectors = vectors or {"current_vector": K_TRUE}
    flight = simulate_flight(clean, rng, delay_s=DELAY, **vectors)
    return flight, replace(clean, extra=dict(flight.extra)), SENSOR


@pytest.fixture(scope="module")
def fitted():
    flight, clean, sensor = _flight()
    return magfit.fit(flight, "quadric", compensate="current"), flight, clean, sensor


def test_recovers_k_within_5_percent_and_delay_within_10_ms(fitted):
    cal, *_ = fitted
    (term,) = cal.interference
    assert term.source == "current" and term.column == "current" and term.unit == "mG/A"
    assert np.linalg.norm(term.vector - K_TRUE) <= 0.05 * np.linalg.norm(K_TRUE)
    assert abs(term.delay_s - DELAY) <= 0.010
    report = cal.diagnostics["compensation"]
    lo, hi = report["delay_interval_s"]
    assert lo <= term.delay_s <= hi
    assert report["terms"][0]["significant"]
    # ArduPilot's figure: the calibrated interference at the largest current, in % of the
    # field; here from the simulator's true inverse W = T⁻¹/F (the oracle)
    w_true = SensorModel().with_distortion("Cb").calibration().soft_iron_matrix
    full = np.max(fitted[1].extra["current"])  # the largest current in the data
    expected = 100 * np.linalg.norm(w_true @ K_TRUE) * full
    assert report["terms"][0]["percent_of_field_at_full"] == pytest.approx(expected, rel=0.05)
    assert report["correlated_residual_reduction"] >= 0.9


def _heading_rmse(cal, rec):
    return magfit.evaluate(cal, rec).heading_rmse_deg


def test_heading_under_throttle_close_to_a_flight_without_interference(fitted):
    cal, _, _, sensor = fitted
    # the interference-free reference: the same dance without the motor field
    reference = magfit.fit(fitted[2], "quadric")
    rng = np.random.default_rng(11)
    test_clean = record(yaw_steps_trajectory(rng), sensor, rng)
    loaded = simulate_flight(test_clean, rng, current_vector=K_TRUE, delay_s=DELAY)
    compensated = _heading_rmse(cal, loaded)
    without = _heading_rmse(reference, test_clean)
    uncompensated = _heading_rmse(magfit.fit(fitted[1], "quadric"), loaded)
    assert compensated <= 1.2 * without
    assert uncompensated > 1.5 * compensated  # the test does see the interference


def test_calibration_applies_the_terms_and_round_trips(fitted):
    cal, flight, _, _ = fitted
    again = magfit.Calibration.from_json_text(cal.to_json())
    assert again == cal
    norms = np.linalg.norm(cal.apply(flight), axis=1)
    bare = np.linalg.norm(cal.without_interference().apply(flight.mag), axis=1)
    assert np.std(norms) < 0.5 * np.std(bare)
    with pytest.raises(InputError, match="corrects interference from the column"):
        cal.apply(flight.mag)
    with pytest.raises(InputError, match="lack the column"):
        cal.apply(replace(flight, extra={}))
    with pytest.raises(InputError, match="lack the column"):
        magfit.evaluate(cal, replace(flight, extra={}))


def test_per_motor_terms():
    vectors = np.array([[6.0, 0, 2.0], [-4.0, 3.0, 0], [0, -5.0, 4.0], [2.0, 2.0, -6.0]])
    flight, _, _ = _flight(seed=4, motor_vectors=vectors)
    cal = magfit.fit(flight, "quadric", compensate="throttle:motors")
    assert [k.column for k in cal.interference] == ["motor1", "motor2", "motor3", "motor4"]
    got = np.array([k.vector for k in cal.interference])
    se = np.array([t["vector_se"] for t in cal.diagnostics["compensation"]["terms"]])
    # the motors move together (a 0.15 differential on a 0.1-0.95 throttle), so each k is
    # less determined than a current term: every component within 3.5 reported standard
    # errors (12 components: a two-sided 99 % bound with Bonferroni's correction is 3.34)
    assert np.all(np.abs(got - vectors) <= 3.5 * se)
    assert np.all(se < 0.1 * np.linalg.norm(vectors, axis=1)[:, None])  # and well determined
    assert abs(cal.interference[0].delay_s - DELAY) <= 0.015
    assert cal.diagnostics["compensation"]["correlated_residual_reduction"] >= 0.9


def test_throttle_and_no_delay_without_time():
    flight, _, _ = _flight(seed=2, n=3000)
    cal = magfit.fit(flight, "quadric", compensate="throttle")
    assert cal.interference[0].unit == "mG/throttle"
    no_time = replace(flight, t=None)
    cal0 = magfit.fit(no_time, "quadric", compensate="current")
    assert cal0.interference[0].delay_s == 0.0
    assert cal0.diagnostics["compensation"]["delay_search_s"] == [0.0, 0.0]


def test_refusals():
    flight, _, _ = _flight(seed=3, n=1500)
    with pytest.raises(InputError, match="lack the column"):
        magfit.fit(replace(flight, extra={}), "quadric", compensate="current")
    with pytest.raises(InputError, match="not bare samples"):
        magfit.fit(flight.mag, "quadric", compensate="current")
    with pytest.raises(InputError, match="must be current, throttle"):
        magfit.fit(flight, "quadric", compensate="voltage")
    constant = replace(flight, extra={"current": np.full(len(flight), 12.0)})
    with pytest.raises(DegenerateDataError, match="is constant"):
        magfit.fit(constant, "quadric", compensate="current")
    percent = replace(flight, extra={"throttle": 100 * flight.extra["throttle"]})
    with pytest.raises(InputError, match="throttle must be 0-1"):
        magfit.fit(percent, "quadric", compensate="throttle")
    same = replace(
        flight, extra={"motor1": flight.extra["throttle"], "motor2": flight.extra["throttle"]}
    )
    with pytest.raises(DegenerateDataError, match="nearly collinear"):
        magfit.fit(same, "quadric", compensate="throttle:motors")


def test_parse_compensate():
    cols = ["current", "motor2", "motor1", "motor10", "throttle"]
    assert parse_compensate("current", cols).columns == ("current",)
    assert parse_compensate("throttle:motors", cols).columns == ("motor1", "motor2", "motor10")
    assert parse_compensate("current:current", cols).source == "current"
    with pytest.raises(InputError, match="empty or repeated"):
        parse_compensate("throttle:motor1,motor1", cols)


def test_correlated_residual_hand_computed():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x = rng.uniform(0, 1, size=(500, 1))
    c = np.array([0.2, -0.1, 0.3])
    part = (x[:, 0] - x.mean()) * (d @ c)
    # a residual that is exactly the regressors' part is explained entirely
    assert correlated_residual(part, d, x) == pytest.approx(np.sqrt(np.mean(part**2)), rel=1e-9)
    # noise independent of x is (almost) not explained
    noise = rng.normal(scale=1.0, size=500)
    assert correlated_residual(noise, d, x) < 0.15


def test_a_column_that_lags_the_field_gives_a_negative_delay():
    # a filtered current sensor: the logged current lags the field it causes by 40 ms
    rng = np.random.default_rng(11)
    clean = record(hand_trajectory(rng, 6000), SENSOR, rng)
    flight = simulate_flight(clean, rng, delay_s=-0.040, current_vector=K_TRUE)
    cal = magfit.fit(flight, "quadric", compensate="current")
    (term,) = cal.interference
    assert abs(term.delay_s + 0.040) <= 0.010
    assert np.linalg.norm(term.vector - K_TRUE) <= 0.05 * np.linalg.norm(K_TRUE)
    report = cal.diagnostics["compensation"]
    assert report["delay_search_s"] == [-0.1, 0.1] and not report["delay_at_bound"]
