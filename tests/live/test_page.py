"""The browser view in headless Chromium (the system package), driven by the DevTools
protocol over the ``websockets`` package.

A real :class:`~magfit.live.engine.LiveEngine` is fed a simulated hand-held tumble
(``paper-cb``, 100 Hz in the simulation, replayed at 500 Hz) while the page is open. The
test checks that the page loads without a console message, that the point count and the
coverage it shows rise, that "Save JSON" and "Export" download files with the engine's
calibration, that "Send to device" writes MotionCal's packet and a template line to the
engine's device, that "Freeze" and "Reset" reach the engine, and saves a screenshot. It
also records the sample-to-screen latency (``last_sample_time`` of each drawn snapshot
against the page's clock at the end of the draw, both this machine's wall clock);
``benchmarks/bench_live_latency.py`` reports it.

Environment: ``MAGFIT_LIVE_SCREENSHOT=<path>`` also writes the screenshot there,
``MAGFIT_LIVE_REPORT=<path>`` writes the latency figures as JSON, ``MAGFIT_LIVE_SEED``
picks the simulation's seed (default 1).
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from magfit.core.calibration import Calibration
from magfit.live.engine import LiveEngine
from magfit.live.formats import Samples
from magfit.live.server import serve
from magfit.studies.simulate import simulate_scenario

websockets_sync = pytest.importorskip("websockets.sync.client")

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
NO_CHROMIUM = pytest.mark.skipif(
    not os.access(CHROMIUM, os.X_OK),
    reason="headless Chromium not installed (Debian package `chromium`): browser view untested",
)
STATIC = Path(__file__).resolve().parents[2] / "src" / "magfit" / "live" / "static"
TIMEOUT = 60.0


class Chromium:
    """One headless Chromium with one page, driven over its DevTools web socket."""

    def __init__(self, profile: Path) -> None:
        self.proc = subprocess.Popen(
            [
                CHROMIUM,
                "--headless=new",
                "--remote-debugging-port=0",
                "--remote-debugging-address=127.0.0.1",
                f"--user-data-dir={profile}",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-extensions",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-sandbox",
                "--window-size=1280,860",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            self._connect(profile)
        except BaseException:
            self.close()
            raise

    def _connect(self, profile: Path) -> None:
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + TIMEOUT
        while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail("Chromium did not start its DevTools endpoint")
            time.sleep(0.05)
        port, path = port_file.read_text().split()[:2]
        self._stack = contextlib.ExitStack()
        url = f"ws://127.0.0.1:{port}{path}"
        self.ws = self._stack.enter_context(websockets_sync.connect(url, max_size=None))
        self.ids = itertools.count(1)
        self.events: list[dict] = []
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]
        for domain in ("Runtime", "Log", "Page"):
            self.call(f"{domain}.enable", session=True)

    def call(self, method: str, *, session: bool = False, **params) -> dict:
        msg_id = next(self.ids)
        msg = {"id": msg_id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        self.ws.send(json.dumps(msg))
        deadline = time.monotonic() + TIMEOUT
        while time.monotonic() < deadline:
            reply = json.loads(self.ws.recv(timeout=TIMEOUT))
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)
        raise TimeoutError(method)

    def js(self, expression: str):
        result = self.call(
            "Runtime.evaluate",
            session=True,
            expression=expression,
            returnByValue=True,
            awaitPromise=True,
        )
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = self.js(expression)
            if value:
                return value
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {expression}")

    def messages(self) -> list[str]:
        """Every console call, uncaught exception and log entry seen so far."""
        out = []
        for e in self.events:
            p = e.get("params", {})
            if e["method"] == "Runtime.consoleAPICalled":
                out.append(f"console.{p['type']}: {[a.get('value') for a in p['args']]}")
            elif e["method"] == "Runtime.exceptionThrown":
                out.append(f"exception: {p['exceptionDetails'].get('text')}")
            elif e["method"] == "Log.entryAdded":
                out.append(f"log {p['entry']['level']}: {p['entry']['text']}")
        return out

    def close(self) -> None:
        if getattr(self, "_stack", None) is not None:
            self._stack.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


class _Device:
    """A writable source that keeps what the engine sends to it."""

    name = "test device"
    writable = True

    def __init__(self) -> None:
        self.written: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.written.append(data)


def _feed(engine: LiveEngine, rec, stop: threading.Event, rate_hz: float = 500.0) -> None:
    """Replay the recording in blocks of 10 samples at ``rate_hz``, stamped when fed."""
    block = 10
    start = time.monotonic()
    for k in range(0, len(rec.mag), block):
        if stop.is_set():
            return
        sl = slice(k, k + block)
        engine.feed(Samples(rec.mag[sl], rec.acc[sl], read_time=time.time()))
        delay = start + (k + block) / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def _downloaded(folder: Path, suffix: str, timeout: float = 20.0) -> Path:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done = [p for p in folder.glob(f"*{suffix}") if p.stat().st_size > 0]
        if done:
            return done[0]
        time.sleep(0.1)
    raise AssertionError(f"no *{suffix} file downloaded into {folder}")


def _latency(latencies: list[float]) -> dict:
    lat = np.asarray(latencies, float)
    return {
        "n_frames": int(lat.size),
        "median_ms": float(np.median(lat)),
        "p95_ms": float(np.percentile(lat, 95)),
        "max_ms": float(lat.max()),
        "target_ms": 100.0,
    }


@pytest.mark.skipif(shutil.which("node") is None, reason="node not installed")
def test_script_parses():
    """Without a browser, at least the page's script must be valid JavaScript."""
    done = subprocess.run(
        ["node", "--check", str(STATIC / "live.js")], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr


def _to_fixed(value: float, digits: int) -> float:
    """JavaScript's ``value.toFixed(digits)`` as a number: the exact binary value rounded,
    a tie to the larger neighbour (Python's ``round`` takes the even one: 56.25 → 56.2,
    where the page shows 56.3)."""
    from decimal import ROUND_HALF_UP, Decimal

    step = Decimal(1).scaleb(-digits)
    return float(Decimal(value).quantize(step, rounding=ROUND_HALF_UP))


@NO_CHROMIUM
def test_page_in_headless_chromium(tmp_path):
    seed = int(os.environ.get("MAGFIT_LIVE_SEED", "1"))
    rec = simulate_scenario("paper-cb", seed=seed).recordings["calib"]
    device = _Device()
    engine = LiveEngine(unit=rec.unit, writer=device)
    handle = serve(engine, open_browser=False)
    profile, downloads = tmp_path / "profile", tmp_path / "downloads"
    profile.mkdir()
    downloads.mkdir()
    browser = None
    stop = threading.Event()
    feeder = threading.Thread(target=_feed, args=(engine, rec, stop), daemon=True)
    try:
        browser = Chromium(profile)
        browser.call("Browser.setDownloadBehavior", behavior="allow", downloadPath=str(downloads))
        browser.call("Page.navigate", session=True, url=handle.url)
        browser.wait_for("document.readyState === 'complete' && window.magfitLive !== undefined")
        browser.wait_for("document.getElementById('format').options.length > 0")
        time.sleep(0.5)
        assert browser.messages() == []  # nothing on the console on load
        assert browser.js("document.getElementById('n-points').textContent") == "0"

        feeder.start()
        seen = []
        deadline = time.monotonic() + TIMEOUT
        while feeder.is_alive() and time.monotonic() < deadline:
            time.sleep(0.5)
            seen.append(
                browser.js(
                    "[+document.getElementById('n-points').textContent,"
                    " +document.getElementById('coverage').textContent]"
                )
            )
        feeder.join(TIMEOUT)
        browser.wait_for(f"window.magfitLive.seq === {engine.snapshot()['seq']}")
        points = [s[0] for s in seen]
        coverage = [s[1] for s in seen]
        # both grow as the board turns; both may dip a little when a refit moves the centre
        # (coverage is of the calibrated directions, and the buffer re-bins its samples about
        # the new centre, keeping the newest per cell), so only the overall rise is required;
        # the page's final count equals the engine's (below)
        assert len(seen) >= 5
        assert points[-1] > 2 * points[0] > 0
        assert coverage[-1] > 2 * coverage[0] > 0
        snap = engine.snapshot()
        final = browser.js(
            "[+document.getElementById('n-points').textContent,"
            " +document.getElementById('coverage').textContent,"
            " document.getElementById('verdict').textContent]"
        )
        percent = _to_fixed(snap["coverage"]["percent"], 1)
        assert final == [len(snap["raw"]), percent, snap["verdict"]]
        assert snap["has_acc"] and browser.js("!document.getElementById('dial-box').hidden")
        assert browser.messages() == []

        shot = base64.b64decode(browser.call("Page.captureScreenshot", session=True)["data"])
        assert shot[:8] == b"\x89PNG\r\n\x1a\n"
        (tmp_path / "live.png").write_bytes(shot)
        if os.environ.get("MAGFIT_LIVE_SCREENSHOT"):
            Path(os.environ["MAGFIT_LIVE_SCREENSHOT"]).write_bytes(shot)

        browser.js("document.getElementById('save-json').click()")
        saved = _downloaded(downloads, ".json")
        cal = Calibration.from_json_text(saved.read_text())
        assert cal.allclose(engine.calibration())
        browser.js(
            "document.getElementById('format').value = 'c-header';"
            "document.getElementById('force').checked = true;"
            "document.getElementById('export').click()"
        )
        header = _downloaded(downloads, ".h").read_text()
        assert "magfit_cal_apply" in header
        browser.wait_for("document.getElementById('message').textContent.startsWith('saved')")

        browser.js(
            "document.getElementById('writer').value = 'motioncal';"
            "document.getElementById('send').click()"
        )
        browser.wait_for("document.getElementById('message').textContent.startsWith('sent 68')")
        assert len(device.written) == 1 and device.written[0][:2] == b"uT"
        browser.js(
            "const w = document.getElementById('writer'); w.value = 'template';"
            "w.dispatchEvent(new Event('change'));"
            "document.getElementById('template').value = 'OFS {ox:.1f} {oy:.1f} {oz:.1f}';"
            "document.getElementById('send').click()"
        )
        browser.wait_for("document.getElementById('message').textContent.includes('template')")
        o = engine.calibration().hard_iron_offset
        assert device.written[1] == f"OFS {o[0]:.1f} {o[1]:.1f} {o[2]:.1f}\n".encode()

        browser.js("document.getElementById('freeze').click()")
        browser.wait_for("document.getElementById('connection').textContent === 'frozen'")
        assert engine.frozen
        browser.js("document.getElementById('freeze').click()")
        browser.wait_for("document.getElementById('connection').textContent === 'live'")
        assert not engine.frozen
        assert browser.messages() == []

        latencies = browser.js("window.magfitLive.latencies_ms")
        report = {"seed": seed, **_latency(latencies)}
        assert report["n_frames"] >= 10 and min(latencies) > -5.0  # one clock: never early
        print("\nlive latency", json.dumps(report))
        if os.environ.get("MAGFIT_LIVE_REPORT"):
            Path(os.environ["MAGFIT_LIVE_REPORT"]).write_text(json.dumps(report))

        browser.js("document.getElementById('reset').click()")
        browser.wait_for("document.getElementById('n-points').textContent === '0'")
        assert engine.snapshot()["n_accepted"] == 0
    finally:
        stop.set()
        if browser is not None:
            browser.close()
        handle.stop()
