r"""Compass–motor and current compensation: the calibration plus interference terms.

The model (docs/theory.md §13, :mod:`magfit.core.interference`)

.. math:: m_i = W\,\Bigl(y_i - o - \sum_j k_j\, x_j(t_i - \Delta t)\Bigr),
          \qquad |m_i| = F

has one vector ``k_j`` (raw units per ampere, or per unit throttle) per column ``x_j``
of the chosen source (``current``, ``throttle``, or several per-motor columns) and one
delay ``Δt`` for the source, searched in ``[−max_delay_s, max_delay_s]`` (a negative delay:
the logged column lags the field, e.g. a filtered current sensor).

The fit (:func:`fit_compensated`):

1. **Start.** The base method (any registered method, through :func:`magfit.fit`) on the
   raw samples gives ``o`` and ``W``; ``k = 0``.
2. **Joint refinement.** For a fixed ``Δt``, ``o``, a lower-triangular ``W`` and every
   ``k_j`` are refined together by :func:`magfit.methods.lsq.solve` on the distance
   residual ``|W(y_i − o − Σ k_j x_j)| − F`` in pre-conditioned units.
3. **Delay.** The residual sum of squares ``S(Δt)`` of step 2 is profiled on a grid of
   step ``min(5 ms, half the median sample interval)``, at least ``max_delay_s/20`` (at
   most 41 points) over ``[−max_delay_s, max_delay_s]``, then
   refined by a golden-section search around the best grid point. The 95 % interval is
   the set of grid delays with ``S(Δt) − S_min ≤ 3.84 σ̂²`` (the likelihood-ratio bound of
   one parameter, ``σ̂² = S_min/(N − p)``); successive samples are correlated, so it is a
   lower bound of the true uncertainty. A best delay on a bound of the search
   (``delay_at_bound``) means the true one may lie beyond it.
4. **Finish.** The data are corrected by ``Σ k_j x_j(t − Δt)`` and the base method is run
   again on them, so the result keeps the base method's own model, frame and
   diagnostics; the terms are attached as :attr:`Calibration.interference`.

Reported under ``diagnostics["compensation"]``: the source and columns, the delay and
its interval, each ``k`` with its standard error and the χ² test of ``k = 0`` (3 degrees
of freedom per term, 95 %: 7.81), the interference as ArduPilot states it (the field at
full current — the largest current in the data — or at full throttle, in % of the Earth
field: ``100 |W k| x_full / F``, the interference calibrated like the field), and the
current-correlated residual before and after: the RMS of the part of
the magnitude residual explained by the regressors ``x_j m̂_i`` (the linearisation of the
model in ``k``), for the calibration fitted without and with compensation.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from magfit.core.calibration import Calibration, lower_triangular_part
from magfit.core.errors import DegenerateDataError, InputError
from magfit.core.interference import (
    SOURCES,
    Interference,
    delayed,
    interference_field,
    unit_of,
)
from magfit.core.numeric import golden_minimum
from magfit.core.recording import Recording
from magfit.methods.lsq import magnitude_jacobian, magnitude_residual, solve

__all__ = [
    "CHI2_3_95",
    "LR_95",
    "MAX_DELAY_S",
    "MAX_VIF",
    "Compensation",
    "correlated_residual",
    "fit_compensated",
    "parse_compensate",
]

#: Delays searched, seconds: ``[-MAX_DELAY_S, MAX_DELAY_S]``.
MAX_DELAY_S = 0.1
#: 95 % point of χ² with one degree of freedom (the delay's likelihood-ratio interval).
LR_95 = 3.841
#: 95 % point of χ² with three degrees of freedom (the test of ``k = 0`` for one term).
CHI2_3_95 = 7.815
#: Largest variance inflation factor of per-motor columns accepted: above it the columns
#: are so nearly collinear that their terms are not separately determined (the usual
#: regression rule of thumb is 10).
MAX_VIF = 10.0
#: Largest throttle value accepted (throttle must be 0–1; a little overshoot is allowed).
MAX_THROTTLE = 1.05

_LOWER = np.tril_indices(3)
_MOTOR = re.compile(r"^motor\d+$")


@dataclass(frozen=True)
class Compensation:
    r"""A parsed ``--compensate`` request.

    Attributes
    ----------
    source : {"current", "throttle"}
    columns : tuple of str
        The data columns, one term each.
    """

    source: str
    columns: tuple[str, ...]


def parse_compensate(text: str, columns: list[str] | tuple[str, ...]) -> Compensation:
    r"""Parse ``"current"``, ``"throttle"``, ``"SOURCE:COLUMN[,COLUMN…]"`` or ``"throttle:motors"``.

    ``SOURCE`` alone uses the column of that name; ``throttle:motors`` every column named
    ``motor<N>`` (per-motor terms).

    Parameters
    ----------
    text : str
    columns : sequence of str
        The data columns available.

    Returns
    -------
    Compensation

    Raises
    ------
    InputError
        An unknown source, or a column the data lack (one line, naming what is there).
    """
    if not isinstance(text, str):
        raise InputError(f"`compensate` must be a string, got {type(text).__name__}")
    source, _, rest = text.partition(":")
    source = source.strip()
    if source not in SOURCES:
        raise InputError(
            f"--compensate must be current, throttle, current:COLUMN or throttle:COLUMN, "
            f"got {text!r:.60}"
        )
    if not rest.strip():
        wanted: tuple[str, ...] = (source,)
    elif rest.strip() == "motors":
        wanted = tuple(sorted((c for c in columns if _MOTOR.match(c)), key=lambda c: int(c[5:])))
        if not wanted:
            raise InputError("--compensate throttle:motors: the data have no motor<N> columns")
    else:
        wanted = tuple(c.strip() for c in rest.split(","))
    if len(set(wanted)) != len(wanted) or not all(wanted):
        raise InputError(f"--compensate {text!r:.60}: empty or repeated column names")
    lacking = [c for c in wanted if c not in columns]
    if lacking:
        shown = ", ".join(sorted(columns)[:12]) or "none"
        raise InputError(
            f"--compensate {source}: the data lack the column(s) {', '.join(lacking)} "
            f"(extra columns present: {shown})"
        )
    return Compensation(source, wanted)


def _check_columns(request: Compensation, x: np.ndarray, what: str) -> None:
    """Refuse columns that cannot determine their terms (constant, out of range, collinear)."""
    for j, name in enumerate(request.columns):
        col = x[:, j]
        if not np.all(np.isfinite(col)):
            bad = int(np.count_nonzero(~np.isfinite(col)))
            raise InputError(f"{what}: column {name!r} has {bad} non-finite value(s)")
        if request.source == "throttle" and (col.min() < -0.05 or col.max() > MAX_THROTTLE):
            raise InputError(
                f"{what}: throttle column {name!r} spans {col.min():.3g} to {col.max():.3g}; "
                "throttle must be 0-1 (convert percent or PWM first)"
            )
        spread = float(np.std(col))
        if not spread > 1e-9 * max(float(np.abs(col).max()), 1e-300):
            raise DegenerateDataError(
                f"{what}: column {name!r} is constant ({col[0]:.4g}): its interference cannot "
                "be told from the hard-iron offset; record a throttle or current ramp"
            )
    if x.shape[1] > 1:
        centred = x - x.mean(axis=0)
        corr = np.corrcoef(centred, rowvar=False)
        try:
            vif = np.diag(np.linalg.inv(corr))
        except np.linalg.LinAlgError:
            vif = np.array([math.inf])
        worst = float(np.max(vif)) if np.all(np.isfinite(vif)) else math.inf
        if not worst <= MAX_VIF:
            raise DegenerateDataError(
                f"{what}: the columns {', '.join(request.columns)} are nearly collinear "
                f"(variance inflation {worst:.3g} > {MAX_VIF:g}): per-column terms are not "
                "determined; drive the motors differently or compensate one summed column"
            )


@dataclass
class _Joint:
    """The joint model for one delay, in pre-conditioned units (``u = (y − μ)/s``)."""

    u: np.ndarray  # (N, 3)
    x: np.ndarray  # (N, J) columns (undelayed)
    t: np.ndarray | None

    def columns_at(self, delay: float) -> np.ndarray:
        if delay == 0:
            return self.x
        return np.column_stack([delayed(c, self.t, delay) for c in self.x.T])

    @staticmethod
    def unpack(p: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        matrix = np.zeros((3, 3))
        matrix[_LOWER] = p[:6]
        return matrix, p[6:9], p[9:].reshape(j, 3)

    def residual(self, p: np.ndarray, xd: np.ndarray) -> np.ndarray:
        matrix, offset, k = self.unpack(p, xd.shape[1])
        return magnitude_residual(matrix, offset + xd @ k, self.u, 1.0, squared=False)

    def jacobian(self, p: np.ndarray, xd: np.ndarray) -> np.ndarray:
        matrix, offset, k = self.unpack(p, xd.shape[1])
        base = magnitude_jacobian(matrix, offset + xd @ k, self.u, squared=False, entries=_LOWER)
        terms = (base[:, 6:9][:, None, :] * xd[:, :, None]).reshape(len(xd), -1)
        return np.hstack([base, terms])

    def solve(self, p0: np.ndarray, delay: float) -> tuple[np.ndarray, float, np.ndarray]:
        xd = self.columns_at(delay)
        result = solve(self.residual, p0, self.jacobian, method="lm", args=(xd,))
        if not result.ok:
            raise DegenerateDataError(f"the joint interference fit failed: {result.message}")
        fun = self.residual(result.x, xd)
        return result.x, float(fun @ fun), xd


def correlated_residual(residual: np.ndarray, directions: np.ndarray, x: np.ndarray) -> float:
    r"""RMS of the part of ``residual`` explained by the regressors ``x_j m̂_i`` (3J columns).

    Parameters
    ----------
    residual : ndarray, shape (N,)
        Magnitude residuals ``|m_i| − F`` (any unit).
    directions : ndarray, shape (N, 3)
        Calibrated unit directions ``m̂_i``.
    x : ndarray, shape (N, J)
        The (delayed) columns.

    Returns
    -------
    float
        Units of ``residual``; 0 when nothing is explained.
    """
    x = x - x.mean(axis=0)
    design = (x[:, :, None] * directions[:, None, :]).reshape(len(x), -1)
    # a constant or an offset error (directions alone) is not "correlated": fitted, not counted
    design = np.column_stack([design, directions, np.ones(len(x))])
    coef, *_ = np.linalg.lstsq(design, residual, rcond=None)
    explained = design[:, : x.shape[1] * 3] @ coef[: x.shape[1] * 3]
    return float(np.sqrt(np.mean(explained * explained)))


def _directions_and_residual(cal: Calibration, mag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = (mag - cal.hard_iron_offset) @ cal.soft_iron_matrix.T
    norm = np.linalg.norm(m, axis=1)
    return m / np.maximum(norm, 1e-300)[:, None], norm - cal.field_strength


def _delay_grid(t: np.ndarray | None, max_delay: float) -> np.ndarray:
    if t is None or max_delay == 0:
        return np.zeros(1)
    dt = np.diff(t)
    positive = dt[dt > 0]
    median = float(np.median(positive)) if positive.size else 0.005
    step = max(min(0.005, 0.5 * median), max_delay / 20)  # at most 41 solves
    half = math.ceil(max_delay / step - 1e-9)
    return np.linspace(-max_delay, max_delay, 2 * half + 1)


def fit_compensated(
    recording: Recording,
    compensate: str,
    base_fit: Callable[[Recording], Calibration],
    *,
    max_delay_s: float = MAX_DELAY_S,
) -> Calibration:
    r"""Fit a calibration with interference terms (see the module docstring).

    Parameters
    ----------
    recording : Recording
        Raw samples, with the columns of ``compensate`` in ``extra`` and ``t`` (seconds)
        for the delay search (without ``t`` the delay is 0).
    compensate : str
        ``"current"``, ``"throttle"``, ``"SOURCE:COLUMN[,COLUMN…]"`` or
        ``"throttle:motors"`` (:func:`parse_compensate`).
    base_fit : callable
        ``base_fit(recording) -> Calibration``: the base method (:func:`magfit.fit` with
        its method and options).
    max_delay_s : float
        Half-width of the delay search, seconds (0 disables it).

    Returns
    -------
    Calibration
        The base method's result on the corrected data, with :attr:`interference` set and
        ``diagnostics["compensation"]``; the base result as it is when it failed.

    Raises
    ------
    InputError
        A column the data lack, non-finite or out-of-range values.
    DegenerateDataError
        A constant column, collinear per-motor columns, or a joint fit that failed.
    """
    if not isinstance(recording, Recording):
        raise InputError("--compensate needs a recording with its columns, not bare samples")
    what = recording.source or "data"
    columns = [k for k, v in recording.extra.items() if v.ndim == 1]
    request = parse_compensate(compensate, columns)
    if not (isinstance(max_delay_s, (int, float)) and 0 <= max_delay_s <= MAX_DELAY_S):
        raise InputError(f"`max_delay_s` must be in [0, {MAX_DELAY_S}] s, got {max_delay_s!r}")
    x = np.column_stack([recording.extra[c] for c in request.columns])
    _check_columns(request, x, what)
    t = recording.t
    if t is not None and (not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0)):
        raise InputError(f"{what}: the delay search needs finite, non-decreasing times `t`")

    start = base_fit(recording)
    if not start.success:
        return start
    mag = recording.mag
    mu = mag.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((mag - mu) ** 2, axis=1))))
    if not scale > 0:
        raise DegenerateDataError(f"{what}: all samples are identical: nothing to fit")
    field = start.field_strength
    joint = _Joint(u=(mag - mu) / scale, x=x, t=t)
    lower = lower_triangular_part(start.soft_iron_matrix) * (scale / field)
    p0 = np.concatenate(
        [lower[_LOWER], (start.hard_iron_offset - mu) / scale, np.zeros(3 * x.shape[1])]
    )

    grid = _delay_grid(t, float(max_delay_s))
    profile: dict[float, float] = {}
    solutions: dict[float, np.ndarray] = {}
    p = p0
    for delay in grid:
        p, cost, _ = joint.solve(p, float(delay))
        profile[float(delay)], solutions[float(delay)] = cost, p
    best = min(profile, key=profile.get)
    if len(grid) > 1:
        step = float(grid[1] - grid[0])
        lo, hi = max(-float(max_delay_s), best - step), min(float(max_delay_s), best + step)

        def cost_at(delay: float) -> float:
            value = joint.solve(solutions[best], float(delay))[1]
            profile[float(delay)] = value
            return value

        found, value, _ = golden_minimum(cost_at, lo, hi, 2e-4)
        if value < profile[best]:
            best = float(found)
    p, cost, xd = joint.solve(solutions.get(best, p), best)
    n, n_par = len(mag), len(p)
    sigma2 = cost / max(n - n_par, 1)
    inside = [d for d, s in profile.items() if s - cost <= LR_95 * sigma2]
    jac = joint.jacobian(p, xd)
    try:
        cov = np.linalg.inv(jac.T @ jac) * sigma2
    except np.linalg.LinAlgError:
        cov = np.full((n_par, n_par), math.nan)

    _, _, k_u = joint.unpack(p, x.shape[1])
    vectors = k_u * scale
    unit = unit_of(request.source, recording.unit)
    terms = tuple(
        Interference(request.source, c, vectors[j], unit, float(best))
        for j, c in enumerate(request.columns)
    )
    corrected = replace(
        recording,
        mag=mag - interference_field(terms, recording.extra, t, n, what),
        extra=dict(recording.extra),
    )
    final = base_fit(corrected)
    if not final.success:
        return final
    final = final.replace(interference=terms)

    # the report: ArduPilot's percentage, the k = 0 test and the correlated residual
    dirs0, res0 = _directions_and_residual(start, mag)
    dirs1, res1 = _directions_and_residual(final, corrected.mag)
    before = correlated_residual(res0, dirs0, xd)
    after = correlated_residual(res1, dirs1, xd)
    report_terms = []
    for j, term in enumerate(terms):
        block = cov[9 + 3 * j : 12 + 3 * j, 9 + 3 * j : 12 + 3 * j] * scale**2
        se = np.sqrt(np.clip(np.diag(block), 0.0, None))
        try:
            chi2 = float(term.vector @ np.linalg.solve(block, term.vector))
        except np.linalg.LinAlgError:
            chi2 = math.nan
        full = 1.0 if request.source == "throttle" else float(np.max(np.abs(x[:, j])))
        report_terms.append(
            {
                "column": term.column,
                "vector": term.vector.tolist(),
                "vector_se": se.tolist(),
                "unit": unit,
                "chi2_k_zero": chi2,
                "significant": bool(chi2 > CHI2_3_95),
                "full_scale": full,
                "percent_of_field_at_full": 100.0
                * float(np.linalg.norm(final.soft_iron_matrix @ term.vector))
                * full
                / final.field_strength,
            }
        )
    final.diagnostics["compensation"] = {
        "source": request.source,
        "columns": list(request.columns),
        "delay_s": float(best),
        "delay_interval_s": [min(inside), max(inside)] if inside else [best, best],
        "delay_search_s": [
            -float(max_delay_s) if t is not None else 0.0,
            float(max_delay_s) if t is not None else 0.0,
        ],
        "delay_at_bound": bool(t is not None and abs(best) >= max_delay_s),
        "terms": report_terms,
        "correlated_residual_before": before,
        "correlated_residual_after": after,
        "correlated_residual_reduction": 1.0 - after / before if before > 0 else math.nan,
        "residual_rms_before": start.residual_rms,
        "base_method": final.method,
    }
    return final
