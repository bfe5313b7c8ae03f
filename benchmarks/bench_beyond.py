"""Accuracy of ``auto``/``aligned`` beyond the paper, as ratios to the oracle (one JSON doc).

Scenarios (``magfit.studies.simulate``; oracle = the true calibration on the same test data):

* ``cb-hand`` / ``cb-uniform``: the paper's "C and b" case (Tests 1-2, 2-2) with hand-held
  (gyro) or i.i.d. static (accelerometer) calibration data;
* ``outliers``: ``cb-uniform`` with 5 % of the calibration samples disturbed by 25 % of F;
* ``planar-3``: near-planar calibration, tilt s.d. 3°, "b" distortion, inclination given;
* predicted (eq. F3, ``magfit.analysis.uncertainty``) vs Monte-Carlo calibration-induced heading
  error of ``quadric`` (SPD frame, noise-free test attitudes) on ``paper-cb``,
  ``paper-cb-uniform``, ``planar-15`` and ``planar-5``, level and random test attitudes;
* real recordings: tyrex d1 → Thibaud walks (forward y), BROAD 32/34 (fit 45–70 s, test
  72–95 s): azimuth RMSE of ``auto`` minus ``quadric``.

Run: ``python benchmarks/bench_beyond.py [--runs N]`` (default 5 seeds per scenario).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import magfit
from magfit.analysis.evaluate import evaluate
from magfit.studies.simulate import planar_trajectory, record, simulate_scenario

MAGNITUDE_ONLY = ["quadric", "sphere", "nxp10", "li-griffiths", "ml", "magical", "nls-full"]
INC = math.radians(53.70)


def _heading(cal, sc) -> list[float]:
    return [
        evaluate(cal, sc.recordings[t], world="enu").heading_rmse_deg for t in ("test1", "test2")
    ]


def _disturb(rec, share: float, size: float, rng) -> magfit.Recording:
    mag = rec.mag.copy()
    idx = rng.choice(len(mag), int(share * len(mag)), replace=False)
    d = rng.normal(size=(len(idx), 3))
    mag[idx] += size * d / np.linalg.norm(d, axis=1, keepdims=True)
    return magfit.Recording(mag=mag, t=rec.t, acc=rec.acc, gyr=rec.gyr, unit=rec.unit)


def simulated(runs: int) -> dict:
    methods = ["auto", "aligned"] + [m for m in MAGNITUDE_ONLY if m in magfit.available_methods()]
    out = {}
    for name in ("cb-hand", "cb-uniform", "outliers", "planar-3"):
        rows = {m: [] for m in ["oracle", *methods]}
        for seed in range(runs):
            base = "paper-cb" if name == "cb-hand" else "paper-cb-uniform"
            if name == "planar-3":
                base = "planar-2"
            sc = simulate_scenario(base, seed=seed)
            calib = sc.recordings["calib"]
            if name == "outliers":
                calib = _disturb(calib, 0.05, 0.25 * 507.7, np.random.default_rng(1000 + seed))
            if name == "planar-3":
                traj = planar_trajectory(np.random.default_rng(100 + seed), 3.0)
                calib = record(traj, sc.truth.sensor, np.random.default_rng(200 + seed))
            rows["oracle"].append(_heading(sc.truth.calibration(), sc))
            for m in methods:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        cal = magfit.fit(calib, m, inclination=INC)
                        rows[m].append(_heading(cal, sc) if cal.success else [math.nan] * 2)
                    except magfit.MagfitError:
                        rows[m].append([math.nan, math.nan])
        oracle = np.array(rows["oracle"])
        res = {"oracle_deg": np.median(oracle, axis=0).tolist()}
        for m in methods:
            arr = np.array(rows[m])
            ratio = arr / oracle
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-failed columns → null
                res[m] = {
                    "median_deg": np.nanmedian(arr, axis=0).tolist(),
                    "median_ratio": np.nanmedian(ratio, axis=0).tolist(),
                    "worst_ratio": np.nanmax(ratio, axis=0).tolist(),
                    "failed_runs": int(np.sum(np.isnan(arr[:, 0]))),
                }
        out[name] = res
    return out


def _calibration_error_deg(cal, ref, rots) -> float:
    """Heading RMSE (deg) that ``cal`` adds at attitudes ``rots``: noise-free samples of
    ``ref`` (both in the SPD frame, i.e. the 9 identifiable parameters are compared)."""
    m_n = np.array([math.cos(INC), 0.0, math.sin(INC)])
    h = rots.inv().apply(m_n)
    d = rots.inv().apply([0.0, 0.0, 1.0])
    y = ref.hard_iron_offset + np.linalg.solve(ref.soft_iron_matrix, h.T).T
    m = cal.apply(y)
    h_h = h - d * np.einsum("ij,ij->i", d, h)[:, None]
    err = np.arctan2(np.einsum("ij,ij->i", np.cross(d, h), m), np.einsum("ij,ij->i", h_h, m))
    return float(np.degrees(np.sqrt(np.mean(err**2))))


def predicted_vs_mc(runs: int) -> dict:
    """F3 prediction (uncertainty.py) vs Monte Carlo of ``quadric`` on the paper's scenarios."""
    from magfit.analysis.diagnostics import predicted_error
    from magfit.analysis.uncertainty import attitude_set

    out = {}
    n_mc = max(runs * 6, 30)
    for name in ("paper-cb", "paper-cb-uniform", "planar-15", "planar-5"):
        res = {}
        ref = simulate_scenario(name, seed=0).truth.calibration().as_frame("spd")
        for att in ("level", "random"):
            rots = attitude_set(att)
            mc, pred = [], []
            for seed in range(n_mc):
                calib = simulate_scenario(name, seed=seed).recordings["calib"]
                cal = magfit.fit(calib, "quadric").as_frame("spd")
                pred.append(predicted_error(cal, calib.mag, inclination=INC, attitudes=att))
                mc.append(_calibration_error_deg(cal, ref, rots))
            mc_rms = float(np.sqrt(np.mean(np.square(mc))))
            res[att] = {
                "monte_carlo_deg": mc_rms,
                "predicted_deg": float(np.median(pred)),
                "ratio": float(np.median(pred) / mc_rms),
            }
        res["runs"] = n_mc
        out[name] = res
    return out


