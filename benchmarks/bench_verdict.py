"""Predicted heading error and verdict of ``assess`` against the measured error (JSON).

Random scenarios (seeded; ``--seeds 1 2`` by default, never the seed 0 the inadequacy gain
was looked at on): hand-held tumbling or i.i.d. attitudes restricted to a cap of the
sphere (coverage), N 300-3000, noise 0.2-1.5 % of F, inclination ±72°, soft iron with a
0-6° rotational part, 0-6 % disturbed samples, an accelerometer (a gyro too on the
hand-held ones), and a method drawn from quadric, sphere, nxp7, ml, robust-quadric and
auto (model mismatch for the simpler ones).

Measured error: the random-attitude heading RMSE of the fitted calibration on 500 noisy
raw samples of the true sensor, in the calibration's own frame against the body frame (the
heading a user gets: a rotation the fit leaves uncorrected counts; the test noise is the
sensor's). Oracle: the true calibration on the same samples (the noise floor).

Reported per seed: the share of scenarios whose prediction is within a factor 2 of the
measured value, the verdict confusion against the measured error (> 3°: bad; ≤ 1.5° and
≤ 1.5× the oracle: good), and the median predicted/measured ratio.

Run: ``python benchmarks/bench_verdict.py [--n 100] [--seeds 1 2]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

import magfit
from magfit.analysis.diagnostics import assess
from magfit.core.calibration import Calibration
from magfit.studies.generalisation import trajectory_from_rotations
from magfit.studies.simulate import hand_trajectory

METHODS = ("quadric", "sphere", "nxp7", "ml", "robust-quadric", "auto")


def _soft_iron(rng: np.random.Generator, rot_deg: float) -> np.ndarray:
    a = rng.normal(scale=0.12, size=(3, 3))
    sym = np.eye(3) + 0.5 * (a + a.T)
    w, v = np.linalg.eigh(sym)
    sym = (v * np.clip(w, 0.6, 1.5)) @ v.T
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return Rotation.from_rotvec(math.radians(rot_deg) * axis).as_matrix() @ sym


def _attitudes(rng: np.random.Generator, n: int, kind: str, cap_deg: float) -> Rotation:
    """Body → world attitudes; the field directions cover a cap of half-angle ``cap_deg``."""
    if kind == "hand":
        rots = hand_trajectory(rng, n).rotation
    else:
        rots = Rotation.random(n, random_state=rng)
    if cap_deg >= 180:
        return rots
    # fold attitudes into a cap: shrink each rotation vector's angle
    vec = rots.as_rotvec()
    return Rotation.from_rotvec(vec * (math.radians(cap_deg) / math.pi))


def scenario(rng: np.random.Generator) -> dict:
    n = int(rng.integers(300, 3001))
    f = 500.0
    noise = float(rng.uniform(0.002, 0.015)) * f
    inc = math.radians(float(rng.uniform(-72, 72)))
    rot_deg = float(rng.uniform(0, 6))
    t_mat = _soft_iron(rng, rot_deg)
    offset = rng.normal(scale=0.6 * f, size=3)
    kind = str(rng.choice(["hand", "iid"]))
    cap = float(rng.choice([180, 180, 120, 90, 60]))
    disturbed = float(rng.choice([0.0, 0.0, 0.02, 0.06]))
    method = str(rng.choice(METHODS))
    rots = _attitudes(rng, n, kind, cap)
    m_n = f * np.array([math.cos(inc), 0.0, math.sin(inc)])
    h = rots.inv().apply(m_n)
    down = rots.inv().apply([0.0, 0.0, 1.0])
    raw = h @ t_mat.T + offset + rng.normal(scale=noise, size=(n, 3))
    k = int(disturbed * n)
    if k:
        idx = rng.choice(n, k, replace=False)
        d = rng.normal(size=(k, 3))
        raw[idx] += 0.25 * f * d / np.linalg.norm(d, axis=1, keepdims=True)
    acc = 9.81 * down
    # a gyro on the hand-held recordings (body rates between successive attitudes); i.i.d.
    # attitudes have no meaningful rate, so none there
    gyr = trajectory_from_rotations(rots, 100.0).rate if kind == "hand" else None
    rec = magfit.Recording(mag=raw, t=np.arange(n) / 100.0, acc=acc, gyr=gyr)
    truth = Calibration(offset, np.linalg.inv(t_mat) / f, field_strength=1.0)
    return {
        "rec": rec,
        "truth": truth,
        "inclination": inc,
        "noise": noise,
        "method": method,
        "desc": {
            "n": n,
            "noise_percent": 100 * noise / f,
            "inclination_deg": math.degrees(inc),
            "rotation_deg": rot_deg,
            "trajectory": kind,
            "cap_deg": cap,
            "disturbed_share": disturbed,
            "method": method,
        },
    }


def measured_error(cal: Calibration, truth: Calibration, inc: float, noise: float, rng) -> float:
    """Random-attitude heading RMSE (deg) of ``cal`` on noisy samples of ``truth``.

    Both in their own frames: ``truth`` maps the raw samples to the body frame.
    """
    rots = Rotation.random(500, random_state=rng)
    m_n = np.array([math.cos(inc), 0.0, math.sin(inc)])
    h = rots.inv().apply(m_n)
    d = rots.inv().apply([0.0, 0.0, 1.0])
    y = truth.hard_iron_offset + np.linalg.solve(truth.soft_iron_matrix, h.T).T
    y = y + rng.normal(scale=noise, size=y.shape)
    out = []
    for c in (cal, truth):
        m = c.apply(y)
        h_h = h - d * np.einsum("ij,ij->i", d, h)[:, None]
        err = np.arctan2(np.einsum("ij,ij->i", np.cross(d, h), m), np.einsum("ij,ij->i", h_h, m))
        out.append(float(np.degrees(np.sqrt(np.mean(err**2)))))
    return out[0], out[1]


def run(seed: int, n: int, rows_out: bool = False) -> dict:
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        sc = scenario(rng)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                cal = magfit.fit(sc["rec"], sc["method"], inclination=sc["inclination"])
            except magfit.MagfitError:
                continue
            if not cal.success:
                continue
            q = assess(cal, sc["rec"], inclination=sc["inclination"])
        meas, oracle = measured_error(
            cal, sc["truth"], sc["inclination"], sc["noise"], np.random.default_rng(seed + 7)
        )
        rows.append(
            {
                **sc["desc"],
                "measured_deg": meas,
                "oracle_deg": oracle,
                "predicted_deg": q.predicted_heading_error_deg,
                "verdict": q.verdict,
                "hard_failures": q.failures,
            }
        )
    pred = np.array([r["predicted_deg"] for r in rows])
    meas = np.array([r["measured_deg"] for r in rows])
    orac = np.array([r["oracle_deg"] for r in rows])
    ratio = pred / meas
    within2 = np.isfinite(ratio) & (ratio <= 2) & (ratio >= 0.5)
    verdict = np.array([r["verdict"] for r in rows])
    bad = meas > 3.0
    fine = (meas <= 1.5) & (meas <= 1.5 * orac)
    confusion = {
        v: {
            "measured>3deg": int(np.sum((verdict == v) & bad)),
            "measured<=1.5deg_and_<=1.5x_oracle": int(np.sum((verdict == v) & fine)),
            "other": int(np.sum((verdict == v) & ~bad & ~fine)),
        }
        for v in ("good", "poor", "insufficient")
    }
    out = {
        "seed": seed,
        "scenarios": len(rows),
        "within_factor_2_share": float(np.mean(within2)),
        "median_predicted_over_measured": float(np.median(ratio[np.isfinite(ratio)])),
        "good_where_measured_above_3deg": int(np.sum((verdict == "good") & bad)),
        "good_share_of_fine": float(np.mean(verdict[fine] == "good")) if fine.any() else None,
        "confusion": confusion,
        "worst_underprediction": sorted(
            (r for r in rows if r["predicted_deg"] < 0.5 * r["measured_deg"]),
            key=lambda r: r["predicted_deg"] / r["measured_deg"],
        )[:5],
    }
    if rows_out:
        out["rows"] = rows
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="scenarios per seed (default 100)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rows", action="store_true", help="include every scenario's row")
    args = ap.parse_args(argv)
    out = {"per_seed": [run(s, args.n, args.rows) for s in args.seeds]}
    json.dump(out, sys.stdout, indent=1, default=float)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
