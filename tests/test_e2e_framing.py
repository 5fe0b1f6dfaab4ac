"""MAVLink 2 framing on the FC's GCS link, with the real sim and FC processes in lockstep
(issue 7): a frame with an unknown incompat flag or an unverifiable signature has no effect,
whatever it says, and is counted as malformed; the same message framed correctly works."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as M
from pymavlink.generator.mavcrc import x25crc

from fofro_core.modes import FlightMode

pytestmark = pytest.mark.timeout(60)

# The issue's frame: COMMAND_LONG DO_SET_MODE (AUTO, LAND) from 255/190, incompat flags 0x30,
# valid CRC.
ISSUE_FRAME = bytes.fromhex(
    "fd20300000ffbe4c00000000803f000080400000c04000000000000000000000000000000000b00001010ac0"
)


def reframed(msg: M.MAVLink_message, mav: M.MAVLink, flags: int, signature: bytes = b"") -> bytes:
    """``msg`` packed by ``mav`` with ``flags`` as its incompat flags and a valid CRC (and the
    13-byte signature block appended when the signed flag is set)."""
    frame = bytearray(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    frame[2] = flags
    body = frame[1:-2]
    crc = x25crc(bytes(body) + bytes((msg.crc_extra,))).crc
    return bytes(frame[:-2]) + crc.to_bytes(2, "little") + signature


def test_the_issue_frame_is_valid_mavlink_apart_from_its_flags() -> None:
    """The reproduction holds: without the flags check pymavlink decodes a LAND command."""
    msg = M.MAVLink(None).decode(bytearray(ISSUE_FRAME))
    assert msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_DO_SET_MODE
    assert (msg.param2, msg.param3) == FlightMode.LAND.value and ISSUE_FRAME[2] == 0x30
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    assert reframed(msg, mav, 0x30) == ISSUE_FRAME


class RawGcs:
    """A ground station that sends hand-made frames and reads what comes back."""

    def __init__(self, fc_port: int) -> None:
        self.fc = ("127.0.0.1", fc_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.fc)

    def replies(self, msg_type: str, wait_s: float) -> list[M.MAVLink_message]:
        """Messages of ``msg_type`` that reach this socket within ``wait_s`` of wall time."""
        got = []
        parser = M.MAVLink(None)
        deadline = time.monotonic() + wait_s
        while (remaining := deadline - time.monotonic()) > 0:
            self.sock.settimeout(remaining)
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                break
            got += [m for m in parser.parse_buffer(data) or [] if m.get_type() == msg_type]
        return got

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def raw_gcs(sitl_stack):
    stack, _ = sitl_stack
    gcs = RawGcs(stack.gcs_bind_port)
    yield gcs
    gcs.close()


def _errors_comm(vehicle) -> int:
    return vehicle.request_message(M.MAVLINK_MSG_ID_SYS_STATUS).errors_comm


def test_unknown_incompat_flags_are_dropped_and_counted(vehicle, raw_gcs) -> None:
    vehicle.arm()
    assert vehicle.telemetry().mode == FlightMode.HOLD
    errors_before = _errors_comm(vehicle)
    mav = raw_gcs.mav
    land_int = M.MAVLink_command_int_message(
        1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    force_disarm = M.MAVLink_command_int_message(
        1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0.0, 21196.0, 0, 0, 0, 0, 0
    )
    gain = M.MAVLink_param_set_message(1, 1, b"ATT_K1_X", 1.0, M.MAV_PARAM_TYPE_REAL32)
    frames = [ISSUE_FRAME] + [
        reframed(m, mav, f) for m in (land_int, force_disarm, gain) for f in (0x30, 0x02, 0x80)
    ]
    for frame in frames:
        raw_gcs.send(frame)
    assert raw_gcs.replies("COMMAND_ACK", 1.0) == []
    tel = vehicle.telemetry()
    assert tel.armed and tel.mode == FlightMode.HOLD, vehicle.statustexts()
    assert vehicle.param_get("ATT_K1_X") != 1.0
    assert _errors_comm(vehicle) - errors_before == len(frames)
    # The same messages framed as MAVLink 2 says do work: the test can tell the difference.
    raw_gcs.send(reframed(gain, mav, 0))
    assert raw_gcs.replies("PARAM_VALUE", 1.0)[0].param_value == 1.0
    raw_gcs.send(reframed(force_disarm, mav, 0))
    assert [a.result for a in raw_gcs.replies("COMMAND_ACK", 1.0)] == [M.MAV_RESULT_ACCEPTED]
    vehicle.wait_until(lambda t: t.armed is False, 5.0, what="disarmed")


def test_signed_frame_without_a_verifiable_signature_is_dropped(vehicle, raw_gcs) -> None:
    """No signing key is set, so no signature can verify: a frame with the signed flag and an
    all-zero (or any) signature block is dropped."""
    vehicle.arm()
    force_disarm = M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0, 0, 0, 0, 0, 0
    )
    raw_gcs.send(reframed(force_disarm, raw_gcs.mav, 0x01, bytes(13)))
    raw_gcs.send(reframed(force_disarm, raw_gcs.mav, 0x01, bytes(range(13))))
    assert raw_gcs.replies("COMMAND_ACK", 1.0) == []
    assert vehicle.telemetry().armed, vehicle.statustexts()