def real() -> dict:
    root = Path(__file__).resolve().parents[1].parent / "shared" / "data"
    out = {}
    if not root.is_dir():
        return {"skipped": f"no data at {root}"}
    pairs = [
        ("tyrex/calib_mag_Nexus5_d1.csv.gz", None, f"tyrex/{w}.csv.gz", None, "y")
        for w in ("Thibaud_Nexus5_NoDist_AR", "Thibaud_Nexus5_NoDist_Texting")
    ] + [
        (f"broad/{b}.csv.gz", "45:70", f"broad/{b}.csv.gz", "72:95", "x")
        for b in ("32_disturbed_attached_magnet_1cm", "34_disturbed_attached_magnet_3cm")
    ]
    for calib_path, fit_range, test_path, test_range, fwd in pairs:
        calib = magfit.read_csv(root / calib_path, time_range=fit_range)
        test = magfit.read_csv(root / test_path, time_range=test_range)
        row = {}
        for m in ("quadric", "auto", "aligned"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cal = magfit.fit(calib, m)
            ev = evaluate(cal, test, world="enu", forward=fwd)
            row[m] = {
                "azimuth_rmse_deg": ev.azimuth_rmse_deg,
                "heading_rmse_deg": ev.heading_rmse_deg,
                "frame": cal.frame,
            }
            if m == "auto":
                row[m]["choice"] = cal.diagnostics["auto"]["choice"]
        row["auto_minus_quadric_azimuth_deg"] = (
            row["auto"]["azimuth_rmse_deg"] - row["quadric"]["azimuth_rmse_deg"]
        )
        out[Path(test_path).name.split(".")[0]] = row
    return out


def _clean(value):
    """NaN/inf → None so that the output is strict JSON."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    doc = {
        "runs": args.runs,
        "simulated": simulated(args.runs),
        "predicted_vs_monte_carlo": predicted_vs_mc(args.runs),
        "real": real(),
    }
    doc["elapsed_s"] = time.perf_counter() - t0
    sys.stdout.write(json.dumps(_clean(doc), indent=2, allow_nan=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
