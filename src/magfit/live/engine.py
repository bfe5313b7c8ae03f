r"""The live engine: accumulate a stream, fit and judge it at a fixed rate, report a snapshot.

What it does with each block of samples (:meth:`LiveEngine.feed`)
    Every accepted sample goes to the :class:`~magfit.live.buffer.SampleStore` (up to
    100,000) and to the direction-binned :class:`~magfit.live.buffer.LiveBuffer`
    (per cell of the one direction grid at most 6 still and 6 moving samples, 2 × 1728
    in all; still by the test the verdict applies, so that the accelerometer can measure
    the rotation to the body frame). When at least
    :data:`FIT_INTERVAL` seconds have passed since the last fit and the buffer changed,
    the feeding thread refits: :func:`magfit.fit` on the buffer (``quadric`` unless
    another method is given, aligned into the accelerometer's frame when the stream has
    one; the calibrated points and the coverage follow it), and the
    buffer is re-binned about the new offset. Every :data:`JUDGE_EVERY`-th fit is also
    judged with :func:`magfit.analysis.diagnostics.judge` (the verdict, the predicted
    heading error, the MotionCal-style gauges and the advice): the judgement costs ten
    times the fit, and a verdict renewed at 1.25 Hz is as fresh as a person reads it. The
    fit runs outside the lock, so :meth:`LiveEngine.snapshot` from another thread (the
    browser view) never waits for it.
The noise of a binned buffer
    Successive samples of the buffer are not successive in time, so their differences
    overstate the sensor noise; :func:`~magfit.analysis.diagnostics.predict_heading_error`
    then takes the smaller of that and the reference ellipsoid's residual, i.e. the
    residual, as it does for any recording.
The final calibration (:meth:`LiveEngine.final`)
    Fitted on every accepted sample, in arrival order, when the store holds them all —
    then it is what ``magfit fit`` gives on the ``--record`` file of the same run —
    otherwise on the binned buffer (:meth:`LiveEngine.final_samples` returns exactly the
    samples used). It is judged like ``magfit fit`` judges.
"""

from __future__ import annotations

import math
import threading
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from magfit.analysis.diagnostics import THRESHOLDS, Quality, judge
from magfit.attitude.heading import tilt_compensated_heading
from magfit.attitude.static import static_mask
from magfit.core.calibration import Calibration
from magfit.core.errors import InputError, MagfitError
from magfit.core.grid import COVERAGE_GRID
from magfit.core.recording import Recording, as_rows
from magfit.live.buffer import PER_CELL, STORE_CAP, LiveBuffer, SampleStore
from magfit.live.formats import Row, Samples
from magfit.methods.fitting import fit
from magfit.methods.registry import check_options, resolve
from magfit.outputs.export import export_calibration
from magfit.outputs.formats import FORMATS

__all__ = [
    "EXPORT_NAMES",
    "FIT_INTERVAL",
    "HOLD_STILL_ADVICE",
    "JUDGE_EVERY",
    "MAX_POINTS",
    "MIN_FIT_SAMPLES",
    "NO_ACC_ADVICE",
    "LiveEngine",
]

#: Seconds between live fits (2.5 Hz, at least the 2 Hz docs/live.md promises).
FIT_INTERVAL = 0.4
#: Every this many live fits is judged (the verdict at 1.25 Hz; the points follow every fit).
JUDGE_EVERY = 2
#: Samples in the buffer before the first fit (the verdict's own minimum, THRESHOLDS).
MIN_FIT_SAMPLES = int(THRESHOLDS["min_samples"])
#: Points of each cloud a snapshot carries at most.
MAX_POINTS = 2000
#: File name of each export format (and ``json``).
EXPORT_NAMES = {
    "json": "magfit-live.json",
    "c-header": "magfit_cal.h",
    "fusion": "magfit-fusion.c",
    "ardupilot": "magfit-ardupilot.parm",
    "px4": "magfit-px4.params",
    "matlab": "magfit_cal.m",
    "ros": "magfit-ros.yaml",
    "ros-madgwick": "magfit-ros-madgwick.yaml",
}

