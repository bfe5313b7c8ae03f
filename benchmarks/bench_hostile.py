r"""Hostile-input targets (docs/inputs.md "Limits"): prints one JSON document.

* ``bomb``: a 1 GiB run of NUL bytes gzip-compressed (about 1 MB), and 1 GiB of valid rows
  compressed (about 2 MB), each given to ``magfit fit``: wall time and peak RSS of the
  process (target: refused within 2 s under 300 MB).
* ``large``: ``--rows`` rows of ``t,mx,my,mz`` (default 5,000,000), the same file read to
  float64 arrays by ``pandas.read_csv(usecols=["t", "mx", "my", "mz"])``, by
  ``magfit.read_csv`` (its fast path: pandas' parser on line-aligned blocks in threads;
  then ``magfit.fit(..., "quadric")``, timed apart) and by ``magfit.read_csv`` without
  its fast path (pandas' parser in chunks on one stream; no fit), each in a fresh
  process, with every module it uses imported before the clock starts (pandas for the
  reference; the reader and the fit's modules for magfit). ``--repeat``
  rounds, each running the three back to back (the order turned round every round).
  Reported: medians of wall time, CPU time of the process and peak RSS above the
  imports, the median of the rounds' ratios to pandas (wall and CPU) and the ratio of the
  fastest runs (other work on the machine only adds time). Targets: read and fit
  time ≤ 1.2 × pandas' read (``targets``: ``read_and_fit_time_ratio``, the median of the
  rounds, and ``read_and_fit_fastest_runs``, the fastest runs), peak ≤ 3 × the numeric
  columns used (rows × 4 × 8 bytes). The 1-minute load average before and after is printed:
  other work on a shared machine moves every wall time.

Run: ``python benchmarks/bench_hostile.py [--rows N] [--repeat K] [--no-bomb]``.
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
# every library this child uses is imported before the clock starts, as pandas is for
# the reference: the reader, and the modules the first fit loads
import magfit.io.csvread, magfit.methods.fitting, magfit.methods.quadric
base = rss("VmRSS:")
what, path = sys.argv[1], sys.argv[2]
t0, c0 = time.perf_counter(), time.process_time()
if what == "pandas":
    frame = pd.read_csv(path, usecols=["t", "mx", "my", "mz"])
    t_read, c_read = time.perf_counter() - t0, time.process_time() - c0
    t_fit = c_fit = 0.0
else:
    import warnings
    warnings.simplefilter("ignore")
    if what == "magfit_pandas_path":  # without the fast path: the chunks of pandas' parser
        magfit.io.csvread.available = lambda: False
    rec = magfit.read_csv(path, unit="uT")
    t_read, c_read = time.perf_counter() - t0, time.process_time() - c0
    t_fit = c_fit = 0.0
    if what == "magfit":
        cal = magfit.fit(rec, "quadric")
        t_fit = time.perf_counter() - t0 - t_read
        c_fit = time.process_time() - c0 - c_read
print(json.dumps({"read_s": t_read, "read_cpu_s": c_read, "fit_s": t_fit,
                  "total_s": t_read + t_fit, "total_cpu_s": c_read + c_fit,
                  "peak_above_imports": rss("VmHWM:") - base}))
"""
#: The readers timed: pandas (the reference), magfit (its fast path, then a fit), magfit
#: without its fast path (pandas' parser in chunks).
_READERS = ("pandas", "magfit", "magfit_pandas_path")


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


