r"""A simulated flight for the interference fit: throttle ramps, motor currents, a delay.

On top of a recording of :mod:`magfit.studies.simulate` (its attitudes, its sensor
distortion), :func:`simulate_flight` adds what motors do to a compass:

* a collective throttle of random ramps between random levels (0.1–0.95, a new level
  every ``step_s``);
* four motor outputs: the throttle plus a smooth differential (the attitude controller),
  clipped to 0–1;
* a battery current ``I = I_max · mean_j(motor_j^1.5)`` (amperes);
* the interference field ``k_I I(t − Δt) + Σ_j k_j motor_j(t − Δt)`` added to the raw
  samples (raw units, the sensor frame), as :mod:`magfit.core.interference` models it.

The columns ``throttle``, ``current`` and ``motor1`` … ``motor4`` go to ``extra``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from magfit.core.errors import InputError
from magfit.core.interference import delayed
from magfit.core.recording import Recording
from magfit.studies.simulate import smooth_noise

__all__ = ["MOTORS", "simulate_flight", "throttle_ramps"]

#: Motors of the simulated vehicle.
MOTORS = 4


def throttle_ramps(
    rng: np.random.Generator,
    t: np.ndarray,
    *,
    step_s: float = 0.7,
    low: float = 0.1,
    high: float = 0.95,
) -> np.ndarray:
    r"""Throttle (0–1) ramping linearly between random levels, one every ``step_s`` seconds.

    Parameters
    ----------
    rng : numpy.random.Generator
    t : ndarray, shape (N,)
        Times, seconds.
    step_s, low, high : float
        Ramp length (s) and the range of the levels.

    Returns
    -------
    ndarray, shape (N,)
    """
    if not 0 <= low < high <= 1 or not step_s > 0:
        raise InputError("throttle levels must satisfy 0 <= low < high <= 1, step_s > 0")
    knots = np.arange(float(t[0]), float(t[-1]) + 2 * step_s, step_s)
    return np.interp(t, knots, rng.uniform(low, high, len(knots)))


def simulate_flight(
    recording: Recording,
    rng: np.random.Generator,
    *,
    current_vector: np.ndarray | None = None,
    motor_vectors: np.ndarray | None = None,
    delay_s: float = 0.035,
    max_current_a: float = 32.0,
    differential: float = 0.15,
) -> Recording:
    r"""``recording`` with throttle ramps, motors, current and their interference added.

    Parameters
    ----------
    recording : Recording
        Raw samples with ``t`` (seconds), e.g. from :func:`magfit.studies.simulate.record`.
    rng : numpy.random.Generator
    current_vector : array_like, shape (3,), optional
        ``k_I``: raw units per ampere.
    motor_vectors : array_like, shape (4, 3), optional
        ``k_j``: raw units per unit output of motor ``j``.
    delay_s : float
        ``Δt`` ≥ 0, seconds.
    max_current_a : float
        Current at full output of every motor, amperes.
    differential : float
        RMS of each motor's smooth deviation from the throttle (0–1 units).

    Returns
    -------
    Recording
        The same rows; ``mag`` with the interference, ``extra`` with ``throttle``,
        ``current`` and ``motor1`` … ``motor4``.
    """
    if recording.t is None:
        raise InputError("a simulated flight needs the recording's times `t`")
    t = recording.t
    n = len(t)
    throttle = throttle_ramps(rng, t)
    sigma = max(1.0, 0.3 / float(np.median(np.diff(t))))  # 0.3 s correlation
    wobble = np.column_stack(
        [smooth_noise(rng, n, sigma, differential)[:, 0] for _ in range(MOTORS)]
    )
    motors = np.clip(throttle[:, None] + wobble, 0.0, 1.0)
    current = max_current_a * np.mean(motors**1.5, axis=1)
    field = np.zeros((n, 3))
    if current_vector is not None:
        field += np.outer(delayed(current, t, delay_s), np.asarray(current_vector, float))
    if motor_vectors is not None:
        vectors = np.asarray(motor_vectors, float)
        if vectors.shape != (MOTORS, 3):
            raise InputError(f"`motor_vectors` must have shape ({MOTORS}, 3), got {vectors.shape}")
        for j in range(MOTORS):
            field += np.outer(delayed(motors[:, j], t, delay_s), vectors[j])
    extra = dict(recording.extra)
    extra.update({"throttle": throttle, "current": current})
    extra.update({f"motor{j + 1}": motors[:, j] for j in range(MOTORS)})
    return replace(recording, mag=recording.mag + field, extra=extra)
