r"""Random scenarios nobody tuned for, and how ``auto`` does on them (docs/model-choice.md).

:func:`random_scenario` draws one calibration recording from a seeded distribution that
covers what users meet:

* **direction coverage** — full hand-held tumble, i.i.d. uniform attitudes, caps of the
  sphere (tilt of the body z axis up to 35–150°, smooth motion) and near-planar motion
  (yaw turns with 1–8° of tilt wobble);
* **N** 300–3,000 samples (log-uniform), 50 Hz;
* **noise** 0.2–1.5 % of F, F 250–650 mG, quantisation on half the scenarios;
* **inclination** ±72° (both hemispheres), any declination;
* **soft iron** with eigenvalues 0.7–1.35 and a 0–6° rotational part, hard iron up to
  1.5 F, a 0–3° magnetometer-to-accelerometer misalignment; one scenario in ten is
  **already calibrated** (identity scale, zero offset, rotation below 0.5°);
* **disturbed samples** 0–6 %, in 1–4 bursts in time (a vector of 5–40 % of F);
* **inertial data** (accelerometer + gyro, with hand accelerations on tumbles) on 70 % of
  the scenarios, none on the rest.

:func:`heading_rmse` is the random-attitude heading RMSE of a calibration against the
truth (300 uniform attitudes, the scenario's noise, true down vector, the constant
offset removed as in (H4)). :func:`run_scenario` fits ``auto`` and the fixed methods on one
scenario, with and without field information, and returns the numbers that
``benchmarks/bench_generalisation.py`` aggregates.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from magfit.analysis.diagnostics import assess
from magfit.core.calibration import Calibration
from magfit.core.errors import MagfitError
from magfit.core.recording import Recording
from magfit.methods.auto import identity_calibration
from magfit.methods.fitting import fit
from magfit.studies.simulate import (
    GRAVITY,
    SensorModel,
    Trajectory,
    hand_trajectory,
    record,
    smooth_noise,
)

__all__ = [
    "FIXED_METHODS",
    "heading_rmse",
    "random_scenario",
    "run_scenario",
    "trajectory_from_rotations",
]

#: The fixed methods ``auto`` is compared with (best in hindsight per scenario); "identity"
#: is the raw data unchanged.
FIXED_METHODS = (
    "identity",
    "sphere",
    "nxp7",
    "quadric",
    "li-griffiths",
    "robust-quadric",
    "ml",
    "aligned",
)

COVERAGES = ("tumble", "uniform", "cap", "near-planar")
_COVERAGE_P = (0.35, 0.15, 0.3, 0.2)
SAMPLE_RATE = 50.0


def _smooth(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d

    x = gaussian_filter1d(rng.normal(size=n), sigma=max(sigma, 1e-3), mode="wrap")
    return x / max(float(np.std(x)), 1e-12)


def trajectory_from_rotations(
    rot: Rotation, sample_rate: float, lin_acc: np.ndarray | None = None
) -> Trajectory:
    r"""A :class:`~magfit.studies.simulate.Trajectory` through given attitudes.

    Parameters
    ----------
    rot : Rotation
        N body → world attitudes.
    sample_rate : float
        Hz.
    lin_acc : ndarray, shape (N, 3), optional
        World linear acceleration, m/s² (default zero).

    Returns
    -------
    Trajectory
        Body rates from consecutive attitudes, ``(R_kᵀ R_{k+1})`` as a rotation vector per
        sample interval (the last rate repeats).
    """
    n = len(rot)
    dt = 1.0 / sample_rate
    rel = (rot[:-1].inv() * rot[1:]).as_rotvec() / dt
    rate = np.vstack([rel, rel[-1:]]) if n > 1 else np.zeros((1, 3))
    acc = np.zeros((n, 3)) if lin_acc is None else lin_acc
    return Trajectory(np.arange(n) * dt, rot, rate, acc)


def _cap_rotations(rng: np.random.Generator, n: int, max_tilt_deg: float) -> Rotation:
    """Smooth motion whose body z axis stays within ``max_tilt_deg`` of the vertical."""
    turns = rng.uniform(1.0, 4.0)
    yaw = np.cumsum(np.abs(1.0 + 0.7 * _smooth(rng, n, n / 20))) / n * 2 * math.pi * turns
    tilt = math.radians(max_tilt_deg) * (0.5 + 0.5 * np.tanh(_smooth(rng, n, n / 25)))
    azi = np.cumsum(_smooth(rng, n, n / 30)) / n * 2 * math.pi * rng.uniform(0.5, 3.0)
    axis = np.column_stack([np.cos(azi), np.sin(azi), np.zeros(n)])
    start = Rotation.from_euler("z", rng.uniform(0, 2 * math.pi))
    return (
        start * Rotation.from_euler("z", yaw[:, None]) * Rotation.from_rotvec(axis * tilt[:, None])
    )


def _planar_rotations(rng: np.random.Generator, n: int, tau_deg: float) -> Rotation:
    turns = rng.uniform(1.0, 3.0)
    yaw = np.cumsum(np.abs(1.0 + 0.5 * _smooth(rng, n, n / 20))) / n * 2 * math.pi * turns
    tilt = np.radians(tau_deg) * np.column_stack([_smooth(rng, n, n / 40), _smooth(rng, n, n / 40)])
    return Rotation.from_euler("z", yaw[:, None]) * Rotation.from_euler("xy", tilt)


def _tumble_rotations(rng: np.random.Generator, n: int) -> Rotation:
    return hand_trajectory(rng, n, sample_rate=SAMPLE_RATE, hand_acc=0.0).rotation


def _soft_iron(rng: np.random.Generator, calibrated: bool) -> tuple[np.ndarray, float]:
    if calibrated:
        angle = rng.uniform(0.0, 0.5)
        scale = np.diag(1.0 + rng.uniform(-0.003, 0.003, 3))
    else:
        angle = rng.uniform(0.0, 6.0)
        q = Rotation.random(random_state=rng).as_matrix()
        scale = q @ np.diag(rng.uniform(0.7, 1.35, 3)) @ q.T
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rot = Rotation.from_rotvec(math.radians(angle) * axis).as_matrix()
    return rot @ scale, angle


def random_scenario(
    rng: np.random.Generator, index: int = 0
) -> tuple[Recording, SensorModel, dict]:
    r"""One random calibration recording (module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness.
    index : int
        Stored in the description.

    Returns
    -------
    recording : Recording
        Raw mG samples, 50 Hz, with ``acc``/``gyr`` when drawn (``None`` otherwise).
    sensor : SensorModel
        The truth (``sensor.calibration()`` is the oracle).
    params : dict
        The drawn parameters (plain JSON).
    """
    coverage = str(rng.choice(COVERAGES, p=_COVERAGE_P))
    n = round(math.exp(rng.uniform(math.log(300), math.log(3000))))
    f = rng.uniform(250.0, 650.0)
    noise_frac = rng.uniform(0.002, 0.015)
    inc = rng.uniform(-72.0, 72.0)
    calibrated = bool(rng.random() < 0.1)
    matrix, rot_deg = _soft_iron(rng, calibrated)
    offset = np.zeros(3) if calibrated else rng.uniform(-1.5, 1.5, 3) * f
    mis = np.zeros(3) if calibrated else rng.normal(size=3) * rng.uniform(0.0, 3.0) / math.sqrt(3)
    inertial = bool(rng.random() < 0.7)
    disturbed = rng.uniform(0.0, 0.06) if rng.random() < 0.6 else 0.0
    extra: dict = {}
    if coverage == "tumble":
        rot = _tumble_rotations(rng, n)
        lin = None
        if inertial:
            lin = smooth_noise(rng, n, 5.0, rng.uniform(0.0, 1.0))
    elif coverage == "uniform":
        rot, lin = Rotation.random(n, random_state=rng), None
    elif coverage == "cap":
        extra["max_tilt_deg"] = float(rng.uniform(35.0, 150.0))
        rot, lin = _cap_rotations(rng, n, extra["max_tilt_deg"]), None
    else:
        extra["tau_deg"] = float(rng.uniform(1.0, 8.0))
        rot, lin = _planar_rotations(rng, n, extra["tau_deg"]), None
    traj = trajectory_from_rotations(rot, SAMPLE_RATE, lin)
    sensor = SensorModel(
        field_strength=f,
        inclination_deg=inc,
        declination_deg=rng.uniform(-20.0, 20.0),
        native_matrix=matrix,
        native_offset=offset,
        misalignment_deg=mis,
        mag_noise=noise_frac * f,
        lsb=(f / 500.0) if rng.random() < 0.5 else 0.0,
        clip=math.inf,
        acc_noise=0.0035 * GRAVITY,
    )
    rec = record(traj, sensor, rng, source=f"generalisation-{index}")
    mag = rec.mag.copy()
    bursts = []
    if disturbed > 0:
        k = int(rng.integers(1, 5))
        total = max(1, round(disturbed * n))
        for length in np.diff(np.linspace(0, total, k + 1).round().astype(int)):
            if length <= 0:
                continue
            start = int(rng.integers(0, max(1, n - length)))
            v = rng.normal(size=3)
            v *= rng.uniform(0.05, 0.4) * f / np.linalg.norm(v)
            mag[start : start + length] += v
            bursts.append([start, int(start + length)])
    rec = replace(
        rec,
        mag=mag,
        acc=rec.acc if inertial else None,
        # i.i.d. attitudes have no meaningful rate between samples: no gyro then
        gyr=rec.gyr if inertial and coverage != "uniform" else None,
        quat=None,
        ref_valid=None,
        extra={},
    )
    params = {
        "index": index,
        "coverage": coverage,
        "n": n,
        "field_strength": f,
        "noise_percent": 100 * noise_frac,
        "inclination_deg": inc,
        "already_calibrated": calibrated,
        "soft_iron_rotation_deg": rot_deg,
        "misalignment_deg": float(np.linalg.norm(mis)),
        "inertial": inertial,
        "disturbed_percent": 100 * sum(b - a for a, b in bursts) / n,
        **extra,
    }
    return rec, sensor, params


def heading_rmse(
    cal: Calibration | None, sensor: SensorModel, rng: np.random.Generator, n: int = 300
) -> float:
    r"""Random-attitude heading RMSE (deg) of ``cal`` on ``sensor`` (module docstring).

    ``inf`` when ``cal`` is ``None`` or unsuccessful. The same ``rng`` state gives the same
    test set, so call it with a fresh generator of one seed for every calibration compared.
    """
    if cal is None or not cal.success:
        return math.inf
    rot = Rotation.random(n, random_state=rng)
    h = rot.inv().apply(sensor.field_world)
    raw = (h @ sensor.misalignment.T) @ sensor.native_matrix.T + sensor.native_offset
    raw = raw + rng.normal(scale=sensor.mag_noise, size=raw.shape)
    d = rot.inv().apply([0.0, 0.0, -1.0])
    m = cal.apply(raw)

    def azimuth(v: np.ndarray) -> np.ndarray:
        e = np.cross(d, v)
        north = np.cross(e, d)
        return np.arctan2(e[:, 0], north[:, 0])

    err = np.angle(np.exp(1j * (azimuth(m) - azimuth(h))))
    err = np.angle(np.exp(1j * (err - np.angle(np.mean(np.exp(1j * err))))))
    return float(np.degrees(np.sqrt(np.mean(err * err))))


def _fit(rec: Recording, method: str, field_info: bool, sensor: SensorModel) -> Calibration | None:
    kwargs: dict = {}
    if field_info:
        kwargs = {
            "field_strength": sensor.field_strength,
            "inclination": math.radians(sensor.inclination_deg),
        }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            if method == "identity":
                return identity_calibration(rec.mag, kwargs.get("field_strength", 1.0))
            if method == "aligned" and rec.acc is None and rec.gyr is None:
                return None
            return fit(rec, method, **kwargs)
        except (MagfitError, ValueError, np.linalg.LinAlgError):
            return None


def run_scenario(seed: int, index: int) -> dict:
    r"""Fit ``auto`` and :data:`FIXED_METHODS` on scenario ``index`` of ``seed``.

    Returns
    -------
    dict
        ``params`` (:func:`random_scenario`), ``oracle_deg``, and per mode (``"field"``:
        F and inclination given; ``"nofield"``: neither) ``auto_deg``, ``auto_model``,
        ``auto_success``, ``fixed_deg`` (method → deg, ``None`` when it failed),
        ``best_fixed``, ``verdict`` and ``predicted_deg``.
    """
    ss = np.random.SeedSequence([seed, index])
    gen_seed, test_seed = ss.spawn(2)
    rec, sensor, params = random_scenario(np.random.default_rng(gen_seed), index)

    def err(cal: Calibration | None) -> float:
        return heading_rmse(cal, sensor, np.random.default_rng(test_seed))

    out: dict = {"params": params, "oracle_deg": err(sensor.calibration())}
    fixed_cache: dict = {}
    for mode, info in (("field", True), ("nofield", False)):
        fixed = {}
        for m in FIXED_METHODS:
            key = (m, info if m in ("aligned",) else None)
            if key not in fixed_cache:
                fixed_cache[key] = err(_fit(rec, m, info, sensor))
            fixed[m] = fixed_cache[key]
        cal = _fit(rec, "auto", info, sensor)
        a = err(cal)
        verdict, predicted, frame_determined, hard_failure = None, None, None, None
        if cal is not None and cal.success:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    q = assess(
                        cal,
                        rec,  # as `magfit fit` does: time stamps, accelerometer and gyro
                        inclination=math.radians(sensor.inclination_deg) if info else None,
                    )
                verdict = q.verdict
                predicted = q.metrics.get("predicted_heading_error_deg")
                frame_determined = q.metrics.get("frame_determined")
                hard_failure = bool(q.failures)
            except (MagfitError, ValueError, np.linalg.LinAlgError):
                pass
        finite = {k: v for k, v in fixed.items() if math.isfinite(v)}
        best = min(finite, key=finite.get) if finite else None
        auto_info = cal.diagnostics.get("auto", {}) if cal is not None else {}
        out[mode] = {
            "auto_deg": a if math.isfinite(a) else None,
            "auto_success": bool(cal is not None and cal.success),
            "auto_model": auto_info.get("choice", {}).get("model"),
            "auto_aligned": auto_info.get("choice", {}).get("aligned"),
            "fixed_deg": {k: (v if math.isfinite(v) else None) for k, v in fixed.items()},
            "best_fixed": best,
            "best_fixed_deg": finite[best] if best else None,
            "verdict": verdict,
            "predicted_deg": None
            if predicted is None or not math.isfinite(float(predicted))
            else float(predicted),
            "frame_determined": frame_determined,
            "hard_failure": hard_failure,
        }
    return out
