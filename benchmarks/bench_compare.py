"""Speed of ``magfit.studies.compare.compare`` on real recordings (goal: all methods ≤ 10 s).

Workload: Tyrex ``calib_mag_Nexus5_d1`` (1388 rows) → the three Thibaud walks (≈ 5,900 rows
each), every default method (all registered keys except ``de`` plus the option-carrying
paper aliases), forward y, ENU, with the Android baseline row. Baseline measured in the same
run: the same comparison with ``quadric`` only (reading and evaluating dominate it), so the
ratio says what the methods themselves cost.

Usage::

    python benchmarks/bench_compare.py [--runs 5] [--data DIR]

Prints one JSON document: medians in seconds, the ratio to the baseline, the per-method
fit times of the median run and whether the 10 s goal holds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings

from magfit.io import datasets
from magfit.studies.compare import compare, default_methods

GOAL_S = 10.0


def _once(calib, tests, methods, options) -> tuple[float, object]:
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = compare(calib, tests, methods=methods, show_progress=False, **options)
    return time.perf_counter() - start, result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="repetitions (default 5)")
    parser.add_argument("--data", help="data directory (default MAGFIT_DATA or ../shared/data)")
    args = parser.parse_args(argv)
    pairing = datasets.PAIRINGS["tyrex-d1"]
    try:
        calib, tests = pairing.paths(args.data)
    except Exception as exc:
        print(f"bench_compare: {exc}", file=sys.stderr)
        return 2
    options = pairing.options()
    methods = default_methods()
    _once(calib, tests, ["quadric"], options)  # warm-up (imports, file cache)

    baseline, full, results = [], [], []
    for _ in range(args.runs):
        t, _res = _once(calib, tests, ["quadric"], options)
        baseline.append(t)
        t, res = _once(calib, tests, methods, options)
        full.append(t)
        results.append((t, res))
    med_full = statistics.median(full)
    med_base = statistics.median(baseline)
    median_run = sorted(results, key=lambda x: x[0])[len(results) // 2][1]
    fit_times = {
        r.method: round(r.fit_time_s, 4) for r in median_run.results if r.fit_time_s is not None
    }
    doc = {
        "benchmark": "compare",
        "workload": {
            "calib": calib.name,
            "tests": [p.name for p in tests],
            "test_rows": [t.n_samples for t in median_run.results[0].tests],
            "methods": methods,
        },
        "runs": args.runs,
        "median_s": round(med_full, 4),
        "baseline_quadric_only_median_s": round(med_base, 4),
        "ratio_to_baseline": round(med_full / med_base, 2),
        "all_runs_s": [round(t, 4) for t in full],
        "fit_time_s_median_run": fit_times,
        "slowest_fit": max(fit_times, key=fit_times.get) if fit_times else None,
        "failed": [r.method for r in median_run.results if not r.success],
        "goal_s": GOAL_S,
        "goal_met": med_full <= GOAL_S,
    }
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