def _run(what: str, path: str) -> dict:
    res = subprocess.run([sys.executable, "-c", _CHILD, what, path], capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(f"{what}: {res.stderr.strip()[-500:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _large(folder: str, rows: int, repeat: int, seed: int) -> dict:
    path = os.path.join(folder, "large.csv")
    _write_rows(path, rows, seed)
    runs: dict[str, list] = {what: [] for what in _READERS}
    load_before = os.getloadavg()
    for i in range(repeat):
        # one round: every reader once, back to back, the order turned round each time
        # (A B C, C B A, ...) so that a drift of the machine's load favours none
        for what in _READERS if i % 2 == 0 else _READERS[::-1]:
            runs[what].append(_run(what, path))
    numeric = rows * 4 * 8

    def med(what: str, key: str) -> float:
        return statistics.median(r[key] for r in runs[what])

    def low(what: str, key: str) -> float:
        return min(r[key] for r in runs[what])

    def ratios(what: str, key: str, ref: str | None = None) -> list[float]:
        """``what``'s ``key`` / pandas' ``ref`` (default ``key``) in each round."""
        ref = key if ref is None else ref
        return [m[key] / p[ref] for m, p in zip(runs[what], runs["pandas"], strict=True)]

    out = {
        "rows": rows,
        "file_mb": round(os.path.getsize(path) / 2**20, 1),
        "numeric_columns_mb": round(numeric / 2**20, 1),
        "repeat": repeat,
        "load_average_1min": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
        "pandas_read_s": round(med("pandas", "read_s"), 3),
        "pandas_read_cpu_s": round(med("pandas", "read_cpu_s"), 3),
        "pandas_peak_above_imports_mb": round(med("pandas", "peak_above_imports") / 2**20, 1),
        "magfit_fit_s": round(med("magfit", "fit_s"), 3),
    }
    total, total_cpu = (
        ratios("magfit", "total_s", "read_s"),
        ratios("magfit", "total_cpu_s", "read_cpu_s"),
    )
    out["read_and_fit"] = {
        "total_s": round(med("magfit", "total_s"), 3),
        # the target: read and fit in at most 1.2 × pandas' read (median of the rounds)
        "read_and_fit_time_ratio": round(statistics.median(total), 3),
        "read_and_fit_time_ratios": [round(r, 3) for r in total],
        "read_and_fit_cpu_ratio": round(statistics.median(total_cpu), 3),
        "ratio_of_minima": round(low("magfit", "total_s") / low("pandas", "read_s"), 3),
    }
    for what in ("magfit", "magfit_pandas_path"):
        wall, cpu = ratios(what, "read_s"), ratios(what, "read_cpu_s")
        out[what] = {
            "read_s": round(med(what, "read_s"), 3),
            "read_cpu_s": round(med(what, "read_cpu_s"), 3),
            # the median of the rounds' ratios: the target is read_time_ratio <= 1.2
            "read_time_ratio": round(statistics.median(wall), 3),
            "read_time_ratios": [round(r, 3) for r in wall],
            "read_cpu_ratio": round(statistics.median(cpu), 3),
            "read_cpu_ratios": [round(r, 3) for r in cpu],
            # other work only ever adds time: the fastest run of each is the least
            # disturbed one, and the ratio of the minima the least noisy estimate
            "read_time_ratio_of_minima": round(low(what, "read_s") / low("pandas", "read_s"), 3),
            "read_cpu_ratio_of_minima": round(
                low(what, "read_cpu_s") / low("pandas", "read_cpu_s"), 3
            ),
            "peak_above_imports_mb": round(med(what, "peak_above_imports") / 2**20, 1),
            "memory_ratio_to_numeric": round(med(what, "peak_above_imports") / numeric, 3),
            "memory_ratio_to_pandas": round(
                med(what, "peak_above_imports") / med("pandas", "peak_above_imports"), 3
            ),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=5_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-bomb", action="store_true", help="the large file only")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        doc = {} if args.no_bomb else {"bomb": _bomb(folder)}
        doc["large"] = large = _large(folder, args.rows, args.repeat, args.seed)
    doc["targets"] = {
        "read_and_fit_time_ratio<=1.2": large["read_and_fit"]["read_and_fit_time_ratio"] <= 1.2,
        # the least disturbed estimate: the fastest runs of each
        "read_and_fit_fastest_runs<=1.2": large["read_and_fit"]["ratio_of_minima"] <= 1.2,
        "peak<=3x_numeric": large["magfit"]["memory_ratio_to_numeric"] <= 3.0,
    }
    if "bomb" in doc:
        doc["targets"]["bombs_refused_2s_300MB"] = all(
            b["exit_code"] == 2 and b["wall_s"] <= 2.0 and b["peak_rss_mb"] < 300
            for b in doc["bomb"].values()
        )
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
