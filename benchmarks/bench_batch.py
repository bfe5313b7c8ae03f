"""``magfit batch`` on a generated fleet: overhead per file, scaling with workers, memory.

For each of two seeds, 1,000 small recordings (300 samples of a hand-held tumble, mG,
unit-to-unit spread of offsets and gains) are written to a temporary folder. Then:

* ``fit_ms``: what ``magfit fit`` does per file, in this process (read the file, then
  :func:`magfit.methods.calibrate.calibrate`: fit and judge), mean over the files;
* ``process_ms``: what a worker does per file, in this process (hash, read, fit, judge,
  the row), mean;
* ``pool1`` / ``pool2``: ``magfit.batch.write`` over all files with a local pool of one
  and of two worker processes (Parquet parts of 500 rows): files/s, and the overhead per
  file beyond the work itself, ``wall × workers / files − worker_ms_per_file`` (target
  ≤ 20 ms), where ``worker_ms_per_file`` is the mean of the table's ``wall_s`` (the
  workers' own time per file, measured in the same run, so a changing load on a shared
  machine affects both terms alike); also without the engine's start-up (``startup_s``:
  the same run over one file);
* ``speedup``: pool2 / pool1 throughput (target ≥ 1.7 on a machine with two free cores);
* ``dask2``: the same on ``--scheduler local:2`` (a LocalCluster, start-up included).

Driver memory: the peak of Python allocations in the driver (:mod:`tracemalloc`) during
``write`` with the two-worker pool over 1,000, 2,000 and 4,000 paths (symbolic links to
the seed-0 files), the peak so far at each quarter of each run, and the ratio
largest/smallest (flat: close to 1).

Run: ``python benchmarks/bench_batch.py [--files N] [--quick] [--only speed|memory]``
(quick: 200 files, memory at 200/400/800). Prints one JSON document.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

import magfit.batch
from magfit.attitude.field import choose_field
from magfit.batch.engines import Dask, Pool
from magfit.batch.tasks import Options, process
from magfit.io.tables import read_any, write_csv
from magfit.methods.calibrate import calibrate
from magfit.studies.simulate import O_SENSOR, T_SENSOR, SensorModel, hand_trajectory, record

SAMPLES = 300


def write_fleet(folder: Path, n: int, seed: int) -> list[str]:
    """``n`` recordings of distinct simulated units; returns their paths."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        gains = 1.0 + rng.normal(scale=0.01, size=3)
        sensor = SensorModel(
            native_offset=O_SENSOR + rng.normal(scale=15.0, size=3),
            native_matrix=np.diag(gains) @ T_SENSOR,
            clip=4000.0,
        )
        rec = record(hand_trajectory(rng, SAMPLES, sample_rate=10.0), sensor, rng)
        path = folder / f"unit{i:05d}.csv"
        write_csv(rec, path)
        paths.append(str(path))
    return paths


def _per_file_ms(paths: list[str], opts: Options) -> tuple[float, float]:
    fit_s, proc_s = [], []
    for path in paths:
        t0 = time.perf_counter()
        rec = read_any(path, unit=opts.unit)
        calibrate(rec, opts.method, choose_field(unit=opts.unit))
        fit_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        process(path, opts)
        proc_s.append(time.perf_counter() - t0)
    return 1e3 * statistics.fmean(fit_s), 1e3 * statistics.fmean(proc_s)


def _timed(inputs: list[str], out: Path, engine, **kw) -> tuple[float, magfit.batch.Summary]:
    t0 = time.perf_counter()
    summary = magfit.batch.write(inputs, out, engine=engine, show_progress=False, **kw)
    return time.perf_counter() - t0, summary


