"""Sources: line splitting, stdin, UDP and TCP on 127.0.0.1, files, a pty serial port, reopening."""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest

from helpers import PtyDevice
from magfit.core.errors import InputError
from magfit.live import sources
from magfit.live.formats import MAX_LINE
from magfit.live.sources import (
    FileSource,
    LineSplitter,
    SerialSource,
    StdinSource,
    TcpSource,
    UdpSource,
    open_source,
)

TIMEOUT = 10.0


def _lines(source, n: int | None = None, timeout: float = TIMEOUT) -> list[bytes]:
    """Lines from ``source`` until it ends (or ``n`` lines); fails after ``timeout`` s."""
    out: list[bytes] = []
    deadline = time.monotonic() + timeout
    while not source.ended and (n is None or len(out) < n):
        assert time.monotonic() < deadline, f"timed out with {len(out)} lines"
        chunk = source.get(0.05)
        if chunk is not None:
            assert chunk.read_time <= time.time()
            out += chunk.lines
    return out


# ---------------------------------------------------------------------- splitting
def test_line_ends_across_reads():
    s = LineSplitter()
    got = s.feed(b"a\r") + s.feed(b"\nb\rc") + s.feed(b"\n\n\r\n") + s.feed(b"d")
    assert got + s.finish() == [b"a", b"b", b"c", b"d"]


def test_overlong_line_is_cut_once_and_the_rest_dropped():
    s = LineSplitter()
    long = b"x" * (3 * MAX_LINE)
    got = s.feed(long[:MAX_LINE]) + s.feed(long[MAX_LINE:] + b"\nok\n")
    assert [len(x) for x in got] == [MAX_LINE + 1, 2]
    assert got[1] == b"ok"


def test_drop_first_partial_line():
    s = LineSplitter(drop_first=True)
    assert s.feed(b"7,8\n1,2,3\n") == [b"1,2,3"]
    s.restart()
    assert s.feed(b"tail") == [] and s.feed(b"\n4,5,6\n") == [b"4,5,6"]


# ---------------------------------------------------------------------- spec parsing
@pytest.mark.parametrize(
    ("spec", "kind"),
    [("-", StdinSource), ("udp://:0", UdpSource), ("udp://127.0.0.1:0", UdpSource),
     ("/dev/ttyNOPE9", SerialSource), ("COM3", SerialSource)],
)  # fmt: skip
def test_open_source_kinds(spec, kind):
    assert isinstance(open_source(spec), kind)


@pytest.mark.parametrize(
    "spec", ["udp://x", "tcp://:80", "udp://host:99999", "tcp://h:0", "no-such-file.csv"]
)
def test_open_source_refuses(spec):
    with pytest.raises(InputError):
        open_source(spec)


def test_follow_is_for_files(tmp_path):
    with pytest.raises(InputError, match="--follow"):
        open_source("-", follow=True)
    with pytest.raises(InputError, match="folder"):
        open_source(str(tmp_path))


def test_missing_serial_port_is_an_input_error():
    with pytest.raises(InputError, match="cannot open serial port"):
        open_source("/dev/ttyNOPE9").start()


# ---------------------------------------------------------------------- stdin, file
def test_stdin(monkeypatch):
    read, write = os.pipe()

    class In:
        def fileno(self) -> int:
            return read

    monkeypatch.setattr("sys.stdin", In())
    source = StdinSource().start()
    try:
        os.write(write, b"1,2,3\n4,5")
        os.write(write, b",6\n7,8,9")
        os.close(write)
        assert _lines(source) == [b"1,2,3", b"4,5,6", b"7,8,9"]
        assert not source.writable
        with pytest.raises(InputError, match="cannot be written"):
            source.write(b"x")
    finally:
        source.close()
        os.close(read)


def test_file_to_its_end_and_followed(tmp_path):
    path = tmp_path / "s.txt"
    path.write_bytes(b"a\nb\n")
    with FileSource(str(path)) as source:
        assert _lines(source) == [b"a", b"b"]
    with FileSource(str(path), follow=True) as source:
        assert _lines(source, 2) == [b"a", b"b"]
        with open(path, "ab") as handle:
            handle.write(b"c\n")
        assert _lines(source, 1) == [b"c"]
        assert not source.ended


