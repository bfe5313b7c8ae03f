"""One session: stop conditions, Ctrl-C, the record, counts."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import magfit
from helpers import ellipsoid_data, paused_tumble
from magfit.live import session, sources
from magfit.live.engine import LiveEngine
from magfit.live.formats import LineDecoder
from magfit.live.session import run_session
from magfit.live.sources import FileSource


def _file(tmp_path, n: int = 1500, junk: bool = True) -> tuple[str, np.ndarray]:
    y = np.round(ellipsoid_data(n, noise=0.5, seed=2), 3)
    text = "".join(f"{a},{b},{c}\n" for a, b, c in y)
    if junk:
        text = "hello\n" + text + "1,2\n"
    path = tmp_path / "s.csv"
    path.write_text(text)
    return str(path), y


def test_to_the_end_with_a_record(tmp_path):
    path, y = _file(tmp_path)
    engine = LiveEngine(fit_interval=0.0)
    seen = []
    result = run_session(
        FileSource(path), engine, LineDecoder(), record=str(tmp_path / "r.csv"), status=seen.append
    )
    assert result.reason == "end of input" and result.format == "csv"
    assert (result.n_lines, result.n_accepted, result.n_skipped, result.n_recorded) == (
        1502,
        1500,
        2,
        1500,
    )
    assert seen and seen[-1]["n_accepted"] == 1500
    np.testing.assert_array_equal(magfit.read_csv(tmp_path / "r.csv").mag, y)
    expected = magfit.fit(y, "quadric")
    assert result.calibration.allclose(expected, rtol=1e-9, atol=0)


def test_until_good_duration_and_stop(tmp_path, monkeypatch):
    path, _ = _file(tmp_path, 3000, junk=False)
    monkeypatch.setattr(sources, "READ_BYTES", 1024)  # many small blocks, as a port gives
    monkeypatch.setattr(session, "DRAIN_BLOCKS", 0)  # each decoded and fed on its own
    # a board with an accelerometer (9-column CSV), paused now and then: good is reachable
    rec = paused_tumble(seed=3)
    board = tmp_path / "board.csv"
    rows = np.c_[rec.acc, rec.gyr, rec.mag]
    board.write_text("".join(",".join(f"{v:.4f}" for v in row) + "\n" for row in rows))
    notices = []
    result = run_session(
        FileSource(str(board)),
        LiveEngine(fit_interval=0.0),
        LineDecoder(),
        until="good",
        notice=notices.append,
    )
    assert result.reason == "verdict good" and result.n_accepted < len(rec) and not notices
    # magnetometer only: the verdict cannot be good; said once, and the input ends it
    result = run_session(
        FileSource(path),
        LiveEngine(fit_interval=0.0),
        LineDecoder(),
        until="good",
        notice=notices.append,
    )
    assert result.reason == "end of input" and result.n_accepted == 3000
    assert notices == [session.UNTIL_GOOD_NEEDS_ACC]
    assert result.quality.verdict == "poor" and not result.quality.metrics["frame_determined"]
    stop = threading.Event()
    stop.set()
    result = run_session(FileSource(path, follow=True), LiveEngine(), LineDecoder(), stop=stop)
    assert result.reason == "stopped"
    result = run_session(FileSource(path, follow=True), LiveEngine(), LineDecoder(), duration=0.2)
    assert result.reason == "duration" and 0 < result.n_accepted <= 3000


def test_ctrl_c_still_writes_the_record_and_fits(tmp_path):
    path, _ = _file(tmp_path, junk=False)
    record = tmp_path / "r.csv"

    def interrupt(snapshot: dict) -> None:
        if snapshot["n_accepted"] >= 1500:
            raise KeyboardInterrupt

    result = run_session(
        FileSource(path, follow=True),
        LiveEngine(),
        LineDecoder(),
        record=str(record),
        status=interrupt,
    )
    assert result.reason == "interrupted" and result.calibration.success
    assert len(magfit.read_csv(record)) == 1500


def test_a_failing_session_leaves_no_record(tmp_path):
    path, _ = _file(tmp_path)
    record = tmp_path / "r.csv"

    def fail(snapshot: dict) -> None:
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        run_session(FileSource(path), LiveEngine(), LineDecoder(), record=str(record), status=fail)
    assert not record.exists() and not list(tmp_path.glob(".r.csv*"))


def test_unit_comes_from_the_format(tmp_path):
    path = tmp_path / "raw.txt"
    path.write_text("".join(f"Raw:0,0,8192,0,0,0,{i},{2 * i},5\n" for i in range(20)))
    engine = LiveEngine()
    result = run_session(FileSource(str(path)), engine, LineDecoder())
    assert engine.unit == "uT" and result.format == "raw"
    assert not result.calibration.success  # a line of samples: no calibration
