"""The one quasi-static detector (magfit.attitude.static) on hand-built signals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magfit.analysis.evaluate
import magfit.attitude.align
import magfit.methods.auto
import magfit.studies.compare
from magfit.attitude.static import (
    ACC_TOL,
    GRAVITY,
    GYR_TOL,
    WINDOW_S,
    static_mask,
)
from magfit.core.errors import InputError
from magfit.core.recording import Recording

RATE = 100.0  # Hz
G = 9.81


def _still(n: int = 1000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) / RATE
    return np.tile([0.0, 0.0, G], (n, 1)), np.zeros((n, 3)), t


def test_every_caller_uses_the_same_detector():
    for module in (
        magfit.attitude.align,
        magfit.analysis.evaluate,
        magfit.methods.auto,
        magfit.studies.compare,
    ):
        assert module.static_mask is static_mask, module.__name__
    assert (ACC_TOL, GYR_TOL, WINDOW_S, GRAVITY) == (0.2, 0.1, 0.2, 9.80665)


def test_a_turn_seen_by_the_gyro_costs_half_a_window_on_each_side():
    acc, gyr, t = _still()
    gyr[300:400, 2] = 0.5
    mask = static_mask(acc, gyr, t)
    half = round(0.5 * WINDOW_S * RATE)  # 10 rows
    want = np.ones(1000, bool)
    want[300 - half : 400 + half] = False
    np.testing.assert_array_equal(mask, want)
    # the same from a Recording, and in any row order when `t` is given
    rec = Recording(mag=np.ones((1000, 3)), t=t, acc=acc, gyr=gyr)
    np.testing.assert_array_equal(static_mask(rec), want)
    perm = np.random.default_rng(0).permutation(1000)
    np.testing.assert_array_equal(static_mask(acc[perm], gyr[perm], t[perm]), want[perm])
    # without a time column the rows are no time series: no window unless asked for
    np.testing.assert_array_equal(static_mask(acc, gyr), gyr[:, 2] == 0)
    np.testing.assert_array_equal(static_mask(acc, gyr, window=2 * half + 1), want)


@pytest.mark.parametrize(("rate", "static"), [(0.099, True), (0.101, False)])
def test_rate_threshold_is_in_rad_per_s(rate, static):
    acc, gyr, t = _still(200)
    gyr[:] = rate * np.array([0.6, 0.0, 0.8])
    assert static_mask(acc, gyr, t).all() == static and static_mask(acc, gyr, t).any() == static


@pytest.mark.parametrize(("excess", "static"), [(0.15, True), (-0.15, True), (0.25, False)])
def test_magnitude_tolerance_is_in_m_per_s2_in_any_unit(excess, static):
    acc, gyr, t = _still()
    acc[500:600, 2] += excess  # |a| − g inside or outside 0.2 m/s²
    mask = static_mask(acc, gyr, t)
    assert mask[500:600].all() == static and mask[:480].all() and mask[620:].all()
    # the same recording in g: g is taken from the data, the tolerance scales with it
    np.testing.assert_array_equal(static_mask(acc / G, gyr, t), mask)
    np.testing.assert_array_equal(static_mask(acc / G, gyr, t, gravity=1.0), mask)


def test_without_a_gyro_the_accelerometer_spread_finds_a_turn():
    # |a| stays g while the device turns about x at ω: only the spread over the window
    # (RMS of g·ω·τ, τ uniform over the 21 rows) sees it; its threshold is ACC_TOL.
    n = 1000
    t = np.arange(n) / RATE
    tau_sd = math.sqrt((21**2 - 1) / 12) / RATE
    for omega, static in ((0.2, True), (0.6, False)):
        assert (G * omega * tau_sd < ACC_TOL) == static  # 0.12 and 0.36 m/s²
        angle = np.zeros(n)
        angle[400:600] = omega * (t[400:600] - t[400])
        angle[600:] = angle[599]
        acc = Rotation.from_rotvec(np.c_[angle, 0 * angle, 0 * angle]).apply([0.0, 0.0, G])
        mask = static_mask(acc, None, t)
        assert mask[:380].all() and mask[620:].all()
        assert mask[420:580].all() == static and mask[420:580].any() == static
    # a bump of |a| is found with and without gyro
    acc, _, _ = _still(n)
    acc[700:720] *= 1.3
    assert not static_mask(acc, None, t)[690:730].any()


def test_separate_still_poses_are_judged_row_by_row():
    """Independent still poses logged at 100 Hz without a gyro: every row is still on its
    own, but the window spread of test 3 is that of the poses' directions. The rows are
    no continuous motion (median turn between rows near 90°), so each row is judged as
    without a time column; the same poses shaken by vibration stay refused."""
    n = 600
    t = np.arange(n) / RATE
    rng = np.random.default_rng(3)
    poses = Rotation.random(n, random_state=rng)
    acc = poses.inv().apply([0.0, 0.0, G]) + rng.normal(scale=0.034, size=(n, 3))
    mask = static_mask(acc, None, t)
    assert mask.mean() > 0.99  # the accelerometer noise is 0.034 m/s², 1/6 of ACC_TOL
    np.testing.assert_array_equal(mask, static_mask(acc, None, None))  # as without t
    shaken = acc + rng.normal(scale=3.0, size=(n, 3))  # vibration of 3 m/s² per axis
    assert not static_mask(shaken, None, t).any()
    # a quarter of the rows jolted: still 3/4 of the rows on their own, poses found
    jolted = acc.copy()
    jolted[::4] *= 1.2
    got = static_mask(jolted, None, t)
    assert not got[::4].any() and got[1::4].mean() > 0.99


def test_non_finite_rows_are_never_static_and_gyro_only_works():
    acc, gyr, t = _still(300)
    acc[100] = np.nan
    gyr[200, 0] = np.inf
    mask = static_mask(acc, gyr, t)
    assert not mask[90:111].any() and not mask[190:211].any() and mask[:90].all()
    only_gyr = static_mask(Recording(mag=np.ones((300, 3)), t=t, gyr=gyr))
    assert not only_gyr[190:211].any() and only_gyr[:190].all()


def test_input_errors():
    acc, gyr, t = _still(50)
    rec = Recording(mag=np.ones((50, 3)), t=t)
    with pytest.raises(InputError, match="static detection needs"):
        static_mask(rec)
    with pytest.raises(InputError, match="static detection needs"):
        static_mask(None, None, t)
    with pytest.raises(InputError, match="not both"):
        static_mask(Recording(mag=np.ones((50, 3)), acc=acc), gyr)
    with pytest.raises(InputError, match="`gyr` has"):
        static_mask(acc, gyr[:5])
    with pytest.raises(InputError, match="`t` to have shape"):
        static_mask(acc, gyr, t[:5])
    with pytest.raises(InputError, match="shape"):
        static_mask(acc[:, :2])
    for name in ("acc_tol", "gyr_tol", "window_s", "gravity"):
        for bad in (0.0, -1.0, math.nan, "x"):
            with pytest.raises(InputError, match=f"`{name}`"):
                static_mask(acc, gyr, t, **{name: bad})
    for bad in (0, 2.5, True):
        with pytest.raises(InputError, match="`window`"):
            static_mask(acc, window=bad)
    with pytest.raises(InputError, match="magnitude"):
        static_mask(np.zeros((5, 3)))
