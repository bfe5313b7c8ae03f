"""The browser view's server, against a small fake engine: endpoints, the event stream and
its bounded per-client mailbox, and the cross-site protections."""

from __future__ import annotations

import base64
import http.client
import json
import socket
import threading
import time

import numpy as np
import pytest

from magfit.core.calibration import Calibration
from magfit.core.errors import InputError
from magfit.core.grid import COVERAGE_GRID
from magfit.live import server as live_server
from magfit.live.server import MAX_BODY, MAX_STREAMS, encode_snapshot, serve


class FakeEngine:
    """The LiveEngine interface over a list of points; records the calls it gets."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.points: list[list[float]] = []
        self.seq = 0
        self.frozen = False
        self.resets = 0
        self.sent: list[bytes] = []
        self.snapshots = 0
        self.writable = True
        self.cal = Calibration([1.0, 2.0, 3.0], np.eye(3) * 0.02, field_strength=1.0, unit="uT")

    def feed(self, samples) -> None:
        with self.lock:
            self.points += [list(map(float, s)) for s in samples]
            self.points = self.points[-2000:]
            self.seq += 1

    def snapshot(self) -> dict:
        with self.lock:
            self.snapshots += 1
            pts = list(self.points)
            return {
                "seq": self.seq,
                "n_samples": len(pts),
                "n_accepted": len(pts),
                "n_skipped": 0,
                "unit": "uT",
                "raw": pts,
                "calibrated": pts,
                "coverage": {
                    "percent": 100.0 * COVERAGE_GRID.coverage(pts) if pts else 0.0,
                    "cells": COVERAGE_GRID.counts(pts).tolist() if pts else [0] * 288,
                    "n_lat": COVERAGE_GRID.n_bands,
                    "n_lon": COVERAGE_GRID.n_sectors,
                },
                "gauges": {"gaps": 12.5},
                "verdict": "marginal",
                "predicted_heading_error_deg": float("nan"),
                "advice": ["rotate about x"],
                "heading_deg": None,
                "has_acc": False,
                "frozen": self.frozen,
                "fit_ok": True,
                "calibration": self.cal.to_dict(),
                "last_sample_time": time.time(),
                "formats": ["json", "px4"],
            }

    def reset(self) -> None:
        with self.lock:
            self.points, self.seq, self.resets = [], self.seq + 1, self.resets + 1

    def set_frozen(self, frozen: bool) -> None:
        with self.lock:
            self.frozen = frozen

    def calibration(self):
        return self.cal

    def export(self, fmt: str):
        if fmt == "px4":
            raise InputError("cannot export to px4: test refusal")
        return "magfit_cal.json", self.cal.to_json().encode()

    def send(self, payload: bytes) -> None:
        if self.writable is None:
            raise BrokenPipeError(32, "Broken pipe")
        if not self.writable:
            raise InputError("the source is not writable (stdin)")
        self.sent.append(payload)


@pytest.fixture
def live():
    engine = FakeEngine()
    handle = serve(engine, open_browser=False)
    yield engine, handle
    handle.stop()


def _conn(handle, timeout=5.0) -> http.client.HTTPConnection:
    return http.client.HTTPConnection("127.0.0.1", handle.port, timeout=timeout)


def _get(handle, path, headers=None):
    c = _conn(handle)
    c.request("GET", path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    c.close()
    return r, body


def _token(handle) -> str:
    _, page = _get(handle, "/")
    text = page.decode()
    start = text.index('name="magfit-token" content="') + len('name="magfit-token" content="')
    return text[start : text.index('"', start)]


def _post(handle, path, doc=None, *, token=None, headers=None, body=None):
    data = body if body is not None else json.dumps(doc or {}).encode()
    h = {"Content-Type": "application/json", "Content-Length": str(len(data))}
    if token is not None:
        h["X-Magfit-Token"] = token
    h.update(headers or {})
    c = _conn(handle)
    c.request("POST", path, body=data, headers=h)
    r = c.getresponse()
    out = r.read()
    c.close()
    return r, out


def _events(handle, n, timeout=5.0):
    """The first ``n`` snapshots of the event stream, decoded."""
    sock = socket.create_connection(("127.0.0.1", handle.port), timeout=timeout)
    sock.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{handle.port}\r\n\r\n".encode())
    buf, docs = b"", []
    deadline = time.monotonic() + timeout
    while len(docs) < n and time.monotonic() < deadline:
        buf += sock.recv(65536)
        while b"\n\n" in buf:
            block, buf = buf.split(b"\n\n", 1)
            for line in block.split(b"\n"):
                if line.startswith(b"data: "):
                    docs.append(json.loads(line[6:]))
    sock.close()
    return docs


def _points(packed) -> np.ndarray:
    return np.frombuffer(base64.b64decode(packed["b64"]), "<f4").reshape(-1, 3)


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.2", "::", "example.com", ""])
def test_refuses_non_loopback_hosts(host):
    with pytest.raises(InputError, match="loopback"):
        serve(FakeEngine(), host=host, open_browser=False)


@pytest.mark.parametrize("port", [-1, 70000, 1.5, True])
def test_refuses_bad_ports(port):
    with pytest.raises(InputError, match="port"):
        serve(FakeEngine(), port=port, open_browser=False)


def test_page_and_assets(live):
    _, handle = live
    assert handle.url == f"http://127.0.0.1:{handle.port}/"
    r, page = _get(handle, "/")
    assert r.status == 200 and b"@TOKEN@" not in page
    assert "script-src 'self'" in r.getheader("Content-Security-Policy")
    assert len(_token(handle)) >= 30
    for name in ("live.js", "live.css"):
        r, body = _get(handle, f"/static/{name}")
        assert r.status == 200 and len(body) > 500
    assert _get(handle, "/static/../server.py")[0].status == 404
    r, body = _get(handle, "/api/config")
    config = json.loads(body)
    assert config["formats"] == ["json", "px4"] and config["writers"] == ["motioncal", "template"]
    assert config["grid"]["z_edges"] == COVERAGE_GRID.z_edges.tolist()


def test_wrong_host_is_refused(live):
    _, handle = live
    for path in ("/", "/events", "/api/config"):
        r, _ = _get(handle, path, {"Host": "attacker.example:80"})
        assert r.status == 421
    r, _ = _post(handle, "/api/reset", token=_token(handle), headers={"Host": "evil:1"})
    assert r.status == 421


def test_post_needs_token_and_own_origin(live):
    engine, handle = live
    token = _token(handle)
    assert _post(handle, "/api/reset")[0].status == 403
    assert _post(handle, "/api/reset", token="x" * len(token))[0].status == 403
    origin = {"Origin": "http://evil.example"}
    assert _post(handle, "/api/reset", token=token, headers=origin)[0].status == 403
    site = {"Sec-Fetch-Site": "cross-site"}
    assert _post(handle, "/api/reset", token=token, headers=site)[0].status == 403
    assert engine.resets == 0
    own = {"Origin": f"http://127.0.0.1:{handle.port}", "Sec-Fetch-Site": "same-origin"}
    r, body = _post(handle, "/api/reset", token=token, headers=own)
    assert r.status == 200 and json.loads(body) == {"ok": True} and engine.resets == 1


def test_bounded_and_malformed_bodies(live):
    engine, handle = live
    token = _token(handle)
    r, _ = _post(handle, "/api/freeze", token=token, body=b"{" + b" " * MAX_BODY + b"}")
    assert r.status == 413
    assert _post(handle, "/api/freeze", token=token, body=b"not json")[0].status == 400
    assert _post(handle, "/api/freeze", token=token, body=b"[1]")[0].status == 400
    assert _post(handle, "/api/freeze", {"frozen": "yes"}, token=token)[0].status == 400
    assert not engine.frozen
    assert _post(handle, "/api/freeze", {"frozen": True}, token=token)[0].status == 200
    assert engine.frozen
    assert _post(handle, "/api/nothing", token=token)[0].status == 404


def test_export_and_send(live):
    engine, handle = live
    token = _token(handle)
    r, body = _post(handle, "/api/export", {"format": "json"}, token=token)
    assert r.status == 200 and body == engine.cal.to_json().encode()
    assert r.getheader("Content-Disposition") == 'attachment; filename="magfit_cal.json"'
    r, body = _post(handle, "/api/export", {"format": "px4"}, token=token)
    assert r.status == 400 and "test refusal" in json.loads(body)["error"]
    assert _post(handle, "/api/export", {"format": "exe"}, token=token)[0].status == 400
    r, body = _post(handle, "/api/send", {"writer": "motioncal"}, token=token)
    assert r.status == 200 and json.loads(body)["bytes"] == 68 and len(engine.sent[-1]) == 68
    doc = {"writer": "template", "template": "O {ox} {oy} {oz}"}
    assert _post(handle, "/api/send", doc, token=token)[0].status == 200
    assert engine.sent[-1] == b"O 1.0 2.0 3.0\n"
    doc["template"] = "{ox.__class__}"
    r, body = _post(handle, "/api/send", doc, token=token)
    assert r.status == 400 and "unknown template field" in json.loads(body)["error"]
    engine.writable = False
    r, body = _post(handle, "/api/send", {"writer": "motioncal"}, token=token)
    assert r.status == 400 and "not writable" in json.loads(body)["error"]
    engine.writable = None  # unplugged while writing
    r, body = _post(handle, "/api/send", {"writer": "motioncal"}, token=token)
    assert r.status == 502 and "Broken pipe" in json.loads(body)["error"]


def test_stream_pushes_new_snapshots(live):
    engine, handle = live
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * 50

    def feeder():
        for k in range(0, 500, 50):
            engine.feed(pts[k : k + 50])
            time.sleep(0.06)

    threading.Thread(target=feeder, daemon=True).start()
    docs = _events(handle, 6)
    assert len(docs) == 6
    seqs = [d["seq"] for d in docs]
    assert seqs == sorted(seqs) and len(set(seqs)) == 6  # only changed snapshots are sent
    last = docs[-1]
    n = last["raw"]["n"]
    np.testing.assert_allclose(_points(last["raw"]), pts[:n], rtol=1e-6, atol=1e-4)
    assert last["predicted_heading_error_deg"] is None  # NaN travels as null
    assert last["coverage"]["percent"] > 0


def test_slow_client_does_not_stall_the_publisher(live):
    engine, handle = live
    engine.feed(np.random.default_rng(1).normal(size=(2000, 3)) * 1e3)
    stalled = socket.create_connection(("127.0.0.1", handle.port), timeout=5)
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{handle.port}\r\n\r\n".encode())
    # ~100 kB frames that the stalled client never reads: its socket fills at once
    start = engine.snapshots

    def feeder():
        for _ in range(30):
            engine.feed([[1.0, 2.0, 3.0]])
            time.sleep(0.06)

    feeding = threading.Thread(target=feeder, daemon=True)
    feeding.start()
    time.sleep(0.6)
    assert engine.snapshots - start >= 8  # the publisher ran on at its rate
    docs = _events(handle, 3)  # and another page still gets fresh frames
    assert len(docs) == 3 and docs[0]["seq"] < docs[-1]["seq"]
    feeding.join()
    stalled.close()


def test_stream_limit(live):
    _, handle = live
    socks = []
    for _ in range(MAX_STREAMS):
        s = socket.create_connection(("127.0.0.1", handle.port), timeout=5)
        s.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{handle.port}\r\n\r\n".encode())
        assert s.recv(12) == b"HTTP/1.1 200"
        socks.append(s)
    r, _ = _get(handle, "/events")
    assert r.status == 503
    for s in socks:
        s.close()


def test_stop_ends_streams_and_frees_the_port():
    engine = FakeEngine()
    handle = serve(engine, open_browser=False)
    s = socket.create_connection(("127.0.0.1", handle.port), timeout=5)
    s.sendall(f"GET /events HTTP/1.1\r\nHost: 127.0.0.1:{handle.port}\r\n\r\n".encode())
    assert s.recv(12) == b"HTTP/1.1 200"
    t0 = time.monotonic()
    handle.stop()
    handle.stop()  # idempotent
    assert time.monotonic() - t0 < 6
    s.settimeout(8)
    while s.recv(65536):
        pass  # the stream ends (EOF) instead of hanging
    s.close()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", handle.port), timeout=1).close()


def test_encode_snapshot_is_strict_json():
    frame = encode_snapshot({"seq": 1, "x": float("inf"), "raw": [[1, 2, 3]], "calibrated": []})
    assert frame.startswith(b"data: ") and frame.endswith(b"\n\n")
    doc = json.loads(frame[6:])
    assert doc["x"] is None and doc["raw"]["n"] == 1 and doc["calibrated"]["n"] == 0
    assert live_server.PUSH_HZ >= 10


def test_localhost_and_ipv6_loopback():
    with serve(FakeEngine(), host="localhost", open_browser=False) as handle:
        assert handle.url.startswith("http://127.0.0.1:")
        assert _get(handle, "/")[0].status == 200
    try:
        handle = serve(FakeEngine(), host="::1", open_browser=False)
    except InputError as exc:
        pytest.skip(f"no IPv6 loopback here: {exc}")
    with handle:
        assert handle.url == f"http://[::1]:{handle.port}/"
        c = http.client.HTTPConnection("::1", handle.port, timeout=5)
        c.request("GET", "/api/config")
        r = c.getresponse()
        assert r.status == 200 and json.loads(r.read())["writers"]
        c.close()


@pytest.mark.parametrize(
    "env, platform, opens",
    [
        ({}, "linux", False),  # SSH or a container: no text browser over the status line
        ({"DISPLAY": ":0"}, "linux", True),
        ({"WAYLAND_DISPLAY": "wayland-0"}, "linux", True),
        ({"BROWSER": "firefox"}, "linux", True),
        ({}, "darwin", True),
        ({}, "win32", True),
    ],
)
def test_browser_opened_only_where_a_graphical_one_is_expected(monkeypatch, env, platform, opens):
    for key in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER"):
        monkeypatch.delenv(key, raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setattr(live_server.sys, "platform", platform)
    opened = threading.Event()
    urls = []
    monkeypatch.setattr(
        live_server.webbrowser, "open", lambda url: (urls.append(url), opened.set())
    )
    with serve(FakeEngine(), open_browser=True) as handle:
        assert opened.wait(2.0) is opens
        assert urls == ([handle.url] if opens else [])
