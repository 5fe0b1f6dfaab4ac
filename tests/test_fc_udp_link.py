"""The UDP MAVLink endpoint (fofro_core.udp_link) over real loopback sockets."""

from __future__ import annotations

import select
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as M

from fofro_core.udp_link import UdpMavlink, parse_host_port


@pytest.fixture
def link():
    a = UdpMavlink(("127.0.0.1", 0), 1, 1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield a, s
    a.close()
    s.close()


GCS = M.MAVLink(None, srcSystem=255, srcComponent=190)


def heartbeat() -> bytes:
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(GCS)


def command(n: int) -> bytes:
    return M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, float(n), 0, 0, 0, 0, 0, 0
    ).pack(GCS)


def drain(a: UdpMavlink, expect_datagrams: int, timeout: float = 1.0):
    """Receive until ``expect_datagrams`` more datagrams were read (or time out)."""
    out = []
    target = a.counters.datagrams + expect_datagrams
    deadline = time.monotonic() + timeout
    while a.counters.datagrams < target and time.monotonic() < deadline:
        select.select([a], [], [], 0.05)
        for data, addr in a.receive_datagrams():
            out.extend((msg, addr, data) for msg in a.parse(data))
    return out


def test_good_frames_parsed_with_sender(link):
    a, s = link
    hb = heartbeat()
    s.sendto(hb, a.address)
    s.sendto(command(7) + command(8), a.address)  # two frames in one datagram
    got = drain(a, 2)
    assert [m.get_type() for m, _, _ in got] == ["HEARTBEAT", "COMMAND_LONG", "COMMAND_LONG"]
    assert [m.param1 for m, _, _ in got[1:]] == [7.0, 8.0]
    assert all(addr == s.getsockname() for _, addr, _ in got)
    assert got[0][0].get_srcSystem() == 255 and got[0][0].get_srcComponent() == 190
    assert got[0][2] == hb  # the raw datagram comes along
    assert a.counters.datagrams == 2 and a.counters.messages == 3 and a.counters.malformed == 0


def test_mavlink1_frame_parsed(link):
    a, s = link
    v1 = M.MAVLink(None, srcSystem=255, srcComponent=190)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    frame = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(v1, force_mavlink1=True)
    assert frame[0] == 0xFE
    s.sendto(frame, a.address)
    got = drain(a, 1)
    assert [m.get_type() for m, _, _ in got] == ["HEARTBEAT"]


def bad_crc(frame: bytes) -> bytes:
    b = bytearray(frame)
    b[-1] ^= 0xFF
    return bytes(b)


@pytest.mark.parametrize(
    "bad",
    [
        b"garbage!!",
        b"\x00" * 40,
        b"\xfd",  # a lone start byte
        heartbeat()[:7],  # truncated header
        command(1)[:-3],  # truncated payload/CRC
        bad_crc(command(1)),
        bad_crc(heartbeat()),
        bytes([0xFD, 9, 0, 0, 0, 255, 190, 0xFF, 0xFF, 0xFF]) + bytes(11),  # unknown message id
    ],
    ids=["text", "zeros", "start-byte", "trunc-header", "trunc-crc", "crc-cmd", "crc-hb", "unknown-id"],
)
def test_bad_datagram_counted_and_next_good_one_unaffected(link, bad):
    a, s = link
    s.sendto(bad, a.address)
    s.sendto(command(5), a.address)
    got = drain(a, 2)
    assert [(m.get_type(), m.param1) for m, _, _ in got] == [("COMMAND_LONG", 5.0)]
    assert a.counters.malformed >= 1
    assert a.counters.messages == 1 and a.counters.datagrams == 2


def test_truncated_datagram_is_not_glued_to_the_next(link):
    """The first half of a frame, then a datagram holding its second half: neither is a message."""
    a, s = link
    frame = command(3)
    s.sendto(frame[:10], a.address)
    s.sendto(frame[10:], a.address)
    s.sendto(heartbeat(), a.address)
    got = drain(a, 3)
    assert [m.get_type() for m, _, _ in got] == ["HEARTBEAT"]
    assert a.counters.malformed == 2


def test_bad_frame_then_good_frame_in_one_datagram(link):
    a, s = link
    s.sendto(bad_crc(command(1)) + command(2), a.address)
    got = drain(a, 1)
    assert [m.param1 for m, _, _ in got] == [2.0]
    assert a.counters.malformed == 1


