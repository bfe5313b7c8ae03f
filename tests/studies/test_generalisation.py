"""Random-scenario generator and the generalisation benchmark (studies.generalisation)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

import magfit
from magfit.studies.generalisation import heading_rmse, random_scenario, run_scenario

ROOT = Path(__file__).resolve().parents[2]


def test_scenarios_are_seeded_and_cover_the_axes():
    a = random_scenario(np.random.default_rng(1), 0)
    b = random_scenario(np.random.default_rng(1), 0)
    np.testing.assert_array_equal(a[0].mag, b[0].mag)
    params = [random_scenario(np.random.default_rng(s), s)[2] for s in range(60)]
    assert {p["coverage"] for p in params} == {"tumble", "uniform", "cap", "near-planar"}
    assert min(p["n"] for p in params) >= 300 and max(p["n"] for p in params) <= 3000
    inc = [p["inclination_deg"] for p in params]
    assert min(inc) < -30 and max(inc) > 30 and max(map(abs, inc)) <= 72
    assert all(0.2 <= p["noise_percent"] <= 1.5 for p in params)
    assert all(p["soft_iron_rotation_deg"] <= 6.0 for p in params)
    assert all(p["disturbed_percent"] <= 6.0 + 1e-9 for p in params)
    assert any(p["already_calibrated"] for p in params)
    assert any(p["inertial"] for p in params) and not all(p["inertial"] for p in params)
    assert any(p["disturbed_percent"] > 0 for p in params)


def test_heading_rmse_of_the_truth_is_the_noise_floor_and_of_raw_data_is_large():
    _, sensor, p = random_scenario(np.random.default_rng(3), 0)
    oracle = heading_rmse(sensor.calibration(), sensor, np.random.default_rng(0))
    raw = heading_rmse(magfit.Calibration(np.zeros(3), np.eye(3)), sensor, np.random.default_rng(0))
    # σ/H rad per axis is the floor of a perfect calibration
    h = sensor.field_strength * math.cos(math.radians(sensor.inclination_deg))
    assert oracle < 3 * math.degrees(sensor.mag_noise / h)
    if not p["already_calibrated"]:
        assert raw > 5 * oracle
    assert heading_rmse(None, sensor, np.random.default_rng(0)) == math.inf


def test_run_scenario_reports_both_modes():
    out = run_scenario(0, 3)
    assert out["oracle_deg"] > 0
    for mode in ("field", "nofield"):
        m = out[mode]
        assert set(m["fixed_deg"]) >= {"identity", "sphere", "quadric", "ml"}
        assert m["best_fixed"] in m["fixed_deg"]
        assert m["auto_deg"] is None or m["auto_deg"] >= 0
        # scenario 3 has no accelerometer or gyro: the frame is not determined, and the
        # verdict (judged on the whole recording, as `magfit fit` does) cannot be good
        assert not out["params"]["inertial"]
        assert m["frame_determined"] is False and m["verdict"] != "good"


def test_quick_benchmark_runs_and_prints_json():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_generalisation.py"), "--quick"],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    doc = json.loads(proc.stdout)
    field = doc["by_seed"]["0"]["field"]
    assert field["scenarios"] == 20
    assert 0.0 <= field["share_within_1.25x+0.1"] <= 1.0
    assert set(field["verdict_confusion"]) <= {"good", "poor", "insufficient", "none"}
