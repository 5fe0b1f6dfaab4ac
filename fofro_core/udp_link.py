"""A non-blocking UDP MAVLink 2 endpoint: one socket, datagram-exact parsing, counters.

Each datagram is parsed on its own, as whole frames: bytes of a truncated or corrupt datagram
are never glued to the next one, so one bad datagram costs only itself.

Framing follows MAVLink 2 to the letter (DESIGN.md, "Framing, peers and sessions"), checked
here because pymavlink checks it only in its stream parser, not in ``MAVLink.decode``:

- a frame with an incompat flag other than SIGNED is dropped and counted as malformed;
- a signed frame is decoded only if the link's :attr:`MavlinkCodec.verify_signature` accepts
  it; without one (no signing key) nothing verifies and every signed frame is dropped;
- a MAVLink 1 frame is dropped on a link built with ``mavlink1=False`` (the simulator link,
  and a GCS link while signing is on).
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.wire import pack_message

Address = tuple[str, int]
# A signed frame's verifier: the whole frame in, True if its signature is good and new.
SignatureVerifier = Callable[[bytes], bool]

STX_V1, STX_V2 = 0xFE, 0xFD
IFLAG_SIGNED = 0x01  # the only incompat flag MAVLink 2 defines
SIGNATURE_BYTES = 13  # link id, 48-bit timestamp, 48-bit signature


@dataclass
class LinkCounters:
    """What the link received and sent.

    Attributes:
        malformed: frames that are not MAVLink, fail their CRC, have an unknown message id or
            an unknown incompat flag.
        bad_signature: signed frames that did not verify (all of them while no key is set).
        refused_mavlink1: MAVLink 1 frames on a link that takes MAVLink 2 only.
    """

    datagrams: int = 0
    messages: int = 0
    malformed: int = 0
    bad_signature: int = 0
    refused_mavlink1: int = 0
    send_errors: int = 0


def frame_refusal(frame: bytes, mavlink1: bool, verify_signature: SignatureVerifier | None) -> str | None:
    """Why ``frame`` (one whole frame, as cut by :func:`split_frames`) must be dropped before
    it is decoded: the :class:`LinkCounters` field to count it in, or None if it may be decoded.
    """
    if frame[0] == STX_V1:
        return None if mavlink1 else "refused_mavlink1"
    flags = frame[2]
    if flags & ~IFLAG_SIGNED:
        return "malformed"  # MAVLink 2: a frame with an incompat flag we do not know is dropped
    if flags & IFLAG_SIGNED and (verify_signature is None or not verify_signature(frame)):
        return "bad_signature"
    return None


def parse_host_port(text: str) -> Address:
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


def format_host_port(addr: Address) -> str:
    """(host, port) → ``HOST:PORT``, the inverse of :func:`parse_host_port`."""
    return f"{addr[0]}:{addr[1]}"


class Link(Protocol):
    """What the flight controller needs of a link: packing, datagram-exact parsing, sending,
    counters. :class:`UdpMavlink` is one; replay uses one without a socket."""

    mav: mavlink.MAVLink
    counters: LinkCounters
    address: Address
    accept_mavlink1: bool
    verify_signature: SignatureVerifier | None

    def pack(self, msg: mavlink.MAVLink_message) -> bytes: ...

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]: ...

    def send_bytes(self, frame: bytes, addr: Address) -> None: ...

    def close(self) -> None: ...


class MavlinkCodec:
    """Packing and datagram-exact parsing of MAVLink 2, with counters; no I/O.

    Args:
        system_id, component_id: our identity in packed messages.
        mavlink1: whether MAVLink 1 frames are accepted (see :attr:`accept_mavlink1`).

    Attributes:
        accept_mavlink1: MAVLink 1 frames are decoded, else dropped and counted.
        verify_signature: the verifier of signed frames (the signing module installs it
            when a key is set); None drops every signed frame.
    """

    def __init__(self, system_id: int, component_id: int, mavlink1: bool = True) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        # Frames are decoded by a MAVLink object that never holds a key, even while ``mav``
        # signs what we send: pymavlink's own signature check would refuse, and record the
        # stream timestamp of, frames that ``verify_signature`` judges (fofro_core.signing).
        self._decoder = mavlink.MAVLink(None)
        self.counters = LinkCounters()
        self.accept_mavlink1 = mavlink1
        self.verify_signature: SignatureVerifier | None = None

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """A frame with the link's next sequence number (pymavlink only counts in ``send``),
        byte for byte pymavlink's, by the fast codec."""
        return pack_message(self.mav, msg)

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """The messages of one datagram; bad frames are counted and dropped."""
        frames = split_frames(data)
        if frames is None:
            self.counters.malformed += 1
            return []
        good = []
        counters = self.counters
        for frame in frames:
            refusal = frame_refusal(frame, self.accept_mavlink1, self.verify_signature)
            if refusal is not None:
                setattr(counters, refusal, getattr(counters, refusal) + 1)
                continue
            try:
                msg = self._decoder.decode(bytearray(frame))
            except Exception:  # pymavlink raises MAVError, struct.error and more on bad bytes
                counters.malformed += 1
                continue
            if msg.get_type() == "UNKNOWN" or msg.get_msgId() < 0:
                counters.malformed += 1
            else:
                good.append(msg)
        counters.messages += len(good)
        return good


class UdpMavlink(MavlinkCodec):
    """MAVLink 2 over one UDP socket bound to ``bind`` (port 0 picks a free one)."""

    def __init__(self, bind: Address, system_id: int, component_id: int, mavlink1: bool = True) -> None:
        super().__init__(system_id, component_id, mavlink1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.address: Address = self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def connect(self, peer: Address) -> None:
        """Receive only from ``peer``: the kernel drops datagrams from any other address before
        they reach us (a connected UDP socket), so a flood or a forgery costs nothing. Sending
        elsewhere still works. Raises OSError (e.g. a host name that does not resolve)."""
        self.sock.connect(peer)

    def close(self) -> None:
        self.sock.close()

    def send_bytes(self, frame: bytes, addr: Address) -> None:
        try:
            self.sock.sendto(frame, addr)
        except OSError:
            # Nobody listening (ICMP refused) or a full buffer: telemetry is best effort.
            self.counters.send_errors += 1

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


def split_frames(data: bytes) -> list[bytes] | None:
    """Cut a datagram into MAVLink frames by their length bytes, or None if they do not tile
    it exactly. Garbage is rejected here in a microsecond instead of being scanned byte by
    byte by pymavlink's stream parser, which keeps a flood of it from starving the loop."""
    frames = []
    i, n = 0, len(data)
    while i < n:
        if data[i] == STX_V2 and i + 3 <= n:
            size = 12 + data[i + 1] + (SIGNATURE_BYTES if data[i + 2] & IFLAG_SIGNED else 0)
        elif data[i] == STX_V1 and i + 2 <= n:
            size = 8 + data[i + 1]  # v1
        else:
            return None
        if i + size > n:
            return None
        frames.append(data[i : i + size])
        i += size
    return frames
