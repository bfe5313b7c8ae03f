r"""The checks shared by the flight-log readers (DataFlash and ULog).

:func:`check_indices` refuses instance numbers that are not integers >= 0.
:func:`check_log_rate` refuses a magnetometer stream slower than :data:`MIN_RATE_HZ`,
naming the logging setting to change. The reason for 10 Hz: the interference fit
searches delays of −100 to +100 ms (:mod:`magfit.methods.compensation`), which a slower stream
cannot resolve, and a calibration dance turns the vehicle by about 10° between samples at
that rate already (1.6 rad/s); default PX4 logging (1 Hz) gives a few dozen samples in a
flight, which no fit should pass.
"""

from __future__ import annotations

import numpy as np

from magfit.core.errors import InputError

__all__ = ["MIN_RATE_HZ", "check_indices", "check_log_rate", "log_rate_hz"]

#: Slowest magnetometer stream accepted, Hz.
MIN_RATE_HZ = 10.0


def check_indices(**values: object) -> None:
    r"""Refuse any of ``values`` (instance numbers by name) that is not an integer >= 0.

    Raises
    ------
    InputError
        Naming the first bad argument.
    """
    for name, value in values.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise InputError(f"`{name}` must be a non-negative integer, got {value!r}")


def log_rate_hz(t: np.ndarray) -> float:
    r"""Mean rate of samples at times ``t`` (seconds): ``(N − 1) / (t_max − t_min)``, Hz.

    Returns 0 for fewer than two samples or a zero span.
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return 0.0
    span = float(np.max(t) - np.min(t))
    return (t.size - 1) / span if span > 0 else 0.0


def check_log_rate(
    t: np.ndarray, source: str, stream: str, advice: str, min_rate_hz: float = MIN_RATE_HZ
) -> float:
    r"""Refuse a magnetometer stream slower than ``min_rate_hz``.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times, seconds.
    source, stream : str
        File and stream (``"sensor_mag 0"``, ``"MAG 1"``) for the message.
    advice : str
        The logging setting to change, appended to the message.
    min_rate_hz : float
        Threshold, Hz (0 accepts any rate).

    Returns
    -------
    float
        The measured rate, Hz.

    Raises
    ------
    InputError
        The rate is below the threshold; the message gives the rate, the sample count
        and ``advice``.
    """
    rate = log_rate_hz(t)
    if min_rate_hz > 0 and rate < min_rate_hz:
        span = float(np.ptp(t)) if len(t) else 0.0
        raise InputError(
            f"{source}: {stream} is logged at {rate:.3g} Hz ({len(t)} samples in {span:.0f} s), "
            f"below the {min_rate_hz:g} Hz a calibration needs; {advice}"
        )
    return rate