def test_many_bad_datagrams_then_good(link):
    a, s = link
    for i in range(50):
        s.sendto(bytes([0xFD, i]) + bytes(range(i)), a.address)
    s.sendto(heartbeat(), a.address)
    got = drain(a, 51, timeout=2.0)
    assert [m.get_type() for m, _, _ in got] == ["HEARTBEAT"]
    assert a.counters.malformed >= 50


def test_send_and_pack_use_our_identity(link):
    a, s = link
    frame = a.pack(M.MAVLink_heartbeat_message(29, 0, 0, 0, 0, 3))
    a.send_bytes(frame, s.getsockname())
    data, _ = s.recvfrom(1024)
    assert data == frame
    parsed = M.MAVLink(None).parse_char(bytearray(data))
    assert parsed.get_srcSystem() == 1 and parsed.get_srcComponent() == 1 and parsed.type == 29


@pytest.mark.parametrize(
    "text,expected",
    [
        ("127.0.0.1:4560", ("127.0.0.1", 4560)),
        ("localhost:0", ("localhost", 0)),
        ("::1:14550", ("::1", 14550)),
        ("host:65535", ("host", 65535)),
    ],
)
def test_parse_address(text, expected):
    assert parse_host_port(text) == expected


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("127.0.0.1", "not HOST:PORT"),
        (":4560", "not HOST:PORT"),
        ("host:", "is not a number"),
        ("host:abc", "'abc' is not a number"),
        ("host:65536", "65536 is out of range"),
        ("host:-1", "-1 is out of range"),
        ("", "not HOST:PORT"),
    ],
)
def test_parse_address_errors_name_the_text(text, fragment):
    with pytest.raises(ValueError) as info:
        parse_host_port(text)
    assert fragment in str(info.value)
    assert repr(text) in str(info.value)


def with_flags(
    frame: bytes, flags: int, msg_class=M.MAVLink_command_long_message, signature: bytes = b""
) -> bytes:
    """``frame`` with other incompat flags and a CRC that is valid for them."""
    from pymavlink.generator.mavcrc import x25crc

    b = bytearray(frame)
    b[2] = flags
    crc = x25crc(bytes(b[1:-2]) + bytes((msg_class.crc_extra,))).crc
    return bytes(b[:-2]) + crc.to_bytes(2, "little") + signature


@pytest.mark.parametrize("flags", [0x02, 0x30, 0x80, 0xFE, 0x31])
def test_unknown_incompat_flags_are_malformed(link, flags):
    """MAVLink 2: a frame with an incompat flag the receiver does not know is dropped."""
    a, s = link
    s.sendto(with_flags(command(4), flags, signature=bytes(13) if flags & 1 else b""), a.address)
    s.sendto(command(5), a.address)
    got = drain(a, 2)
    assert [m.param1 for m, _, _ in got] == [5.0]
    assert a.counters.malformed == 1 and a.counters.bad_signature == 0


def test_signed_frames_are_dropped_without_a_verifier_and_kept_with_one(link):
    a, s = link
    signed = with_flags(command(6), 0x01, signature=bytes(13))  # all-zero signature block
    s.sendto(signed, a.address)
    assert drain(a, 1) == [] and a.counters.bad_signature == 1
    seen = []
    a.verify_signature = lambda frame: seen.append(frame) or frame[-1] == 0
    s.sendto(signed, a.address)
    s.sendto(with_flags(command(7), 0x01, signature=bytes(12) + b"\x01"), a.address)
    got = drain(a, 2)
    assert [m.param1 for m, _, _ in got] == [6.0]  # the verifier's verdict decides
    assert seen[0] == signed and a.counters.bad_signature == 2 and a.counters.malformed == 0


def test_mavlink1_refused_on_a_mavlink2_only_link():
    a = UdpMavlink(("127.0.0.1", 0), 1, 1, mavlink1=False)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        v1 = M.MAVLink(None, srcSystem=255, srcComponent=190)
        v1.WIRE_PROTOCOL_VERSION = "1.0"
        s.sendto(
            M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(v1, force_mavlink1=True),
            a.address,
        )
        s.sendto(heartbeat(), a.address)
        got = drain(a, 2)
        assert [m.get_type() for m, _, _ in got] == ["HEARTBEAT"] and got[0][2][0] == 0xFD
        assert a.counters.refused_mavlink1 == 1 and a.counters.malformed == 0
    finally:
        a.close()
        s.close()
