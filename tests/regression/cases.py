"""The fixed cases of the numerical regression test: every method on four inputs.

Three simulated scenarios (seeded) and one real recording (Tyrex Nexus 5, d1). Only the
public API is used, so the same code produced the saved results before the package was
restructured and reproduces them after.
"""

from __future__ import annotations

import warnings

import numpy as np

import magfit

#: (name, scenario, seed, rows kept): the simulated inputs.
SIMULATED = (
    ("paper-cb", "paper-cb", 1, 1200),
    ("paper-b-uniform", "paper-b-uniform", 2, 800),
    ("native", "native", 3, 800),
)
REAL = ("tyrex-d1", "tyrex", "calib_mag_Nexus5_d1")


def simulated(name: str):
    """The calibration recording of one simulated case, cut to its kept rows."""
    from magfit.studies.simulate import simulate_scenario

    _, scenario, seed, rows = next(c for c in SIMULATED if c[0] == name)
    rec = simulate_scenario(scenario, seed=seed).recordings["calib"]
    return rec.select(np.arange(rows)) if hasattr(rec, "select") else _cut(rec, rows)


def _cut(rec, rows: int):
    from dataclasses import fields, replace

    changes = {}
    for f in fields(rec):
        value = getattr(rec, f.name)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == len(rec.mag):
            changes[f.name] = value[:rows]
    return replace(rec, **changes)


def real(root):
    """The real recording (Tyrex d1), every 4th row to keep the test fast."""
    from magfit.io import datasets

    rec = datasets.load(REAL[1], REAL[2], root=root)
    return _cut_every(rec, 4)


def _cut_every(rec, step: int):
    from dataclasses import fields, replace

    n = len(rec.mag)
    changes = {}
    for f in fields(rec):
        value = getattr(rec, f.name)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == n:
            changes[f.name] = value[::step]
    return replace(rec, **changes)


def result(rec, method: str) -> dict:
    """The numbers one fit gives: offset, matrix, field, residual, success (or the error)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            cal = magfit.fit(rec, method)
        except magfit.MagfitError as exc:
            return {"error": type(exc).__name__}
    return {
        "success": bool(cal.success),
        "frame": cal.frame,
        "offset": [float(v) for v in cal.hard_iron_offset],
        "matrix": [float(v) for v in np.asarray(cal.soft_iron_matrix).ravel()],
        "field_strength": float(cal.field_strength),
        "residual_rms": float(cal.residual_rms),
    }
