r"""The quasi-static detector: which samples were recorded while the device was still.

One detector serves the inertial alignment (docs/theory.md §4.6.1: the dot-product
invariance holds only without dynamic acceleration), the tilt-aided fit of ``auto`` and
the static-only evaluation and comparison of heading errors (docs/theory.md §5.1).

Criterion
    Let ``W_k`` be the centred window of ``2h + 1`` samples around sample ``k``
    (``h = round(window_s / (2·Δt))`` with ``Δt`` the median sample period; without a time
    column ``h = window // 2`` samples). Sample ``k`` is static when

    1. every sample ``j`` in ``W_k`` has ``| |a_j| − g | < acc_tol`` (accelerometer given),
    2. every sample ``j`` in ``W_k`` has ``|ω_j| < gyr_tol`` (gyro given), and
    3. without a gyro, the accelerometer is quiet over ``W_k``: the RMS vector deviation
       ``sqrt(Σ_axes var_{W_k}(a))`` is below ``acc_tol`` (a rotation turns ``a`` without
       changing ``|a|``, so test 1 alone would pass a slow turn).

    ``g`` is ``gravity`` when given, else the median of the finite ``|a_j|``: that absorbs
    the accelerometer's own scale error and works in any unit. ``acc_tol`` is in m/s² and
    is converted to the accelerometer's unit by ``g ↔ 9.80665 m/s²`` (in g units the test is
    ``| |a| − g | < acc_tol/9.80665``). Criteria without data are skipped; rows with
    non-finite values are never static. Rows out of time order are evaluated in time order
    and returned in input order.
Tolerances (defaults)
    ``acc_tol`` = :data:`ACC_TOL` = 0.2 m/s² (≈ 2 % of g). Accelerometer noise of phone and
    IMU parts is 0.01–0.04 m/s² per axis and sample (the simulator's 3.5 mg = 0.034 m/s²),
    so still samples pass test 1 by more than 5 σ and test 3 (the RMS of three axes) by
    about 3 σ; a linear acceleration of 0.2 m/s² tilts the measured down vector by at most
    atan(0.2/9.81) = 1.2°.
    ``gyr_tol`` = :data:`GYR_TOL` = 0.1 rad/s (5.7 °/s). Well above MEMS gyro noise and
    uncalibrated bias (≈ 0.001–0.02 rad/s), below a slow deliberate turn (≥ 10 °/s); at
    0.1 rad/s a 10 ms skew between magnetometer, accelerometer and reference costs 0.06°.
    ``window_s`` = :data:`WINDOW_S` = 0.2 s: two periods of 10 Hz hand tremor and 11–21
    samples at 50–100 Hz, enough for the spread of test 3; requiring the whole window to
    pass also drops the first and last 0.1 s of every hold, where a slew starts or ends
    below the thresholds.
    Without a time column the rows are not assumed to be a time series: ``window``
    (default 1 sample) applies, i.e. per-sample tests 1 and 2 only. The same holds, with
    a time column but no gyro, for rows that are separate still poses (most rows pass
    test 1 on their own while the accelerometer direction jumps by a median of 20° or
    more from row to row: no continuous motion does that, see ``_still_poses``).
"""

from __future__ import annotations

import math

import numpy as np

from magfit.core.errors import InputError
from magfit.core.numeric import row_norms
from magfit.core.recording import Recording, as_rows

__all__ = ["ACC_TOL", "GRAVITY", "GYR_TOL", "WINDOW_S", "static_mask"]

#: Standard gravity, m/s².
GRAVITY = 9.80665
#: Default tolerance on the accelerometer magnitude and spread, m/s².
ACC_TOL = 0.2
#: Default angular-rate threshold, rad/s.
GYR_TOL = 0.1
#: Default window length, s.
WINDOW_S = 0.2
#: Rows of separate still poses (:func:`_still_poses`): the share of rows still on their
#: own, and the median turn of the accelerometer direction between consecutive rows.
POSE_STILL_FRACTION = 0.5
POSE_TURN_DEG = 20.0


