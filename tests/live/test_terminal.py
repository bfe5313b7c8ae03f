"""The status line: its text from a snapshot, drawn in place on a TTY only."""

from __future__ import annotations

import io

from magfit.live import terminal
from magfit.live.terminal import StatusLine, status_text


def _snap(**changes) -> dict:
    snap = {
        "n_accepted": 250,
        "n_skipped": 0,
        "coverage": {"percent": 12.4},
        "predicted_heading_error_deg": None,
        "verdict": None,
        "frozen": False,
        "advice": "rotate the board slowly through every orientation",
    }
    snap.update(changes)
    return snap


def test_text_before_a_fit_and_when_good():
    assert status_text(_snap()) == (
        "250 samples  coverage 12 %  heading error -  no fit yet"
        "  - rotate the board slowly through every orientation"
    )
    good = _snap(verdict="good", predicted_heading_error_deg=0.84, advice="save", frozen=True)
    assert status_text(good) == "250 samples  coverage 12 %  heading error 0.8 deg  good  FROZEN"


def test_text_says_why_good_is_out_of_reach():
    poor = dict(verdict="poor", predicted_heading_error_deg=3.8, frame_determined=False)
    assert "poor (good needs an accelerometer)" in status_text(_snap(**poor, has_acc=False))
    assert "poor (good needs still moments)" in status_text(_snap(**poor, has_acc=True))
    measured = _snap(**{**poor, "frame_determined": True}, has_acc=True)
    assert "  poor  - " in status_text(measured)


def test_text_from_outside_cannot_move_the_cursor():
    text = status_text(_snap(advice="a\x1b[2J\nb"))
    assert "\x1b" not in text and "\n" not in text


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_drawn_in_place_on_a_tty_at_a_bounded_rate(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(terminal.time, "monotonic", lambda: now[0])
    out = Tty()
    line = StatusLine(out)
    assert line.tty
    line(_snap())
    line(_snap(n_accepted=251))  # too soon: not drawn
    now[0] += 2.0 / terminal.REDRAW_HZ
    line(_snap(n_accepted=252))
    line.close()
    text = out.getvalue()
    assert text.count("\r\x1b[K") == 2 and "251" not in text and "252 samples" in text
    assert text.endswith("\n")


def test_nothing_is_drawn_when_not_a_tty():
    out = io.StringIO()
    line = StatusLine(out)
    line(_snap())
    line.close()
    assert not line.tty and out.getvalue() == ""
    forced = StatusLine(Tty(), tty=False)
    forced(_snap())
    assert forced.stream.getvalue() == ""
