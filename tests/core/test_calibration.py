"""Calibration result type: apply, units, frames, JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.linalg import polar, sqrtm
from scipy.spatial.transform import Rotation

from magfit import Calibration
from magfit.core.calibration import lower_triangular_part, spd_part
from magfit.core.errors import FormatVersionError, InputError, UnitMismatchError

W = np.array([[1.2, 0.1, -0.3], [0.05, 0.9, 0.2], [0.1, -0.2, 1.1]])
OFS = np.array([10.0, -20.0, 5.0])


def make(**kw) -> Calibration:
    args = {"hard_iron_offset": OFS, "soft_iron_matrix": W, "unit": "uT", "frame": "full"}
    args.update(kw)
    return Calibration(**args)


def test_apply_hand_computed():
    cal = make()
    y = np.array([[11.0, -19.0, 6.0], [10.0, -20.0, 5.0]])
    expected = np.array([W @ [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(cal.apply(y), expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(cal.apply(y[0]), expected[0], atol=1e-15)


def test_apply_checks_units_and_shape():
    cal = make()
    with pytest.raises(UnitMismatchError, match="'uT' but the data are in 'mG'"):
        cal.apply(np.zeros((2, 3)), unit="mG")
    cal.apply(np.zeros((2, 3)), unit="uT")
    cal.apply(np.zeros((2, 3)))  # unknown unit: accepted
    with pytest.raises(InputError, match=r"shape \(N, 3\), got \(2, 2\)"):
        cal.apply(np.zeros((2, 2)))


def test_constructor_validates():
    with pytest.raises(InputError, match="hard_iron_offset"):
        make(hard_iron_offset=[1.0, 2.0])
    with pytest.raises(InputError, match="soft_iron_matrix"):
        make(soft_iron_matrix=np.eye(2))
    with pytest.raises(InputError, match="Unknown frame"):
        make(frame="weird")


def test_spd_frame_is_polar_factor():
    # independent oracle: scipy.linalg.polar (W = U P, left polar "right" form)
    _, p = polar(W, side="right")
    np.testing.assert_allclose(spd_part(W), p, atol=1e-12)
    cal = make().as_frame("spd")
    assert cal.frame == "spd"
    np.testing.assert_allclose(cal.soft_iron_matrix, cal.soft_iron_matrix.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cal.soft_iron_matrix) > 0)
    np.testing.assert_allclose(cal.soft_iron_matrix, np.real(sqrtm(W.T @ W)), atol=1e-12)


def test_sensor_frame_is_lower_triangular_with_same_ellipsoid():
    lt = lower_triangular_part(W)
    assert np.allclose(np.triu(lt, 1), 0.0)
    assert np.all(np.diag(lt) > 0)
    np.testing.assert_allclose(lt.T @ lt, W.T @ W, atol=1e-12)
    cal = make().as_frame("sensor")
    # same magnitudes for any data: only the rotation gauge changed
    y = np.random.default_rng(0).normal(size=(50, 3)) * 30
    np.testing.assert_allclose(
        np.linalg.norm(cal.apply(y), axis=1), np.linalg.norm(make().apply(y), axis=1), rtol=1e-12
    )


def test_rotation_between_frames():
    r = Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix()
    a = make(soft_iron_matrix=spd_part(W))
    b = make(soft_iron_matrix=r @ spd_part(W))
    np.testing.assert_allclose(a.rotation_to(b), r, atol=1e-12)


def test_aligned_frame_cannot_be_converted():
    with pytest.raises(InputError, match="accelerometer or gyro"):
        make().as_frame("aligned")


def test_scaled():
    cal = make(field_strength=1.0, residual_rms=0.01).scaled(50.0)
    assert cal.field_strength == 50.0
    np.testing.assert_allclose(cal.soft_iron_matrix, W * 50)
    assert cal.residual_rms == pytest.approx(0.5)


def test_json_round_trip_and_layout(tmp_path):
    cal = make(diagnostics={"condition_number": np.float64(3.5), "v": np.arange(3)}, n_samples=7)
    doc = json.loads(cal.to_json())
    assert doc["format_version"] == 1
    assert set(doc) >= {
        "method",
        "options",
        "hard_iron_offset",
        "soft_iron_matrix",
        "field_strength",
        "unit",
        "frame",
        "n_samples",
        "residual_rms",
        "success",
        "message",
        "diagnostics",
    }
    assert doc["residual_rms"] is None  # NaN is written as null, never as invalid JSON
    back = Calibration.from_json(cal.to_json(tmp_path / "c.json"))
    np.testing.assert_array_equal(back.soft_iron_matrix, W)
    assert back.diagnostics["v"] == [0, 1, 2]
    assert Calibration.from_json(tmp_path / "c.json").n_samples == 7


def test_json_errors(tmp_path):
    good = make().to_dict()
    with pytest.raises(FormatVersionError, match=r"format_version 2.*upgrade"):
        Calibration.from_dict({**good, "format_version": 2})
    with pytest.raises(InputError, match="format_version"):
        Calibration.from_dict({k: v for k, v in good.items() if k != "format_version"})
    with pytest.raises(InputError, match=r"soft_iron_matrix.*shape \(3, 3\)"):
        Calibration.from_dict({**good, "soft_iron_matrix": [[1, 0], [0, 1]]})
    with pytest.raises(InputError, match=r"hard_iron_offset.*shape \(3,\)"):
        Calibration.from_dict({**good, "hard_iron_offset": [1, 2, 3, 4]})
    with pytest.raises(InputError, match="non-numeric"):
        Calibration.from_dict({**good, "hard_iron_offset": ["a", 2, 3]})
    with pytest.raises(InputError, match="lacks `soft_iron_matrix`"):
        Calibration.from_dict({k: v for k, v in good.items() if k != "soft_iron_matrix"})
    with pytest.raises(InputError, match="not found"):
        Calibration.from_json(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        Calibration.from_json(tmp_path / "bad.json")
    with pytest.raises(InputError, match="must be an object"):
        Calibration.from_dict([1, 2])
