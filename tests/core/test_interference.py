"""Interference terms of a calibration (core.interference) and their JSON form."""

from __future__ import annotations

import json

import numpy as np
import pytest

from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.interference import (
    Interference,
    delayed,
    interference_field,
    remove_interference,
    unit_of,
)
from magfit.core.recording import Recording


def _term(**kw):
    base = dict(source="current", column="current", vector=[1.0, -2.0, 0.5], unit="uT/A")
    base.update(kw)
    return Interference(**base)


def test_field_by_hand_with_a_delay():
    t = np.array([0.0, 0.1, 0.2, 0.3])
    x = np.array([0.0, 10.0, 20.0, 40.0])
    k = _term(delay_s=0.05)
    # x(t − 0.05): held at 0 before the start, then halfway between the samples
    np.testing.assert_allclose(delayed(x, t, 0.05), [0.0, 5.0, 15.0, 30.0])
    field = interference_field([k], {"current": x}, t, 4)
    np.testing.assert_allclose(field, np.outer([0.0, 5.0, 15.0, 30.0], [1.0, -2.0, 0.5]))
    two = [k, _term(source="throttle", column="throttle", vector=[0, 0, 3], unit="uT/throttle")]
    field2 = interference_field(two, {"current": x, "throttle": np.ones(4)}, t, 4)
    np.testing.assert_allclose(field2[:, 2], 0.5 * np.array([0.0, 5.0, 15.0, 30.0]) + 3.0)


def test_model_applied_by_the_calibration():
    w = np.diag([0.5, 0.25, 1.0])
    o = np.array([1.0, 2.0, 3.0])
    k = _term()
    cal = Calibration(o, w, unit="uT", interference=(k,))
    y = np.array([[3.0, 2.0, 3.0], [3.0, 2.0, 3.0]])
    rec = Recording(mag=y, unit="uT", extra={"current": np.array([0.0, 1.0])})
    # m = W (y − o − k x): by hand
    expected = np.array([[1.0, 0.0, 0.0], [0.5, 0.5, -0.5]])
    np.testing.assert_allclose(cal.apply(rec), expected)
    np.testing.assert_allclose(remove_interference((k,), rec).mag, y - [[0, 0, 0], [1, -2, 0.5]])
    with pytest.raises(InputError, match="not to bare samples"):
        cal.apply(y)
    with pytest.raises(InputError, match="lack the column"):
        cal.apply(Recording(mag=y))
    with pytest.raises(InputError, match="needs a time column"):
        Calibration(o, w, interference=(_term(delay_s=0.01),)).apply(rec)


def test_json_round_trip_and_old_files_unchanged():
    plain = Calibration([1, 2, 3], np.eye(3), unit="uT")
    assert "interference" not in plain.to_dict()
    k = _term(delay_s=0.02)
    cal = plain.replace(interference=(k,))
    doc = cal.to_dict()
    assert doc["interference"] == [
        {
            "source": "current",
            "column": "current",
            "vector": [1.0, -2.0, 0.5],
            "unit": "uT/A",
            "delay_s": 0.02,
        }
    ]
    back = Calibration.from_json_text(cal.to_json())
    assert back == cal and back.allclose(cal) and not back.allclose(plain)
    assert Calibration.from_dict(plain.to_dict()) == plain


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"source": "voltage"}, "source"),
        ({"column": "9lives"}, "not a column name"),
        ({"column": "a b"}, "not a column name"),
        ({"vector": [1.0, np.nan, 0.0]}, "three finite numbers"),
        ({"vector": [1.0, 2.0]}, "three finite numbers"),
        ({"delay_s": -1.5}, "delay_s"),
        ({"delay_s": 2.0}, "delay_s"),
        ({"delay_s": True}, "delay_s"),
        ({"unit": ""}, "unit"),
    ],
)
def test_invalid_terms_are_refused(change, match):
    with pytest.raises(InputError, match=match):
        _term(**change)


def test_strict_json_reading():
    cal = Calibration([0, 0, 0], np.eye(3), interference=(_term(),))
    doc = cal.to_dict()
    for bad, match in (
        ({**doc["interference"][0], "extra": 1}, "has unknown extra"),
        ({k: v for k, v in doc["interference"][0].items() if k != "unit"}, "lacks unit"),
        ({**doc["interference"][0], "vector": [1, "2", 3]}, "three numbers"),
        ({**doc["interference"][0], "delay_s": "0"}, "must be a number"),
    ):
        with pytest.raises(InputError, match=match):
            Calibration.from_dict({**doc, "interference": [bad]})
    with pytest.raises(InputError, match="twice"):
        Calibration.from_dict({**doc, "interference": doc["interference"] * 2})
    with pytest.raises(InputError, match="list of at most 64"):
        Calibration.from_dict({**doc, "interference": {"a": 1}})
    text = json.dumps(
        {**doc, "interference": [{**doc["interference"][0], "vector": [1e200, 0, 0]}]}
    )
    with pytest.raises(InputError, match="out of range"):
        Calibration.from_json_text(text)


def test_units_and_frames_keep_the_vector():
    assert unit_of("current", "mG") == "mG/A" and unit_of("throttle", None) == "raw/throttle"
    cal = Calibration([1, 2, 3], np.diag([1.0, 2.0, 3.0]), interference=(_term(),))
    for other in (cal.as_frame("sensor"), cal.scaled(5.0), cal.without_interference()):
        expected = () if other.interference == () else cal.interference
        assert other.interference == expected


def test_a_negative_delay_reads_the_column_later():
    t = np.array([0.0, 0.1, 0.2, 0.3])
    x = np.array([0.0, 10.0, 20.0, 40.0])
    # x(t + 0.05): halfway to the next sample, held at the last value after the end
    np.testing.assert_allclose(delayed(x, t, -0.05), [5.0, 15.0, 30.0, 40.0])
