"""Speed of the further established methods and of ``magfit.analysis.uncertainty``.

Median fit time of ``nxp7``, ``nxp10``, ``li-griffiths``, ``magical``, ``ml`` (linear and
Cauchy loss) and ``robust-quadric`` on 2,300 samples (symmetric distortion, σ = 2 mG; the
robust variants also on the same data with 5 % of the samples disturbed by 25 % of F),
next to ``quadric`` measured in the same run, as ratios. Also the median time of
``fisher_information`` and ``predicted_heading_error`` (goal < 2 ms each on 2,300 samples).

Run: ``python benchmarks/bench_ml.py [--repeat R]`` (prints one JSON document).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import magfit
from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data, unit_vectors
from magfit.analysis import uncertainty

T_SYM = 0.5 * (T_GEN + T_GEN.T)
CASES = [
    ("quadric", {}),
    ("nxp7", {}),
    ("nxp10", {}),
    ("li-griffiths", {}),
    ("magical", {}),
    ("ml", {}),
    ("ml", {"loss": "cauchy"}),
    ("robust-quadric", {}),
]


def timed(func, repeat: int, number: int) -> list[float]:
    out = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            func()
        out.append((time.perf_counter() - start) / number)
    return out


def disturbed(n: int = 2300, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    h = unit_vectors(n, rng) * F_MG
    bad = rng.choice(n, size=n // 20, replace=False)
    h[bad] += unit_vectors(len(bad), rng) * 0.25 * F_MG
    return h @ T_SYM.T + O_GEN + rng.normal(scale=2.0, size=(n, 3))


def label(method: str, options: dict) -> str:
    return method + "".join(f"[{k}={v}]" for k, v in options.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15, help="timing repeats (median)")
    args = parser.parse_args()
    data = {"clean": ellipsoid_data(2300, T=T_SYM, noise=2.0, seed=1), "disturbed": disturbed()}
    doc: dict = {"benchmark": "ml", "n_samples": 2300, "repeat": args.repeat, "fits": {}}
    for kind, y in data.items():
        rows = {}
        for method, options in CASES:
            if kind == "disturbed" and method not in ("quadric", "ml", "robust-quadric"):
                continue
            magfit.fit(y, method, **options)  # warm up
            number = 20 if method in ("quadric", "nxp7", "nxp10", "li-griffiths") else 3
            times = timed(
                lambda m=method, o=options, y=y: magfit.fit(y, m, **o), args.repeat, number
            )
            cal = magfit.fit(y, method, field_strength=F_MG, **options)
            rows[label(method, options)] = {
                "median_ms": statistics.median(times) * 1e3,
                "offset_error_mG": float(np.linalg.norm(cal.hard_iron_offset - O_GEN)),
                "iterations": cal.diagnostics.get("iterations"),
                "success": cal.success,
            }
        base = rows["quadric"]["median_ms"]
        for row in rows.values():
            row["ratio_to_quadric"] = row["median_ms"] / base
        doc["fits"][kind] = rows

    y = data["clean"]
    cal = magfit.fit(y, "ml", field_strength=F_MG)
    fisher = timed(lambda: uncertainty.fisher_information(cal, y, 2.0), args.repeat, 50)
    pred = timed(
        lambda: uncertainty.predicted_heading_error(cal, y, 2.0, attitudes="level"),
        args.repeat,
        50,
    )
    doc["uncertainty"] = {
        "fisher_information_median_ms": statistics.median(fisher) * 1e3,
        "predicted_heading_error_median_ms": statistics.median(pred) * 1e3,
        "goal_ms": 2.0,
    }
    doc["meets_goals"] = bool(
        doc["uncertainty"]["fisher_information_median_ms"] < 2.0
        and doc["uncertainty"]["predicted_heading_error_median_ms"] < 2.0
    )
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
