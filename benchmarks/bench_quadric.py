"""Speed and memory of `quadric` (paper Method A) through the Python API.

Goals (issue "foundation"): 2,300 samples median ≤ 0.3 ms; 1,000,000 samples ≤ 0.5 s and
peak memory ≤ 4× the input array. A baseline measured in the same run — the textbook numpy
implementation most small PyPI tools use (column_stack + lstsq + eig) — gives a ratio that
is robust to machine load.

Run: ``python benchmarks/bench_quadric.py`` (prints one JSON document).
"""

from __future__ import annotations

import json
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import magfit
from helpers import ellipsoid_data


def textbook_quadric(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The usual algebraic ellipsoid fit as found in small tools (baseline only)."""
    x, yy, z = y.T
    d = np.column_stack(
        [x * x, yy * yy, z * z, 2 * x * yy, 2 * x * z, 2 * yy * z, 2 * x, 2 * yy, 2 * z]
    )
    v = np.linalg.lstsq(d, np.ones(len(y)), rcond=None)[0]
    a = np.array(
        [
            [v[0], v[3], v[4], v[6]],
            [v[3], v[1], v[5], v[7]],
            [v[4], v[5], v[2], v[8]],
            [v[6], v[7], v[8], -1.0],
        ]
    )
    centre = np.linalg.solve(-a[:3, :3], v[6:9])
    t = np.eye(4)
    t[3, :3] = centre
    r = t @ a @ t.T
    evals, evecs = np.linalg.eig(r[:3, :3] / -r[3, 3])
    return centre, evecs @ np.diag(np.sqrt(np.abs(evals))) @ evecs.T


def timed(func, repeat: int, number: int) -> list[float]:
    out = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            func()
        out.append((time.perf_counter() - start) / number)
    return out


def main() -> None:
    y = ellipsoid_data(2300, noise=2.0, seed=1)
    magfit.fit(y)
    fit_times = timed(lambda: magfit.fit(y, "quadric"), repeat=15, number=200)
    base_times = timed(lambda: textbook_quadric(y), repeat=15, number=200)

    big = ellipsoid_data(1_000_000, noise=2.0, seed=2)
    magfit.fit(big)
    big_times = timed(lambda: magfit.fit(big, "quadric"), repeat=5, number=1)
    tracemalloc.start()
    magfit.fit(big, "quadric")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    doc = {
        "benchmark": "quadric",
        "n_small": 2300,
        "quadric_median_ms": statistics.median(fit_times) * 1e3,
        "quadric_min_ms": min(fit_times) * 1e3,
        "textbook_numpy_median_ms": statistics.median(base_times) * 1e3,
        "ratio_quadric_to_textbook": statistics.median(fit_times) / statistics.median(base_times),
        "goal_small_ms": 0.3,
        "n_large": len(big),
        "large_median_s": statistics.median(big_times),
        "goal_large_s": 0.5,
        "large_peak_memory_bytes": peak,
        "input_array_bytes": big.nbytes,
        "memory_ratio_to_input": peak / big.nbytes,
        "goal_memory_ratio": 4.0,
    }
    doc["meets_goals"] = bool(
        doc["quadric_median_ms"] <= 0.3
        and doc["large_median_s"] <= 0.5
        and doc["memory_ratio_to_input"] <= 4.0
    )
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
