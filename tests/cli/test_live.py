"""``magfit live`` end to end: a simulated board on a pseudo-terminal, stdin, UDP; errors.

The board is :func:`magfit.studies.simulate.simulate_scenario`'s hand-held tumble,
written at 100 Hz as MotionCal ``Raw:`` lines or plain CSV with boot messages and torn
lines mixed in. What the board sent is known here independently (MotionCal's scales are
copied in tests/helpers.py), so the result is checked against ``magfit.fit`` of exactly
the whole lines, and the ``--record`` file against those samples.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import termios
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import magfit
from helpers import PtyDevice, motioncal_raw, paused_tumble, with_junk
from magfit.cli.main import main
from magfit.studies.simulate import simulate_scenario

SRC = Path(__file__).resolve().parents[2] / "src"
TIMEOUT = 60.0


def _env() -> dict:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
    }


def _default_sigint() -> None:
    # Ctrl-C reaches a foreground process, whose SIGINT is the default. A test run started
    # in the background by a non-interactive shell (`cmd &`) has SIGINT ignored, the child
    # would inherit that, and Python installs no KeyboardInterrupt handler then.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _magfit(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "magfit", "live", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=_env(),
        preexec_fn=_default_sigint,
        **kwargs,
    )


def _finish(proc: subprocess.Popen, timeout: float = TIMEOUT) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # its summary says how far it got
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        pytest.fail(f"magfit live did not end: {err.decode()[-2000:]} {out.decode()[-2000:]}")
    return proc.returncode, out.decode(), err.decode()


def _calibration(rec_seed: int = 1, n: int = 700):
    rec = simulate_scenario("paper-b", seed=rec_seed).recordings["calib"]
    return replace(
        rec, mag=rec.mag[:n], acc=rec.acc[:n], gyr=rec.gyr[:n], t=rec.t[:n], quat=None,
        ref_valid=None,
    )  # fmt: skip


def _same_model(path: Path, expected: magfit.Calibration, tol: float = 1e-6) -> None:
    cal = magfit.Calibration.from_json(str(path))
    assert cal.success
    o, w = expected.hard_iron_offset, expected.soft_iron_matrix
    assert np.abs(cal.hard_iron_offset - o).max() <= tol * np.abs(o).max()
    assert np.abs(cal.soft_iron_matrix - w).max() <= tol * np.abs(w).max()


def _wait_opened(device: PtyDevice, baud: int = termios.B115200) -> None:
    """Until pyserial has configured the port (it flushes what came before)."""
    deadline = time.monotonic() + TIMEOUT
    while termios.tcgetattr(device.slave)[4] != baud:
        assert time.monotonic() < deadline, "magfit live never opened the port"
        time.sleep(0.05)
    time.sleep(0.3)


def test_motioncal_board_on_a_pty_end_to_end(tmp_path):
    rec = _calibration()
    lines, mag_ut = motioncal_raw(rec)
    stream, whole = with_junk(lines, seed=0)
    device = PtyDevice()
    cal_path, rec_path = tmp_path / "cal.json", tmp_path / "rec.csv"
    proc = _magfit(device.path, "--no-browser", "-o", str(cal_path), "--record", str(rec_path))
    try:
        _wait_opened(device)
        device.emit(stream, rate=100.0)
        assert device.done.wait(TIMEOUT)
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)  # Ctrl-C ends the session normally
        code, _out, err = _finish(proc)
    finally:
        device.close()
    assert code == 0, err
    assert "interrupted" in err and "format raw" in err
    # every whole line and nothing else, as the board sent it
    got = np.loadtxt(rec_path, delimiter=",", skiprows=1)
    expected = np.c_[mag_ut, rec.acc, rec.gyr][whole]
    assert got.shape == expected.shape
    np.testing.assert_allclose(got[:, :3], expected[:, :3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:6], expected[:, 3:6], atol=9.8 / 8192)  # 1 count
    np.testing.assert_allclose(got[:, 6:], expected[:, 6:], atol=np.radians(1 / 16))
    # the calibration equals the batch fit the engine makes of the same accepted samples
    # (with an accelerometer: aligned; this tumble has no still moment, so nothing is rotated)
    batch = magfit.fit(
        magfit.Recording(got[:, :3], acc=got[:, 3:6], gyr=got[:, 6:]), "quadric", align=True
    )
    assert not batch.diagnostics["alignment"]["applied"]
    _same_model(cal_path, batch)
    _same_model(cal_path, magfit.fit(mag_ut[whole], "quadric"))
    skipped = int(err.split(" lines skipped")[0].split()[-1])
    assert skipped == len(stream) - int(whole.sum()) - 1  # the first line after opening is dropped
    doc = json.loads(cal_path.read_text())
    assert doc["unit"] == "uT" and doc["diagnostics"]["quality"]["verdict"] in ("good", "poor")
    # magfit fit on the record gives the same calibration
    assert main(["fit", str(rec_path), "--unit", "uT", "-o", str(tmp_path / "fit.json")]) == 0
    _same_model(tmp_path / "fit.json", magfit.Calibration.from_json(str(cal_path)), tol=1e-9)


def test_csv_board_on_a_pty_until_good(tmp_path):
    rec = paused_tumble(seed=2)  # "good" needs the accelerometer and still moments
    rows = np.c_[rec.acc, rec.gyr, rec.mag]
    lines = [",".join(f"{v:.4f}" for v in row) for row in rows]
    stream, whole = with_junk(lines, seed=1, every=25)
    device = PtyDevice()
    cal_path = tmp_path / "cal.json"
    proc = _magfit(
        device.path, "--no-browser", "--until", "good", "--unit", "mG", "-o", str(cal_path)
    )
    try:
        _wait_opened(device)
        device.emit(stream, rate=100.0)
        code, _out, err = _finish(proc)
    finally:
        device.close()
    assert code == 0, err
    assert "verdict good" in err and "format csv" in err
    assert not device.done.is_set()  # it stopped by itself before the board's last line
    cal = magfit.Calibration.from_json(str(cal_path))
    assert cal.diagnostics["quality"]["verdict"] == "good" and cal.unit == "mG"
    # the accepted samples are the first n whole lines (a boot line was dropped at opening),
    # fitted as the engine fits a stream with an accelerometer: aligned into its frame
    sent = np.round(rows, 4)[whole][: cal.n_samples]
    batch = magfit.fit(
        magfit.Recording(sent[:, 6:], acc=sent[:, :3], gyr=sent[:, 3:6], unit="mG"),
        "quadric",
        align=True,
    )
    assert batch.diagnostics["alignment"]["applied"]
    _same_model(cal_path, batch)


def test_stdin_key_value_to_its_end(tmp_path):
    rec = _calibration(rec_seed=3, n=1500)
    text = "hello from the board\n" + "".join(
        f"mx={x:.3f} my={y:.3f} mz={z:.3f}\n" for x, y, z in rec.mag
    )
    cal_path = tmp_path / "cal.json"
    proc = _magfit("-", "--no-browser", "-o", str(cal_path), "--json", stdin=subprocess.PIPE)
    out, err = proc.communicate(text.encode(), timeout=TIMEOUT)
    assert proc.returncode == 0, err.decode()
    assert "end of input: 1500 samples accepted, 1 lines skipped (format kv)" in err.decode()
    _same_model(cal_path, magfit.fit(np.round(rec.mag, 3), "quadric"))
    assert json.loads(out)["n_samples"] == 1500


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_udp_json_lines_until_good(tmp_path):
    rec = paused_tumble(seed=4)
    n = len(rec)
    port = _free_udp_port()
    cal_path = tmp_path / "cal.json"
    proc = _magfit(
        f"udp://127.0.0.1:{port}", "--no-browser", "--until", "good", "-o", str(cal_path)
    )
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        deadline = time.monotonic() + TIMEOUT
        i = 0
        while proc.poll() is None and time.monotonic() < deadline:
            # an ESP32 sends a few samples per datagram
            j = i % n
            block = zip(rec.mag[j : j + 5].tolist(), rec.acc[j : j + 5].tolist(), strict=True)
            sender.sendto(
                "".join(json.dumps({"mag": m, "acc": a}) + "\n" for m, a in block).encode(),
                ("127.0.0.1", port),
            )
            i += 5
            time.sleep(0.02)
        code, _out, err = _finish(proc)
    finally:
        sender.close()
    assert code == 0, err
    assert "verdict good" in err and "format json" in err
    assert "needs an accelerometer" not in err
    cal = magfit.Calibration.from_json(str(cal_path))
    assert cal.success and cal.diagnostics["quality"]["verdict"] == "good"
    assert cal.diagnostics["quality"]["frame"]["source"] == "accelerometer"


def test_until_good_without_an_accelerometer_says_so(tmp_path):
    data = tmp_path / "s.csv"
    data.write_text("".join(f"{x},{y},{z}\n" for x, y, z in np.round(_calibration().mag, 2)))
    proc = _magfit(str(data), "--no-browser", "--until", "good")
    code, _out, err = _finish(proc)
    assert code == 0 and "end of input" in err
    notice = [line for line in err.splitlines() if "--until good needs an accelerometer" in line]
    assert len(notice) == 1 and notice[0].startswith("magfit: ")


def test_no_align_fits_without_rotating(tmp_path):
    rec = paused_tumble(seed=5)
    rows = np.round(np.c_[rec.acc, rec.gyr, rec.mag], 4)
    data = tmp_path / "board.csv"
    data.write_text("".join(",".join(f"{v:.4f}" for v in row) + "\n" for row in rows))
    for flag, applied in (("--align", True), ("--no-align", False)):
        out, record = tmp_path / f"cal{flag}.json", tmp_path / f"rec{flag}.csv"
        args = ["live", str(data), "--no-browser", flag, "-o", str(out), "--record", str(record)]
        assert main(args) == 0
        cal = magfit.Calibration.from_json(str(out))
        assert bool(cal.diagnostics.get("alignment", {}).get("applied")) is applied
        batch = magfit.fit(
            magfit.Recording(rows[:, 6:], acc=rows[:, :3], gyr=rows[:, 3:6]),
            "quadric",
            align=applied,
        )
        _same_model(out, batch)
        # and magfit fit on the record, aligned as docs/live.md says
        method = "aligned" if applied else "quadric"
        refit = tmp_path / f"fit{flag}.json"
        assert main(["fit", str(record), "--method", method, "-o", str(refit)]) == 0
        _same_model(refit, magfit.Calibration.from_json(str(out)), tol=1e-9)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give a SOURCE"),
        (["missing.csv"], "no such file or serial port"),
        (["-", "--follow"], "--follow applies to files"),
        (["udp://nohost"], "expected udp://"),
        (["-", "--method", "nope"], "nope"),
        (["-", "--columns", "a,b,c"], "--columns"),
        (["-", "--format", "raw", "--columns", "mx,my,mz"], "--columns applies"),
    ],
)
def test_usage_errors_exit_2_with_one_line(capsys, args, message):
    assert main(["live", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_host_must_be_loopback(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["live", "-", "--host", "192.168.1.5"])
    assert exc.value.code == 2 and "loopback" in capsys.readouterr().err


def test_too_few_samples_fail_without_writing(tmp_path, capsys, monkeypatch):
    data = tmp_path / "few.txt"
    data.write_text("1,2,3\n4,5,6\n7,8,9\n")
    out = tmp_path / "cal.json"
    assert main(["live", str(data), "--no-browser", "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "not written" in err and not out.exists()


def test_output_and_record_are_not_inputs(tmp_path, capsys):
    data = tmp_path / "s.csv"
    data.write_text("1,2,3\n")
    assert main(["live", str(data), "--no-browser", "-o", str(data)]) == 2
    assert main(["live", str(data), "--no-browser", "--record", str(data)]) == 2
    out = str(tmp_path / "same.csv")
    assert main(["live", str(data), "--no-browser", "--record", out, "-o", out]) == 2
    assert data.read_text() == "1,2,3\n"


def test_list_ports(capsys, monkeypatch):
    monkeypatch.setattr(
        "magfit.cli.commands.live.list_ports", lambda: [("/dev/ttyACM0", "Teensy\x1b[2J")]
    )
    assert main(["live", "--list-ports"]) == 0
    assert capsys.readouterr().out == "/dev/ttyACM0\tTeensy\\x1b[2J\n"


def test_browser_view_is_served_and_stopped(tmp_path, capsys, monkeypatch):
    calls = []

    class View:
        url = "http://127.0.0.1:5555/?t=x"

        def stop(self) -> None:
            calls.append("stop")

    def serve(engine, *, host, port, open_browser):
        calls.append((host, port, open_browser, engine.snapshot()["n_accepted"]))
        return View()

    monkeypatch.setattr("magfit.cli.commands.live.serve", serve)
    data = tmp_path / "s.csv"
    data.write_text("".join(f"{x},{y},{z}\n" for x, y, z in np.round(_calibration().mag, 2)))
    assert main(["live", str(data), "--port", "5555", "-o", str(tmp_path / "c.json")]) == 0
    assert calls == [("127.0.0.1", 5555, True, 0), "stop"]
    assert "live view at http://127.0.0.1:5555/" in capsys.readouterr().err
