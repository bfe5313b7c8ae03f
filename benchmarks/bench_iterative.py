"""Speed of the paper's iterative methods (B, C, nls-tri, ...) against ``quadric``.

Goal (issue 3): on 2,300 noisy samples the median fit time of ``B`` (alias of
``nls-full``: LM on the squared residual from the crude start), ``C`` (TWOSTEP) and
``nls-tri`` is ≤ 5 ms each. ``quadric`` (closed form) is timed in the same run, methods
interleaved round by round, so the ratios are robust to machine load; quote medians.

Run: ``python benchmarks/bench_iterative.py [--rounds R] [--number K]`` (prints one JSON
document). Set ``OPENBLAS_NUM_THREADS=1`` to remove BLAS thread contention on a busy host.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import magfit
from helpers import F_MG, O_GEN, ellipsoid_data

GOAL_MS = 5.0
TARGETS = [("B", {}), ("C", {}), ("nls-tri", {})]
EXTRA = [
    ("nls-full", {}),
    ("nls-full", {"residual": "distance"}),
    ("nls-tri", {"residual": "distance"}),
    ("Cp", {}),
    ("D", {}),
]
BASELINE = ("quadric", {})


def _label(name: str, options: dict) -> str:
    return name + "".join(f"[{k}={v}]" for k, v in options.items())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15, help="timed rounds (default 15)")
    parser.add_argument("--number", type=int, default=20, help="fits per round (default 20)")
    args = parser.parse_args(argv)

    y = ellipsoid_data(2300, noise=2.0, seed=1)
    cases = [BASELINE, *TARGETS, *EXTRA]
    times: dict[str, list[float]] = {_label(*c): [] for c in cases}
    info: dict[str, dict] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, options in cases:  # warm-up, and one result per case for the report
            cal = magfit.fit(y, name, **options)
            info[_label(name, options)] = {
                "success": bool(cal.success),
                "iterations": cal.diagnostics.get("iterations"),
                "nfev": cal.diagnostics.get("nfev"),
                "offset_error_mG": float(abs(cal.hard_iron_offset - O_GEN).max()),
                "residual_rms_mG": float(cal.residual_rms * F_MG),
            }
        for _ in range(args.rounds):
            for name, options in cases:
                start = time.perf_counter()
                for _ in range(args.number):
                    magfit.fit(y, name, **options)
                times[_label(name, options)].append((time.perf_counter() - start) / args.number)

    base = statistics.median(times[_label(*BASELINE)])
    results = {}
    for label, values in times.items():
        med = statistics.median(values)
        results[label] = {
            "median_ms": med * 1e3,
            "min_ms": min(values) * 1e3,
            "ratio_to_quadric": med / base,
            **info[label],
        }
    doc = {
        "benchmark": "iterative",
        "n_samples": len(y),
        "noise_mG": 2.0,
        "rounds": args.rounds,
        "fits_per_round": args.number,
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "goal_ms": GOAL_MS,
        "methods": results,
        "goals_met": {_label(*c): results[_label(*c)]["median_ms"] <= GOAL_MS for c in TARGETS},
    }
    sys.stdout.write(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
