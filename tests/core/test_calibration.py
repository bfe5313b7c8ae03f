"""Calibration result type: validation, value semantics, apply, frames, strict JSON."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.linalg import polar, sqrtm
from scipy.spatial.transform import Rotation

from magfit import Calibration
from magfit.core.calibration import (
    FRAMES,
    MAX_JSON_BYTES,
    InvalidCalibrationError,
    lower_triangular_part,
    spd_part,
)
from magfit.core.errors import FormatVersionError, InputError, UnitMismatchError

W = np.array([[1.2, 0.1, -0.3], [0.05, 0.9, 0.2], [0.1, -0.2, 1.1]])
OFS = np.array([10.0, -20.0, 5.0])
NAN3 = np.full(3, np.nan)
NAN33 = np.full((3, 3), np.nan)

#: Written by magfit 0.1.0 (``to_json(indent=None)``), before this module was made strict.
V010_GOOD = (
    '{"format_version": 1, "method": "quadric", "options": {"precondition": true}, '
    '"hard_iron_offset": [10.0, -20.0, 5.0], "soft_iron_matrix": [[1.2, 0.1, -0.3], '
    '[0.05, 0.9, 0.2], [0.1, -0.2, 1.1]], "field_strength": 50.0, "unit": "uT", '
    '"frame": "full", "n_samples": 7, "residual_rms": 0.25, "success": true, "message": "", '
    '"diagnostics": {"condition_number": 3.5, "iterations": 0, "v": [0, 1, 2], "bad": null}}\n'
)
V010_FAILED = (
    '{"format_version": 1, "method": "sphere", "options": {}, "hard_iron_offset": '
    '[null, null, null], "soft_iron_matrix": [[null, null, null], [null, null, null], '
    '[null, null, null]], "field_strength": 1.0, "unit": null, "frame": "spd", '
    '"n_samples": 0, "residual_rms": null, "success": false, "message": '
    '"sphere fit gave a non-positive squared radius", "diagnostics": {}}\n'
)


def make(**kw) -> Calibration:
    args = {"hard_iron_offset": OFS, "soft_iron_matrix": W, "unit": "uT", "frame": "full"}
    args.update(kw)
    return Calibration(**args)


def good_dict(**changes) -> dict:
    return {**make(n_samples=7, residual_rms=0.25).to_dict(), **changes}


# ---------------------------------------------------------------------- apply / residuals
def test_apply_hand_computed():
    cal = make()
    y = np.array([[11.0, -19.0, 6.0], [10.0, -20.0, 5.0]])
    expected = np.array([W @ [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(cal.apply(y), expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(cal.apply(y[0]), expected[0], atol=1e-15)
    assert cal.apply(y[0]).shape == (3,)


def test_apply_checks_units_and_shape():
    cal = make()
    with pytest.raises(UnitMismatchError, match="'uT' but the data are in 'mG'"):
        cal.apply(np.zeros((2, 3)), unit="mG")
    cal.apply(np.zeros((2, 3)), unit="uT")
    cal.apply(np.zeros((2, 3)))  # unknown unit: accepted
    for bad in (np.zeros((2, 2)), np.zeros(4), np.zeros((3, 1)), np.zeros((1, 2, 3))):
        with pytest.raises(InputError, match=r"shape \(N, 3\) or \(3,\), got"):
            cal.apply(bad)
    with pytest.raises(InputError, match="`mag` must be numeric"):
        cal.apply(["a", "b", "c"])


def test_residuals_accept_one_sample_and_many():
    cal = make(field_strength=2.0)
    y = OFS + np.linalg.solve(W, [0.0, 3.0, 0.0])  # calibrates to |m| = 3
    one = cal.residuals(y)
    assert np.shape(one) == ()
    assert float(one) == pytest.approx(1.0, abs=1e-12)
    many = cal.residuals(np.vstack([y, OFS]))
    assert many.shape == (2,)
    np.testing.assert_allclose(many, [1.0, -2.0], atol=1e-12)
    np.testing.assert_allclose(cal.residuals(list(y)), one)  # a plain list of 3
    assert cal.residuals(np.zeros((0, 3))).shape == (0,)
    with pytest.raises(InputError, match="shape"):
        cal.residuals(np.zeros(2))
    with pytest.raises(UnitMismatchError):
        cal.residuals(y, unit="mG")


def test_apply_and_residuals_take_a_recording():
    from magfit import Recording

    cal = make()
    rec = Recording(mag=np.vstack([OFS + 1.0, OFS]), unit="uT")
    np.testing.assert_allclose(cal.apply(rec)[1], 0.0)
    assert cal.residuals(rec).shape == (2,)
    with pytest.raises(UnitMismatchError):
        cal.residuals(Recording(mag=np.vstack([OFS, OFS]), unit="mG"))


# ---------------------------------------------------------------------- construction
@pytest.mark.parametrize(
    ("changes", "field_name"),
    [
        ({"field_strength": 0.0}, "field_strength"),
        ({"field_strength": -1.0}, "field_strength"),
        ({"field_strength": math.nan}, "field_strength"),
        ({"field_strength": math.inf}, "field_strength"),
        ({"field_strength": True}, "field_strength"),
        ({"field_strength": "50"}, "field_strength"),
        ({"hard_iron_offset": [1.0, 2.0]}, "hard_iron_offset"),
        ({"hard_iron_offset": np.zeros((3, 1))}, "hard_iron_offset"),
        ({"hard_iron_offset": ["a", "b", "c"]}, "hard_iron_offset"),
        ({"hard_iron_offset": [True, False, True]}, "hard_iron_offset"),
        ({"hard_iron_offset": np.array([1j, 0, 0])}, "hard_iron_offset"),
        ({"soft_iron_matrix": np.eye(2)}, "soft_iron_matrix"),
        ({"soft_iron_matrix": np.ones(9)}, "soft_iron_matrix"),
        ({"frame": "weird"}, "frame"),
        ({"frame": None}, "frame"),
        ({"unit": 5}, "unit"),
        ({"method": None}, "method"),
        ({"message": None}, "message"),
        ({"options": None}, "options"),
        ({"diagnostics": [1]}, "diagnostics"),
        ({"n_samples": -1}, "n_samples"),
        ({"n_samples": 2.5}, "n_samples"),
        ({"n_samples": True}, "n_samples"),
        ({"residual_rms": -0.1}, "residual_rms"),
        ({"residual_rms": "0.1"}, "residual_rms"),
        ({"success": "false"}, "success"),
        ({"success": 1}, "success"),
    ],
)
def test_constructor_refuses(changes, field_name):
    with pytest.raises(InputError, match=field_name) as info:
        make(**changes)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("changes", "field_name"),
    [
        ({"hard_iron_offset": [np.nan, 0.0, 0.0]}, "hard_iron_offset"),
        ({"hard_iron_offset": [np.inf, 0.0, 0.0]}, "hard_iron_offset"),
        ({"soft_iron_matrix": NAN33}, "soft_iron_matrix"),
        ({"soft_iron_matrix": np.diag([1.0, 1.0, -1.0])}, "soft_iron_matrix"),  # reflection
        ({"soft_iron_matrix": -W}, "soft_iron_matrix"),  # det(-W) = -det(W) < 0
        ({"soft_iron_matrix": np.diag([1.0, 1.0, 0.0])}, "soft_iron_matrix"),  # singular
        ({"residual_rms": math.inf}, "residual_rms"),
    ],
)
def test_successful_calibration_must_be_finite_and_proper(changes, field_name):
    with pytest.raises(InvalidCalibrationError, match=field_name):
        make(**changes)
    # the same values are a valid failed result
    failed = make(**changes, success=False)
    assert failed.success is False


def test_det_check_matches_numpy():
    assert np.linalg.det(W) > 0 > np.linalg.det(-W)  # the premise of the cases above
    assert make().success is True


def test_failed_result_still_needs_shapes_and_positive_field():
    cal = Calibration(NAN3, NAN33, success=False, message="no fit")
    assert np.isnan(cal.soft_iron_matrix).all()
    with pytest.raises(InputError, match="field_strength"):
        Calibration(NAN3, NAN33, field_strength=0.0, success=False)
    with pytest.raises(InputError, match="soft_iron_matrix"):
        Calibration(NAN3, np.full((2, 2), np.nan), success=False)
    with pytest.raises(InputError, match="frame"):
        Calibration(NAN3, NAN33, frame="nope", success=False)


def test_constructor_normalises_types():
    cal = Calibration([1, 2, 3], [[1, 0, 0], [0, 1, 0], [0, 0, 1]], field_strength=np.float32(2))
    assert cal.hard_iron_offset.dtype == float and cal.soft_iron_matrix.dtype == float
    assert type(cal.field_strength) is float and cal.field_strength == 2.0
    assert type(cal.success) is bool and math.isnan(cal.residual_rms)
    assert Calibration(OFS, W, residual_rms=None, success=np.bool_(True)).success is True


def test_class_default_frame_is_full():
    assert Calibration(OFS, W).frame == "full"


def test_validate_rechecks_after_assignment():
    cal = make()
    cal.validate()
    cal.field_strength = 0.0
    with pytest.raises(InputError, match="field_strength"):
        cal.validate()
    cal = make()
    cal.soft_iron_matrix = -W
    with pytest.raises(InputError, match="det W"):
        cal.validate()
    cal.success = False
    cal.validate()  # a failed result may be a reflection


def test_invalid_error_turns_into_failed_result():
    with pytest.raises(InvalidCalibrationError) as info:
        make(soft_iron_matrix=-W, message="converged")
    failed = info.value.failed()
    assert failed.success is False
    assert "reflection" in failed.message and failed.message.endswith("; converged")
    np.testing.assert_array_equal(failed.soft_iron_matrix, -W)  # values kept for diagnosis


# ---------------------------------------------------------------------- equality
def test_equality_is_exact_and_by_value():
    cal = make(diagnostics={"v": np.arange(3), "c": 3.5}, options={"k": 1})
    assert cal == cal  # raised ValueError when the dataclass compared arrays
    assert cal == make(diagnostics={"v": np.arange(3), "c": 3.5}, options={"k": 1})
    assert not (cal != make(diagnostics={"v": np.arange(3), "c": 3.5}, options={"k": 1}))
    w2 = W.copy()
    w2[0, 1] += 1e-15
    assert cal != make(soft_iron_matrix=w2, diagnostics=cal.diagnostics, options={"k": 1})
    assert cal != make(diagnostics={"v": np.arange(4), "c": 3.5}, options={"k": 1})
    assert cal != make(diagnostics={"v": np.arange(3), "c": 3.5}, options={"k": 2})
    assert cal != dataclasses.replace(cal, message="x")
    assert cal != dataclasses.replace(cal, frame="spd")
    assert cal != "not a calibration"
    failed = Calibration(NAN3, NAN33, success=False)
    assert failed == Calibration(NAN3, NAN33, success=False)  # NaN in the same places
    assert failed != Calibration(NAN3, NAN33, success=False, residual_rms=0.0)
    with pytest.raises(TypeError):
        hash(cal)  # mutable: not hashable


def test_allclose_compares_the_model_within_tolerance():
    cal = make(field_strength=50.0)
    near = make(field_strength=50.0, soft_iron_matrix=W * (1 + 1e-12), method="other")
    far = make(field_strength=50.0, soft_iron_matrix=W * (1 + 1e-6))
    assert near != cal and cal.allclose(near)  # metadata ignored, tiny difference accepted
    assert not cal.allclose(far)
    assert cal.allclose(far, rtol=1e-5)
    assert not cal.allclose(cal.as_frame("spd"))  # same ellipsoid, other frame
    assert not cal.allclose(make(field_strength=50.0, unit="mG"))
    assert not cal.allclose(make(field_strength=50.0 * (1 + 1e-6)))
    # an offset near zero is compared on the data's scale (the ellipsoid's semi-axis)
    zero = make(field_strength=50.0, hard_iron_offset=np.zeros(3))
    assert zero.allclose(make(field_strength=50.0, hard_iron_offset=np.full(3, 1e-12)))
    assert not zero.allclose(make(field_strength=50.0, hard_iron_offset=np.full(3, 1e-3)))
    assert zero.allclose(
        make(field_strength=50.0, hard_iron_offset=np.full(3, 1e-3)), rtol=0, atol=1e-2
    )
    failed = Calibration(NAN3, NAN33, success=False)
    assert failed.allclose(Calibration(NAN3, NAN33, success=False))
    assert not failed.allclose(Calibration(NAN3, np.eye(3), success=False))
    with pytest.raises(InputError, match="rtol"):
        cal.allclose(near, rtol=-1.0)
    with pytest.raises(InputError, match="other"):
        cal.allclose(W)


# ---------------------------------------------------------------------- frames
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
    with pytest.raises(InputError, match="other"):
        a.rotation_to(W)


def test_frame_conversion_errors():
    with pytest.raises(InputError, match="accelerometer or gyro"):
        make().as_frame("aligned")
    with pytest.raises(InputError, match="Unknown frame"):
        make().as_frame("weird")
    failed = Calibration(NAN3, NAN33, success=False)
    for frame in ("spd", "sensor"):
        with pytest.raises(InputError, match="not finite"):
            failed.as_frame(frame)
    assert failed.as_frame("full").frame == "full"
    singular = Calibration(OFS, np.diag([1.0, 1.0, 0.0]), success=False)
    with pytest.raises(InputError, match="singular"):
        singular.as_frame("sensor")
    assert set(FRAMES) == {"spd", "sensor", "full", "aligned"}


def test_scaled():
    cal = make(field_strength=1.0, residual_rms=0.01).scaled(50.0)
    assert cal.field_strength == 50.0
    np.testing.assert_allclose(cal.soft_iron_matrix, W * 50)
    assert cal.residual_rms == pytest.approx(0.5)
    np.testing.assert_allclose(cal.apply(OFS + 1.0), 50 * make().apply(OFS + 1.0))
    for bad in (0.0, -1.0, math.nan, math.inf, True, "50"):
        with pytest.raises(InputError, match="field_strength"):
            make().scaled(bad)


# ---------------------------------------------------------------------- JSON: valid files
def test_json_round_trip_and_layout(tmp_path):
    cal = make(diagnostics={"condition_number": np.float64(3.5), "v": np.arange(3)}, n_samples=7)
    doc = json.loads(cal.to_json())
    assert list(doc) == [
        "format_version",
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
    ]
    assert doc["format_version"] == 1
    assert doc["residual_rms"] is None  # NaN is written as null, never as invalid JSON
    back = Calibration.from_json_text(cal.to_json(tmp_path / "c.json"))
    assert back == cal
    assert back.diagnostics["v"] == [0, 1, 2]
    from_file = Calibration.from_json(tmp_path / "c.json")
    assert from_file == cal and from_file.n_samples == 7
    assert Calibration.from_json(str(tmp_path / "c.json")) == cal


def test_files_written_by_magfit_010_still_load_and_rewrite_identically():
    cal = Calibration.from_json_text(V010_GOOD)
    assert cal.frame == "full" and cal.field_strength == 50.0 and cal.success is True
    np.testing.assert_array_equal(cal.soft_iron_matrix, W)
    expected = {"condition_number": 3.5, "iterations": 0, "v": [0, 1, 2], "bad": None}
    assert cal.diagnostics == expected
    assert cal.to_json(indent=None) == V010_GOOD  # the format_version 1 contract
    failed = Calibration.from_json_text(V010_FAILED)
    assert failed.success is False and np.isnan(failed.soft_iron_matrix).all()
    assert math.isnan(failed.residual_rms) and failed.frame == "spd"
    assert failed.to_json(indent=None) == V010_FAILED


@pytest.mark.parametrize(
    "key",
    [
        "method",
        "options",
        "field_strength",
        "unit",
        "frame",
        "n_samples",
        "residual_rms",
        "success",
        "message",
        "diagnostics",
    ],
)
def test_missing_optional_keys_take_the_class_default(key):
    data = good_dict()
    del data[key]
    loaded = Calibration.from_dict(data)
    plain = Calibration(OFS, W)  # the class's own defaults
    value, default = getattr(loaded, key), getattr(plain, key)
    if isinstance(default, float) and math.isnan(default):
        assert math.isnan(value)
    else:
        assert value == default


# ---------------------------------------------------------------------- JSON: refused
@pytest.mark.parametrize(
    ("changes", "pattern"),
    [
        ({"success": "false"}, "success"),
        ({"success": 0}, "success"),
        ({"success": None}, "success"),
        ({"field_strength": 0}, "field_strength"),
        ({"field_strength": -1.0}, "field_strength"),
        ({"field_strength": "50"}, "field_strength"),
        ({"field_strength": True}, "field_strength"),
        ({"field_strength": None}, "field_strength"),
        ({"field_strength": 1e300}, "field_strength"),
        ({"field_strength": 10**200}, "field_strength"),
        ({"residual_rms": 1e300}, "residual_rms"),
        ({"residual_rms": False}, "residual_rms"),
        ({"n_samples": True}, "n_samples"),
        ({"n_samples": 7.0}, "n_samples"),
        ({"n_samples": "7"}, "n_samples"),
        ({"n_samples": -1}, "n_samples"),
        ({"n_samples": 10**200}, "n_samples"),
        ({"hard_iron_offset": [1e300, 0, 0]}, r"hard_iron_offset\[0\]"),
        ({"hard_iron_offset": [0, -1e101, 0]}, r"hard_iron_offset\[1\]"),
        ({"hard_iron_offset": [True, 0, 0]}, r"hard_iron_offset\[0\]"),
        ({"hard_iron_offset": ["1", 0, 0]}, r"hard_iron_offset\[0\]"),
        ({"hard_iron_offset": [1, 2, 3, 4]}, r"hard_iron_offset.*shape \(3,\)"),
        ({"hard_iron_offset": "1,2,3"}, r"hard_iron_offset.*shape \(3,\)"),
        ({"hard_iron_offset": {"x": 1}}, r"hard_iron_offset.*shape \(3,\)"),
        ({"hard_iron_offset": [[1], [2], [3]]}, r"hard_iron_offset\[0\]"),
        ({"hard_iron_offset": [None, 0, 0]}, "hard_iron_offset"),  # NaN with success
        ({"soft_iron_matrix": [[1, 0], [0, 1]]}, r"soft_iron_matrix.*shape \(3, 3\)"),
        ({"soft_iron_matrix": [1, 0, 0, 0, 1, 0, 0, 0, 1]}, r"soft_iron_matrix.*shape"),
        ({"soft_iron_matrix": [[1, 0, 0], [0, 1, 0], [0, 0]]}, r"soft_iron_matrix\[2\]"),
        ({"soft_iron_matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1e300]]}, r"\[2\]\[2\]"),
        ({"soft_iron_matrix": [[1, 0, 0], [0, 1, 0], [0, 0, False]]}, r"\[2\]\[2\]"),
        ({"soft_iron_matrix": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "det W"),
        ({"frame": "weird"}, "frame"),
        ({"frame": None}, "frame"),
        ({"unit": 3}, "unit"),
        ({"method": 3}, "method"),
        ({"message": None}, "message"),
        ({"options": None}, "options"),
        ({"options": []}, "options"),
        ({"diagnostics": "x"}, "diagnostics"),
        ({"format_version": 0}, "format_version"),
        ({"format_version": "1"}, "format_version"),
        ({"format_version": True}, "format_version"),
        ({"format_version": 1.0}, "format_version"),
        ({"feild_strength": 50.0}, "unknown key.*feild_strength"),
    ],
)
def test_from_dict_refuses(changes, pattern):
    with pytest.raises(InputError, match=pattern) as info:
        Calibration.from_dict(good_dict(**changes))
    assert "\n" not in str(info.value)


def test_from_dict_structure_errors():
    good = good_dict()
    with pytest.raises(FormatVersionError, match=r"format_version 2.*upgrade"):
        Calibration.from_dict({**good, "format_version": 2})
    with pytest.raises(InputError, match="format_version"):
        Calibration.from_dict({k: v for k, v in good.items() if k != "format_version"})
    for key in ("hard_iron_offset", "soft_iron_matrix"):
        with pytest.raises(InputError, match=f"lacks `{key}`"):
            Calibration.from_dict({k: v for k, v in good.items() if k != key})
    with pytest.raises(InputError, match="must be an object"):
        Calibration.from_dict([1, 2])
    nested: dict = {}
    deep = nested
    for _ in range(40):
        deep["x"] = {}
        deep = deep["x"]
    with pytest.raises(InputError, match="nested deeper"):
        Calibration.from_dict({**good, "diagnostics": nested})
    cycle: dict = {}
    cycle["self"] = cycle
    with pytest.raises(InputError, match="nested deeper"):
        Calibration.from_dict({**good, "options": cycle})


def test_from_dict_failed_result_may_carry_null():
    cal = Calibration.from_dict(
        good_dict(success=False, hard_iron_offset=[None] * 3, soft_iron_matrix=[[None] * 3] * 3)
    )
    assert cal.success is False and np.isnan(cal.hard_iron_offset).all()


def test_json_text_syntax_and_limits():
    with pytest.raises(InputError, match="not valid JSON"):
        Calibration.from_json_text("{not json")
    with pytest.raises(InputError, match="NaN"):
        Calibration.from_json_text(json.dumps(good_dict()).replace("0.25", "NaN"))
    with pytest.raises(InputError, match="Infinity"):
        Calibration.from_json_text(json.dumps(good_dict()).replace("0.25", "Infinity"))
    with pytest.raises(InputError, match="twice"):
        Calibration.from_json_text('{"format_version": 1, "format_version": 1}')
    with pytest.raises(InputError, match="field_strength"):  # 1e400 parses to inf
        text = json.dumps(good_dict())
        assert '"field_strength": 1.0,' in text
        Calibration.from_json_text(
            text.replace('"field_strength": 1.0,', '"field_strength": 1e400,')
        )
    deep = "[" * 100_000 + "]" * 100_000  # json.loads alone raises RecursionError
    with pytest.raises(InputError, match="nested deeper than 32"):
        Calibration.from_json_text(deep)
    doc = good_dict(diagnostics={"x": json.loads("[" * 40 + "]" * 40)})
    with pytest.raises(InputError, match="nested deeper than 32"):
        Calibration.from_json_text(json.dumps(doc))
    # brackets inside strings do not count as nesting
    assert Calibration.from_json_text(json.dumps(good_dict(message="[" * 100))).message
    huge = json.dumps(good_dict(message="x" * MAX_JSON_BYTES))
    with pytest.raises(InputError, match="larger than"):
        Calibration.from_json_text(huge)
    with pytest.raises(InputError, match="must be a str"):
        Calibration.from_json_text(b"{}")


def test_from_json_takes_a_path_only(tmp_path):
    text = make().to_json()
    with pytest.raises(InputError, match="from_json_text") as info:
        Calibration.from_json(text)
    assert "\n" not in str(info.value)
    with pytest.raises(InputError, match="not found"):
        Calibration.from_json(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        Calibration.from_json(tmp_path / "bad.json")
    (tmp_path / "latin1.json").write_bytes(b'{"message": "\xe9"}')
    with pytest.raises(InputError, match="UTF-8"):
        Calibration.from_json(tmp_path / "latin1.json")
    (tmp_path / "huge.json").write_text(" " * (MAX_JSON_BYTES + 1) + text)
    with pytest.raises(InputError, match="larger than"):
        Calibration.from_json(tmp_path / "huge.json")
    with pytest.raises(InputError, match="cannot read"):
        Calibration.from_json(tmp_path)  # a directory
    with pytest.raises(InputError, match="path"):
        Calibration.from_json(None)


WEIRD = (None, True, False, 0, -1, 1.5, 1e300, "x", "false", [], {}, [1, 2, 3], [[None] * 3] * 3)


@pytest.mark.parametrize("key", sorted(good_dict()))
def test_from_dict_never_raises_anything_but_input_errors(key):
    # whatever a key holds, the result is a Calibration or an InputError (never a
    # KeyError/TypeError/ValueError/OverflowError from the conversion code)
    outcomes = set()
    for value in WEIRD:
        try:
            Calibration.from_dict(good_dict(**{key: value}))
            outcomes.add("ok")
        except (InputError, FormatVersionError):
            outcomes.add("refused")
    assert "refused" in outcomes  # every key has values that are refused


def test_truncated_json_text_is_refused_cleanly():
    text = make().to_json(indent=None)
    for end in range(len(text) - 2):
        with pytest.raises(InputError):
            Calibration.from_json_text(text[:end])


def test_model_is_the_fit_behind_the_result():
    cal = Calibration(np.zeros(3), np.eye(3), method="sphere")
    assert cal.model == "sphere"
    auto = Calibration(
        np.zeros(3), np.eye(3), method="auto", diagnostics={"auto": {"choice": {"model": "nxp7"}}}
    )
    assert auto.model == "nxp7"
    aligned = Calibration(
        np.zeros(3), np.eye(3), method="aligned", diagnostics={"base_method": "robust-quadric"}
    )
    assert aligned.model == "robust-quadric"
    assert Calibration(np.zeros(3), np.eye(3), method="auto").model == ""
