"""Method ``auto``: model choice from the data, recorded in diagnostics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magfit
from helpers import F_MG, O_GEN, T_GEN, ellipsoid_data, inertial_data, near_planar_data
from magfit.methods.auto import plane_ellipse_fit, tilt_aided_fit

INC = math.radians(53.7)


def _max_tilted_heading_error(cal, seed=9, level=False):
    """Heading RMSE (deg, offset removed) of ``cal`` against the truth at test attitudes."""
    rot = Rotation.random(300, random_state=np.random.default_rng(seed))
    if level:
        rot = Rotation.from_euler("z", np.linspace(0, 2 * np.pi, 36, endpoint=False)[:, None])
    h = rot.inv().apply(F_MG * np.array([math.cos(INC), 0, math.sin(INC)]))
    y = h @ T_GEN.T + O_GEN
    d = rot.inv().apply([0, 0, 1.0])
    m = cal.apply(y)

    def az(v):
        e = np.cross(d, v)
        n = np.cross(e, d)
        return np.arctan2(e[:, 0], n[:, 0])

    err = np.degrees(np.angle(np.exp(1j * (az(m) - az(h)))))
    err -= np.degrees(np.angle(np.mean(np.exp(1j * np.radians(err)))))
    return float(np.sqrt(np.mean(err**2)))


def test_near_planar_with_acc_is_constrained_not_full():
    y, acc = near_planar_data()
    cal = magfit.fit(y, "auto", acc=acc, inclination=INC, field_strength=F_MG)
    info = cal.diagnostics["auto"]
    assert info["choice"]["model"] == "tilt-aided"
    assert cal.frame == "aligned"
    assert info["unconstrained_predicted_heading_error_deg"] > 1.0
    assert "not determined" in cal.message
    assert np.max(np.abs(cal.hard_iron_offset - O_GEN)) < 15.0
    with pytest.warns(magfit.MagfitWarning):
        quad = magfit.fit(y, "quadric", field_strength=F_MG)
    assert _max_tilted_heading_error(cal) < 0.5 * _max_tilted_heading_error(quad)


def test_near_planar_without_acc_is_2d():
    y, _ = near_planar_data(tau_deg=1.0)
    cal = magfit.fit(y, "auto", field_strength=F_MG)
    assert cal.diagnostics["auto"]["choice"]["model"] == "plane-ellipse"
    assert "not determined" in cal.message
    # the ellipse centre is o + T[:, 2]·F sin I (the image of the vertical field), which is
    # what level headings need (the residual error is the tilt of the data plane, unknown
    # without an accelerometer); tilted headings are not determined by such data
    with pytest.warns(magfit.MagfitWarning):
        quad = magfit.fit(y, "quadric", field_strength=F_MG)
    assert _max_tilted_heading_error(cal, level=True) < 0.5 * _max_tilted_heading_error(
        quad, level=True
    )


def test_exactly_planar_runs():
    y, _ = near_planar_data(tau_deg=0.0, n=400)
    y = y - np.outer((y - y.mean(0)) @ np.array([0, 0, 1.0]), [0, 0, 1.0])  # flatten exactly
    cal = magfit.fit(y, "auto")
    assert cal.success and cal.diagnostics["auto"]["choice"]["model"] == "plane-ellipse"


def test_full_coverage_with_acc_is_aligned_quadric():
    d = inertial_data(2300, noise=2.0, seed=1)
    cal = magfit.fit(d["mag"], "auto", acc=d["acc"], inclination=INC)
    choice = cal.diagnostics["auto"]["choice"]
    assert choice == {"model": "quadric", "robust": False, "aligned": True}
    assert cal.frame == "aligned"


def test_outliers_trigger_robust_refit():
    y = ellipsoid_data(2300, noise=2.0, seed=2)
    rng = np.random.default_rng(3)
    idx = rng.choice(2300, 115, replace=False)
    kick = rng.normal(size=(115, 3))
    y[idx] += 0.25 * F_MG * kick / np.linalg.norm(kick, axis=1, keepdims=True)
    cal = magfit.fit(y, "auto", field_strength=F_MG)
    quad = magfit.fit(y, "quadric", field_strength=F_MG)
    assert cal.diagnostics["auto"]["choice"]["robust"] is True
    assert np.max(np.abs(cal.hard_iron_offset - O_GEN)) < 0.3 * np.max(
        np.abs(quad.hard_iron_offset - O_GEN)
    )


def test_clean_data_no_robust_and_same_as_quadric():
    y = ellipsoid_data(1000, noise=2.0)
    cal = magfit.fit(y, "auto")
    assert cal.diagnostics["auto"]["choice"] == {
        "model": "quadric",
        "robust": False,
        "aligned": False,
    }
    np.testing.assert_allclose(cal.soft_iron_matrix, magfit.fit(y, "quadric").soft_iron_matrix)


def test_tilt_aided_estimates_inclination_when_unknown():
    y, acc = near_planar_data(tau_deg=5.0, seed=4)
    cal = tilt_aided_fit(y, acc, F_MG, None, initial=plane_ellipse_fit(y, F_MG))
    assert cal.success and cal.diagnostics["inclination_estimated"]
    assert abs(cal.diagnostics["inclination_deg"] - 53.7) < 1.0


def test_partial_coverage_falls_back_to_hard_iron_and_says_so(data_dir):
    # x-io's recording never turned upside down: quadric makes a hyperboloid there
    rec = magfit.read_csv(data_dir / "xio" / "sensor_data.csv.gz", unit="uT")
    assert not magfit.fit(rec, "quadric").success
    cal = magfit.fit(rec, "auto")
    assert cal.success
    auto = cal.diagnostics["auto"]
    assert auto["choice"]["model"] == "sphere"
    assert any("coverage" in r for r in auto["reasons"])
    quality = magfit.assess(cal, rec)
    assert quality.verdict == "insufficient"