def test_bounded_queue_waits_instead_of_growing(tmp_path, monkeypatch):
    monkeypatch.setattr(sources, "QUEUE_BLOCKS", 3)
    monkeypatch.setattr(sources, "READ_BYTES", 8)
    path = tmp_path / "big.txt"
    path.write_bytes(b"1,2,3\n" * 400)
    with FileSource(str(path)) as source:
        time.sleep(0.3)
        assert source._queue.qsize() <= 3  # the reader waits for the consumer
        assert len(_lines(source)) == 400  # and nothing is lost


# ---------------------------------------------------------------------- UDP, TCP
def test_udp_on_loopback_and_answer_to_the_sender():
    source = UdpSource("127.0.0.1", 0).start()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        address = source.address
        assert address[0] == "127.0.0.1"
        with pytest.raises(InputError, match="no datagram"):
            source.write(b"hello")
        sender.sendto(b"1,2,3\n4,5,6", address)  # a datagram ends its last line
        sender.sendto(b"7,8,9\r\n", address)
        assert _lines(source, 3) == [b"1,2,3", b"4,5,6", b"7,8,9"]
        source.write(b"Cal1:ok\n")
        sender.settimeout(TIMEOUT)
        assert sender.recvfrom(100)[0] == b"Cal1:ok\n"
    finally:
        sender.close()
        source.close()


def test_tcp_client_to_its_end():
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    got = []

    def serve() -> None:
        conn, _ = server.accept()
        with conn:
            conn.sendall(b"partial line from before\n")
            conn.sendall(b"x: 1 y: 2 z: 3\nx: 4 y: 5 z: 6\n")
            conn.settimeout(TIMEOUT)
            got.append(conn.recv(100))

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    source = TcpSource("127.0.0.1", port).start()
    try:
        source.write(b"hi\n")
        assert _lines(source) == [b"x: 1 y: 2 z: 3", b"x: 4 y: 5 z: 6"]  # the first dropped
        thread.join(TIMEOUT)
        assert got == [b"hi\n"]
    finally:
        source.close()
        server.close()
    with pytest.raises(InputError, match="cannot connect"):
        TcpSource("127.0.0.1", port).start()


# ---------------------------------------------------------------------- serial
def test_serial_port_on_a_pseudo_terminal():
    device = PtyDevice()
    source = SerialSource(device.path, 115200).start()
    try:
        device.emit(["boot banner", "Raw:1,2,3,4,5,6,7,8,9", "Raw:9,8,7,6,5,4,3,2,1"], rate=100)
        assert _lines(source, 2) == [b"Raw:1,2,3,4,5,6,7,8,9", b"Raw:9,8,7,6,5,4,3,2,1"]
        source.write(b"to the board\n")
        deadline = time.monotonic() + TIMEOUT
        echo = b""
        while not echo.endswith(b"\n") and time.monotonic() < deadline:
            echo += os.read(device.master, 100)
        assert echo == b"to the board\n"
    finally:
        source.close()
        device.close()


class _FakePort:
    """A pyserial stand-in: hands out ``data`` and then fails like an unplugged port."""

    def __init__(self, data: bytes, fail: bool) -> None:
        self.data, self.fail = data, fail

    @property
    def in_waiting(self) -> int:
        return len(self.data)

    def read(self, n: int) -> bytes:
        if not self.data:
            if self.fail:
                raise OSError("device reports readiness to read but returned no data")
            time.sleep(0.01)
            return b""
        out, self.data = self.data[:n], self.data[n:]
        return out

    def close(self) -> None:
        pass


def test_serial_port_is_reopened_after_unplugging(monkeypatch):
    monkeypatch.setattr(sources, "REOPEN_SECONDS", 0.01)
    ports = [
        _FakePort(b"ial\n1,2,3\n4,5", fail=True),
        _FakePort(b"6\n7,8,9\n", fail=False),  # the first line after reopening is dropped
    ]
    attempts = []

    def connect(self):
        attempts.append(1)
        if len(attempts) == 2:
            raise OSError("no such device (still unplugged)")
        return ports.pop(0)

    monkeypatch.setattr(SerialSource, "_connect", connect)
    source = SerialSource("/dev/ttyFAKE").start()
    try:
        assert _lines(source, 2) == [b"1,2,3", b"7,8,9"]
        assert source.reopened == 1 and len(attempts) == 3
    finally:
        source.close()
