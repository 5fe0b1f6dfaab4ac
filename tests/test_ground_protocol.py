"""The ground client and ``fofro gcs`` against a scripted MAVLink peer over real loopback UDP.

:class:`ScriptedVehicle` is a test peer, not a model of the vehicle: it runs its own clock
(10× real time by default), sends time-stamped telemetry, and answers commands and the
parameter protocol as each test scripts it, recording what it received.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fofro.cli import main
from fofro_core.modes import FlightMode
from fofro_core.quaternion import angle_between
from ground import (
    AttitudeTarget,
    CommandRefused,
    GroundClient,
    GroundError,
    LinkLost,
    ParamError,
    PositionTarget,
    VehicleTimeout,
)
from ground.client import RECEIVE_BUFFER_BYTES
from ground.mission import fly_paper_mission

pytestmark = pytest.mark.timeout(60)

M = mavlink
ACCEPT = (M.MAV_RESULT_ACCEPTED, None)
CommandScript = Callable[["ScriptedVehicle", object, int], "tuple[int, str | None] | None"]


@dataclass
class Param:
    value: float
    param_type: int = M.MAV_PARAM_TYPE_REAL32


@dataclass
class ScriptedVehicle:
    """A vehicle-side MAVLink peer (system 1, component 1) on a loopback socket.

    ``on_command(peer, msg, attempt)`` returns ``(result, statustext)`` or None to drop the
    command; ``attempt`` counts the deliveries of that command id. ``refuse_params`` are
    answered with their unchanged value; ``drop_list_indices`` are left out of the first
    PARAM_REQUEST_LIST answer. ``echo_targets`` makes the telemetry report the last accepted
    target as both state and target, which is enough to check the mission's plumbing.
    ``leave_offboard_after_s`` drops to HOLD that long (vehicle time) after entering OFFBOARD,
    on the peer's own clock, so no other thread's timing can move it.
    """

    gcs_port: int | None = None  # where to send; None: answer whoever sends (udpout clients)
    speed: float = 10.0
    on_command: CommandScript = lambda peer, msg, attempt: ACCEPT
    params: dict[str, Param] = field(
        default_factory=lambda: {
            "ATT_K1": Param(2.0),
            "POS_K1": Param(1.5),
            "COM_MODE": Param(3.0, M.MAV_PARAM_TYPE_INT32),
        }
    )
    refuse_params: set[str] = field(default_factory=set)
    drop_list_indices: set[int] = field(default_factory=set)
    echo_targets: bool = False
    telemetry: bool = True
    leave_offboard_after_s: float | None = None

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.001)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(self, 1, 1)
        self.parser = M.MAVLink(None)
        self.peer = None if self.gcs_port is None else ("127.0.0.1", self.gcs_port)
        self.time_us = 1_000_000
        self.armed = False
        self.mode = FlightMode.HOLD
        self._offboard_since_us: int | None = None
        self.received: list[tuple[int, object]] = []
        self.attempts: dict[int, int] = {}
        self.position_ned = (0.0, 0.0, 0.0)
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.last_target_us: int | None = None
        self.list_requests = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # pymavlink's packer writes here
    def write(self, data: bytes) -> None:
        if self.peer is not None:
            self.sock.sendto(data, self.peer)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def of_type(self, msg_type: str) -> list[object]:
        return [m for _, m in list(self.received) if m.get_type() == msg_type]

    def statustext(self, text: str) -> None:
        self.mav.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_WARNING, text.encode()))

    def _run(self) -> None:
        step_us, next_hb_us, last_tick = 20_000, 0, time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
                for msg in self.parser.parse_buffer(data) or ():
                    if self.gcs_port is None:
                        self.peer = addr  # answer the latest client, as the FC does
                    self.received.append((self.time_us, msg))
                    self._handle(msg)
            except TimeoutError:
                pass
            if time.monotonic() - last_tick >= step_us / 1e6 / self.speed:
                last_tick = time.monotonic()
                self.time_us += step_us
                self._scripted_mode_change()
                if self.telemetry:
                    self._telemetry()
                if self.time_us >= next_hb_us:
                    next_hb_us = self.time_us + 1_000_000
                    self._heartbeat()

    def _heartbeat(self) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.mav.send(
            M.MAVLink_heartbeat_message(
                M.MAV_TYPE_DODECAROTOR,
                M.MAV_AUTOPILOT_GENERIC,
                base,
                self.mode.custom_mode,
                M.MAV_STATE_ACTIVE,
                3,
            )
        )

    def _scripted_mode_change(self) -> None:
        if self.leave_offboard_after_s is None or self.mode is not FlightMode.OFFBOARD:
            self._offboard_since_us = None
            return
        if self._offboard_since_us is None:
            self._offboard_since_us = self.time_us
        elif self.time_us - self._offboard_since_us >= self.leave_offboard_after_s * 1e6:
            self.mode = FlightMode.HOLD

    def _telemetry(self) -> None:
        ms = self.time_us // 1000
        if self.mode is FlightMode.OFFBOARD and self.time_us - (self.last_target_us or 0) > 500_000:
            self.mode = FlightMode.HOLD
            self.statustext("offboard stream lost: HOLD")
        self.mav.send(M.MAVLink_local_position_ned_message(ms, *self.position_ned, 0.0, 0.0, 0.0))
        self.mav.send(
            M.MAVLink_position_target_local_ned_message(
                ms, M.MAV_FRAME_LOCAL_NED, 3576, *self.position_ned, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )
        self.mav.send(M.MAVLink_attitude_quaternion_message(ms, *self.q, 0.0, 0.0, 0.0))
        self.mav.send(M.MAVLink_attitude_target_message(ms, 71, list(self.q), 0.0, 0.0, 0.0, 0.0))

    def _handle(self, msg: object) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            self.attempts[msg.command] = self.attempts.get(msg.command, 0) + 1
            answer = self._command(msg)
            if answer is not None:
                result, text = answer
                if text:
                    self.statustext(text)
                self.mav.send(
                    M.MAVLink_command_ack_message(
                        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.last_target_us = self.time_us
            if self.echo_targets:
                self.position_ned = (msg.x, msg.y, msg.z)
        elif kind == "SET_ATTITUDE_TARGET":
            self.last_target_us = self.time_us
            if self.echo_targets:
                self.q = tuple(msg.q)
        elif kind == "PARAM_REQUEST_READ":
            names = list(self.params)
            name = names[msg.param_index] if msg.param_index >= 0 else msg.param_id
            if name in self.params:
                self._param_value(name)
        elif kind == "PARAM_SET":
            if msg.param_id in self.params and msg.param_id not in self.refuse_params:
                self.params[msg.param_id].value = msg.param_value
            elif msg.param_id in self.refuse_params:
                self.statustext(f"param {msg.param_id} refused: out of range")
            self._param_value(msg.param_id)
        elif kind == "PARAM_REQUEST_LIST":
            self.list_requests += 1
            for index, name in enumerate(self.params):
                if not (self.list_requests == 1 and index in self.drop_list_indices):
                    self._param_value(name)

    def _command(self, msg: object) -> tuple[int, str | None] | None:
        answer = self.on_command(self, msg, self.attempts[msg.command])
        if answer is None or answer[0] != M.MAV_RESULT_ACCEPTED:
            return answer
        if msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
        elif msg.command == M.MAV_CMD_DO_SET_MODE:
            mode = FlightMode.from_main_sub(int(msg.param2), int(msg.param3))
            recent = self.last_target_us is not None and self.time_us - self.last_target_us <= 500_000
            if mode is FlightMode.OFFBOARD and not recent:
                return M.MAV_RESULT_DENIED, "offboard refused: no target stream"
            self.mode = mode
        return answer

    def _param_value(self, name: str) -> None:
        names = list(self.params)
        p = self.params[name]
        self.mav.send(
            M.MAVLink_param_value_message(name.encode(), p.value, p.param_type, len(names), names.index(name))
        )


@pytest.fixture
def link() -> Iterator[Callable[..., tuple[ScriptedVehicle, GroundClient]]]:
    """``link(**peer_options)`` → (peer, connected client on a free port); all closed after.

    The client resends a request after 0.3 s (``request_timeout_s``, so that the retry tests
    are quick) and declares the link lost after 5 s of silence (``link_timeout_s``: longer than
    a busy machine holds off the peer's thread). Either can be set with the same keywords."""
    opened: list[object] = []

    def make(
        request_timeout_s: float = 0.3, link_timeout_s: float = 5.0, **options: object
    ) -> tuple[ScriptedVehicle, GroundClient]:
        client = GroundClient(
            "udpin:127.0.0.1:0", request_timeout_s=request_timeout_s, link_timeout_s=link_timeout_s
        )
        opened.append(client)
        peer = ScriptedVehicle(gcs_port=client.local_port, **options)
        opened.append(peer)
        client.wait_heartbeat(30.0)
        return peer, client

    yield make
    for thing in reversed(opened):
        thing.close()


def wait_for(condition: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.01)


# --------------------------------------------------------------------------- link, heartbeat, time


def test_heartbeat_identity_and_vehicle_time(link) -> None:
    peer, client = link()
    wait_for(lambda: peer.of_type("HEARTBEAT"))
    hb = peer.of_type("HEARTBEAT")[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (255, 190, M.MAV_TYPE_GCS)
    t0 = client.wait_until(lambda tel: tel.vehicle_time_s is not None, 1.0).vehicle_time_s
    tel = client.wait_vehicle_time(0.5)
    assert tel.vehicle_time_s >= t0 + 0.5
    assert tel.position_ned_m == (0.0, 0.0, 0.0) and tel.mode is FlightMode.HOLD and tel.armed is False


def test_gcs_heartbeat_is_paced_in_wall_time(link) -> None:
    """1 Hz of wall time, never of vehicle time: while the peer's clock (10× real time) runs
    10 s, the client sends no more than one heartbeat per wall second. A busy machine can only
    stretch the wall time of those 10 s, never squeeze more heartbeats into it."""
    peer, _client = link(speed=10.0)
    wait_for(lambda: peer.of_type("HEARTBEAT"))  # the first, at connect
    start_wall, start_us, first = time.monotonic(), peer.time_us, len(peer.of_type("HEARTBEAT"))
    wait_for(lambda: peer.time_us - start_us >= 10_000_000, timeout_s=120.0)
    wall_s = time.monotonic() - start_wall
    assert len(peer.of_type("HEARTBEAT")) - first <= wall_s + 1.0


def test_udpout_client_is_answered_where_it_sends_from() -> None:
    peer = ScriptedVehicle(gcs_port=None)
    try:
        with GroundClient.connect(f"udpout:127.0.0.1:{peer.port}", heartbeat_timeout_s=30.0) as client:
            client.arm()
            assert peer.armed
    finally:
        peer.close()


def test_no_heartbeat_times_out_quickly() -> None:
    with pytest.raises(VehicleTimeout, match="no heartbeat"):
        GroundClient.connect("udpin:127.0.0.1:0", heartbeat_timeout_s=0.3)


def test_wrong_vehicle_type_is_refused(link) -> None:
    client = GroundClient("udpin:127.0.0.1:0")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = M.MAVLink(None, 1, 1)
        px4 = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
        sock.sendto(px4.pack(mav), ("127.0.0.1", client.local_port))
        with pytest.raises(GroundError, match="not the FOFRO vehicle"):
            client.wait_heartbeat(2.0)
    finally:
        sock.close()
        client.close()


def test_garbage_and_other_systems_are_ignored(link) -> None:
    _peer, client = link()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        other = M.MAVLink(None, 7, 1)
        for data in (
            b"\xfd\x09garbage",
            bytes(range(256)),
            M.MAVLink_local_position_ned_message(5, 9.0, 9.0, 9.0, 0, 0, 0).pack(other),
        ):
            sock.sendto(data, ("127.0.0.1", client.local_port))
        client.wait_vehicle_time(0.2)
        assert client.telemetry().position_ned_m == (0.0, 0.0, 0.0)
        client.arm()  # the receiver survived
    finally:
        sock.close()


def _rmem_max() -> int:
    try:
        return int(Path("/proc/sys/net/core/rmem_max").read_text())
    except OSError:
        return 0


@pytest.mark.skipif(_rmem_max() < RECEIVE_BUFFER_BYTES, reason="the kernel caps socket buffers lower")
def test_a_burst_waits_in_the_socket_while_the_receiver_is_held_off() -> None:
    """Before: the socket had the kernel's default buffer, 256 datagrams; under load a vehicle's
    MISSION_ITEM_REACHED was lost with the others past it, and a mission's reached list had
    gaps. Holding the client's lock stands for a receive thread that a busy machine does not
    run: 3000 messages sent meanwhile must all arrive once it runs again."""
    client = GroundClient("udpin:127.0.0.1:0")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = M.MAVLink(None, 1, 1)
        with client.subscribe("MISSION_ITEM_REACHED") as inbox:
            with client._cond:  # the receive thread stops at its first message
                for seq in range(3000):
                    sock.sendto(
                        M.MAVLink_mission_item_reached_message(seq).pack(mav),
                        ("127.0.0.1", client.local_port),
                    )
            got = [inbox.get(timeout=10.0).seq for _ in range(3000)]
        assert got == list(range(3000))
    finally:
        sock.close()
        client.close()


# --------------------------------------------------------------------------- commands


def test_arm_disarm_and_force_magic(link) -> None:
    peer, client = link()
    client.arm()
    assert peer.armed
    client.disarm(force=True)
    cmd = peer.of_type("COMMAND_LONG")[-1]
    assert (cmd.param1, cmd.param2, cmd.target_system, cmd.target_component) == (0.0, 21196.0, 1, 1)
    assert not peer.armed


def test_refusal_names_result_and_reason(link) -> None:
    reason = "pre-arm check failed: state not fresh"
    _peer, client = link(on_command=lambda p, m, n: (M.MAV_RESULT_DENIED, reason))
    with pytest.raises(CommandRefused) as info:
        client.arm()
    assert str(info.value) == "arm refused: MAV_RESULT_DENIED: pre-arm check failed: state not fresh"
    assert info.value.result == M.MAV_RESULT_DENIED


def test_lost_commands_are_resent_with_confirmation(link) -> None:
    # 1 s per attempt: an answer slower than the 0.3 s default on a loaded machine would be
    # one more resend, and the list one longer.
    peer, client = link(on_command=lambda p, m, n: None if n < 3 else ACCEPT, request_timeout_s=1.0)
    client.arm()
    assert [c.confirmation for c in peer.of_type("COMMAND_LONG")] == [0, 1, 2]


def test_no_ack_is_a_timeout_after_the_retries(link) -> None:
    """Three attempts, each given its full 0.3 s: it never gives up early (a busy machine can
    only make it later)."""
    peer, client = link(on_command=lambda p, m, n: None)
    start = time.monotonic()
    with pytest.raises(VehicleTimeout, match="arm: no COMMAND_ACK after 3 attempts"):
        client.arm()
    assert time.monotonic() - start >= 3 * 0.3
    wait_for(lambda: peer.attempts.get(M.MAV_CMD_COMPONENT_ARM_DISARM) == 3)


def test_in_progress_waits_without_resending(link) -> None:
    def script(peer: ScriptedVehicle, msg: object, attempt: int) -> tuple[int, str | None]:
        def later() -> None:
            # Progress every 0.25 s, done after 2.5 s: 2.5 request timeouts in all, but never
            # one without news (0.75 s to spare in each gap, for a busy machine).
            for result in [M.MAV_RESULT_IN_PROGRESS] * 9 + [M.MAV_RESULT_ACCEPTED]:
                time.sleep(0.25)
                peer.mav.send(M.MAVLink_command_ack_message(msg.command, result, 0, 0, 255, 190))

        threading.Thread(target=later, daemon=True).start()
        return M.MAV_RESULT_IN_PROGRESS, None

    peer, client = link(on_command=script, request_timeout_s=1.0)
    client.arm()
    assert peer.attempts[M.MAV_CMD_COMPONENT_ARM_DISARM] == 1


def test_acks_for_other_commands_or_other_gcs_are_not_ours(link) -> None:
    def script(peer: ScriptedVehicle, msg: object, attempt: int) -> tuple[int, str | None] | None:
        peer.mav.send(M.MAVLink_command_ack_message(msg.command + 1, M.MAV_RESULT_DENIED, 0, 0, 255, 190))
        peer.mav.send(M.MAVLink_command_ack_message(msg.command, M.MAV_RESULT_DENIED, 0, 0, 254, 190))
        return ACCEPT

    _peer, client = link(on_command=script)
    client.arm()


def test_set_mode_sends_px4_numbers(link) -> None:
    peer, client = link()
    client.set_mode(FlightMode.LAND)
    cmd = peer.of_type("COMMAND_LONG")[-1]
    assert (cmd.command, cmd.param1, cmd.param2, cmd.param3) == (
        M.MAV_CMD_DO_SET_MODE,
        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        4.0,
        6.0,
    )
    tel = client.wait_until(lambda t: t.mode is FlightMode.LAND, 3.0)
    assert tel.mode is FlightMode.LAND


# --------------------------------------------------------------------------- streaming and offboard


def test_stream_rate_is_in_vehicle_time(link) -> None:
    """At 2× real time: at 10× one period was 4 ms of wall time, and a loaded machine could
    hold the streaming thread off for more than the few periods the bound allows."""
    peer, client = link(speed=2.0)
    client.set_position_target(PositionTarget(position_m=(1.0, 2.0, -3.0)))
    client.start_stream(rate_hz=25.0)
    start = client.vehicle_time_s
    client.wait_vehicle_time(2.0)
    client.stop_stream()
    end = client.vehicle_time_s
    stamps = [
        m.time_boot_ms / 1000
        for m in peer.of_type("SET_POSITION_TARGET_LOCAL_NED")
        if start <= m.time_boot_ms / 1000 <= end
    ]
    # 25 Hz of vehicle time over ~2 s: about 50, where 25 Hz of wall time would give about 25.
    assert 40 <= len(stamps) <= 53
    msg = peer.of_type("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert (msg.x, msg.y, msg.z, msg.type_mask) == (1.0, 2.0, -3.0, 3576)
    assert msg.coordinate_frame == M.MAV_FRAME_LOCAL_NED


def test_stream_at_real_time(link) -> None:
    peer, client = link(speed=1.0)
    client.set_position_target(PositionTarget(position_m=(0.0, 0.0, -1.0)))
    client.start_stream(rate_hz=50.0)
    client.wait_vehicle_time(0.5)
    client.stop_stream()
    assert 22 <= len(peer.of_type("SET_POSITION_TARGET_LOCAL_NED")) <= 28


def test_offboard_goto_and_fallback(link) -> None:
    peer, client = link(echo_targets=True)
    client.arm()
    with pytest.raises(CommandRefused, match="no target stream"):
        client.set_mode(FlightMode.OFFBOARD)
    tel = client.goto_ned(3.0, 4.0, -5.0, tolerance_m=0.01, timeout_s=5.0)
    assert tel.position_ned_m == pytest.approx((3.0, 4.0, -5.0))
    client.goto_enu(4.0, 3.0, 6.0, timeout_s=5.0)  # ENU helper: east 4, north 3, up 6
    assert peer.position_ned == (3.0, 4.0, -6.0)
    client.stop_stream()
    client.wait_until(lambda t: t.mode is FlightMode.HOLD, 3.0)


def test_attitude_holds_position_and_streams_quaternion(link) -> None:
    peer, client = link(echo_targets=True)
    client.arm()
    tel = client.attitude_euler123_enu(0.0, math.pi / 2, 0.0, timeout_s=5.0)
    expected = AttitudeTarget.from_euler123_enu(0.0, math.pi / 2, 0.0).q_ned_frd
    assert angle_between(tel.q_ned_frd, expected) < 0.05
    assert peer.of_type("SET_POSITION_TARGET_LOCAL_NED")  # the position held meanwhile
    assert peer.of_type("SET_ATTITUDE_TARGET")[-1].type_mask == 0b0100_0111
    client.goto_ned(0.0, 0.0, -2.0, yaw_rad=0.3, timeout_s=5.0)  # a yaw drops the attitude target
    count = len(peer.of_type("SET_ATTITUDE_TARGET"))
    client.wait_vehicle_time(0.5)
    assert len(peer.of_type("SET_ATTITUDE_TARGET")) == count


def test_stream_without_telemetry_fails_clearly(link) -> None:
    _peer, client = link(telemetry=False)
    with pytest.raises(VehicleTimeout, match="no time-stamped telemetry"):
        client.start_stream(20.0, timeout_s=0.3)


# --------------------------------------------------------------------------- waiting


def test_wait_until_vehicle_time_timeout(link) -> None:
    """The timeout counts vehicle time: it fires once 2 s of it have passed (the peer runs at
    10×, so 2 s of wall time would be 20 s of vehicle time), whatever the load."""
    _peer, client = link(speed=10.0)
    start_s = client.wait_until(lambda t: t.vehicle_time_s is not None, 30.0).vehicle_time_s
    with pytest.raises(VehicleTimeout, match="within 2 s of vehicle time"):
        client.wait_until(lambda t: False, timeout_s=2.0, wall_timeout_s=300.0, what="never")
    assert 2.0 < client.vehicle_time_s - start_s <= 3.0


def test_wait_until_wall_safety_and_link_loss(link) -> None:
    peer, client = link(speed=0.05, link_timeout_s=1.0)  # vehicle time crawls
    with pytest.raises(VehicleTimeout, match="wall-clock safety"):
        client.wait_until(lambda t: False, timeout_s=5.0, wall_timeout_s=0.3)
    peer.close()
    with pytest.raises(LinkLost, match="nothing from the vehicle"):
        client.wait_until(lambda t: False, timeout_s=60.0)


# --------------------------------------------------------------------------- parameters


def test_param_get_set_and_types(link) -> None:
    peer, client = link()
    assert client.param_get("ATT_K1") == 2.0
    assert client.param_set("ATT_K1", 2.5) == 2.5
    assert peer.params["ATT_K1"].value == 2.5
    assert client.param_get("COM_MODE") == 3 and isinstance(client.param_get("COM_MODE"), int)
    assert client.param_set("COM_MODE", 4) == 4
    sent = peer.of_type("PARAM_SET")[-1]
    assert (sent.param_type, sent.param_value) == (M.MAV_PARAM_TYPE_INT32, 4.0)  # C-cast


def test_param_refusal_names_parameter_and_value(link) -> None:
    _peer, client = link(refuse_params={"POS_K1"})
    with pytest.raises(ParamError, match=r"param set POS_K1 = 99 refused: the vehicle kept 1\.5: .*out of"):
        client.param_set("POS_K1", 99)
    with pytest.raises(ValueError, match=r"COM_MODE = 2\.5"):
        client.param_set("COM_MODE", 2.5)


def test_unknown_param_times_out(link) -> None:
    _peer, client = link()
    with pytest.raises(VehicleTimeout, match="param get NOPE: no PARAM_VALUE"):
        client.param_get("NOPE")


def test_param_list_rerequests_missing_indices(link) -> None:
    # 1 s per attempt, as in test_lost_commands_are_resent_with_confirmation.
    peer, client = link(drop_list_indices={0, 2}, request_timeout_s=1.0)
    assert client.param_list() == {"ATT_K1": 2.0, "POS_K1": 1.5, "COM_MODE": 3}
    rereads = [m.param_index for m in peer.of_type("PARAM_REQUEST_READ")]
    assert sorted(rereads) == [0, 2] and peer.list_requests == 1


# --------------------------------------------------------------------------- mission and CLI


def test_paper_mission_plumbing(link) -> None:
    peer, client = link(echo_targets=True, speed=20.0)
    result = fly_paper_mission(client, duration_s=6.0, rate_hz=50.0)
    assert peer.armed and peer.mode is FlightMode.HOLD
    # The echoing peer tracks perfectly: only the one-sample lag of the echo remains.
    assert result["position_error_m"]["samples"] > 200
    assert result["position_error_m"]["max"] < 1.0 and result["attitude_error_rad"]["max"] < 0.2
    positions = [m for m in peer.of_type("SET_POSITION_TARGET_LOCAL_NED")]
    assert all(m.type_mask == 3576 for m in positions)
    assert (positions[0].x, positions[0].y, positions[0].z) == (0.0, 0.0, -20.0)
    late = positions[-1]
    t = late.time_boot_ms / 1000 - result["vehicle_time_start_s"]
    assert (late.x, late.y) == pytest.approx((25.0 * math.cos(t - 5.0), 5.0 * t), abs=0.05)
    att = peer.of_type("SET_ATTITUDE_TARGET")[0]
    assert att.type_mask == 0b0100_0111


def test_mission_fails_when_the_vehicle_leaves_offboard(link) -> None:
    """The vehicle drops to HOLD 2 s (its time) into a 20-s mission: the mission stops with the
    reason. Both times are vehicle time, so a busy machine cannot let the mission end first."""
    _peer, client = link(echo_targets=True, speed=5.0, leave_offboard_after_s=2.0)
    with pytest.raises(GroundError, match="left OFFBOARD"):
        fly_paper_mission(client, duration_s=20.0)
    assert not client.streaming


def run_cli(peer: ScriptedVehicle, *argv: str) -> int:
    return main(
        ["gcs", *argv[:1], *argv[1:], "--connect", f"udpout:127.0.0.1:{peer.port}", "--timeout", "30"]
    )


@pytest.fixture
def peer() -> Iterator[ScriptedVehicle]:
    vehicle = ScriptedVehicle(gcs_port=None, echo_targets=True)
    yield vehicle
    vehicle.close()


def test_cli_status_arm_mode(peer: ScriptedVehicle, capsys: pytest.CaptureFixture[str]) -> None:
    assert run_cli(peer, "status") == 0
    out = capsys.readouterr().out
    assert "mode      HOLD, disarmed" in out and "position  NED (0.000, 0.000, 0.000)" in out
    assert run_cli(peer, "arm") == 0 and peer.armed
    assert main(["gcs", "mode", "LAND", "--connect", f"udpout:127.0.0.1:{peer.port}"]) == 0
    assert peer.mode is FlightMode.LAND


def test_cli_errors(peer: ScriptedVehicle, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        run_cli(peer, "mode", "sideways")
    assert info.value.code == 2 and "'sideways'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        run_cli(peer, "goto", "0", "nan", "-1")
    assert info.value.code == 2
    with pytest.raises(SystemExit) as info:
        run_cli(peer, "attitude", "--quat", "2,0,0,0")
    assert info.value.code == 2 and "quaternion must be unit" in capsys.readouterr().err
    assert run_cli(peer, "goto", "0", "0", "-1") == 1  # disarmed
    assert "arm it first" in capsys.readouterr().err
    peer.on_command = lambda p, m, n: (M.MAV_RESULT_DENIED, "not now")
    assert run_cli(peer, "arm") == 1
    assert "arm refused: MAV_RESULT_DENIED: not now" in capsys.readouterr().err
    assert main(["gcs", "status", "--connect", "tcp:x:1"]) == 2


def test_cli_goto_attitude_params(peer: ScriptedVehicle, capsys: pytest.CaptureFixture[str]) -> None:
    peer.armed = True
    assert run_cli(peer, "goto", "1", "2", "-3", "--yaw", "90", "--hold-for", "0.2") == 0
    last = peer.of_type("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert (last.x, last.y, last.z) == (1.0, 2.0, -3.0) and last.yaw == pytest.approx(math.pi / 2)
    assert run_cli(peer, "goto", "1", "2", "3", "--enu") == 0
    last = peer.of_type("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert (last.x, last.y, last.z) == (2.0, 1.0, -3.0)
    assert run_cli(peer, "attitude", "--euler", "0,90,0") == 0
    assert run_cli(peer, "param", "set", "ATT_K1", "3") == 0
    assert run_cli(peer, "param", "get", "ATT_K1") == 0
    assert "ATT_K1 = 3.0" in capsys.readouterr().out
    assert run_cli(peer, "param", "list") == 0
    assert "COM_MODE         3" in capsys.readouterr().out
    peer.refuse_params.add("POS_K1")
    assert run_cli(peer, "param", "set", "POS_K1", "7") == 1
    assert "POS_K1 = 7 refused" in capsys.readouterr().err


def test_cli_mission_paper_writes_json(peer: ScriptedVehicle, tmp_path, capsys) -> None:
    peer.speed = 20.0
    out = tmp_path / "summary.json"
    assert run_cli(peer, "mission", "paper", "--duration", "3", "--out", str(out)) == 0
    text = capsys.readouterr()
    assert "position error  RMS" in text.out and text.err == ""  # no progress: stderr is no TTY
    summary = json.loads(out.read_text())
    assert summary["mission"] == "paper" and summary["position_error_m"]["rms_after_10s"] is None