def _run(folder: Path, n: int, seed: int) -> dict:
    paths = write_fleet(folder / f"seed{seed}", n, seed)
    inputs = [str(folder / f"seed{seed}" / "*.csv")]
    opts = Options(unit="mG")
    fit_ms, process_ms = _per_file_ms(paths[: min(n, 200)], opts)
    out: dict = {"seed": seed, "files": n, "fit_ms": fit_ms, "process_ms": process_ms}
    for name, engine, workers in (
        ("pool1", Pool(1), 1),
        ("pool2", Pool(2), 2),
        ("dask2", Dask("local:2"), 2),
    ):
        start, _ = _timed(paths[:1], folder / f"{name}-{seed}-start.parquet", engine, unit="mG")
        table_path = folder / f"{name}-{seed}.parquet"
        wall, summary = _timed(inputs, table_path, engine, unit="mG")
        assert summary.n_files == n and summary.n_errors == 0, summary
        # the workers' own time per file (hash, read, fit, judge), measured in the same run
        work_ms = 1e3 * float(magfit.batch.read_table(table_path, ["wall_s"])["wall_s"].mean())
        out[name] = {
            "wall_s": wall,
            "startup_s": start,
            "files_per_s": n / wall,
            "worker_ms_per_file": work_ms,
            "overhead_ms": 1e3 * wall * workers / n - work_ms,
            "overhead_after_startup_ms": 1e3 * (wall - start) * workers / n - work_ms,
        }
    out["speedup_pool2_over_pool1"] = out["pool2"]["files_per_s"] / out["pool1"]["files_per_s"]
    return out


def _memory(folder: Path, sizes: list[int]) -> dict:
    source = sorted((folder / "seed0").glob("*.csv"))
    rows = []
    for n in sizes:
        links = folder / f"links{n}"
        links.mkdir()
        for i in range(n):
            os.symlink(source[i % len(source)], links / f"f{i:06d}.csv")
        along: list[list[float]] = []
        seen = [0]

        def on_rows(_rows, seen=seen, n=n, along=along):
            seen[0] += 1
            if seen[0] % (n // 4) == 0:  # the peak so far, at each quarter of the run
                along.append([seen[0], tracemalloc.get_traced_memory()[1] / 2**20])

        tracemalloc.start()
        t0 = time.perf_counter()
        summary = magfit.batch.write(
            [str(links / "*.csv")],
            folder / f"mem{n}.parquet",
            engine=Pool(2),
            show_progress=False,
            unit="mG",
            on_rows=on_rows,
        )
        wall = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert summary.n_files == n
        rows.append(
            {
                "files": n,
                "driver_peak_mib": peak / 2**20,
                "peak_mib_after_files": along,
                "wall_s": wall,
            }
        )
    return {
        "runs": rows,
        "peak_ratio_largest_to_smallest": rows[-1]["driver_peak_mib"] / rows[0]["driver_peak_mib"],
    }


def _medians(seeds: list[dict]) -> dict:
    def med(engine: str, key: str) -> float:
        return statistics.median(s[engine][key] for s in seeds)

    return {
        "overhead_ms_pool1_median": med("pool1", "overhead_ms"),
        "overhead_after_startup_ms_pool1_median": med("pool1", "overhead_after_startup_ms"),
        "overhead_ms_pool2_median": med("pool2", "overhead_ms"),
        "speedup_median": statistics.median(s["speedup_pool2_over_pool1"] for s in seeds),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=1000)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", choices=("speed", "memory"), help="one half of the benchmark")
    args = parser.parse_args(argv)
    n = 200 if args.quick else args.files
    sizes = [200, 400, 800] if args.quick else [1000, 2000, 4000]
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        folder = Path(tmp)
        if args.only == "memory":
            write_fleet(folder / "seed0", min(n, 1000), 0)
            seeds = []
        else:
            seeds = [_run(folder, n, seed) for seed in (0, 1)]
        memory = None if args.only == "speed" else _memory(folder, sizes)
    doc = {
        "benchmark": "batch",
        "cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "samples_per_file": SAMPLES,
        "seeds": seeds,
        **(_medians(seeds) if seeds else {}),
        "targets": {"overhead_ms_max": 20.0, "speedup_min": 1.7},
        "driver_memory": memory,
    }
    json.dump(doc, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
