"""``fofro log play``: the logged GCS-bound frames reach a ground station's UDP port, each
once, in order, at the logged pace scaled by --speed; bad --to and Ctrl-C are handled cleanly."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from logs.export import datagram
from logs.mcap_log import read_log
from logs.records import Kind


class Receiver:
    """A ground station's UDP port on loopback, collecting datagrams in a thread."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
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
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            self.datagrams.append((time.monotonic(), data))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def fofro(*args: str) -> list[str]:
    return [sys.executable, "-m", "fofro_fc.cli", *args]


def test_play_sends_every_gcs_frame_once_at_the_logged_pace(short_flight_log: Path) -> None:
    log = read_log(short_flight_log)
    expected = [datagram(r) for r in log.of(Kind.GCS_OUT)]
    records = list(log.of(Kind.GCS_OUT))
    span_s = (records[-1].time_us - records[0].time_us) * 1e-6
    speed = 10.0
    rx = Receiver()
    try:
        done = subprocess.run(
            fofro(
                "log",
                "play",
                str(short_flight_log),
                "--to",
                f"udpout:127.0.0.1:{rx.port}",
                "--speed",
                str(speed),
            ),
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )
        time.sleep(0.2)
    finally:
        rx.close()
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # not a terminal: no progress
    assert done.stdout.startswith(f"sent {len(expected)} of {len(expected)} frames")
    assert [d for _, d in rx.datagrams] == expected
    wall = rx.datagrams[-1][0] - rx.datagrams[0][0]
    assert wall == pytest.approx(span_s / speed, rel=0.25)
    parser = mavlink.MAVLink(None)
    types = {parser.decode(bytearray(d)).get_type() for d in expected[:200]}
    assert "HEARTBEAT" in types


def test_progress_only_on_a_terminal(short_flight_log: Path) -> None:
    rx = Receiver()
    primary, secondary = os.openpty()
    try:
        proc = subprocess.Popen(
            fofro(
                "log", "play", str(short_flight_log), "--to", f"udpout:127.0.0.1:{rx.port}", "--speed", "20"
            ),
            stdout=subprocess.PIPE,
            stderr=secondary,
        )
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
    from fofro_fc.cli import main

    assert main(["log", "play", str(short_flight_log), "--to", to]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and problem in err and "Traceback" not in err


def test_ctrl_c_stops_cleanly(short_flight_log: Path) -> None:
    rx = Receiver()
    try:
        proc = subprocess.Popen(
            fofro("log", "play", str(short_flight_log), "--to", f"udpout:127.0.0.1:{rx.port}"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + 20
        while not rx.datagrams and time.monotonic() < deadline:  # playing
            time.sleep(0.05)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        rx.close()
    assert proc.returncode == 130
    assert "Traceback" not in err
    assert out.startswith("interrupted after ")
    sent = int(out.split()[2])
    assert sent > 0 and abs(sent - len(rx.datagrams)) <= 1  # a signal may land between send and count
