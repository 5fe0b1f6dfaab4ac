"""Ground-station peers of the FC (issue 7), real sim and FC processes on loopback: a peer gets
telemetry while it talks and for 5 s of wall time after, the peer table is bounded, the
configured outputs always get it; SYS_STATUS drop_rate_comm counts real sequence gaps."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as M

from fofro.stack import Stack, free_udp_port
from fofro_fc.gcs_output import GCS_PEER_SILENCE_S, MAX_GCS_PEERS
from ground.client import GroundClient

pytestmark = pytest.mark.timeout(120)
FLOOD_PORTS = 500
TELEMETRY = {"ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HEARTBEAT"}


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(socks: list[socket.socket]) -> set[int]:
    """Indices of the sockets that had telemetry waiting; empties them all."""
    got = set()
    parser = M.MAVLink(None)
    for i, s in enumerate(socks):
        while True:
            try:
                data, _ = s.recvfrom(65535)
            except BlockingIOError:
                break
            if any(m.get_type() in TELEMETRY for m in parser.parse_buffer(data) or []):
                got.add(i)
    return got


def _gcs_heartbeat(mav: M.MAVLink) -> bytes:
    frame = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 4).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return frame


def test_peers_expire_the_table_is_bounded_and_configured_outputs_stay() -> None:
    """Issue 7: one heartbeat from each of 500 ports got full telemetry forever (lockstep 5.3× →
    1.7×, the FC at 100 % CPU)."""
    gcs_port = free_udp_port()
    silent_output = _socket()  # configured, never says a word
    stack = Stack(
        speed="max",
        gcs_outputs=(f"127.0.0.1:{gcs_port}", f"127.0.0.1:{silent_output.getsockname()[1]}"),
    )
    flood: list[socket.socket] = []
    opened = [silent_output]
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        with stack, GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as gcs:
            gcs.wait_until(lambda t: t.position_ned_m is not None, 10.0, wall_timeout_s=20.0)
            # Bound only now that the FC holds its ports: 500 ephemeral ports taken before the
            # FC started could include the free port picked for it (seen: "Address already in use").
            flood.extend(_socket() for _ in range(FLOOD_PORTS))
            talker = _socket()  # keeps talking, once a second
            opened.append(talker)
            fc = ("127.0.0.1", stack.gcs_bind_port)
            talker.sendto(_gcs_heartbeat(mav), fc)
            for s in flood:
                s.sendto(_gcs_heartbeat(mav), fc)
            flood_end = time.monotonic()
            served: set[int] = set()
            # For a second, and until one is served (well inside GCS_PEER_SILENCE_S).
            while time.monotonic() - flood_end < 1.0 or (not served and time.monotonic() - flood_end < 3.0):
                time.sleep(0.1)
                served |= _drain(flood)
            assert 1 <= len(served) <= MAX_GCS_PEERS - 1  # the talker holds one place
            # Silent for longer than GCS_PEER_SILENCE_S of wall time: no more telemetry.
            last_talk = time.monotonic()
            while time.monotonic() - flood_end < GCS_PEER_SILENCE_S + 0.5:
                if time.monotonic() - last_talk >= 1.0:
                    talker.sendto(_gcs_heartbeat(mav), fc)
                    last_talk = time.monotonic()
                time.sleep(0.05)
            _drain(flood)
            _drain([silent_output, talker])
            time.sleep(1.0)
            assert _drain(flood) == set()
            assert _drain([silent_output, talker]) == {0, 1}
            assert not stack.failed()
    finally:
        for s in (*flood, *opened):
            s.close()


def test_drop_rate_comm_counts_sequence_gaps() -> None:
    """SYS_STATUS drop_rate_comm (c%) from the gaps in each sender's sequence numbers."""
    gcs_port = free_udp_port()
    stack = Stack(speed="1", gcs_outputs=(f"127.0.0.1:{gcs_port}",))
    sender = _socket()
    with stack, sender, GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as gcs:
        gcs.wait_until(lambda t: t.position_ned_m is not None, 10.0, wall_timeout_s=20.0)
        assert gcs.request_message(M.MAVLINK_MSG_ID_SYS_STATUS).drop_rate_comm == 0
        mav = M.MAVLink(None, srcSystem=250, srcComponent=1)
        fc = ("127.0.0.1", stack.gcs_bind_port)
        frames = []
        for _ in range(50):  # every other sequence number never arrives: 49 lost of 99
            frames.append(_gcs_heartbeat(mav))
            mav.seq = (mav.seq + 1) % 256
        # One datagram, handled at once: a drop-rate window cannot end in the middle of the
        # pattern (one that did would report part of it, below the bound, on a busy machine).
        sender.sendto(b"".join(frames), fc)
        status = gcs.wait_until(
            lambda t: t.get("SYS_STATUS") is not None and t.get("SYS_STATUS").drop_rate_comm > 0,
            5.0,
            what="a drop rate",
        ).get("SYS_STATUS")
        # The window also holds the ground client's own frames (no gaps): a few per second.
        assert 10000 * 49 / (99 + 20) <= status.drop_rate_comm <= 10000 * 49 / 99 + 1
