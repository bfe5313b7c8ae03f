"""Method registry and the validation done by magfit.fit before any work."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import magfit
from helpers import ellipsoid_data, unit_vectors
from magfit.core.errors import DegenerateDataError, InputError, MagfitWarning
from magfit.methods.problem import planarity_index
from magfit.methods.registry import describe, resolve


def test_keys_and_aliases_listed():
    names = magfit.available_methods(include_aliases=True)
    assert {"sphere", "quadric", "A"} <= set(names)
    assert "A" not in magfit.available_methods()
    rows = {r["name"]: r for r in describe()}
    assert rows["A"]["alias_of"] == "quadric"
    assert rows["A"]["options"]["precondition"] is False
    assert "A" in rows["quadric"]["aliases"]


def test_unknown_method_lists_valid_ones():
    with pytest.raises(
        InputError, match=r"unknown method 'nope'; valid methods: .*quadric.*sphere"
    ):
        magfit.fit(ellipsoid_data(50), "nope")


def test_alias_presets_and_user_override():
    y = ellipsoid_data(200, noise=1.0)
    cal = magfit.fit(y, "A")
    assert cal.method == "quadric" and cal.options == {"precondition": False}
    assert cal.diagnostics["alias"] == "A"
    assert magfit.fit(y, "A", precondition=True).options == {"precondition": True}


@pytest.mark.parametrize(
    "options, match",
    [
        ({"bogus": 1}, "has no option 'bogus'; valid options: precondition"),
        ({"precondition": "yes"}, "must be true or false"),
    ],
)
def test_option_validation(options, match):
    with pytest.raises(InputError, match=match):
        magfit.fit(ellipsoid_data(50), "quadric", **options)


@pytest.mark.parametrize("fs", [0.0, -1.0, float("nan"), float("inf"), "1", True])
def test_field_strength_validation(fs):
    with pytest.raises(InputError, match="field_strength"):
        magfit.fit(ellipsoid_data(50), field_strength=fs)


def test_too_few_samples():
    with pytest.raises(InputError, match="needs at least 9 samples, got 8"):
        magfit.fit(ellipsoid_data(8), "quadric")
    with pytest.raises(InputError, match="needs at least 4 samples, got 3"):
        magfit.fit(ellipsoid_data(3), "sphere")


def test_identical_samples():
    with pytest.raises(DegenerateDataError, match="identical"):
        magfit.fit(np.tile([1.0, 2.0, 3.0], (100, 1)))


def _circle(n=400, tilt_deg=0.0, seed=0):
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(0, 2 * np.pi, n)
    tilt = np.deg2rad(tilt_deg) * rng.normal(size=n)
    h = np.c_[np.cos(yaw) * np.cos(tilt), np.sin(yaw) * np.cos(tilt), np.sin(tilt)]
    return h * 50 + [5.0, -3.0, 40.0]


@pytest.mark.parametrize("method", ["quadric", "A", "sphere"])
def test_exactly_planar_data_is_degenerate(method):
    with pytest.raises(DegenerateDataError, match="lie on a plane"):
        magfit.fit(_circle(), method)


def test_near_planar_warns():
    with pytest.warns(MagfitWarning, match="near-planar"):
        magfit.fit(_circle(tilt_deg=1.0), "quadric")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        magfit.fit(ellipsoid_data(300), "quadric")


def test_planarity_index_values():
    assert planarity_index(ellipsoid_data(3000, T=np.eye(3))) == pytest.approx(1.0, abs=0.1)
    assert planarity_index(_circle()) < 1e-12
    assert 0.01 < planarity_index(_circle(tilt_deg=5.0)) < 0.3


def test_fit_accepts_recording_and_dataframe():
    import pandas as pd

    y = ellipsoid_data(300, noise=0.5)
    rec = magfit.Recording(mag=y, unit="mG")
    assert magfit.fit(rec).unit == "mG"
    df = pd.DataFrame(y, columns=["mx", "my", "mz"])
    np.testing.assert_allclose(magfit.fit(df).hard_iron_offset, magfit.fit(y).hard_iron_offset)
    assert magfit.fit(y, unit="uT").unit == "uT"


def test_reflection_is_reported_not_returned():
    # a method that returns a reflection must come back with success=False
    from magfit.core.calibration import Calibration
    from magfit.methods.registry import _METHODS, register

    @register("_test_reflect", summary="test only", min_samples=4)
    def _reflect(problem):
        return Calibration(np.zeros(3), np.diag([1.0, 1.0, -1.0]))

    try:
        cal = magfit.fit(unit_vectors(50, np.random.default_rng(0)), "_test_reflect")
        assert not cal.success and "reflection" in cal.message
    finally:
        del _METHODS["_test_reflect"]


def test_resolve_returns_copy_of_preset():
    _spec, preset = resolve("A")
    preset["precondition"] = True
    assert resolve("A")[1] == {"precondition": False}


def test_call_names_the_result_after_the_method():
    # inside a method (auto, aligned) a result is not finished by magfit.fit: call gives
    # it the registry key, so that auto can tell li-griffiths from quadric
    from helpers import hyperboloid_data
    from magfit.methods.auto import _ellipsoid
    from magfit.methods.problem import FitProblem
    from magfit.methods.registry import call, check_options

    spec, preset = resolve("sphere")
    problem = FitProblem(mag=ellipsoid_data(300, seed=2))
    assert call(spec, problem, check_options(spec, preset)).method == "sphere"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bent = _ellipsoid(FitProblem(mag=hyperboloid_data(600)), None)
        plain = _ellipsoid(problem, None)
    assert (bent.method, plain.method) == ("li-griffiths", "quadric")
