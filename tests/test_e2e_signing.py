"""MAVLink 2 signing end to end: ``fofro sim`` + ``fofro fc`` as processes, pymavlink as the
ground station (``mavutil.setup_signing``), forgeries from other sockets, over loopback UDP.

What the vehicle sends is checked by an independent receiver (fofro_core.signing's check on
the raw frames, with the expected key); what it refused shows as a missing COMMAND_ACK and in
SYS_STATUS ``errors_count3`` (frames dropped by signing).
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import stat
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v10 import common as M1
from pymavlink.dialects.v20 import common as M

from fofro.stack import Stack, free_udp_port
from fofro_core.signing import SignatureCheck, Verdict, sign_outgoing, timestamp_now

pytestmark = pytest.mark.timeout(120)

KEY = bytes(range(1, 33))
NEW_KEY = bytes(range(60, 92))
OTHER_KEY = bytes(range(150, 182))
ARM, DISARM = 1.0, 0.0
GCS_LINK_ID = 7


class Gcs:
    """pymavlink's mavutil as a ground station on the vehicle's telemetry port.

    mavutil starts in MAVLink 1 and replaces its MAVLink object when the first MAVLink 2 frame
    arrives, which drops a signing setup made before: so signing is set up after the first
    heartbeat, as a ground station using mavutil must do (or set MAVLINK20=1 beforehand)."""

    def __init__(self, port: int, key: bytes | None) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        assert self.recv("HEARTBEAT", 20.0) is not None, "no heartbeat from the vehicle"
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=GCS_LINK_ID)

    def close(self) -> None:
        self.conn.close()

    def recv(self, types: str | list[str], timeout_s: float, condition=None):
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=types, blocking=True, timeout=min(remaining, 0.2))
            if msg is not None and msg.get_srcSystem() == 1 and (condition is None or condition(msg)):
                return msg
        return None

    def frame(self, msg: M.MAVLink_message) -> bytes:
        """``msg`` packed (and signed, with a key) as this ground station would send it."""
        data = msg.pack(self.conn.mav)
        self.conn.mav.seq = (self.conn.mav.seq + 1) % 256
        return data

    def command(self, command: int, *params: float) -> M.MAVLink_message:
        padded = [*params, *(0.0,) * (7 - len(params))]
        return M.MAVLink_command_long_message(1, 1, command, 0, *padded)

    def ack(self, command: int, timeout_s: float = 3.0):
        return self.recv("COMMAND_ACK", timeout_s, lambda m: m.command == command)

    def send_command(self, command: int, *params: float, timeout_s: float = 3.0):
        self.conn.write(self.frame(self.command(command, *params)))
        return self.ack(command, timeout_s)

    def dropped_by_signing(self) -> int:
        """errors_count3 of a SYS_STATUS sent after everything so far: the ones queued in the
        socket's buffer (up to seconds old in lockstep) are read past first."""
        deadline = time.monotonic() + 2.0
        while self.conn.recv_match(blocking=False) is not None and time.monotonic() < deadline:
            pass
        return self.recv("SYS_STATUS", 5.0).errors_count3


def intruder_send(fc_port: int, frame: bytes, wait_s: float = 1.0) -> list[bytes]:
    """Send ``frame`` from a socket of its own; what the vehicle sent back to it within ``wait_s``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.1)
        s.sendto(frame, ("127.0.0.1", fc_port))
        answers, deadline = [], time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with contextlib.suppress(TimeoutError):
                answers.append(s.recvfrom(65535)[0])
        return [a for a in answers if a[7:10] == bytes((M.MAVLINK_MSG_ID_COMMAND_ACK, 0, 0))]


def signer(key: bytes | None, timestamp: int | None = None, link_id: int = GCS_LINK_ID) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    sign_outgoing(mav, key, link_id, timestamp_now() if timestamp is None else timestamp)
    return mav


def signed_with(key: bytes | None, frame: bytes) -> bool:
    if key is None:
        return frame[2] == 0
    return SignatureCheck(key).verdict(frame) is Verdict.ACCEPTED


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "fofro.key"
    path.write_text(KEY.hex() + "\n")
    return path


@pytest.fixture
def start_stack(tmp_path: Path) -> Iterator:
    stacks: list[Stack] = []

    def start(*fc_args: str, log_dir: Path | None = None) -> tuple[Stack, int]:
        port = free_udp_port()
        stack = Stack(
            speed="max",
            gcs_outputs=(f"127.0.0.1:{port}",),
            extra_fc_args=fc_args,
            log_dir=str(log_dir) if log_dir else None,
        ).start()
        stacks.append(stack)
        return stack, port

    yield start
    for stack in stacks:
        stack.stop()


def connect(port: int, key: bytes | None) -> Gcs:
    gcs = Gcs(port, key)
    assert gcs.recv("LOCAL_POSITION_NED", 10.0) is not None, "no state from the vehicle"
    return gcs


def test_signed_commands_work_and_unsigned_badly_signed_replayed_mavlink1_do_not(start_stack, key_file):
    stack, port = start_stack("--signing-key", str(key_file))
    gcs = connect(port, KEY)
    try:
        hb = gcs.recv("HEARTBEAT", 5.0)
        assert signed_with(KEY, bytes(hb.get_msgbuf())), "the vehicle does not sign its heartbeat"
        assert gcs.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, ARM).result == M.MAV_RESULT_ACCEPTED
        before = gcs.dropped_by_signing()

        force_disarm = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, DISARM, 21196)
        assert intruder_send(stack.gcs_bind_port, force_disarm.pack(signer(None))) == []
        assert intruder_send(stack.gcs_bind_port, force_disarm.pack(signer(OTHER_KEY))) == []
        v1 = M1.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
        assert intruder_send(stack.gcs_bind_port, v1.pack(M1.MAVLink(None, 255, 190))) == []
        # A genuine signed frame, captured and sent again, is a replay.
        request = gcs.frame(gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        gcs.conn.write(request)
        assert gcs.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
        assert intruder_send(stack.gcs_bind_port, request) == []

        assert gcs.recv("HEARTBEAT", 5.0).base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, "a forgery disarmed it"
        assert gcs.dropped_by_signing() - before == 4
        assert gcs.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, DISARM).result == M.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()


def test_forged_future_timestamp_does_not_lock_out_the_ground_station(start_stack, key_file):
    """pymavlink's own check would record the forged frame's timestamp (a day ahead) for the
    stream (link 7, system 255, component 190) before refusing it, and then refuse the real
    ground station's frames on that stream as replays for a day."""
    stack, port = start_stack("--signing-key", str(key_file))
    gcs = connect(port, KEY)
    try:
        forger = signer(OTHER_KEY, timestamp_now() + 86_400 * 100_000)
        forged = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, ARM).pack(forger)
        assert intruder_send(stack.gcs_bind_port, forged) == []
        ack = gcs.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, ARM)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()


