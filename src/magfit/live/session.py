r"""One run of ``magfit live``: source → decoder → engine (→ record, status), then the final fit.

:func:`run_session` takes blocks of lines from the source's queue (waiting at most
:data:`TICK` seconds, so the engine refits and the status line moves also while the input
is quiet), decodes them, feeds the engine and the ``--record`` file, and stops

* at the end of a finite source (a file, standard input, a TCP connection),
* when the verdict is good with ``until="good"``,
* after ``duration`` seconds,
* on Ctrl-C (:class:`KeyboardInterrupt`), or when ``stop`` is set (another thread).

It then fits the final calibration (:meth:`magfit.live.engine.LiveEngine.final`). The
session never writes ``-o``; the caller does, through :mod:`magfit.core.files`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from magfit.analysis.diagnostics import Quality
from magfit.core.calibration import Calibration
from magfit.live.engine import LiveEngine
from magfit.live.formats import LineDecoder, Samples
from magfit.live.record import Recorder
from magfit.live.sources import Source

__all__ = [
    "DRAIN_BLOCKS",
    "STATUS_INTERVAL",
    "TICK",
    "UNTIL",
    "UNTIL_GOOD_NEEDS_ACC",
    "SessionResult",
    "run_session",
]

#: Longest wait for input before the engine and the status line are updated anyway, s.
TICK = 0.1
#: Seconds between status updates (snapshots) at most.
STATUS_INTERVAL = 0.1
#: Queued blocks decoded together at most (what piled up while the last one was handled).
DRAIN_BLOCKS = 64
#: Values of ``until``.
UNTIL = ("good",)
#: The notice of ``until="good"`` on a stream without an accelerometer.
UNTIL_GOOD_NEEDS_ACC = (
    "--until good needs an accelerometer in the stream: without one the rotation from the "
    "magnetometer to the body frame is not measured and the verdict cannot be good "
    "(this session ends with the input, --duration or Ctrl-C)"
)


@dataclass
class SessionResult:
    r"""What a session ended with.

    Attributes
    ----------
    calibration : Calibration
        The final fit (``success`` false when it failed or could not run).
    quality : Quality or None
        Its assessment.
    reason : str
        Why the session stopped: ``"end of input"``, ``"verdict good"``, ``"duration"``,
        ``"interrupted"`` or ``"stopped"``.
    format : str or None
        The line format used.
    n_lines, n_accepted, n_skipped, n_recorded : int
        Lines read, samples accepted, lines skipped, samples written to the record.
    source_error : str or None
        The reader's error, when the source failed.
    """

    calibration: Calibration
    quality: Quality | None
    reason: str
    format: str | None
    n_lines: int
    n_accepted: int
    n_skipped: int
    n_recorded: int
    source_error: str | None


def _feed(
    engine: LiveEngine, decoder: LineDecoder, rows: list, read_time: float, skipped: int
) -> Samples:
    if engine.unit is None and decoder.unit is not None and engine.n_accepted == 0:
        engine.unit = decoder.unit
    block = Samples.from_rows(rows, read_time)
    engine.feed(block, read_time=read_time, skipped=skipped)
    return block


def run_session(
    source: Source,
    engine: LiveEngine,
    decoder: LineDecoder,
    *,
    record: str | None = None,
    until: str | None = None,
    duration: float | None = None,
    status: Callable[[dict], None] | None = None,
    stop: threading.Event | None = None,
    notice: Callable[[str], None] | None = None,
) -> SessionResult:
    r"""Run until the input ends or a stop condition holds; return the final fit.

    Parameters
    ----------
    source : Source
        Started by this function and closed before it returns.
    engine : LiveEngine
    decoder : LineDecoder
    record : str, optional
        ``--record`` target (:class:`~magfit.live.record.Recorder`).
    until : {"good"}, optional
        Stop when the live verdict is good.
    duration : float, optional
        Stop after this many seconds.
    status : callable, optional
        Called with :meth:`LiveEngine.snapshot` at most every :data:`STATUS_INTERVAL`.
    stop : threading.Event, optional
        Set by another thread to end the session.
    notice : callable, optional
        Called once with :data:`UNTIL_GOOD_NEEDS_ACC` when ``until="good"`` and the
        first samples show a stream without an accelerometer (the verdict cannot be good).

    Returns
    -------
    SessionResult
    """
    recorder = Recorder(record) if record else None
    started = time.monotonic()
    reason = "end of input"
    seen_skipped = 0
    shown = -float("inf")
    warned = until != "good" or notice is None
    try:
        with source:
            while True:
                chunk = source.get(TICK)
                if chunk is not None:
                    lines = list(chunk.lines)
                    for _ in range(DRAIN_BLOCKS):
                        more = source.get(0.0) if not source.ended else None
                        if more is None:
                            break
                        lines += more.lines
                        chunk = more
                    rows = decoder.decode(lines)
                    block = _feed(
                        engine, decoder, rows, chunk.read_time, decoder.n_skipped - seen_skipped
                    )
                    seen_skipped = decoder.n_skipped
                    if recorder is not None and not engine.frozen:
                        recorder.add(block)
                elif source.ended:
                    block = _feed(engine, decoder, decoder.finish(), time.time(), 0)
                    engine.skipped(decoder.n_skipped - seen_skipped)
                    seen_skipped = decoder.n_skipped
                    if recorder is not None:
                        recorder.add(block)
                    break
                else:
                    engine.tick()
                if not warned and engine.has_acc is not None:
                    warned = True
                    if not engine.has_acc:
                        notice(UNTIL_GOOD_NEEDS_ACC)
                now = time.monotonic()
                if status is not None and now - shown >= STATUS_INTERVAL:
                    shown = now
                    status(engine.snapshot())
                quality = engine.quality
                if until == "good" and quality is not None and quality.verdict == "good":
                    reason = "verdict good"
                    break
                if duration is not None and now - started >= duration:
                    reason = "duration"
                    break
                if stop is not None and stop.is_set():
                    reason = "stopped"
                    break
    except KeyboardInterrupt:
        reason = "interrupted"
    except BaseException as exc:
        if recorder is not None:
            recorder.abort(exc)
        raise
    if recorder is not None:
        recorder.close()
    calibration, quality = engine.final()
    return SessionResult(
        calibration,
        quality,
        reason,
        decoder.format,
        decoder.n_lines,
        engine.n_accepted,
        engine.n_skipped,
        recorder.n if recorder is not None else 0,
        source.error,
    )
