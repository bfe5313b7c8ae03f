"""magfit.core.recording: the Recording container, as_mag_array and parse_range.

Oracles: hand-written arrays and index arithmetic (numpy fancy indexing of the same
arrays), literal expected error texts from the module's contract.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from magfit.core.errors import InputError
from magfit.core.recording import Recording, as_mag_array, parse_range


def _rec(n: int = 5, **kw) -> Recording:
    """A recording whose rows are recognisable: mag row k = (k, 10k, 100k)."""
    k = np.arange(n, dtype=float)
    fields = {
        "mag": np.c_[k, 10 * k, 100 * k],
        "t": 0.5 * k,
        "acc": np.c_[k + 0.1, k + 0.2, k + 0.3],
        "gyr": np.c_[-k, -2 * k, -3 * k],
        "quat": np.c_[np.ones(n), np.zeros((n, 3))],
        "ref_valid": k % 2 == 0,
        "unit": "uT",
        "extra": {"dev_off": 7 * k},
        "source": "file.csv",
    }
    fields.update(kw)
    return Recording(**fields)


# ---------------------------------------------------------------------- as_mag_array
def test_as_mag_array_converts_lists_and_ints_to_float64():
    arr = as_mag_array([[1, 2, 3], [4, 5, 6]])
    assert arr.dtype == np.float64 and arr.shape == (2, 3)
    np.testing.assert_array_equal(arr, [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    assert as_mag_array(np.empty((0, 3))).shape == (0, 3)


@pytest.mark.parametrize("bad", [[1.0, 2.0, 3.0], np.ones((4, 2)), np.ones((2, 3, 1)), 5.0])
def test_as_mag_array_rejects_wrong_shapes_with_the_shape(bad):
    with pytest.raises(InputError, match=r"`mag` to have shape \(N, 3\), got"):
        as_mag_array(bad)


def test_as_mag_array_names_the_argument_and_counts_bad_rows():
    with pytest.raises(InputError, match=r"`acc` to have shape \(N, 3\), got \(3,\)"):
        as_mag_array([1, 2, 3], name="acc")
    y = np.zeros((6, 3))
    y[1, 0] = np.nan
    y[4, :] = np.inf  # one row with three bad values still counts once
    y[5, 2] = -np.inf
    with pytest.raises(InputError, match=r"`mag` has 3 row\(s\) with NaN or infinite"):
        as_mag_array(y)


@pytest.mark.parametrize("bad", [[["a", "b", "c"]], [[1, [2], 3]], [{"x": 1}]])
def test_as_mag_array_rejects_non_numeric(bad):
    with pytest.raises(InputError, match="numeric"):
        as_mag_array(bad)


# ---------------------------------------------------------------------- parse_range
@pytest.mark.parametrize(
    "text, want",
    [
        ("1:2", (1.0, 2.0)),
        (" 1.5 : 20 ", (1.5, 20.0)),
        (":3", (-math.inf, 3.0)),
        ("3:", (3.0, math.inf)),
        (":", (-math.inf, math.inf)),
        ("-2e1:-1", (-20.0, -1.0)),
        ((1, 4), (1.0, 4.0)),
    ],
)
def test_parse_range_values(text, want):
    got = parse_range(text)
    assert got == want
    assert all(isinstance(v, float) for v in got)


def test_parse_range_none_is_none():
    assert parse_range(None) is None


@pytest.mark.parametrize(
    "text, match",
    [
        ("1", "must look like START:END"),
        ("1:2:3", "must look like START:END"),
        ("a:2", "must be numbers"),
        ("1:b", "must be numbers"),
        ("2:1", "is empty"),
        ("2:2", "is empty"),
    ],
)
def test_parse_range_errors(text, match):
    with pytest.raises(InputError, match=match):
        parse_range(text)


# ---------------------------------------------------------------------- construction
def test_construction_converts_types_and_keeps_labels():
    r = Recording(
        mag=[[1, 2, 3]],
        t=[0],
        ref_valid=[1],
        extra={"x": [4]},
        unit="mG",
        source="a.csv",
    )
    assert r.mag.dtype == np.float64 and r.t.dtype == np.float64
    assert r.ref_valid.dtype == bool and r.ref_valid.tolist() == [True]
    assert r.extra["x"].dtype == np.float64
    assert (r.unit, r.source, len(r)) == ("mG", "a.csv", 1)
    assert r.acc is None and r.gyr is None and r.quat is None


def test_defaults():
    r = Recording(mag=np.zeros((2, 3)))
    assert r.unit is None and r.source == "" and r.extra == {}
    assert Recording(mag=np.zeros((2, 3))).extra is not r.extra  # no shared default


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"mag": np.zeros((3, 2))}, r"`mag` to have shape \(N, 3\), got \(3, 2\)"),
        ({"t": np.zeros(4)}, r"`t` to have shape \(5,\), got \(4,\)"),
        ({"acc": np.zeros((5, 2))}, r"`acc` to have shape \(5, 3\), got \(5, 2\)"),
        ({"gyr": np.zeros((4, 3))}, r"`gyr` to have shape \(5, 3\)"),
        ({"quat": np.zeros((5, 3))}, r"`quat` to have shape \(5, 4\), got \(5, 3\)"),
        ({"ref_valid": np.ones((5, 1), bool)}, r"`ref_valid` to have shape \(5,\)"),
    ],
)
def test_construction_rejects_mismatched_companions(kw, match):
    with pytest.raises(InputError, match=match):
        _rec(**kw)


# ---------------------------------------------------------------------- select
def test_select_by_mask_picks_every_array_the_same_rows():
    r = _rec(6)
    mask = np.array([True, False, False, True, True, False])
    s = r.select(mask)
    idx = [0, 3, 4]
    assert len(s) == 3
    np.testing.assert_array_equal(s.mag, np.c_[idx, np.multiply(idx, 10), np.multiply(idx, 100)])
    np.testing.assert_array_equal(s.t, 0.5 * np.array(idx))
    np.testing.assert_array_equal(s.acc[:, 0], np.array(idx) + 0.1)
    np.testing.assert_array_equal(s.gyr[:, 2], -3.0 * np.array(idx))
    assert s.quat.shape == (3, 4)
    assert s.ref_valid.tolist() == [True, False, True]
    np.testing.assert_array_equal(s.extra["dev_off"], 7.0 * np.array(idx))
    assert (s.unit, s.source) == ("uT", "file.csv")
    assert len(r) == 6  # the original is untouched


def test_select_by_indices_keeps_order_and_repeats():
    r = _rec(5)
    s = r.select(np.array([4, 1, 1]))
    np.testing.assert_array_equal(s.mag[:, 0], [4.0, 1.0, 1.0])
    np.testing.assert_array_equal(s.t, [2.0, 0.5, 0.5])
    assert s.ref_valid.tolist() == [True, False, False]


def test_select_leaves_missing_companions_missing():
    r = Recording(mag=np.arange(12.0).reshape(4, 3))
    s = r.select(np.array([False, True, True, False]))
    np.testing.assert_array_equal(s.mag, [[3, 4, 5], [6, 7, 8]])
    assert s.t is None and s.acc is None and s.gyr is None and s.quat is None
    assert s.ref_valid is None and s.extra == {}


# ---------------------------------------------------------------------- time_slice
def test_time_slice_is_half_open():
    r = _rec(8)  # t = 0, 0.5, ..., 3.5
    s = r.time_slice("1:2")
    np.testing.assert_array_equal(s.t, [1.0, 1.5])
    np.testing.assert_array_equal(r.time_slice("3:").t, [3.0, 3.5])
    np.testing.assert_array_equal(r.time_slice(":0.5").t, [0.0])
    np.testing.assert_array_equal(r.time_slice((0.5, 1.0)).mag[:, 0], [1.0])
    assert r.time_slice(None) is r


def test_time_slice_errors_name_the_source():
    r = _rec(4)
    with pytest.raises(
        InputError, match=r"file.csv: no samples in time range 10:20 \(t spans 0 to 1.5 s\)"
    ):
        r.time_slice("10:20")
    no_t = Recording(mag=np.zeros((3, 3)))
    with pytest.raises(InputError, match="data: a time range needs a `t` column"):
        no_t.time_slice("0:1")


def test_as_row_mask_takes_one_boolean_per_sample():
    from magfit.core.recording import as_row_mask

    assert as_row_mask(None, 3) is None
    mask = np.array([True, False, True])
    assert as_row_mask(mask, 3) is not None and as_row_mask(mask, 3).tolist() == mask.tolist()
    with pytest.raises(InputError, match="`exclude` must be a boolean array of 3 values"):
        as_row_mask(np.array([1, 0, 1]), 3)
    with pytest.raises(InputError, match="`skip` must be a boolean array of 4 values"):
        as_row_mask(mask, 4, "skip")