def setup_signing(gcs: Gcs, key: bytes) -> None:
    gcs.conn.write(gcs.frame(M.MAVLink_setup_signing_message(1, 1, list(key), timestamp_now())))


def statustext(gcs: Gcs, start: str, timeout_s: float = 5.0) -> str | None:
    """The next STATUSTEXT beginning with ``start``, its chunks joined (MAVLink 2 chunking: an
    id, and a chunk shorter than 50 bytes ends the text)."""
    msg = gcs.recv("STATUSTEXT", timeout_s, lambda m: m.text.startswith(start))
    if msg is None:
        return None
    text = msg.text
    while msg is not None and msg.id != 0 and len(msg.text) == 50:
        msg = gcs.recv("STATUSTEXT", 2.0, lambda m, ident=msg.id: m.id == ident)
        text += msg.text if msg is not None else ""
    return text


def vehicle_signs_with(gcs: Gcs, key: bytes | None) -> bool:
    """Whether the vehicle's next ATTITUDE_QUATERNION is signed with ``key`` (unsigned: None)."""
    msg = gcs.recv("ATTITUDE_QUATERNION", 5.0)
    return msg is not None and signed_with(key, bytes(msg.get_msgbuf()))


def test_first_key_may_come_unsigned_a_change_needs_the_current_key(start_stack, tmp_path):
    from logs.mcap_log import read_log
    from logs.replay import replay

    state = tmp_path / "fc.signing"
    stack, port = start_stack("--signing-state", str(state), log_dir=tmp_path / "logs")
    plain = connect(port, None)  # without a key it reads everything, checks nothing
    try:
        assert vehicle_signs_with(plain, None)
        setup_signing(plain, KEY)
        assert statustext(plain, "signing on") == "signing on: key set by SETUP_SIGNING"
        assert vehicle_signs_with(plain, KEY)
        assert stat.S_IMODE(os.stat(state).st_mode) == 0o600

        before = time.monotonic()
        change = M.MAVLink_setup_signing_message(1, 1, list(OTHER_KEY), timestamp_now())
        intruder_send(stack.gcs_bind_port, change.pack(signer(None)))
        intruder_send(stack.gcs_bind_port, change.pack(signer(OTHER_KEY)))
        assert statustext(plain, "signing on", timeout_s=1.0) is None and time.monotonic() - before >= 2.0
        assert vehicle_signs_with(plain, KEY)

        holder = Gcs(port, KEY)
        try:
            setup_signing(holder, NEW_KEY)  # signed with the current key
        finally:
            holder.close()
        assert statustext(plain, "signing on") is not None
        assert vehicle_signs_with(plain, NEW_KEY)
    finally:
        plain.close()
    assert stack.stop()["fc"] == 0
    # The log keeps the three SETUP_SIGNING frames, and none of the keys they carried.
    (path,) = (tmp_path / "logs").glob("fofro-*.mcap")
    log = read_log(path)
    assert not any(key in r.payload for r in log.records for key in (KEY, NEW_KEY, OTHER_KEY))
    result = replay(log)
    assert result.identical, result.divergence


