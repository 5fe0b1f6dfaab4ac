"""A raw MAVLink 2 ground station for the interop tests: one UDP socket to the FC's GCS link,
pymavlink's ``development`` dialect (common plus the standard-modes messages, and
PROTOCOL_VERSION from :mod:`fofro_core.mavlink_ext`), a reader thread, and waits with
wall-clock timeouts. It speaks exactly what a test sends, nothing else (no heartbeats unless
asked), so a test sees the vehicle's protocol behaviour unfiltered."""

from __future__ import annotations

import contextlib
import queue
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import development as D

import fofro_core.mavlink_ext  # noqa: F401  # registers PROTOCOL_VERSION with the development dialect


class RawGcs:
    def __init__(self, fc_port: int, system: int = 255, component: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.connect(("127.0.0.1", fc_port))
        self.sock.settimeout(0.1)
        self.packer = D.MAVLink(None, system, component)
        self.parser = D.MAVLink(None)
        self.parser.robust_parsing = True
        self.inbox: queue.Queue[tuple[float, Any]] = queue.Queue()
        self.statustexts: list[str] = []  # every text, chunks joined, whatever the waits skip
        self._chunks: dict[int, list[str]] = {}
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._closing.is_set():
            try:
                data = self.sock.recv(65535)
            except (TimeoutError, OSError):
                continue
            now = time.monotonic()
            for msg in self.parser.parse_buffer(data) or ():
                if msg.get_type() != "BAD_DATA" and msg.get_srcSystem() == 1:
                    if msg.get_type() == "STATUSTEXT":
                        self._text(msg)
                    self.inbox.put((now, msg))

    def _text(self, msg: Any) -> None:
        if msg.id == 0:
            self.statustexts.append(msg.text)
            return
        parts = self._chunks.setdefault(msg.id, [])
        parts.append(msg.text)
        if len(msg.text) < 50:
            self.statustexts.append("".join(self._chunks.pop(msg.id)))

    def hello(self, timeout_s: float = 20.0) -> None:
        """Send GCS heartbeats until the FC answers (it may still be starting), then drain."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(D.MAVLink_heartbeat_message(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            if self.wait(lambda m: m.get_type() == "HEARTBEAT", 0.3) is not None:
                self.drain()
                return
        raise TimeoutError(f"no HEARTBEAT from the FC within {timeout_s} s")

    def send(self, msg: Any) -> float:
        with contextlib.suppress(ConnectionRefusedError):  # ICMP: the FC's port was not open yet
            self.sock.send(msg.pack(self.packer))
        return time.monotonic()

    def wait(self, predicate: Callable[[Any], bool], timeout_s: float) -> tuple[float, Any] | None:
        """The first message (with its arrival time) that ``predicate`` accepts, or None."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                at, msg = self.inbox.get(timeout=min(left, 0.1))
            except queue.Empty:
                continue
            if predicate(msg):
                return at, msg
        return None

    def drain(self) -> None:
        while not self.inbox.empty():
            self.inbox.get_nowait()

    def close(self) -> None:
        self._closing.set()
        self._thread.join(2.0)
        self.sock.close()


def of(kind: str, **fields: Any) -> Callable[[Any], bool]:
    """A predicate: a message of ``kind`` whose fields equal ``fields``."""
    return lambda m: m.get_type() == kind and all(getattr(m, k) == v for k, v in fields.items())
