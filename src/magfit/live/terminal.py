r"""Terminal mode (``--no-browser``): one status line, redrawn in place on a TTY.

The line shows the samples accepted (and lines skipped), the direction coverage, the
predicted heading error and the verdict, at most :data:`REDRAW_HZ` times a second, cut
to the terminal's width. On anything that is not a terminal nothing is drawn while the
session runs (a log or a pipe gets the final summary only).
"""

from __future__ import annotations

import shutil
import sys
import time
from typing import TextIO

from magfit.core.files import message_text

__all__ = ["REDRAW_HZ", "StatusLine", "status_text"]

#: Redraws per second at most.
REDRAW_HZ = 10.0


def status_text(snapshot: dict) -> str:
    r"""The status line of a :meth:`~magfit.live.engine.LiveEngine.snapshot`.

    Examples
    --------
    >>> status_text({"n_accepted": 1200, "n_skipped": 3, "coverage": {"percent": 61.5},
    ...              "predicted_heading_error_deg": 2.345, "verdict": "poor", "frozen": False,
    ...              "advice": "rotate about x"})
    '1200 samples (3 skipped)  coverage 62 %  heading error 2.3 deg  poor  - rotate about x'
    """
    pred = snapshot.get("predicted_heading_error_deg")
    parts = [
        f"{snapshot['n_accepted']} samples"
        + (f" ({snapshot['n_skipped']} skipped)" if snapshot.get("n_skipped") else ""),
        f"coverage {snapshot['coverage']['percent']:.0f} %",
        f"heading error {pred:.1f} deg" if pred is not None else "heading error -",
        (snapshot.get("verdict") or "no fit yet") + _frame_note(snapshot),
    ]
    if snapshot.get("frozen"):
        parts.append("FROZEN")
    text = "  ".join(parts)
    advice = snapshot.get("advice")
    if advice and snapshot.get("verdict") != "good":
        text += f"  - {advice}"
    return message_text(text, 400)


def _frame_note(snapshot: dict) -> str:
    """Why the verdict cannot be good yet, when the frame is not measured (short: the
    advice after it may be cut to the terminal's width)."""
    if snapshot.get("frame_determined") is not False:
        return ""
    if snapshot.get("has_acc") is False:
        return " (good needs an accelerometer)"
    return " (good needs still moments)"


class StatusLine:
    r"""Draw :func:`status_text` in place on ``stream`` when it is a terminal.

    Parameters
    ----------
    stream : text stream, optional
        Default standard error.
    tty : bool, optional
        Override the ``isatty()`` test (tests).
    """

    def __init__(self, stream: TextIO | None = None, *, tty: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty()) if tty is None else tty
        self._last = -float("inf")
        self._drawn = False

    def __call__(self, snapshot: dict) -> None:
        r"""Redraw with ``snapshot`` (at most :data:`REDRAW_HZ` times a second)."""
        if not self.tty:
            return
        now = time.monotonic()
        if now - self._last < 1.0 / REDRAW_HZ:
            return
        self._last = now
        width = max(20, shutil.get_terminal_size((100, 24)).columns - 1)
        self.stream.write("\r\x1b[K" + status_text(snapshot)[:width])
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        r"""End the line (the next output starts on a fresh one)."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
