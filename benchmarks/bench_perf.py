"""Where users wait: ``ml``, the streaming methods in batch, ``de`` and BLAS threads.

One JSON document, every ratio measured in this run next to ``quadric`` on the same
2,300 samples (symmetric distortion, σ = 2 mG, tests/helpers.py):

* ``ml``: median time and ratio to ``quadric`` (target ≤ 10×); peak traced memory
  (``tracemalloc``, numpy allocations included) of one fit of 1e6 samples as a multiple
  of the input array (target ≤ 5×) and its time; with ``--big`` also 1e7 samples
  (target: completes).
* ``rls`` batch (default, forgetting 0.999, gating): ratio to ``quadric`` (target ≤ 3×).
* ``ekf`` batch: µs per sample of the whole fit (target ≤ 10 µs).
* ``de``: median time (target ≤ 50 ms) and the largest offset / matrix difference to
  ``nls-full`` with the distance residual (the minimum it polishes to; target ≤ 1e-6
  relative).
* ``auto`` on the README's demo recording (``magfit simulate paper-cb``, calibration
  set): median time unloaded and while two busy-loop processes run (bounded to the
  measurement), ratio (target ≤ 2×); the same with the BLAS thread limit of
  :mod:`magfit.core.threads` switched off, for comparison.

Run: ``python benchmarks/bench_perf.py [--repeat R] [--big]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import magfit
from helpers import T_SYM, ellipsoid_data
from magfit.core import threads

N = 2300
BUSY = "import time\nend = time.time() + {seconds}\nwhile time.time() < end:\n    pass\n"


def median_time(func, repeat: int, number: int = 1, clock=time.perf_counter) -> float:
    """Median over ``repeat`` runs of the mean time of ``number`` calls (s).

    ``clock``: wall time by default; ``time.process_time`` gives the process's CPU time
    (all its threads), which other work on a shared machine moves much less: a fit of a
    few milliseconds is preempted more often than one of 0.3 ms, so wall-time ratios of
    short calls grow with the machine's load.
    """
    out = []
    for _ in range(repeat):
        start = clock()
        for _ in range(number):
            func()
        out.append((clock() - start) / number)
    return statistics.median(out)


def peak_memory(y: np.ndarray, method: str) -> dict:
    """Time and peak traced memory of one fit, as a multiple of ``y.nbytes``."""
    tracemalloc.start()
    start = time.perf_counter()
    try:
        cal = magfit.fit(y, method)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return {
        "n_samples": len(y),
        "time_s": time.perf_counter() - start,
        "peak_over_input": peak / y.nbytes,
        "success": cal.success,
    }


def relative_difference(a: magfit.Calibration, b: magfit.Calibration) -> float:
    off = np.abs(a.hard_iron_offset - b.hard_iron_offset).max()
    mat = np.abs(a.soft_iron_matrix - b.soft_iron_matrix).max()
    return float(
        max(off / np.abs(b.hard_iron_offset).max(), mat / np.abs(b.soft_iron_matrix).max())
    )


def auto_under_load(repeat: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [sys.executable, "-m", "magfit", "simulate", "paper-cb", "-o", "demo"],
            cwd=tmp,
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        rec = magfit.read_csv(os.path.join(tmp, "demo_calib.csv"))

    def one() -> None:
        magfit.fit(rec, "auto")

    def unlimited() -> None:
        saved, threads.SMALL_PROBLEM = threads.SMALL_PROBLEM, 0  # no fit counts as small
        try:
            one()
        finally:
            threads.SMALL_PROBLEM = saved

    one()
    unloaded = median_time(one, repeat)
    unloaded_cpu = median_time(one, repeat, clock=time.process_time)
    unloaded_free = median_time(unlimited, repeat)
    seconds = 5.0 + 25.0 * repeat * unloaded  # outlasts the three loaded measurements
    busy = [
        subprocess.Popen([sys.executable, "-c", BUSY.format(seconds=seconds)]) for _ in range(2)
    ]
    try:
        time.sleep(0.3)
        loaded = median_time(one, repeat)
        loaded_cpu = median_time(one, repeat, clock=time.process_time)
        loaded_free = median_time(unlimited, repeat)
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
    return {
        "n_samples": len(rec),
        "unloaded_ms": unloaded * 1e3,
        "loaded_ms": loaded * 1e3,
        "ratio": loaded / unloaded,
        "target": 2.0,
        # CPU time of this process: unchanged if the load only takes CPU share away
        # (2 busy processes + this one on 2 cores leave it 2/3 of a core: 1.5× wall),
        # higher if threads wait for each other (oversubscription)
        "unloaded_cpu_ms": unloaded_cpu * 1e3,
        "loaded_cpu_ms": loaded_cpu * 1e3,
        "cpu_ratio": loaded_cpu / unloaded_cpu,
        "without_thread_limit": {
            "unloaded_ms": unloaded_free * 1e3,
            "loaded_ms": loaded_free * 1e3,
            "ratio": loaded_free / unloaded_free,
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=11, help="timing repeats (median)")
    parser.add_argument("--big", action="store_true", help="also fit ml on 1e7 samples")
    args = parser.parse_args()
    y = ellipsoid_data(N, T=T_SYM, noise=2.0, seed=1)
    fits = [
        ("quadric", {}),
        ("ml", {}),
        ("rls", {}),
        ("rls", {"forgetting": 0.999}),
        ("rls", {"gating": True}),
        ("ekf", {}),
        ("de", {}),
    ]
    times, cpu = {}, {}
    for method, options in fits:
        label = method + "".join(f"[{k}={v}]" for k, v in options.items())
        magfit.fit(y, method, **options)  # warm up
        number = 20 if method in ("quadric", "rls") else 3 if method == "ml" else 1
        call = lambda m=method, o=options: magfit.fit(y, m, **o)  # noqa: E731
        times[label] = median_time(call, args.repeat, number)
        cpu[label] = median_time(call, args.repeat, number, clock=time.process_time)
    quad = times["quadric"]
    doc: dict = {
        "benchmark": "perf",
        "n_samples": N,
        "repeat": args.repeat,
        "load_average": os.getloadavg(),
        "median_ms": {k: v * 1e3 for k, v in times.items()},
        "ratio_to_quadric": {k: v / quad for k, v in times.items()},
        "median_cpu_ms": {k: v * 1e3 for k, v in cpu.items()},
        "cpu_ratio_to_quadric": {k: v / cpu["quadric"] for k, v in cpu.items()},
    }
    doc["ekf_us_per_sample"] = times["ekf"] / N * 1e6
    de = magfit.fit(y, "de")
    ref = magfit.fit(y, "nls-full", residual="distance")
    doc["de_relative_difference_to_nls_full"] = relative_difference(de, ref)
    doc["ml_memory"] = [peak_memory(ellipsoid_data(1_000_000, T=T_SYM, noise=2.0, seed=2), "ml")]
    if args.big:
        doc["ml_memory"].append(
            peak_memory(ellipsoid_data(10_000_000, T=T_SYM, noise=2.0, seed=3), "ml")
        )
    doc["auto_load"] = auto_under_load(args.repeat)
    ratios = doc["ratio_to_quadric"]
    doc["targets"] = {
        "ml_ratio<=10": ratios["ml"] <= 10,
        "ml_cpu_ratio<=10": doc["cpu_ratio_to_quadric"]["ml"] <= 10,
        "ml_peak_1e6<=5x": doc["ml_memory"][0]["peak_over_input"] <= 5,
        "ml_1e7_completes": (doc["ml_memory"][-1]["success"] if args.big else None),
        "rls_ratio<=3": ratios["rls"] <= 3,
        "ekf_us_per_sample<=10": doc["ekf_us_per_sample"] <= 10,
        "de_ms<=50": doc["median_ms"]["de"] <= 50,
        "de_same_result_1e-6": doc["de_relative_difference_to_nls_full"] <= 1e-6,
        "auto_loaded<=2x": doc["auto_load"]["ratio"] <= 2,
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
