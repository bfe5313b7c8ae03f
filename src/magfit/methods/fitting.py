r"""The single entry point of every fit: :func:`fit`.

It resolves the method, validates the options against their declarations and the data
(:mod:`magfit.methods.problem`) before any work, calls the method, then fills in the
fields every result shares (``method``, ``options``, ``n_samples``, ``residual_rms``,
``planarity_index``), marks reflections or non-finite results as failures, and runs the
optional alignment into the inertial frame.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.numeric import magnitude_rms
from magfit.core.recording import Recording
from magfit.core.threads import single_threaded
from magfit.io.tables import recording_from_frame
from magfit.methods.compensation import fit_compensated
from magfit.methods.problem import FitProblem, build_problem, check_problem
from magfit.methods.registry import MethodSpec, call, check_options, resolve

__all__ = ["fit"]


def fit(
    data: Any,
    method: str = "quadric",
    *,
    field_strength: float = 1.0,
    unit: str | None = None,
    acc: Any = None,
    gyr: Any = None,
    inclination: float | None = None,
    reference_magnitude: Any = None,
    align: bool | str | None = None,
    options: Mapping[str, Any] | None = None,
    compensate: str | None = None,
    **method_options: Any,
) -> Calibration:
    r"""Fit a calibration ``m = W (y − o)`` to raw magnetometer samples.

    Parameters
    ----------
    data : array_like, shape (N, 3), :class:`~magfit.Recording` or pandas.DataFrame
        Raw magnetometer samples (a recording also supplies ``acc``, ``gyr``, ``t``
        and its unit label).
    method : str
        Registry key or alias, see :func:`available` (default ``"quadric"``).
    field_strength : float
        Target magnitude of the calibrated field; 1.0 (default) normalises.
    unit : str, optional
        Unit label of the raw data, stored in the result and checked on apply.
    acc, gyr : array_like, shape (N, 3), optional
        Accelerometer (specific force) and gyro samples, for methods that use them.
    inclination : float, optional
        Known magnetic inclination in radians (positive down).
    reference_magnitude : array_like, shape (N,), optional
        Per-sample reference magnitude for methods that accept it (``twostep``).
    align : bool or {"auto", "acc", "gyro"}, optional
        After the fit, rotate ``W`` into the accelerometer/gyro frame when the inertial
        data determine the rotation well (:func:`magfit.attitude.align.align_calibration`; frame
        ``"aligned"``); otherwise the frame is kept and ``message`` says why. ``True``
        means ``"auto"``. ``None`` (default) is the method's own default: ``auto`` aligns
        when the data allow it, every other method does not.
    options : mapping, optional
        Method options (see ``magfit methods`` or docs/methods.md), validated against the
        method's declarations before any work.
    compensate : str, optional
        Fit interference terms as well (:mod:`magfit.methods.compensation`):
        ``"current"``, ``"throttle"``, ``"current:COLUMN"``, ``"throttle:COLUMN[,…]"`` or
        ``"throttle:motors"``. ``data`` must then be a recording (or DataFrame) with those
        columns; the result's :attr:`~Calibration.interference` holds the terms.
    **method_options
        Method options given as keywords, merged with ``options`` (a name given in both
        is refused). No method option shares a name with a keyword of ``fit``.

    Returns
    -------
    Calibration
        ``success`` is ``False`` (with a ``message``) when the solver ran but produced no
        valid calibration (e.g. a hyperboloid, a reflection). A recording that carries
        ``extra["device_id"]`` or ``extra["instance"]`` (a log reader's) gives
        ``diagnostics["device"] = {"id", "instance", "source"}``.

    Raises
    ------
    InputError
        Bad shapes, non-finite values, unknown method or option, too few samples.
    DegenerateDataError
        Data that cannot determine the model (identical samples, exactly planar data for
        a full-matrix method).

    Examples
    --------
    >>> import numpy as np, magfit
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(500, 3)); u /= np.linalg.norm(u, axis=1, keepdims=True)
    >>> raw = u @ np.diag([1.2, 0.9, 1.0]) + [10.0, -5.0, 3.0]
    >>> cal = magfit.fit(raw, "quadric")
    >>> np.round(cal.hard_iron_offset, 6)
    array([10., -5.,  3.])
    """
    if compensate is not None:
        # the joint fit calls this function again, with the same keywords, on each trial
        # compensation of the recording
        base_fit = functools.partial(
            fit,
            method=method,
            field_strength=field_strength,
            unit=unit,
            acc=acc,
            gyr=gyr,
            inclination=inclination,
            reference_magnitude=reference_magnitude,
            align=align,
            options=options,
            **method_options,
        )
        return fit_compensated(_as_recording(data, unit), compensate, base_fit)
    spec, preset = resolve(method)
    given = dict(options or {})
    both = sorted(set(given) & set(method_options))
    if both:
        raise InputError(f"option {both[0]!r} given both in `options` and as a keyword")
    merged = check_options(spec, {**preset, **given, **method_options})
    if align is not None and align not in (False, True, "auto", "acc", "gyro"):
        raise InputError(f"`align` must be true, false, 'auto', 'acc' or 'gyro', got {align!r}")
    problem = build_problem(
        data,
        field_strength,
        unit,
        {
            "acc": acc,
            "gyr": gyr,
            "inclination": inclination,
            "reference_magnitude": reference_magnitude,
        },
    )
    problem.align = align
    kappa = check_problem(problem, spec)
    with single_threaded(problem.n):  # small LAPACK problems on one BLAS thread
        cal = call(spec, problem, merged)
        cal = _finish(cal, spec, merged, problem, kappa, method)
        if (
            align not in (None, False)
            and not spec.handles_align
            and cal.success
            and "alignment" not in cal.diagnostics
        ):
            cal = problem.align_calibration(cal, "auto" if align is True else align)
    if isinstance(data, Recording):
        _record_device(cal, data)
    return cal


def _as_recording(data: Any, unit: str | None) -> Recording:
    if isinstance(data, Recording):
        return data
    if hasattr(data, "columns") and hasattr(data, "to_numpy"):
        return recording_from_frame(data, unit=unit)
    raise InputError(
        "`compensate` needs a recording or DataFrame with the current/throttle columns, "
        "not bare samples"
    )


def _record_device(cal: Calibration, rec: Recording) -> None:
    """``diagnostics["device"]`` from a log reader's ``device_id``/``instance``."""

    def number(key: str) -> int | None:
        value = rec.extra.get(key)
        if value is None or value.ndim != 0 or not np.isfinite(value):
            return None
        return int(value)

    ident, instance = number("device_id"), number("instance")
    if ident is not None or instance is not None:
        cal.diagnostics["device"] = {"id": ident, "instance": instance, "source": rec.stream}


def _finish(
    cal: Calibration,
    spec: MethodSpec,
    options: dict,
    problem: FitProblem,
    kappa: float,
    requested: str,
) -> Calibration:
    cal.method = spec.key
    cal.options = dict(options)
    cal.n_samples = problem.n
    if cal.unit is None:
        cal.unit = problem.unit
    cal.diagnostics.setdefault("planarity_index", kappa)
    if requested != spec.key:
        cal.diagnostics.setdefault("alias", requested)
    finite = np.all(np.isfinite(cal.soft_iron_matrix)) and np.all(np.isfinite(cal.hard_iron_offset))
    if not finite:
        cal.success = False
        cal.message = cal.message or "solver returned non-finite parameters"
        cal.residual_rms = math.nan
        return cal
    det = float(np.linalg.det(cal.soft_iron_matrix))
    if cal.success and det <= 0:
        cal.success = False
        cal.message = (
            "soft-iron matrix is a reflection or singular (det W <= 0); check the axis "
            "order of the magnetometer columns"
        )
    if math.isnan(cal.residual_rms):
        cal.residual_rms = magnitude_rms(
            problem.mag, cal.hard_iron_offset, cal.soft_iron_matrix, cal.field_strength
        )
    return cal
