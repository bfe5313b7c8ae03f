r"""Heading accuracy of a calibration on test recordings with a reference orientation.

Metrics (docs/contracts.md "Metrics", docs/theory.md §5):

``heading_rmse_deg`` — the paper's metric
    Tilt from the accelerometer, field from the calibration, heading of the body forward
    axis by the vector form (H1); compared with the heading of the forward axis from the
    reference quaternion (H3). Samples whose forward axis is within 10° of the vertical
    (per the reference) are left out of this metric (§5.1: heading undefined there).
``azimuth_rmse_deg`` — azimuth with reference tilt
    The calibrated field is rotated into the world frame with the reference quaternion;
    the heading implied by the azimuth of its horizontal part is compared with the
    azimuth of the forward axis. This isolates the calibration from accelerometer errors.
``*_offset_deg``
    Both errors are wrapped to [−180°, 180°) and their circular mean δ0 (declination, the
    yaw of the motion-capture frame) is removed before the RMSE is taken (H4).

Only rows with ``ref_valid`` (when the column exists) are evaluated; ``static_only`` keeps
the quasi-static rows found by :func:`~magfit.attitude.static.static_mask` (re-exported
here; accelerometer magnitude near g, low angular rate, over a short window).
Field-magnitude statistics of the calibrated data (mean, s.d., RMS of
``|m| − field_strength``) come with every result.

The formulas are [confirmed] (§5); the static detector and the near-vertical exclusion are
[proposed].
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from magfit.attitude.heading import (
    _check_world,
    azimuth_in_world,
    forward_vector,
    heading_errors,
    reference_heading,
    rotate_to_world,
    tilt_compensated_heading,
)
from magfit.attitude.static import static_mask
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.interference import remove_interference
from magfit.core.recording import Recording
from magfit.io.tables import read_any

__all__ = ["MAX_FORWARD_PITCH_DEG", "Evaluation", "evaluate", "evaluate_files", "static_mask"]

#: Heading of the forward axis is not evaluated above this pitch (docs/theory.md §5.1).
MAX_FORWARD_PITCH_DEG = 80.0


@dataclass
class Evaluation:
    r"""Heading accuracy of one calibration on one recording.

    Attributes
    ----------
    path : str
        Source of the recording.
    method : str
        Method of the calibration (``"before"`` for raw data).
    n_samples : int
        Rows evaluated (after time range, ``ref_valid`` and static selection).
    n_heading_samples : int
        Rows used for ``heading_rmse_deg`` (accelerometer present, forward axis not near
        vertical).
    heading_rmse_deg, azimuth_rmse_deg : float
        RMSE after removing the circular-mean offset, degrees; ``nan`` when the recording
        has no reference (or no accelerometer, for the heading).
    heading_offset_deg, azimuth_offset_deg : float
        The removed circular-mean offsets δ0, degrees.
    field_strength : float
        Target magnitude (the calibration's; the mean magnitude for raw data).
    magnitude_mean, magnitude_std, magnitude_rms_residual : float
        Statistics of ``|m_k|`` and RMS of ``|m_k| − field_strength``, in the units of
        ``field_strength``.
    t : ndarray, shape (n_samples,)
        Time of the evaluated rows (sample index when the recording has no time).
    heading_error_deg, azimuth_error_deg : ndarray, shape (n_samples,)
        Per-sample errors after offset removal (``nan`` where not evaluated).
    """

    path: str
    method: str
    n_samples: int
    n_heading_samples: int
    heading_rmse_deg: float
    azimuth_rmse_deg: float
    heading_offset_deg: float
    azimuth_offset_deg: float
    field_strength: float
    magnitude_mean: float
    magnitude_std: float
    magnitude_rms_residual: float
    static_only: bool = False
    t: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)
    heading_error_deg: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)
    azimuth_error_deg: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)

    def to_dict(self) -> dict:
        """The ``evaluate --json`` entry of docs/contracts.md (non-finite values as ``None``)."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "path": self.path,
            "n_samples": int(self.n_samples),
            "heading_rmse_deg": num(self.heading_rmse_deg),
            "azimuth_rmse_deg": num(self.azimuth_rmse_deg),
            "heading_offset_deg": num(self.heading_offset_deg),
            "azimuth_offset_deg": num(self.azimuth_offset_deg),
            "n_heading_samples": int(self.n_heading_samples),
            "method": self.method,
            "static_only": bool(self.static_only),
            "field_strength": num(self.field_strength),
            "magnitude_mean": num(self.magnitude_mean),
            "magnitude_std": num(self.magnitude_std),
            "magnitude_rms_residual": num(self.magnitude_rms_residual),
        }