#: The four MotionCal-style gauges: key of the quality metrics, label, limit (percent).
_GAUGES = (
    ("gaps_percent", "gaps"),
    ("variance_percent", "variance"),
    ("wobble_percent", "wobble"),
    ("fit_error_percent", "fit error"),
)

_START_ADVICE = "rotate the board slowly through every orientation"
#: Why a stream without an accelerometer never reaches "good" (docs/live.md).
NO_ACC_ADVICE = (
    "no accelerometer in this stream, so the verdict cannot be good: the rotation from the "
    "magnetometer to the body frame is not measured (stream the accelerometer too: MotionCal "
    "Raw:/Uni: lines, 6- or 9-column CSV)"
)
#: Why a stream with an accelerometer has not measured that rotation yet.
HOLD_STILL_ADVICE = (
    "hold the board still for a moment in several attitudes: the accelerometer measures "
    "the rotation to the body frame only while the board is still"
)


def _finite_or_none(value: float | None) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def _failed(message: str, unit: str | None, field_strength: float, n: int) -> Calibration:
    return Calibration(
        np.full(3, math.nan),
        np.full((3, 3), math.nan),
        field_strength=field_strength,
        unit=unit,
        n_samples=n,
        success=False,
        message=message,
    )


def _as_block(samples: Any, read_time: float | None) -> Samples:
    if isinstance(samples, Samples):
        return samples
    if isinstance(samples, Recording):
        return Samples(samples.mag, samples.acc, samples.gyr, samples.t, read_time)
    if isinstance(samples, Sequence) and samples and isinstance(samples[0], Row):
        return Samples.from_rows(samples, read_time)
    return Samples(as_rows(samples, "samples"), read_time=read_time)


