r"""Hostile-input targets (docs/inputs.md "Limits"): prints one JSON document.

* ``bomb``: a 1 GiB run of NUL bytes gzip-compressed (about 1 MB), and 1 GiB of valid rows
  compressed (about 2 MB), each given to ``magfit fit``: wall time and peak RSS of the
  process (target: refused within 2 s under 300 MB).
* ``large``: ``--rows`` rows of ``t,mx,my,mz`` (default 5,000,000): peak RSS above the
  imports and wall time of ``magfit.read_csv`` + ``magfit.fit(..., "quadric")`` and of
  ``pandas.read_csv(usecols=...)`` alone, each in a fresh process, ``--repeat`` times
  (medians); targets: peak ≤ 3 × the numeric columns used (rows × 4 × 8 bytes), time of
  the read ≤ 1.2 × pandas' (the median of back-to-back pairs' ratios, of wall time and
  of the process's CPU time, which other work on a shared machine moves less).

Run: ``python benchmarks/bench_hostile.py [--rows N] [--repeat K]``.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

_CHILD = r"""
import json, sys, time
def rss(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
import numpy as np, pandas as pd, magfit
base = rss("VmRSS:")
what, path = sys.argv[1], sys.argv[2]
t0, c0 = time.perf_counter(), time.process_time()
if what == "pandas":
    frame = pd.read_csv(path, usecols=["t", "mx", "my", "mz"])
    t_read, c_read = time.perf_counter() - t0, time.process_time() - c0
    t_fit = 0.0
else:
    import warnings
    warnings.simplefilter("ignore")
    rec = magfit.read_csv(path, unit="uT")
    t_read, c_read = time.perf_counter() - t0, time.process_time() - c0
    cal = magfit.fit(rec, "quadric")
    t_fit = time.perf_counter() - t0 - t_read
print(json.dumps({"read_s": t_read, "read_cpu_s": c_read, "fit_s": t_fit,
                  "peak_above_imports": rss("VmHWM:") - base}))
"""


def _write_rows(path: str, rows: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    chunk = 500_000
    with open(path, "w") as out:
        out.write("t,mx,my,mz\n")
        for start in range(0, rows, chunk):
            n = min(chunk, rows - start)
            u = rng.normal(size=(n, 3))
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            mag = u * 50.0 + [10.0, -5.0, 3.0] + rng.normal(scale=0.3, size=(n, 3))
            t = (start + np.arange(n)) * 0.01
            block = np.column_stack([t, mag])
            out.write("\n".join(",".join(f"{v:.6f}" for v in row) for row in block) + "\n")


def _bomb(folder: str) -> dict:
    out = {}
    nul = os.path.join(folder, "nul.csv.gz")
    with gzip.open(nul, "wb", 9) as f:
        block = b"\0" * (1 << 20)
        for _ in range(1024):
            f.write(block)
    rows = os.path.join(folder, "rows.csv.gz")
    with gzip.open(rows, "wb", 9) as f:
        f.write(b"t,mx,my,mz\n")
        block = b"0.1,1.5,2.5,3.5\n" * 65536
        for _ in range((1 << 30) // len(block)):
            f.write(block)
    for name, path in (("nul", nul), ("valid_rows", rows)):
        cmd = ["/usr/bin/time", "-f", "%M", sys.executable, "-m", "magfit", "fit", path]
        start = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - start
        lines = res.stderr.strip().splitlines()
        out[name] = {
            "compressed_bytes": os.path.getsize(path),
            "exit_code": res.returncode,
            "wall_s": round(wall, 3),
            "peak_rss_mb": round(int(lines[-1]) / 1024, 1),
            "message": lines[0][:160],
        }
    return out


def _large(folder: str, rows: int, repeat: int, seed: int) -> dict:
    path = os.path.join(folder, "large.csv")
    _write_rows(path, rows, seed)
    runs: dict[str, list] = {"magfit": [], "pandas": []}
    for _ in range(repeat):
        for what in ("pandas", "magfit"):
            res = subprocess.run(
                [sys.executable, "-c", _CHILD, what, path], capture_output=True, text=True
            )
            runs[what].append(json.loads(res.stdout.strip().splitlines()[-1]))
    numeric = rows * 4 * 8

    def med(what: str, key: str) -> float:
        return statistics.median(r[key] for r in runs[what])

    return {
        "rows": rows,
        "file_mb": round(os.path.getsize(path) / 2**20, 1),
        "numeric_columns_mb": round(numeric / 2**20, 1),
        "magfit_read_s": round(med("magfit", "read_s"), 2),
        "magfit_fit_s": round(med("magfit", "fit_s"), 2),
        "pandas_read_s": round(med("pandas", "read_s"), 2),
        # each repeat runs pandas then magfit back to back: the median of the pairs' ratios
        "read_time_ratio": round(
            statistics.median(
                m["read_s"] / p["read_s"]
                for m, p in zip(runs["magfit"], runs["pandas"], strict=True)
            ),
            3,
        ),
        "read_time_ratios": [
            round(m["read_s"] / p["read_s"], 3)
            for m, p in zip(runs["magfit"], runs["pandas"], strict=True)
        ],
        # CPU time of the process: less moved by other work on a shared machine
        "read_cpu_ratio": round(
            statistics.median(
                m["read_cpu_s"] / p["read_cpu_s"]
                for m, p in zip(runs["magfit"], runs["pandas"], strict=True)
            ),
            3,
        ),
        "magfit_peak_above_imports_mb": round(med("magfit", "peak_above_imports") / 2**20, 1),
        "pandas_peak_above_imports_mb": round(med("pandas", "peak_above_imports") / 2**20, 1),
        "memory_ratio_to_numeric": round(med("magfit", "peak_above_imports") / numeric, 3),
        "repeat": repeat,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=5_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        doc = {"bomb": _bomb(folder), "large": _large(folder, args.rows, args.repeat, args.seed)}
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
