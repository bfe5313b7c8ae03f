"""ROS exports for nodes that exist, re-applied through copies of their equations.

``imu_filter_madgwick`` (ImuFilterRos: ``mag_compensated = mag_fld - mag_bias_``, the
parameters ``mag_bias_x/y/z`` in the message's tesla) and ``magnetometer_pipeline``'s
``magnetometer_bias_remover`` (bias_remover.cpp: ``field = lastScale * (field -
lastBias)`` from ``initial_mag_bias_x/y/z`` and ``initial_mag_scaling_matrix``,
row-major).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

import magfit
from helpers import ellipsoid_data
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.outputs.export import export_calibration

yaml = pytest.importorskip("yaml")
RAW_UT = ellipsoid_data(300, noise=0.0, seed=2) / 10  # uT


def _params(text: str) -> dict:
    doc = yaml.safe_load(text)
    assert set(doc) == {"/**"}
    return doc["/**"]["ros__parameters"]


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_bias_remover_full_matrix_in_tesla():
    cal = magfit.fit(RAW_UT, "quadric", unit="uT", field_strength=50.77)
    p = _params(export_calibration(cal, "ros"))
    assert set(p) == {f"initial_mag_bias_{a}" for a in "xyz"} | {"initial_mag_scaling_matrix"}
    bias = np.array([p[f"initial_mag_bias_{a}"] for a in "xyz"])
    scale = np.array(p["initial_mag_scaling_matrix"]).reshape(3, 3)
    field_t = RAW_UT * 1e-6
    out = (field_t - bias) @ scale.T  # lastScale * (field - lastBias)
    np.testing.assert_allclose(out, cal.apply(RAW_UT) * 1e-6, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 50.77e-6, rtol=1e-6)


def test_madgwick_exact_for_a_spherical_calibration():
    cal = Calibration(np.array([12.0, -3.0, 40.0]), np.eye(3) * 0.02, unit="uT")
    text = export_calibration(cal, "ros-madgwick")
    p = _params(text)
    assert set(p) == {"mag_bias_x", "mag_bias_y", "mag_bias_z"}
    bias = np.array([p[f"mag_bias_{a}"] for a in "xyz"])
    np.testing.assert_allclose(bias, [12e-6, -3e-6, 40e-6], rtol=1e-12)
    compensated = RAW_UT * 1e-6 - bias  # mag_fld - mag_bias_
    assert _angles(compensated, cal.apply(RAW_UT)).max() < 1e-5  # the filter uses direction
    assert "APPROXIMATE" not in text


def test_madgwick_refuses_soft_iron_unless_approximate():
    cal = magfit.fit(RAW_UT, "quadric", unit="uT")
    with pytest.raises(InputError, match=r"up to [0-9.]+ deg\. Pass --approximate"):
        export_calibration(cal, "ros-madgwick")
    text = export_calibration(cal, "ros-madgwick", approximate=True)
    stated = float(re.search(r"directions err by up to ([0-9.]+) deg", text).group(1))
    p = _params(text)
    bias = np.array([p[f"mag_bias_{a}"] for a in "xyz"])
    actual = _angles(RAW_UT * 1e-6 - bias, cal.apply(RAW_UT))
    assert 1.0 < actual.max() <= stated * 1.05  # the number is the real error, not a bound
    np.testing.assert_allclose(bias, cal.hard_iron_offset * 1e-6, rtol=1e-12)


@pytest.mark.parametrize(
    "payload", ["x\nmag_bias_x: 9", "a: b\n  c: [1, 2]", "'; \"\\\n#", "caf\u00e9 \u2028"]
)
def test_madgwick_hostile_text_stays_in_comments(payload):
    cal = Calibration(
        np.array([1.0, 2.0, 3.0]), np.eye(3) * 0.5, unit="uT", method=payload, message=payload
    )
    cal.diagnostics["quality"] = {"verdict": "poor", "reasons": [payload]}
    text = export_calibration(cal, "ros-madgwick")
    assert text.isascii()
    assert _params(text) == pytest.approx(
        {"mag_bias_x": 1e-6, "mag_bias_y": 2e-6, "mag_bias_z": 3e-6}
    )
    assert all(line.startswith("#") for line in text.splitlines()[:4])
