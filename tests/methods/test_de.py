"""Differential evolution (docs/theory.md §10.2): global search, no initial value needed.

DE is slow, so the fits here use a few hundred samples and are shared between tests
through module-level fixtures.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import magfit
from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data
from magfit.core.errors import InputError

N = 300


@pytest.fixture(scope="module")
def exact_fit():
    return magfit.fit(ellipsoid_data(N, seed=11), "de", field_strength=F_MG)


def test_recovers_truth_noise_free(exact_fit):
    cal = exact_fit
    assert cal.success, cal.message
    assert cal.frame == "spd"
    assert np.abs(cal.hard_iron_offset - O_GEN).max() / F_MG < 1e-9
    sv = np.linalg.svd(cal.soft_iron_matrix @ T_GEN, compute_uv=False)
    np.testing.assert_allclose(sv, 1.0, atol=1e-9)
    np.testing.assert_allclose(cal.soft_iron_matrix, cal.soft_iron_matrix.T, atol=1e-12)


def test_reports_the_price_of_global_search(exact_fit):
    d = exact_fit.diagnostics
    # 9 parameters × popsize 10 members per generation, plus the initial population
    assert d["de_evaluations"] >= 90 * d["de_generations"]
    assert d["de_evaluations"] > 20 * d["polish_nfev"]
    assert d["nfev"] == d["de_evaluations"] + d["polish_nfev"]
    assert not any(key.endswith("time_s") for key in d)  # reproducible JSON
    assert d["seed"] == 0


def test_deterministic_for_a_seed_and_the_same_optimum_for_another(exact_fit):
    y = ellipsoid_data(N, seed=11)
    again = magfit.fit(y, "de", field_strength=F_MG)
    # equal to rounding (threaded BLAS may change the summation order between calls)
    np.testing.assert_allclose(again.hard_iron_offset, exact_fit.hard_iron_offset, rtol=1e-12)
    np.testing.assert_allclose(again.soft_iron_matrix, exact_fit.soft_iron_matrix, rtol=1e-10)
    other = magfit.fit(y, "de", field_strength=F_MG, seed=7)
    assert other.diagnostics["de_cost"] != exact_fit.diagnostics["de_cost"]  # another search
    np.testing.assert_allclose(other.hard_iron_offset, exact_fit.hard_iron_offset, atol=1e-9)


def test_polish_matters():
    # a short search without polish lands near, not on, the optimum
    cal = magfit.fit(
        ellipsoid_data(N, seed=11), "de", field_strength=F_MG, polish=False, maxiter=20
    )
    err = np.abs(cal.hard_iron_offset - O_GEN).max() / F_MG
    assert 1e-6 < err < 0.2
    assert cal.diagnostics["polish_nfev"] == 0


def test_squared_residual_reaches_method_b_minimum():
    # the global minimum of B's cost (B1) is what nls-full finds from the quadric start
    y = ellipsoid_data(N, noise=3.0, seed=12)
    de = magfit.fit(y, "de", field_strength=F_MG, residual="squared")
    b = magfit.fit(y, "nls-full", field_strength=F_MG, residual="squared")
    np.testing.assert_allclose(de.hard_iron_offset, b.hard_iron_offset, atol=1e-6 * F_MG)
    ma = de.soft_iron_matrix.T @ de.soft_iron_matrix
    mb = b.soft_iron_matrix.T @ b.soft_iron_matrix
    np.testing.assert_allclose(ma, mb, rtol=1e-6)


@pytest.mark.parametrize(
    "options, match",
    [
        ({"seed": -1}, "seed"),
        ({"popsize": 1}, "popsize"),
        ({"maxiter": 0}, "maxiter"),
        ({"residual": "abs"}, "residual"),
    ],
)
def test_bad_options(options, match):
    with pytest.raises(InputError, match=match):
        magfit.fit(ellipsoid_data(50), "de", **options)


def test_real_recording_near_quadric(data_dir):
    rec = magfit.read_csv(data_dir / "tyrex" / "calib_mag_Nexus5_d1.csv.gz", unit="uT")
    rec = rec.select(np.arange(0, len(rec), 2))  # every second sample keeps DE quick
    quad = magfit.fit(rec, "quadric", field_strength=47.0)
    cal = magfit.fit(rec, "de", field_strength=47.0)
    assert cal.success and cal.unit == "uT"
    assert np.abs(cal.hard_iron_offset - quad.hard_iron_offset).max() < 1.0  # µT
    # DE minimises the geometric residual, which the algebraic quadric does not
    assert cal.residual_rms <= quad.residual_rms * 1.0001


@pytest.mark.parametrize("seed", [0, 7])
def test_same_seed_gives_byte_identical_json(seed):
    # Two fits in one fresh process (the first loads the BLAS libraries inside the fit),
    # and two such processes. A fresh process: in a full test run a two-fit comparison in
    # the test process differed once in the 9th digit, not reproduced in isolated runs
    # (docs/performance.md, "Open: one more difference inside a long test run").
    code = (
        "import sys; sys.path.insert(0, 'tests')\n"
        "import magfit\n"
        "from helpers import F_MG, ellipsoid_data\n"
        "y = ellipsoid_data(400, noise=2.0, seed=3)\n"
        f"fits = [magfit.fit(y, 'de', field_strength=F_MG, seed={seed}) for _ in range(2)]\n"
        "sys.stdout.write(chr(30).join(cal.to_json() for cal in fits))\n"
    )
    root = Path(__file__).resolve().parents[2]
    runs = [
        subprocess.run(
            [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True
        ).stdout
        for _ in range(2)
    ]
    first, second = runs[0].split(chr(30))
    assert first == second
    assert runs[0] == runs[1]
    assert "time_s" not in first
