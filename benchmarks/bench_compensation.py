"""Compass–motor/current compensation on randomised simulated flights (one JSON document).

Each flight (``magfit.studies.flight.simulate_flight`` on a ``hand_trajectory`` dance of
``magfit.studies.simulate``, "C and b" distortion) draws a random interference vector
(|k| giving 2–20 % of the field at full current), a random delay (0–90 ms) and random
throttle ramps. ``magfit.fit(..., compensate="current")`` is scored by:

* ``reduction``: 1 − (current-correlated residual after) / (before), as the fit reports
  it on its own data (``diagnostics["compensation"]``); target ≥ 0.90;
* ``test_reduction``: the same ratio on an independent yaw-step test flown with the same
  interference, the compensated calibration against one fitted without ``--compensate``;
* ``k_error``: |k̂ − k| / |k|; ``delay_error_ms``: |Δt̂ − Δt|;
* ``heading_ratio``: heading RMSE of the compensated calibration on a yaw-step test
  flown with the same interference, over that of a calibration of the same dance without
  interference on the same test without it (the issue's ≤ 1.2).

Medians over the flights of each of two seeds, and the time per fit.

Run: ``python benchmarks/bench_compensation.py [--flights N] [--seeds 0 1]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np

import magfit
from magfit.core.interference import delayed, remove_interference
from magfit.methods.compensation import correlated_residual
from magfit.studies.flight import simulate_flight
from magfit.studies.simulate import SensorModel, hand_trajectory, record, yaw_steps_trajectory


def _flight_score(rng: np.random.Generator) -> dict:
    sensor = SensorModel().with_distortion("Cb")
    w_true = sensor.calibration().soft_iron_matrix  # raw mG -> field units
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    percent = rng.uniform(2.0, 20.0)
    # |W k| · 32 A = percent / 100 of the field (field strength 1)
    k = direction * (percent / 100.0) / (32.0 * np.linalg.norm(w_true @ direction))
    delay = float(rng.uniform(0.0, 0.09))
    clean = record(hand_trajectory(rng, 6000), sensor, rng)
    flight = simulate_flight(clean, rng, current_vector=k, delay_s=delay)
    start = time.perf_counter()
    cal = magfit.fit(flight, "quadric", compensate="current")
    seconds = time.perf_counter() - start
    (term,) = cal.interference
    report = cal.diagnostics["compensation"]
    reference = magfit.fit(replace(clean, extra=dict(flight.extra)), "quadric")
    test_clean = record(yaw_steps_trajectory(rng), sensor, rng)
    test = simulate_flight(test_clean, rng, current_vector=k, delay_s=delay)
    plain = magfit.fit(flight, "quadric")
    x = delayed(test.extra["current"], test.t, term.delay_s)[:, None]
    parts = []
    for c, raw in ((plain, test.mag), (cal, remove_interference(cal.interference, test).mag)):
        m = c.without_interference().apply(raw)
        norm = np.linalg.norm(m, axis=1)
        parts.append(correlated_residual(norm - c.field_strength, m / norm[:, None], x))
    compensated = magfit.evaluate(cal, test).heading_rmse_deg
    without = magfit.evaluate(reference, test_clean).heading_rmse_deg
    return {
        "reduction": report["correlated_residual_reduction"],
        "test_reduction": 1.0 - parts[1] / parts[0],
        "k_error": float(np.linalg.norm(term.vector - k) / np.linalg.norm(k)),
        "delay_error_ms": 1e3 * abs(term.delay_s - delay),
        "heading_ratio": compensated / without,
        "seconds": seconds,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=6, help="flights per seed (default 6)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = parser.parse_args(argv)
    out: dict = {"benchmark": "compensation", "flights_per_seed": args.flights, "seeds": {}}
    worst = []
    for seed in args.seeds:
        rng = np.random.default_rng(seed)
        scores = [_flight_score(rng) for _ in range(args.flights)]
        keys = scores[0].keys()
        medians = {key: float(np.median([s[key] for s in scores])) for key in keys}
        minimum = float(min(min(s["reduction"], s["test_reduction"]) for s in scores))
        out["seeds"][str(seed)] = {"median": medians, "min_reduction": minimum}
        worst.append(minimum)
    out["target_reduction"] = 0.9
    out["min_reduction_all"] = min(worst)
    out["met"] = bool(min(worst) >= 0.9)
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
