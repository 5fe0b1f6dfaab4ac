"""A raw MAVLink 2 ground station for the interop tests: one UDP socket to the FC's GCS link,
pymavlink's ``development`` dialect (common plus the standard-modes messages, and
PROTOCOL_VERSION from :mod:`fofro_core.mavlink_ext`), a reader thread, and waits with
wall-clock timeouts. It speaks exactly what a test sends, nothing else (no heartbeats unless
asked), so a test sees the vehicle's protocol behaviour unfiltered.

Times are the kernel's arrival stamps (``SO_TIMESTAMPNS``, the ``time.time()`` clock), and a
wait's timeout is judged on them: a reader thread that a loaded machine holds off delivers
late, but neither moves a message's time nor makes one that came in time count as too late.
"""

from __future__ import annotations

import contextlib
import queue
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import development as D

import fofro_core.mavlink_ext  # noqa: F401  # registers PROTOCOL_VERSION with the development dialect

# Linux's value (asm-generic/socket.h); Python 3.11's socket module does not name it.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
# The most a wait outlasts its timeout while the reader is held off with what came in time.
READER_LAG_S = 5.0


def arrival_time(ancillary: list[tuple[int, int, bytes]]) -> float:
    """The kernel's arrival stamp of a datagram (``time.time()`` clock), from ``recvmsg``'s
    ancillary data on a socket with ``SO_TIMESTAMPNS`` set."""
    for level, kind, raw in ancillary:
        if (level, kind) == (socket.SOL_SOCKET, SO_TIMESTAMPNS):
            sec, nsec = struct.unpack("qq", raw[:16])
            return sec + nsec * 1e-9
    raise AssertionError("no SO_TIMESTAMPNS stamp on the datagram")


class RawGcs:
    def __init__(self, fc_port: int, system: int = 255, component: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.connect(("127.0.0.1", fc_port))
        self.sock.setblocking(False)
        self.packer = D.MAVLink(None, system, component)
        self.parser = D.MAVLink(None)
        self.parser.robust_parsing = True
        self.inbox: queue.Queue[tuple[float, Any]] = queue.Queue()
        self._held: tuple[float, Any] | None = None  # came after a wait's deadline: the next one's
        self._reading = threading.Lock()  # held from taking a datagram until its messages are in
        self.statustexts: list[str] = []  # every text, chunks joined, whatever the waits skip
        self._chunks: dict[int, list[str]] = {}
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._closing.is_set():
            with contextlib.suppress(OSError):  # the socket closing
                if not select.select([self.sock], [], [], 0.1)[0]:
                    continue
            with self._reading:
                try:
                    data, ancillary, _, _ = self.sock.recvmsg(65535, socket.CMSG_SPACE(16))
                except OSError:  # nothing after all, ICMP from a port not open yet, or closing
                    continue
                now = arrival_time(ancillary)
                for msg in self.parser.parse_buffer(data) or ():
                    if msg.get_type() != "BAD_DATA" and msg.get_srcSystem() == 1:
                        if msg.get_type() == "STATUSTEXT":
                            self._text(msg)
                        self.inbox.put((now, msg))

    def _caught_up(self) -> bool:
        """Every datagram that has arrived is in the inbox, and the inbox is empty."""
        with self._reading:
            return self.inbox.empty() and not select.select([self.sock], [], [], 0)[0]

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
        """Send ``msg``; the time it went (``time.time()``, the clock of the arrival stamps)."""
        with contextlib.suppress(ConnectionRefusedError):  # ICMP: the FC's port was not open yet
            self.sock.send(msg.pack(self.packer))
        return time.time()

    def wait(self, predicate: Callable[[Any], bool], timeout_s: float) -> tuple[float, Any] | None:
        """The first message that ``predicate`` accepts among those arriving within ``timeout_s``
        from now, with its arrival time; None once the deadline has passed and everything that
        came before it has been looked at. Messages passed over are dropped."""
        deadline = time.time() + timeout_s
        give_up = time.monotonic() + timeout_s + READER_LAG_S
        while time.monotonic() < give_up:
            if self._held is not None:
                (at, msg), self._held = self._held, None
            else:
                try:
                    at, msg = self.inbox.get(timeout=min(0.1, max(0.005, deadline - time.time())))
                except queue.Empty:
                    if time.time() > deadline and self._caught_up():
                        return None
                    continue
            if at > deadline:
                self._held = (at, msg)
                return None
            if predicate(msg):
                return at, msg
        return None

    def drain(self) -> None:
        self._held = None
        while not self.inbox.empty():
            self.inbox.get_nowait()

    def close(self) -> None:
        self._closing.set()
        self._thread.join(2.0)
        self.sock.close()


def of(kind: str, **fields: Any) -> Callable[[Any], bool]:
    """A predicate: a message of ``kind`` whose fields equal ``fields``."""
    return lambda m: m.get_type() == kind and all(getattr(m, k) == v for k, v in fields.items())
