# Gyro-referenced heading error of sunsided's rotate-ccw-around-z-pointing-up (z up):
# the compass heading must follow -∫ gz dt; a constant offset and a gyro-bias drift are fitted out.
import warnings

import numpy as np
from scipy.integrate import cumulative_trapezoid

import magfit
from magfit.attitude.heading import tilt_compensated_heading
from magfit.io import datasets
from magfit.studies.compare import default_methods

warnings.simplefilter("ignore")
calib = datasets.load("sunsided", "full-sphere")
rec = datasets.load("sunsided", "rotate-ccw-around-z-pointing-up")
gyro_heading = -cumulative_trapezoid(rec.gyr[:, 2], rec.t, initial=0.0)  # deg/s -> deg
design = np.column_stack([np.ones(len(rec)), rec.t])
print(f"{'method':<14} {'rms deg':>8} {'max deg':>8} {'gyro bias deg/s':>16}")
for method in ["before", *default_methods()]:
    try:
        mag = rec.mag if method == "before" else magfit.fit(calib, method).apply(rec.mag)
    except magfit.MagfitError as exc:
        print(f"{method:<14} failed: {exc}")
        continue
    psi = np.degrees(np.unwrap(tilt_compensated_heading(mag, rec.acc, gravity_sign=-1)))
    diff = psi - gyro_heading
    coef, *_ = np.linalg.lstsq(design, diff, rcond=None)
    err = diff - design @ coef
    rms, worst = np.sqrt(np.mean(err**2)), np.abs(err).max()
    print(f"{method:<14} {rms:8.2f} {worst:8.1f} {coef[1]:16.2f}")