def test_signing_changes_refused_while_armed_and_cleared_with_the_key(start_stack, key_file):
    _, port = start_stack("--signing-key", str(key_file))
    gcs = connect(port, KEY)
    try:
        assert gcs.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, ARM).result == M.MAV_RESULT_ACCEPTED
        setup_signing(gcs, NEW_KEY)
        assert statustext(gcs, "SETUP_SIGNING") == "SETUP_SIGNING refused: armed; disarm to change signing"
        assert gcs.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, DISARM).result == M.MAV_RESULT_ACCEPTED
        setup_signing(gcs, bytes(32))
        gcs.conn.disable_signing()  # the answer comes unsigned: signing is off from then on
        assert statustext(gcs, "signing off") is not None
    finally:
        gcs.close()
    plain = connect(port, None)
    try:
        assert vehicle_signs_with(plain, None)
        assert plain.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, ARM).result == M.MAV_RESULT_ACCEPTED
    finally:
        plain.close()


def test_key_and_stream_clocks_survive_an_fc_restart(start_stack, tmp_path):
    state = tmp_path / "fc.signing"
    stack, port = start_stack("--signing-state", str(state))
    plain = connect(port, None)
    try:
        setup_signing(plain, KEY)
        assert statustext(plain, "signing on") is not None
    finally:
        plain.close()
    gcs = connect(port, KEY)
    try:
        captured = gcs.frame(gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        gcs.conn.write(captured)
        assert gcs.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()
    assert stack.stop()["fc"] == 0

    stack, port = start_stack("--signing-state", str(state))  # no key given: the stored one
    gcs = connect(port, KEY)
    try:
        assert vehicle_signs_with(gcs, KEY)
        unsigned = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, ARM).pack(signer(None))
        assert intruder_send(stack.gcs_bind_port, unsigned) == []
        assert intruder_send(stack.gcs_bind_port, captured) == []  # replayed across the restart
        assert gcs.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, ARM).result == M.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()


@pytest.mark.parametrize(
    ("content", "problem"),
    [(b"12ab\n", "holds 4 characters; a key is 64 hexadecimal characters"), (b"\x89PNG", "is not ASCII")],
)
@pytest.mark.parametrize("command", ["fc", "sitl"])
def test_bad_key_file_is_one_line_and_exit_2(tmp_path, command, content, problem, fofro):
    path = tmp_path / "bad.key"
    path.write_bytes(content)
    sim = (
        ("--sim-port", str(free_udp_port()))
        if command == "sitl"
        else ("--sim", f"127.0.0.1:{free_udp_port()}")
    )
    done = fofro(command, "--signing-key", str(path), *sim)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"fofro {command}: error: signing key file {path}: ")
    assert problem in lines[0]


def test_signed_mission_log_replays_exactly_and_holds_no_key(tmp_path, key_file, fofro):
    """The ground library signs (fofro sitl --signing-key gives the mission's client the key);
    the log keeps the verdicts, not the key, and replays bit for bit."""
    from logs.info import format_info, signing_counters
    from logs.mcap_log import read_log
    from logs.replay import replay

    log_dir = tmp_path / "logs"
    done = fofro(
        "sitl", "--mission", "paper", "--speed", "max", "--duration", "3",
        "--signing-key", str(key_file), "--log-dir", str(log_dir), "--sim-port", str(free_udp_port()),
        "--gcs-bind-port", str(free_udp_port()), "--gcs-out", f"127.0.0.1:{free_udp_port()}",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    (path,) = log_dir.glob("fofro-*.mcap")
    log = read_log(path)
    assert not any(KEY in r.payload for r in log.records)
    assert log.metadata["config"]["signing"] is True
    counters = signing_counters(log)
    assert counters is not None and counters.accepted > 10 and counters.dropped == 0
    assert "MAVLink signing (GCS frames received):" in format_info(log)
    result = replay(log)
    assert result.identical, result.divergence
    # The closed-loop what-if flies the logged commands again through an FC that signs
    # nothing: it gets the frames the signed FC acted on, signatures off, and flies the same.
    out = tmp_path / "closed"
    what_if = fofro("log", "replay", str(path), "--closed-loop", "--out", str(out))
    assert what_if.returncode == 0, what_if.stdout + what_if.stderr
    pos = re.search(r"position difference: RMS ([\d.e+-]+) m, max ([\d.e+-]+) m", what_if.stdout)
    assert pos and float(pos.group(2)) < 1e-3, what_if.stdout


@pytest.mark.parametrize(
    ("content", "problem"),
    [("{not json", "not JSON"), (None, "cannot write it: No such file or directory")],
)
def test_bad_signing_state_file_is_one_line_and_exit_2(tmp_path, content, problem, fofro):
    path = tmp_path / "fc.signing" if content is not None else tmp_path / "missing-dir" / "fc.signing"
    if content is not None:
        path.write_text(content)
    done = fofro(
        "fc", "--signing-state", str(path),
        "--sim", f"127.0.0.1:{free_udp_port()}", "--gcs-bind", f"127.0.0.1:{free_udp_port()}",
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"fofro fc: error: signing state file {path}: "), lines
    assert problem in lines[0]
