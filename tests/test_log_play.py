"""``fofro log play``: the logged GCS-bound frames reach a ground station's UDP port, each
once, in order, at the logged pace scaled by --speed; bad --to and Ctrl-C are handled cleanly."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mavlink_peer import SO_TIMESTAMPNS, arrival_time
from pymavlink.dialects.v20 import common as mavlink

from fofro_fc.recording import Kind
from logs import play as play_module
from logs.export import datagram
from logs.mcap_log import read_log


class Receiver:
    """A ground station's UDP port on loopback, collecting datagrams in a thread, each with the
    kernel's time of arrival (SO_TIMESTAMPNS): a busy machine may delay this thread, not that
    stamp."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.datagrams: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, ancillary, _, _ = self.sock.recvmsg(65536, socket.CMSG_SPACE(16))
            except TimeoutError:
                continue
            self.datagrams.append((arrival_time(ancillary), data))

    def wait_for(self, count: int, timeout_s: float = 60.0) -> None:
        """Until ``count`` datagrams are in (they are all in the socket buffer already)."""
        deadline = time.monotonic() + timeout_s
        while len(self.datagrams) < count and time.monotonic() < deadline:
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def test_play_sends_every_gcs_frame_once_at_the_logged_pace(short_flight_log: Path, fofro) -> None:
    """Every frame once, in order, and never ahead of the pace: frame i leaves no earlier than
    (t_i − t_0)/speed after the first. A busy machine can only make play late, so that bound
    holds at any load, up to how late the first frame itself left (a preemption between play's
    start and its first send, allowed 0.1 s); the exact schedule is checked on a fake clock in
    the next test."""
    log = read_log(short_flight_log)
    records = list(log.of(Kind.GCS_OUT))
    expected = [datagram(r) for r in records]
    span_s = (records[-1].time_us - records[0].time_us) * 1e-6
    speed = 10.0
    rx = Receiver()
    try:
        done = fofro(
            "log", "play", str(short_flight_log), "--to", f"udpout:127.0.0.1:{rx.port}", "--speed", "10"
        )
        rx.wait_for(len(expected))
    finally:
        rx.close()
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # not a terminal: no progress
    assert done.stdout.startswith(f"sent {len(expected)} of {len(expected)} frames")
    assert [d for _, d in rx.datagrams] == expected
    assert rx.datagrams[-1][0] - rx.datagrams[0][0] >= span_s / speed - 0.1
    parser = mavlink.MAVLink(None)
    types = {parser.decode(bytearray(d)).get_type() for d in expected[:200]}
    assert "HEARTBEAT" in types


class FakeClock:
    """``time`` for logs.play: monotonic() and sleep() on a clock that moves only by sleeping."""

    def __init__(self) -> None:
        self.now = 1000.0

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0.0
        self.now += seconds


def test_play_schedule_is_the_logged_pace_scaled(short_flight_log: Path, monkeypatch, capsys) -> None:
    """The deterministic twin of the test above: on a fake clock, frame i leaves exactly
    (t_i − t_0)/speed after the first, neither earlier nor later."""
    log = read_log(short_flight_log)
    records = list(log.of(Kind.GCS_OUT))
    clock, sent = FakeClock(), []

    class FakeSocket:
        def __init__(self, *args: object) -> None:
            pass

        def __enter__(self) -> FakeSocket:
            return self

        def __exit__(self, *exc: object) -> None:
            pass

        def sendto(self, frame: bytes, address: tuple[str, int]) -> int:
            sent.append((clock.now, frame, address))
            return len(frame)

    monkeypatch.setattr(play_module, "time", clock)
    monkeypatch.setattr(play_module.socket, "socket", FakeSocket)
    start = clock.now
    speed = 4.0
    assert play_module.play(log, "udpout:127.0.0.1:14550", speed=speed) == 0
    capsys.readouterr()
    assert [frame for _, frame, _ in sent] == [datagram(r) for r in records]
    assert {address for _, _, address in sent} == {("127.0.0.1", 14550)}
    due = np.array([start + (r.time_us - records[0].time_us) * 1e-6 / speed for r in records])
    np.testing.assert_allclose([when for when, _, _ in sent], due, rtol=0, atol=1e-9)


def test_progress_only_on_a_terminal(short_flight_log: Path, fofro) -> None:
    rx = Receiver()
    primary, secondary = os.openpty()
    try:
        proc = fofro.popen(
            "log", "play", str(short_flight_log), "--to", f"udpout:127.0.0.1:{rx.port}", "--speed", "20",
            stdout=subprocess.PIPE, stderr=secondary,
        )  # fmt: skip
        os.close(secondary)
        out, _ = proc.communicate(timeout=30)
        chunks = []
        while True:
            try:
                chunk = os.read(primary, 65536)
            except OSError:
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(primary)
        rx.close()
    err = b"".join(chunks).decode()
    assert proc.returncode == 0
    assert "s of vehicle time" in err and "\r" in err
    assert out.decode().count("\n") == 1 and "\r" not in out.decode()


@pytest.mark.parametrize(
    ("to", "problem"),
    [
        ("127.0.0.1:14550", "expected udpout:HOST:PORT"),
        ("udpin:127.0.0.1:14550", "expected udpout:HOST:PORT"),
        ("udpout:127.0.0.1", "not HOST:PORT"),
        ("udpout:127.0.0.1:port", "is not a number"),
        ("udpout:127.0.0.1:70000", "out of range"),
        ("udpout:no-such-host.invalid:14550", "cannot resolve"),
    ],
)
def test_bad_destination_is_one_line(
    short_flight_log: Path, to: str, problem: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from fofro.cli import main

    assert main(["log", "play", str(short_flight_log), "--to", to]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and problem in err and "Traceback" not in err


def test_ctrl_c_stops_cleanly(short_flight_log: Path, fofro) -> None:
    """SIGINT while playing: exit 130 and a count of the frames sent that matches what
    arrived. At 0.1× the 6-s log plays for a minute: however long a loaded machine delays
    this test after the first frame, the play is still going when the signal lands."""
    rx = Receiver()
    try:
        proc = fofro.popen(
            "log", "play", str(short_flight_log), "--to", f"udpout:127.0.0.1:{rx.port}", "--speed", "0.1",
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        rx.wait_for(1)  # playing
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        sent = int(out.split()[2]) if out.startswith("interrupted after ") else -1
        rx.wait_for(sent, timeout_s=10.0)
    finally:
        fofro.stop(proc)
        rx.close()
    assert proc.returncode == 130
    assert "Traceback" not in err
    assert out.startswith("interrupted after ")
    # A frame had arrived before the SIGINT; the signal may still land between a send and its
    # count (on a busy machine even the first one's), so the count is the frames that arrived,
    # give or take that one.
    assert len(rx.datagrams) >= 1 and abs(sent - len(rx.datagrams)) <= 1
