"""The methods the paper cites but does not compare, next to ``quadric`` (one JSON doc).

For every method: median fit time on the 2,300-sample calibration set, evaluations
(cost-function evaluations of single parameter vectors for ``de``; per-sample filter
updates for ``ekf``/``rls``; closed forms have none), and median heading RMSE on the
paper's Test 1 / Test 2 (simulated scenarios, ``magfit.evaluate``), with the
oracle (true calibration) and "before" rows. Ratios are to ``quadric`` measured in the
same run. This is the price list: ``quadric`` needs no initial value and is closed form;
``de`` buys the same independence from a start with a global search; ``ekf`` and ``rls``
estimate in one pass with O(1) memory; ``minmax`` is the hobbyist baseline.

Also the real Nexus 5 recording (tyrex ``calib_mag_Nexus5_d1``, µT): time and offset
difference to ``quadric``.

Run: ``python benchmarks/bench_online.py [--runs N] [--scenarios a,b]``
(default 3 seeds of ``paper-b``, ``paper-cb``, ``paper-cb-uniform``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import magfit
from magfit.analysis.evaluate import evaluate
from magfit.studies.simulate import simulate_scenario

#: (label, registry key, options)
METHODS = [
    ("quadric", "quadric", {}),
    ("minmax", "minmax", {}),
    ("minmax-scale", "minmax", {"scale": True}),
    ("de", "de", {}),
    ("ekf", "ekf", {}),
    ("ekf-2pass", "ekf", {"passes": 2}),
    ("rls", "rls", {}),
    ("rls-gated", "rls", {"gating": True}),
]
SCENARIOS = ("paper-b", "paper-cb", "paper-cb-uniform")


def _evaluations(label: str, cal: magfit.Calibration) -> int | None:
    d = cal.diagnostics
    if label == "de":
        return int(d["nfev"])
    if label.startswith(("ekf", "rls")):
        return int(d["samples_used"])
    return None


def _fit(key: str, rec, options: dict) -> tuple[magfit.Calibration, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", magfit.MagfitWarning)
        start = time.perf_counter()
        cal = magfit.fit(rec, key, **options)
        return cal, time.perf_counter() - start


def _median(values: list[float]) -> float:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else math.nan


def simulated(runs: int, scenarios: list[str]) -> dict:
    out = {}
    warm = simulate_scenario(scenarios[0], seed=10_000).recordings["calib"]
    for _, key, options in METHODS:  # first calls pay for imports and caches
        _fit(key, warm, options)
    for name in scenarios:
        rows = {label: {"t": [], "n": [], "h1": [], "h2": [], "ok": 0} for label, _, _ in METHODS}
        extra = {"oracle": ([], []), "before": ([], [])}
        n_samples = 0
        for seed in range(runs):
            sc = simulate_scenario(name, seed=seed)
            calib = sc.recordings["calib"]
            n_samples = len(calib)
            tests = [sc.recordings["test1"], sc.recordings["test2"]]
            for key, cal in (("oracle", sc.truth.calibration()), ("before", None)):
                for i, test in enumerate(tests):
                    extra[key][i].append(evaluate(cal, test, world="enu").heading_rmse_deg)
            for label, key, options in METHODS:
                cal, dt = _fit(key, calib, options)
                row = rows[label]
                row["t"].append(dt)
                row["n"].append(_evaluations(label, cal))
                if cal.success:
                    row["ok"] += 1
                    row["h1"].append(evaluate(cal, tests[0], world="enu").heading_rmse_deg)
                    row["h2"].append(evaluate(cal, tests[1], world="enu").heading_rmse_deg)
        t_quad = _median(rows["quadric"]["t"])
        res: dict = {
            "n_samples": n_samples,
            "oracle_heading_rmse_deg": [_median(extra["oracle"][0]), _median(extra["oracle"][1])],
            "before_heading_rmse_deg": [_median(extra["before"][0]), _median(extra["before"][1])],
            "methods": {},
        }
        for label, _, _ in METHODS:
            row = rows[label]
            t_med = _median(row["t"])
            evals = [n for n in row["n"] if n is not None]
            res["methods"][label] = {
                "time_s_median": t_med,
                "time_ratio_vs_quadric": t_med / t_quad if t_quad > 0 else math.nan,
                "evaluations_median": float(np.median(evals)) if evals else None,
                "heading_rmse_deg_test1": _median(row["h1"]),
                "heading_rmse_deg_test2": _median(row["h2"]),
                "successes": row["ok"],
            }
        out[name] = res
    return out


def real(data_dir: Path) -> dict:
    path = data_dir / "tyrex" / "calib_mag_Nexus5_d1.csv.gz"
    if not path.exists():
        return {"skipped": f"{path} not found"}
    rec = magfit.read_csv(path, unit="uT")
    quad, t_quad = _fit("quadric", rec, {"field_strength": 47.0})
    out = {"file": str(path.name), "n_samples": len(rec), "methods": {}}
    for label, key, options in METHODS:
        cal, dt = _fit(key, rec, {"field_strength": 47.0, **options})
        out["methods"][label] = {
            "time_s": dt,
            "time_ratio_vs_quadric": dt / t_quad if t_quad > 0 else math.nan,
            "offset_minus_quadric_uT": (cal.hard_iron_offset - quad.hard_iron_offset).tolist(),
            "residual_rms_uT": cal.residual_rms,
            "success": bool(cal.success),
        }
    return out


def _plain(value):
    """NaN → null so that the output is strict JSON."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="seeds per scenario (default 3)")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated")
    args = parser.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    data_dir = Path(os.environ.get("MAGFIT_DATA", here.parent / "shared" / "data"))
    doc = {
        "benchmark": "online",
        "runs": args.runs,
        "simulated": simulated(args.runs, [s for s in args.scenarios.split(",") if s]),
        "real": real(data_dir),
        "note": "times are wall-clock medians on this machine; heading RMSE in degrees",
    }
    sys.stdout.write(json.dumps(_plain(doc), indent=2, allow_nan=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