def _as_recording(recording: Recording | str | os.PathLike) -> Recording:
    if isinstance(recording, Recording):
        return recording
    if isinstance(recording, (str, os.PathLike)):
        return read_any(recording)
    raise InputError(
        f"`recording` must be a Recording or a path (CSV, bag, ULog), got "
        f"{type(recording).__name__}"
    )


def _as_calibration(calibration: Calibration | str | os.PathLike | None) -> Calibration | None:
    if calibration is None or isinstance(calibration, Calibration):
        return calibration
    if isinstance(calibration, (str, os.PathLike)):
        return Calibration.from_json(calibration)
    raise InputError(
        "`calibration` must be a Calibration, a JSON path or None (raw data), got "
        f"{type(calibration).__name__}"
    )


def _rmse(errors: np.ndarray) -> float:
    e = errors[np.isfinite(errors)]
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def evaluate(
    calibration: Calibration | str | os.PathLike | None,
    recording: Recording | str | os.PathLike,
    *,
    world: str = "enu",
    forward: str | Sequence[float] = "x",
    time_range: str | tuple | None = None,
    static_only: bool = False,
    gravity_sign: float = 1.0,
    declination: float | None = None,
) -> Evaluation:
    r"""Heading and azimuth RMSE of a calibration on one test recording.

    Parameters
    ----------
    calibration : Calibration, path to a calibration JSON, or None
        ``None`` evaluates the raw data ("before calibration"). A calibration with
        interference terms needs their columns in the recording (and ``t`` for a delay);
        without them it is refused with the reason.
    recording : Recording or path
        Test data with ``mag``; ``quat`` (reference, scalar first, body → world) for the
        heading metrics and ``acc`` for the accelerometer-tilt heading.
    world : {"enu", "ned"}
        World frame of the reference quaternion.
    forward : {"x", "y", "z"} or array_like, shape (3,)
        Body forward axis (``"y"`` for phones held upright).
    time_range : "A:B" or (A, B), optional
        Seconds of ``t``; start inclusive, end exclusive.
    static_only : bool
        Keep only quasi-static rows (:func:`static_mask`).
    gravity_sign : float
        ``+1`` (default) for specific-force accelerometers, ``−1`` for drivers reporting
        gravity.
    declination : float, optional
        Magnetic declination in radians, east positive (e.g. from the World Magnetic
        Model). When given, magnetic headings are turned into true headings before they
        are compared, so the reported offsets are relative to true north; the RMSEs do not
        change (a constant offset is removed either way).

    Returns
    -------
    Evaluation

    Raises
    ------
    InputError
        Bad arguments, a unit mismatch, no rows left after selection.

    Examples
    --------
    >>> import numpy as np, magfit
    >>> from magfit.analysis.evaluate import evaluate
    >>> q = np.array([[np.cos(a / 2), 0, 0, np.sin(a / 2)] for a in np.linspace(0, 6, 50)])
    >>> mag = magfit.attitude.heading.rotate_to_world(q * [1, -1, -1, -1], [0.0, 20.0, -40.0])
    >>> rec = magfit.Recording(mag=mag, acc=np.tile([0, 0, 9.8], (50, 1)), quat=q)
    >>> round(evaluate(None, rec).heading_rmse_deg, 9)
    0.0
    """

    world = _check_world(world)
    fwd = forward_vector(forward)
    if gravity_sign not in (1, -1, 1.0, -1.0):
        raise InputError(f"`gravity_sign` must be +1 or -1, got {gravity_sign!r}")
    if declination is not None and not math.isfinite(float(declination)):
        raise InputError(f"`declination` must be a finite angle in radians, got {declination!r}")
    shift = 0.0 if declination is None else float(declination)
    cal = _as_calibration(calibration)
    rec = _as_recording(recording).time_slice(time_range)
    if cal is not None and cal.interference:  # before any row is dropped: delays interpolate
        rec = remove_interference(cal.interference, rec)
        cal = cal.without_interference()
    source = rec.source or "recording"
    keep = np.ones(len(rec), dtype=bool)
    if rec.ref_valid is not None and rec.quat is not None:
        keep &= rec.ref_valid
    if static_only:
        keep &= static_mask(rec)
    if rec.quat is not None:
        keep &= np.all(np.isfinite(rec.quat), axis=1) & (np.linalg.norm(rec.quat, axis=1) > 0)
    if not np.any(keep):
        what = "static " if static_only else ""
        raise InputError(f"{source}: no {what}rows with a valid reference to evaluate")
    rec = rec.select(keep)
    n = len(rec)
    if cal is None:
        m = rec.mag
        magnitude = np.linalg.norm(m, axis=1)
        target = float(np.mean(magnitude))
        method = "before"
    else:
        m = cal.apply(rec.mag, unit=rec.unit)
        magnitude = np.linalg.norm(m, axis=1)
        target = cal.field_strength
        method = cal.method or "calibration"
    residual = magnitude - target
    t = rec.t if rec.t is not None else np.arange(n, dtype=float)
    heading_err = np.full(n, np.nan)
    azimuth_err = np.full(n, np.nan)
    heading_off = azimuth_off = math.nan
    n_heading = 0
    if rec.quat is not None:
        psi_ref = np.atleast_1d(reference_heading(rec.quat, world=world, forward=fwd))
        m_world = rotate_to_world(rec.quat, m)
        # heading implied by the field azimuth with the reference tilt: ψ = az(fwd) − az(m)
        psi_az = psi_ref - np.atleast_1d(azimuth_in_world(m_world, world=world)) + shift
        azimuth_err, off = heading_errors(psi_az, psi_ref)
        azimuth_off = math.degrees(off)
        azimuth_err = np.rad2deg(azimuth_err)
        if rec.acc is not None:
            fwd_world = rotate_to_world(rec.quat, fwd)
            up = np.array([0.0, 0.0, 1.0])
            level = np.abs(fwd_world @ up) < math.sin(math.radians(MAX_FORWARD_PITCH_DEG))
            psi = shift + np.atleast_1d(
                tilt_compensated_heading(m, rec.acc, forward=fwd, gravity_sign=gravity_sign)
            )
            usable = level & np.isfinite(psi)
            n_heading = int(np.count_nonzero(usable))
            if n_heading:
                err, off = heading_errors(psi[usable], psi_ref[usable])
                heading_err[usable] = np.rad2deg(err)
                heading_off = math.degrees(off)
    return Evaluation(
        path=rec.source,
        method=method,
        n_samples=n,
        n_heading_samples=n_heading,
        heading_rmse_deg=_rmse(heading_err),
        azimuth_rmse_deg=_rmse(azimuth_err),
        heading_offset_deg=heading_off,
        azimuth_offset_deg=azimuth_off,
        field_strength=target,
        magnitude_mean=float(np.mean(magnitude)),
        magnitude_std=float(np.std(magnitude)),
        magnitude_rms_residual=float(np.sqrt(np.mean(residual * residual))),
        static_only=bool(static_only),
        t=np.asarray(t, dtype=float),
        heading_error_deg=heading_err,
        azimuth_error_deg=azimuth_err,
    )


def evaluate_files(
    calibration: Calibration | str | os.PathLike | None,
    paths: Sequence[str | os.PathLike],
    **kwargs,
) -> dict:
    r"""Evaluate one calibration on several CSV files; the ``evaluate --json`` document.

    Parameters
    ----------
    calibration : Calibration, path or None
        As for :func:`evaluate`.
    paths : sequence of path
        Test recordings.
    **kwargs
        Passed to :func:`evaluate`.

    Returns
    -------
    dict
        ``{"files": [Evaluation.to_dict(), ...]}``.
    """
    if not paths:
        raise InputError("no test files given")
    cal = _as_calibration(calibration)
    return {"files": [evaluate(cal, p, **kwargs).to_dict() for p in paths]}
