"""Sample-to-screen latency of the ``magfit live`` browser view, in headless Chromium.

Runs the browser test (tests/live/test_page.py) once per seed of the simulated tumble;
the test feeds the real live engine at 500 Hz and the page records, for every snapshot it
draws, its own clock at the end of the draw minus the snapshot's ``last_sample_time``
(the same machine's wall clock). Prints one JSON document: per seed the number of drawn
frames, the median, 95th percentile and maximum latency (ms), and whether the 95th
percentile meets the 100 ms target; and the median time the server takes to encode one
full snapshot (2 × 2000 points) into a frame.

    python benchmarks/bench_live_latency.py [--seeds 1 2] [--screenshot docs/img/live.png]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from magfit.live.server import encode_snapshot  # noqa: E402 - after the path set-up

TEST = ROOT / "tests" / "live" / "test_page.py"
TARGET_MS = 100.0


def run(seed: int, screenshot: str | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "latency.json"
        env = dict(os.environ, MAGFIT_LIVE_SEED=str(seed), MAGFIT_LIVE_REPORT=str(report))
        env["PYTHONPATH"] = os.pathsep.join(
            filter(None, [str(ROOT / "src"), env.get("PYTHONPATH")])
        )
        if screenshot:
            env["MAGFIT_LIVE_SCREENSHOT"] = str(Path(screenshot).resolve())
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(TEST)]
        done = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
        if done.returncode != 0 or not report.exists():
            tail = (done.stdout + done.stderr).strip().splitlines()[-5:]
            return {"seed": seed, "error": " | ".join(tail)}
        out = json.loads(report.read_text())
        out["meets_target"] = out["p95_ms"] <= TARGET_MS
        return out


def encode_cost(repeats: int = 50) -> dict:
    """Median time to encode one full snapshot (2 × 2000 points) into an SSE frame."""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2, 2000, 3)) * 500.0
    snap = {"seq": 1, "raw": pts[0].tolist(), "calibrated": pts[1].tolist(), "gauges": []}
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        frame = encode_snapshot(snap)
        times.append(time.perf_counter() - t0)
    return {"encode_ms_median": 1e3 * float(np.median(times)), "frame_bytes": len(frame)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--screenshot", help="also save the first run's screenshot here")
    args = parser.parse_args()
    runs = [run(s, args.screenshot if i == 0 else None) for i, s in enumerate(args.seeds)]
    doc = {"benchmark": "live_latency", "target_ms": TARGET_MS, "runs": runs, **encode_cost()}
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
