"""The gyro form on real hand-held recordings: uncorrected, with the time offset estimate
(``estimate_time_offset``, the default) and with the joint gyro bias and time offset
estimate (``estimate_gyro_bias_and_offset``). One JSON doc.

For each recording with a reference (``magfit.io.datasets.data_dir``): ``quadric`` on the
calibration window, then the gyro-form rotation ``uncorrected``, ``offset`` (default) and
``bias_and_offset``; the
ellipsoid mismatch between the gyro solution and the magnitude fit (the alignment gate
refuses > 1 %), the rotation, its consistency between lags, and the azimuth RMSE on the
test recordings for the SPD frame and for each rotated calibration. Then the user's path,
``magfit.fit(rec, "aligned", source="gyro")`` without and with ``gyro_bias=True``: the
frame it returns (``"aligned"`` when the rotation passed the gates), its message, its
time, and the azimuth RMSE on the tests.

Run: ``python benchmarks/bench_gyro_align.py`` (about a minute).
"""

from __future__ import annotations

import json
import sys
import time
import warnings

import numpy as np

import magfit
from magfit.analysis.evaluate import evaluate
from magfit.attitude.align import gyro_alignment
from magfit.core.errors import InputError
from magfit.io.datasets import data_dir

CASES = [
    (
        "tyrex/calib_mag_Nexus5_d1.csv.gz",
        None,
        [
            ("tyrex/Thibaud_Nexus5_NoDist_AR.csv.gz", None),
            ("tyrex/Thibaud_Nexus5_NoDist_Texting.csv.gz", None),
        ],
        "y",
    ),
    (
        "broad/07_undisturbed_fast_rotation_B.csv.gz",
        "0:60",
        [("broad/07_undisturbed_fast_rotation_B.csv.gz", "60:1000")],
        "x",
    ),
]


def main() -> int:
    try:
        root = data_dir()
    except InputError as exc:
        json.dump({"skipped": str(exc)}, sys.stdout)
        return 0
    out = {}
    for calib, window, tests, forward in CASES:
        rec = magfit.read_csv(root / calib, time_range=window)
        cal = magfit.fit(rec, "quadric")
        recs = [magfit.read_csv(root / p, time_range=r) for p, r in tests]

        def azimuth(c: magfit.Calibration, recs=recs, forward=forward) -> list:
            return [evaluate(c, r, world="enu", forward=forward).azimuth_rmse_deg for r in recs]

        row = {"spd_azimuth_rmse_deg": azimuth(cal)}
        for name, estimate, offset in (
            ("uncorrected", False, False),
            ("offset", False, True),
            ("bias_and_offset", True, True),
        ):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                al = gyro_alignment(
                    cal, rec.mag, rec.gyr, rec.t, estimate_bias=estimate, estimate_offset=offset
                )
            rotated = cal.replace(
                soft_iron_matrix=al.rotation @ cal.soft_iron_matrix, frame="aligned"
            )
            row[name] = {
                "shape_mismatch": al.extra["shape_mismatch"],
                "rotation_deg": float(np.linalg.norm(al.rotation_vector_deg)),
                "rotation_consistency_deg": float(np.max(al.rotation_std_deg)),
                "azimuth_rmse_deg": azimuth(rotated),
                **{
                    k: al.extra[k]
                    for k in ("gyro_bias", "time_offset_s", "residual_before", "residual_after")
                    if k in al.extra
                },
            }
        # the user's path: ``aligned`` with the gyro form and its option ``gyro_bias``
        for name, estimate in (("aligned_plain", False), ("aligned_gyro_bias", True)):
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fitted = magfit.fit(rec, "aligned", source="gyro", gyro_bias=estimate)
            row[name] = {
                "seconds": round(time.perf_counter() - start, 3),
                "frame": fitted.frame,
                "message": fitted.message,
                "azimuth_rmse_deg": azimuth(fitted),
            }
        out[f"{calib} {window or 'all'}"] = row
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
