"""A non-blocking UDP MAVLink 2 endpoint: one socket, datagram-exact parsing, counters.

Each datagram is parsed on its own, as whole frames: bytes of a truncated or corrupt datagram
are never glued to the next one, so one bad datagram costs only itself.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

Address = tuple[str, int]


@dataclass
class LinkCounters:
    datagrams: int = 0
    messages: int = 0
    malformed: int = 0
    send_errors: int = 0


def parse_address(text: str) -> Address:
    """``HOST:PORT`` → (host, port); raises ValueError naming the text."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"address {text!r} is not HOST:PORT")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"address {text!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"address {text!r}: port {number} is out of range")
    return host, number


class MavlinkCodec:
    """Packing and datagram-exact parsing of MAVLink 2, with counters; no I/O.

    Args:
        system_id, component_id: our identity in packed messages.
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.counters = LinkCounters()

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """A frame with the link's next sequence number (pymavlink only counts in ``send``)."""
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """The messages of one datagram; bad frames are counted and dropped."""
        frames = split_frames(data)
        if frames is None:
            self.counters.malformed += 1
            return []
        good = []
        for frame in frames:
            try:
                msg = self.mav.decode(bytearray(frame))
            except Exception:
                self.counters.malformed += 1
                continue
            if msg.get_type() == "UNKNOWN" or msg.get_msgId() < 0:
                self.counters.malformed += 1
            else:
                good.append(msg)
        self.counters.messages += len(good)
        return good


class UdpMavlink(MavlinkCodec):
    """MAVLink 2 over one UDP socket bound to ``bind`` (port 0 picks a free one)."""

    def __init__(self, bind: Address, system_id: int, component_id: int) -> None:
        super().__init__(system_id, component_id)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.address: Address = self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def send_bytes(self, frame: bytes, addr: Address) -> None:
        try:
            self.sock.sendto(frame, addr)
        except OSError:
            # Nobody listening (ICMP refused) or a full buffer: telemetry is best effort.
            self.counters.send_errors += 1

    def send(self, msg: mavlink.MAVLink_message, addr: Address) -> bytes:
        frame = self.pack(msg)
        self.send_bytes(frame, addr)
        return frame

    def receive_datagrams(self, max_datagrams: int = 64) -> Iterator[tuple[bytes, Address]]:
        """Up to ``max_datagrams`` waiting datagrams with their senders.

        The lockstep loop asks for one at a time: the extra ``recvfrom`` that would only learn
        that the queue is empty costs as much as the step's useful I/O.
        """
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                continue  # ICMP from an earlier send to a closed port; not an input
            self.counters.datagrams += 1
            yield data, addr

    def receive(self, max_datagrams: int = 64) -> Iterator[tuple[mavlink.MAVLink_message, Address, bytes]]:
        """The messages of up to ``max_datagrams`` waiting datagrams, with sender and raw bytes."""
        for data, addr in self.receive_datagrams(max_datagrams):
            for msg in self.parse(data):
                yield msg, addr, data


def split_frames(data: bytes) -> list[bytes] | None:
    """Cut a datagram into MAVLink frames by their length bytes, or None if they do not tile
    it exactly. Garbage is rejected here in a microsecond instead of being scanned byte by
    byte by pymavlink's stream parser, which keeps a flood of it from starving the loop."""
    frames = []
    i, n = 0, len(data)
    while i < n:
        if data[i] == 0xFD and i + 3 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)  # v2, +signature
        elif data[i] == 0xFE and i + 2 <= n:
            size = 8 + data[i + 1]  # v1
        else:
            return None
        if i + size > n:
            return None
        frames.append(data[i : i + size])
        i += size
    return frames
