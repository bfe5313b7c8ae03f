"""Nothing changes numerically: every method against the results saved in baseline.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import magfit
from regression import cases

BASELINE = json.loads((Path(__file__).parent / "baseline.json").read_text())
RTOL = 1e-9


def _close(got, want, name: str, method: str) -> None:
    got, want = np.asarray(got, float), np.asarray(want, float)
    scale = max(float(np.max(np.abs(want))), 1e-300)
    err = float(np.max(np.abs(got - want))) / scale
    assert err <= RTOL, f"{method}: {name} moved by {err:.3g} relative"


def _check(rec, case: str) -> None:
    saved = BASELINE[case]
    assert sorted(saved) == sorted(magfit.available_methods(include_aliases=True))
    for method, want in saved.items():
        got = cases.result(rec, method)
        if "error" in want:
            assert got == want, method
            continue
        assert got["success"] == want["success"] and got["frame"] == want["frame"], method
        _close(got["offset"], want["offset"], "offset", method)
        _close(got["matrix"], want["matrix"], "matrix", method)
        _close(got["field_strength"], want["field_strength"], "field_strength", method)
        if math.isfinite(want["residual_rms"]):
            _close(got["residual_rms"], want["residual_rms"], "residual_rms", method)


@pytest.mark.parametrize("case", [c[0] for c in cases.SIMULATED])
def test_simulated_results_are_unchanged(case):
    _check(cases.simulated(case), case)


def test_real_recording_results_are_unchanged(data_dir):
    _check(cases.real(data_dir), cases.REAL[0])