def _positive(name: str, value: object) -> float:
    ok = isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
    if not (ok and math.isfinite(float(value)) and float(value) > 0):
        raise InputError(f"`{name}` must be a positive number, got {value!r}")
    return float(value)


def static_mask(
    acc: np.ndarray | Recording | None = None,
    gyr: np.ndarray | None = None,
    t: np.ndarray | None = None,
    *,
    gravity: float | None = None,
    acc_tol: float = ACC_TOL,
    gyr_tol: float = GYR_TOL,
    window_s: float = WINDOW_S,
    window: int = 1,
) -> np.ndarray:
    r"""Quasi-static samples (criterion and tolerances in the module docstring).

    Parameters
    ----------
    acc : ndarray, shape (N, 3), or Recording, optional
        Specific force, any unit (m/s² or g). A :class:`~magfit.core.recording.Recording`
        supplies ``acc``, ``gyr`` and ``t`` itself (then ``gyr`` and ``t`` must be omitted).
    gyr : ndarray, shape (N, 3), optional
        Angular rate, rad/s.
    t : ndarray, shape (N,), optional
        Time, s; with it the window is ``window_s`` long.
    gravity : float, optional
        ``g`` in the unit of ``acc`` (default: the median of ``|a|``).
    acc_tol : float
        Tolerance on ``| |a| − g |`` and on the accelerometer spread, m/s² (default 0.2).
    gyr_tol : float
        Rate threshold, rad/s (default 0.1).
    window_s : float
        Window length, s, when ``t`` is given (default 0.2).
    window : int
        Window length in samples when ``t`` is not given (default 1: no window; an even
        length counts as the next odd one).

    Returns
    -------
    ndarray of bool, shape (N,)

    Raises
    ------
    InputError
        Neither accelerometer nor gyro data, mismatched shapes, a non-positive tolerance
        or window, a non-positive ``gravity``.

    Examples
    --------
    >>> import numpy as np
    >>> acc = np.tile([0.0, 0.0, 9.81], (6, 1))
    >>> gyr = np.zeros((6, 3)); gyr[3, 2] = 0.5  # turning at 0.5 rad/s in row 3
    >>> static_mask(acc, gyr).tolist()
    [True, True, True, False, True, True]
    """
    where = ""
    if isinstance(acc, Recording):
        if gyr is not None or t is not None:
            raise InputError("give either a Recording or the `acc`, `gyr`, `t` arrays, not both")
        where = f"{acc.source or 'recording'}: "
        acc, gyr, t = acc.acc, acc.gyr, acc.t
    if acc is None and gyr is None:
        raise InputError(
            f"{where}static detection needs accelerometer or gyro data (ax,ay,az or gx,gy,gz)"
        )
    acc = None if acc is None else as_rows(acc, "acc")
    gyr = None if gyr is None else as_rows(gyr, "gyr")
    n = len(acc) if acc is not None else len(gyr)
    if acc is not None and gyr is not None and len(gyr) != n:
        raise InputError(f"`gyr` has {len(gyr)} rows but `acc` has {n}")
    acc_tol = _positive("acc_tol", acc_tol)
    gyr_tol = _positive("gyr_tol", gyr_tol)
    window_s = _positive("window_s", window_s)
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise InputError(f"`window` must be a positive number of samples, got {window!r}")
    if t is not None:
        t = np.asarray(t, dtype=float)
        if t.shape != (n,):
            raise InputError(f"Expected `t` to have shape ({n},), got {t.shape}.")
        if n > 1 and np.any(np.diff(t) < 0):
            # rows out of time order: evaluate on the time-sorted rows, return in input order
            order = np.argsort(t, kind="stable")
            out = np.empty(n, dtype=bool)
            out[order] = static_mask(
                None if acc is None else acc[order],
                None if gyr is None else gyr[order],
                t[order],
                gravity=gravity,
                acc_tol=acc_tol,
                gyr_tol=gyr_tol,
                window_s=window_s,
                window=window,
            )
            return out
    half = int(window) // 2
    if t is not None and n > 1:
        dt = float(np.median(np.diff(t)))
        if math.isfinite(dt) and dt > 0:
            half = round(0.5 * window_s / dt)
    half = max(min(half, n // 2), 0)
    ok = np.ones(n, dtype=bool)
    quiet = np.ones(n, dtype=bool)
    if acc is not None:
        norms = np.linalg.norm(acc, axis=1)
        finite = np.isfinite(norms)
        if gravity is not None:
            g = _positive("gravity", gravity)
        elif finite.any():
            g = float(np.median(norms[finite]))
        else:
            g = math.nan
        if not (math.isfinite(g) and g > 0):
            raise InputError(f"{where}no finite, non-zero accelerometer magnitude to take g from")
        tol = acc_tol * g / GRAVITY  # m/s² → unit of acc
        with np.errstate(invalid="ignore"):
            ok &= np.abs(norms - g) < tol
        if gyr is None and half > 0 and _still_poses(acc, ok):
            half = 0  # rows of separate still poses, not one motion: per-sample tests
        if gyr is None and half > 0:
            a = np.where(finite[:, None], acc, 0.0)
            mean = _window_mean(a, half)
            mean_sq = _window_mean(a * a, half)
            spread = np.sqrt(np.maximum(mean_sq - mean * mean, 0.0).sum(axis=1))
            quiet = spread < tol
    if gyr is not None:
        with np.errstate(invalid="ignore"):
            ok &= np.linalg.norm(gyr, axis=1) < gyr_tol
    if half > 0:
        ok = _all_in_window(ok, half)
    return ok & quiet


def _still_poses(acc: np.ndarray, still: np.ndarray) -> bool:
    r"""Whether the rows are separate still poses rather than one continuous motion.

    True when at least :data:`POSE_STILL_FRACTION` of the rows pass test 1 on their own
    and the accelerometer direction turns by a median of at least
    :data:`POSE_TURN_DEG` between consecutive rows. A continuous motion turns the down
    vector by a few degrees per sample (20° per sample at 50 Hz is 1,000 °/s), and
    vibration strong enough to scatter the direction by tens of degrees leaves few
    samples with ``|a|`` within ``acc_tol`` of ``g``; still poses pass test 1 by more
    than 5 σ of accelerometer noise. Such rows are judged one by one, as rows without a
    time column are.
    """
    if len(acc) < 3 or not np.count_nonzero(still) >= POSE_STILL_FRACTION * len(acc):
        return False
    with np.errstate(invalid="ignore", divide="ignore"):
        u = acc / row_norms(acc)[:, None]
        cos = np.einsum("ij,ij->i", u[1:], u[:-1])
    cos = cos[np.isfinite(cos)]
    return bool(cos.size) and float(np.median(cos)) <= math.cos(math.radians(POSE_TURN_DEG))


def _window_mean(values: np.ndarray, half: int) -> np.ndarray:
    """Mean over the ``2 half + 1`` rows centred on each row (edge rows repeated), shape
    as ``values`` (N, 3). A strided view: no (N, 3, window) copy."""
    padded = np.pad(values, ((half, half), (0, 0)), mode="edge")
    view = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1, axis=0)
    return view.mean(axis=-1)


def _all_in_window(ok: np.ndarray, half: int) -> np.ndarray:
    """Whether every row within ``half`` rows of each row is ``ok`` (edge rows repeated):
    a count of the rows that are not, by cumulative sums (exact)."""
    size = 2 * half + 1
    bad = np.concatenate([[0], np.cumsum(np.pad(~ok, half, mode="edge"), dtype=np.int64)])
    return (bad[size:] - bad[:-size]) == 0