class LiveEngine:
    r"""Accumulate a live stream, fit and judge it at :data:`FIT_INTERVAL`, snapshot it.

    Parameters
    ----------
    unit : str, optional
        Unit label of the raw samples (settable until the first sample).
    field : float, optional
        Target ``|m|`` of the calibration in the data's unit (default 1: normalised).
    target_deg : float, optional
        Heading RMSE a "good" verdict needs, degrees (default that of
        :func:`~magfit.analysis.diagnostics.assess`, 1.5).
    writer : object, optional
        Where :meth:`send` writes: anything with ``write(bytes)`` and ``writable``
        (a :class:`~magfit.live.sources.Source`).
    method : str
        Fit method (default ``"quadric"``, as ``magfit fit``).
    options : mapping, optional
        Options of the method.
    inclination : float, optional
        Magnetic inclination, radians (else estimated from the accelerometer).
    align : bool, optional
        Rotate the fit into the accelerometer's frame (:func:`magfit.fit`'s ``align``,
        with its guard). Default: when the stream has an accelerometer, so that the
        heading the verdict judges is the body frame's (a magnitude-only fit leaves the
        rotational part of the soft iron uncorrected, docs/verdict.md).
    fit_interval : float
        Seconds between live fits.
    per_cell, store_cap : int
        Sizes of the binned buffer and of the store (:mod:`magfit.live.buffer`).
    clock : callable
        Wall clock, ``time.time`` (tests pass a fake one).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(3000, 3)); u /= np.linalg.norm(u, axis=1, keepdims=True)
    >>> engine = LiveEngine(unit="uT", field=50.0, fit_interval=0.0)
    >>> engine.feed(u * 48.0 + [10.0, -5.0, 3.0] + rng.normal(scale=0.1, size=u.shape))
    >>> snap = engine.snapshot()
    >>> snap["fit_ok"], snap["verdict"], snap["coverage"]["percent"] > 90
    (True, 'poor', True)
    >>> snap["advice"] == NO_ACC_ADVICE  # magnetometer only: "good" needs an accelerometer
    True
    >>> np.allclose(engine.calibration().hard_iron_offset, [10.0, -5.0, 3.0], atol=0.05)
    True
    """

    def __init__(
        self,
        *,
        unit: str | None = None,
        field: float | None = None,
        target_deg: float | None = None,
        writer: Any = None,
        method: str = "quadric",
        options: Mapping[str, Any] | None = None,
        inclination: float | None = None,
        align: bool | None = None,
        fit_interval: float = FIT_INTERVAL,
        per_cell: int = PER_CELL,
        store_cap: int = STORE_CAP,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.unit = unit
        self.field_strength = 1.0 if field is None else float(field)
        self.align = align
        if not (math.isfinite(self.field_strength) and self.field_strength > 0):
            raise InputError(f"`field` must be a positive number, got {field!r}")
        self._assess: dict[str, Any] = {"inclination": inclination}
        if target_deg is not None:
            self._assess["target_deg"] = float(target_deg)
        self.writer = writer
        spec, preset = resolve(method)  # an unknown method or option fails here, not later
        check_options(spec, {**preset, **dict(options or {})})
        self.method = method
        self.options = dict(options or {})
        self.fit_interval = float(fit_interval)
        self._clock = clock
        self._lock = threading.RLock()
        self._buffer = LiveBuffer(per_cell)
        self._store = SampleStore(store_cap)
        self._cached: tuple[int, dict] | None = None
        self._frozen = False
        self.seq = 0
        self._generation = 0
        self._reset_state()

    # ------------------------------------------------------------------ state
    def _reset_state(self) -> None:
        self._buffer.clear()
        self._store.clear()
        self._layout: tuple[bool, bool, bool] | None = None
        self._sum = np.zeros(3)
        self._acc_norm_sum = 0.0
        self.n_accepted = 0
        self.n_skipped = 0
        self._cal: Calibration | None = None
        self._quality: Quality | None = None
        self._view: Calibration | None = None
        self._n_fits = 0
        self._fit_message = ""
        self._centre: np.ndarray | None = None
        self._last_fit = -math.inf
        self._dirty = False
        self._last_time: float | None = None
        self._last_mag: np.ndarray | None = None
        self._last_acc: np.ndarray | None = None

    def reset(self) -> None:
        r"""Drop every sample and the fit; start over."""
        with self._lock:
            self._reset_state()
            self._generation += 1
            self.seq += 1

    def set_frozen(self, frozen: bool) -> None:
        r"""While frozen, new samples are ignored and the view stays as it is."""
        with self._lock:
            if bool(frozen) != self._frozen:
                self._frozen = bool(frozen)
                self.seq += 1

    @property
    def has_acc(self) -> bool | None:
        """Whether the stream has an accelerometer (``None`` before its first sample)."""
        with self._lock:
            return None if self._layout is None else self._layout[0]

    @property
    def frozen(self) -> bool:
        """Whether new samples are ignored."""
        return self._frozen

    # ------------------------------------------------------------------ input
    def skipped(self, n: int) -> None:
        r"""Count ``n`` lines the decoder skipped (boot messages, torn lines)."""
        if n:
            with self._lock:
                self.n_skipped += int(n)
                self.seq += 1

    def feed(self, samples: Any, *, read_time: float | None = None, skipped: int = 0) -> None:
        r"""Add a block of samples; refit when :data:`FIT_INTERVAL` has passed.

        Parameters
        ----------
        samples : Samples, sequence of Row, Recording or array_like (n, 3)
            Decoded samples (:mod:`magfit.live.formats`) or raw field rows.
        read_time : float, optional
            ``time.time()`` when they were read (default: the block's, else now).
        skipped : int
            Lines skipped by the decoder since the last call.
        """
        block = _as_block(samples, read_time)
        self.skipped(skipped)
        if len(block) == 0:
            return
        stamp = block.read_time if block.read_time is not None else read_time
        with self._lock:
            if self._frozen:
                return
            layout = (block.acc is not None, block.gyr is not None, block.t is not None)
            finite = np.all(np.isfinite(block.mag), axis=1)
            for extra in (block.acc, block.gyr):
                if extra is not None:
                    finite &= np.all(np.isfinite(extra), axis=1)
            if block.t is not None:
                finite &= np.isfinite(block.t)
            if self._layout is None:
                self._layout = layout
            if layout != self._layout:
                self.n_skipped += len(block)
                self.seq += 1
                return
            if not finite.all():
                self.n_skipped += int(np.count_nonzero(~finite))
                block = block.select(finite)
                if len(block) == 0:
                    return
            first = self.n_accepted
            self.n_accepted += len(block)
            self._sum += block.mag.sum(axis=0)
            centre = self._centre if self._centre is not None else self._sum / self.n_accepted
            self._buffer.add(block, first, centre, self._still(block))
            self._store.add(block)
            self._last_mag = block.mag[-1]
            self._last_acc = None if block.acc is None else block.acc[-1]
            self._last_time = stamp if stamp is not None else self._clock()
            self._dirty = True
            self.seq += 1
        self._maybe_fit()

    def _still(self, block: Samples) -> np.ndarray | None:
        """Which samples of ``block`` are still, by the test the live verdict applies to
        the buffer (:func:`~magfit.attitude.static.static_mask` per sample, no time
        window); ``g`` is the mean ``|a|`` of the stream so far. ``None`` without an
        accelerometer."""
        if block.acc is None:
            return None
        self._acc_norm_sum += float(np.linalg.norm(block.acc, axis=1).sum())
        gravity = self._acc_norm_sum / (self.n_accepted or 1)
        if not (math.isfinite(gravity) and gravity > 0):
            return None
        return static_mask(block.acc, block.gyr, gravity=gravity)

    # ------------------------------------------------------------------ fitting
    def tick(self) -> None:
        r"""Refit if one is due (:meth:`feed` does this itself; call it while input is quiet)."""
        self._maybe_fit()

    def _maybe_fit(self) -> None:
        with self._lock:
            due = (
                self._dirty
                and not self._frozen
                and self._clock() - self._last_fit >= self.fit_interval
                and len(self._buffer) >= MIN_FIT_SAMPLES
            )
        if due:
            self.refit()

    def _recording(self, block: Samples) -> Recording:
        return Recording(block.mag, t=block.t, acc=block.acc, gyr=block.gyr, unit=self.unit)

    def _align(self, rec: Recording) -> bool | None:
        """The ``align`` of the fit: as asked, else on with an accelerometer, else the
        method's default."""
        if self.align is not None:
            return self.align
        return True if rec.acc is not None else None

    def _fit(self, block: Samples, with_time: bool) -> tuple[Calibration, Recording | None]:
        """Fit ``block``; the recording is ``None`` when the fit could not run."""
        rec = self._recording(block)
        if not with_time:
            rec = Recording(rec.mag, acc=rec.acc, gyr=rec.gyr, unit=rec.unit)
        try:
            cal = fit(
                rec,
                self.method,
                field_strength=self.field_strength,
                inclination=self._assess["inclination"],
                align=self._align(rec),
                **self.options,
            )
        except MagfitError as exc:
            return _failed(str(exc), self.unit, self.field_strength, len(block)), None
        return cal, rec

    def refit(self) -> None:
        r"""Fit the binned buffer now, and judge it every :data:`JUDGE_EVERY` fits.

        The feeding thread calls it when due. The points and the coverage follow every
        fit; the verdict, the gauges and :meth:`calibration` (a judged result) follow
        every judged one.
        """
        with self._lock:
            block = self._buffer.contents()
            generation = self._generation
            self._dirty = False
            self._last_fit = self._clock()
            assess = self._quality is None or self._n_fits % JUDGE_EVERY == JUDGE_EVERY - 1
            self._n_fits += 1
        if len(block) < MIN_FIT_SAMPLES:
            return
        quality = None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cal, rec = self._fit(block, False)
            if rec is not None and assess:
                judged, quality = judge(cal, rec, **self._assess)
        with self._lock:
            if generation != self._generation:
                return  # reset while fitting
            self._fit_message = cal.message
            if rec is not None:
                self._view = cal
                self._recentre(cal.hard_iron_offset)
            if quality is not None:
                self._cal, self._quality = judged, quality
            self.seq += 1

    def _recentre(self, offset: np.ndarray) -> None:
        """Re-bin about ``offset``, or about the buffer's mean when that spreads it wider."""
        mean = self._buffer.contents().mag.mean(axis=0)
        centre = mean
        if np.all(np.isfinite(offset)) and self._buffer.occupied(offset) >= self._buffer.occupied(
            mean
        ):
            centre = np.array(offset, dtype=float)
        self._centre = centre
        self._buffer.rebin(centre)

    def calibration(self) -> Calibration | None:
        r"""The latest live fit (judged; ``None`` before the first)."""
        with self._lock:
            return self._cal

    @property
    def quality(self) -> Quality | None:
        """The latest live fit's assessment."""
        with self._lock:
            return self._quality

    def final_samples(self) -> Samples:
        r"""The samples :meth:`final` fits: all accepted ones if stored, else the buffer."""
        with self._lock:
            if self._store.full:
                return self._buffer.contents()
            return self._store.contents()

    def final(self) -> tuple[Calibration, Quality | None]:
        r"""Fit and judge :meth:`final_samples` (warnings go to the caller).

        Returns
        -------
        calibration : Calibration
            ``success`` false (with the reason) when the fit failed or could not run.
        quality : Quality or None
            ``None`` when the fit could not run.
        """
        block = self.final_samples()
        if len(block) >= 9:
            cal, rec = self._fit(block, True)
            return judge(cal, rec, **self._assess) if rec is not None else (cal, None)
        message = f"{len(block)} samples accepted; at least 9 are needed"
        return _failed(message, self.unit, self.field_strength, len(block)), None

    # ------------------------------------------------------------------ output
    def export(
        self, fmt: str, *, force: bool = False, approximate: bool = False
    ) -> tuple[str, bytes]:
        r"""The current calibration in a format of ``magfit export`` (or ``json``).

        ``force`` and ``approximate`` are those of
        :func:`~magfit.outputs.export.export_calibration`.

        Returns
        -------
        (str, bytes)
            A file name to suggest and the file's content.

        Raises
        ------
        InputError
            No calibration yet, an unknown format, or one the exporter refuses.
        """
        if fmt not in FORMATS:
            raise InputError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")
        cal = self.calibration()
        if cal is None:
            raise InputError("no calibration yet: keep rotating the board")
        text = export_calibration(cal, fmt, force=force, approximate=approximate)
        return EXPORT_NAMES[fmt], text.encode("utf-8")

    def send(self, payload: bytes) -> None:
        r"""Write ``payload`` to the device through the source.

        Raises
        ------
        InputError
            The source cannot be written to (standard input, a file) or the write failed.
        """
        writer = self.writer
        if writer is None or not getattr(writer, "writable", False):
            name = getattr(writer, "name", "the source")
            raise InputError(f"{name} cannot be written to (only serial, UDP and TCP can)")
        writer.write(bytes(payload))

    # ------------------------------------------------------------------ snapshot
    def snapshot(self) -> dict:
        r"""The state for a view: counts, points, coverage, gauges, verdict (plain JSON).

        Keys: ``seq``, ``n_samples`` (lines read: accepted + skipped), ``n_accepted``,
        ``n_skipped``, ``n_buffer``, ``unit``, ``raw`` and ``calibrated`` (the binned
        buffer, at most :data:`MAX_POINTS` points each; calibrated ones in field units),
        ``coverage`` (``percent``, ``cells`` in :data:`~magfit.core.grid.COVERAGE_GRID`
        order, ``n_lat``, ``n_lon``), ``gauges``, ``verdict``,
        ``predicted_heading_error_deg``, ``advice``, ``heading_deg``, ``has_acc``,
        ``frame_determined`` (whether the verdict measured the rotation to the body frame;
        ``None`` before a verdict),
        ``frozen``, ``fit_ok``, ``calibration``, ``last_sample_time``, ``formats``,
        ``message``.
        """
        with self._lock:
            if self._cached is not None and self._cached[0] == self.seq:
                return self._cached[1]
            snap = self._snapshot()
            self._cached = (self.seq, snap)
            return snap

    def _snapshot(self) -> dict:
        block = self._buffer.contents()
        raw = block.mag
        stride = max(1, math.ceil(len(raw) / MAX_POINTS))
        view, quality = self._view, self._quality
        ok = view is not None and view.success
        if view is not None and np.all(np.isfinite(view.soft_iron_matrix)):
            calibrated = view.apply(raw)
            directions = calibrated
        else:
            calibrated = np.empty((0, 3))
            centre = self._centre
            if centre is None:
                centre = raw.mean(axis=0) if len(raw) else np.zeros(3)
            directions = raw - centre
        cells = COVERAGE_GRID.counts(directions) if len(raw) else np.zeros(COVERAGE_GRID.n_cells)
        metrics = quality.metrics if quality is not None else {}
        gauges = [
            {
                "key": key,
                "name": name,
                "value": _finite_or_none(metrics.get(key)),
                "limit": float(THRESHOLDS[key]),
                "ok": bool(key in metrics and metrics[key] <= THRESHOLDS[key]),
            }
            for key, name in _GAUGES
        ]
        return {
            "seq": self.seq,
            "n_samples": self.n_accepted + self.n_skipped,
            "n_accepted": self.n_accepted,
            "n_skipped": self.n_skipped,
            "n_buffer": len(raw),
            "unit": self.unit,
            "raw": raw[::stride].tolist(),
            "calibrated": calibrated[::stride].tolist(),
            "coverage": {
                "percent": 100.0 * float(np.count_nonzero(cells)) / COVERAGE_GRID.n_cells,
                "cells": [int(c) for c in cells],
                "n_lat": COVERAGE_GRID.n_bands,
                "n_lon": COVERAGE_GRID.n_sectors,
            },
            "gauges": gauges,
            "verdict": quality.verdict if quality is not None else None,
            "predicted_heading_error_deg": (
                _finite_or_none(quality.predicted_heading_error_deg) if quality else None
            ),
            "advice": self._advice(quality),
            "heading_deg": self._heading(view),
            "has_acc": bool(self._layout and self._layout[0]),
            "frame_determined": (
                bool(quality.metrics["frame_determined"])
                if quality is not None and "frame_determined" in quality.metrics
                else None
            ),
            "frozen": self._frozen,
            "fit_ok": bool(ok),
            "calibration": self._cal.to_dict() if self._cal is not None else None,
            "last_sample_time": self._last_time,
            "formats": list(FORMATS),
            "message": self._fit_message,
        }

    def _advice(self, quality: Quality | None) -> str:
        if quality is None:
            return self._fit_message or _START_ADVICE
        if self._layout is not None and not self._layout[0]:
            return NO_ACC_ADVICE  # nothing else the user does makes it good
        if quality.metrics.get("frame_determined") is False:
            return HOLD_STILL_ADVICE
        if quality.advice:
            return str(quality.advice[0])
        if quality.verdict == "good":
            return "good: save or send the calibration"
        return "; ".join(quality.reasons) or _START_ADVICE

    def _heading(self, cal: Calibration | None) -> float | None:
        if cal is None or not cal.success or self._last_acc is None or self._last_mag is None:
            return None
        m = cal.apply(self._last_mag)
        heading = float(tilt_compensated_heading(m, self._last_acc, degrees=True))
        return heading % 360.0 if math.isfinite(heading) else None
