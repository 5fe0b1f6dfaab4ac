"""The onboard loop (fofro_fc.onboard.Onboard) as a component, in process, over real loopback
UDP sockets: the test plays the simulator (ODOMETRY in, HIL_ACTUATOR_CONTROLS out) and one or
two ground stations, and drives the loop by calling ``poll`` itself. Wall time is a fake clock
the test advances, so freshness and link-loss timing are deterministic."""

from __future__ import annotations

import math
import select
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as M

from fofro_core import airframe, frames
from fofro_core.constants import DT_S
from fofro_core.modes import FlightMode
from fofro_fc.onboard import Onboard, OnboardConfig
from fofro_fc.params import Parameters

REST = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
CUSTOM = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


def _socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


class Gcs:
    """A ground station: its own socket and MAVLink identity."""

    def __init__(self, bench, system=255, component=190):
        self.bench = bench
        self.sock = _socket()
        self.address = self.sock.getsockname()
        self.mav = M.MAVLink(None, srcSystem=system, srcComponent=component)
        self.system, self.component = system, component
        self.inbox: list = []

    def send(self, msg, process=True):
        self.sock.sendto(msg.pack(self.mav), self.bench.fc.gcs.address)
        if process:
            self.bench.serve()

    def command(self, command, *params, target=(1, 1), use_int=False):
        p = list(params) + [0.0] * (7 - len(params))
        if use_int:
            msg = M.MAVLink_command_int_message(
                *target, M.MAV_FRAME_GLOBAL, command, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6]
            )
        else:
            msg = M.MAVLink_command_long_message(*target, command, 0, *p)
        self.send(msg)
        return self.take("COMMAND_ACK")

    def read(self):
        """Everything that arrived so far, appended to the inbox."""
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            parser = M.MAVLink(None)
            for m in parser.parse_buffer(data) or []:
                self.inbox.append(m)
        return self.inbox

    def take(self, msg_type):
        """Remove and return the messages of one type from the inbox."""
        self.read()
        got = [m for m in self.inbox if m.get_type() == msg_type]
        self.inbox = [m for m in self.inbox if m.get_type() != msg_type]
        return got

    def texts(self):
        """STATUSTEXTs, with chunked ones (same non-zero id) joined again."""
        out: list[str] = []
        last_id = 0
        for m in self.take("STATUSTEXT"):
            if m.id and m.id == last_id and m.chunk_seq > 0:
                out[-1] += m.text
            else:
                out.append(m.text)
            last_id = m.id
        return out

    def close(self):
        self.sock.close()


class Bench:
    def __init__(self, params=None):
        self.sim = _socket()
        self.sim_mav = M.MAVLink(None, srcSystem=1, srcComponent=M.MAV_COMP_ID_MISSIONPLANNER)
        self.wall = 1000.0
        self.gcs_out = _socket()  # the configured telemetry output (like QGC's 14550)
        self.params = params or Parameters()
        self.fc = Onboard(
            airframe.paper(),
            self.params,
            OnboardConfig(
                sim_address=self.sim.getsockname(),
                gcs_bind=("127.0.0.1", 0),
                gcs_outputs=(self.gcs_out.getsockname(),),
            ),
            wall_clock=lambda: self.wall,
        )
        self.gcs = Gcs(self)
        self.time_us = 0
        self.state = list(REST)

    def serve(self, timeout=0.2):
        """One poll that finds the datagram(s) just sent."""
        self.fc.poll(timeout)

    def odometry(self, state=None, time_us=None, session=0):
        """ODOMETRY of ``state`` at ``time_us`` (default: the bench's clock) in ``session``."""
        f = frames.state_to_odometry(state or self.state)
        return M.MAVLink_odometry_message(
            self.time_us if time_us is None else time_us,
            M.MAV_FRAME_LOCAL_NED,
            M.MAV_FRAME_BODY_FRD,
            f["x"],
            f["y"],
            f["z"],
            list(f["q"]),
            f["vx"],
            f["vy"],
            f["vz"],
            f["rollspeed"],
            f["pitchspeed"],
            f["yawspeed"],
            [math.nan] * 21,
            [math.nan] * 21,
            session,
        )

    def step(self, n=1, state=None, session=0):
        """n lockstep cycles: ODOMETRY(t) → one poll → HIL_ACTUATOR_CONTROLS(t). Returns the last."""
        reply = None
        for k in range(n):
            if k % 50 == 49:
                self.gcs.read()  # keep the loopback socket buffer from overflowing
            self.sim.sendto(self.odometry(state, session=session).pack(self.sim_mav), self.fc.sim.address)
            deadline = time.monotonic() + 1.0
            reply = None
            while reply is None and time.monotonic() < deadline:
                self.fc.poll(0.1)
                reply = self._sim_reply()
            assert reply is not None, "no HIL_ACTUATOR_CONTROLS"
            self.time_us += 1000
            self.wall += DT_S
        return reply

    def _sim_reply(self):
        found = None
        while True:
            r, _, _ = select.select([self.sim], [], [], 0)
            if not r:
                return found
            data, _ = self.sim.recvfrom(65535)
            for m in M.MAVLink(None).parse_buffer(data) or []:
                if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    found = m

    def close(self):
        self.fc.close()
        self.sim.close()
        self.gcs_out.close()
        self.gcs.close()


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


@pytest.fixture
def flying(bench):
    """A bench with a first state received."""
    bench.step(2)
    bench.gcs.read()
    bench.gcs.inbox.clear()
    return bench


# -- commands and acknowledgements ----------------------------------------------------------------


@pytest.mark.parametrize("use_int", [False, True])
def test_unknown_command_gets_one_unsupported_ack_to_the_sender(flying, use_int):
    other = Gcs(flying, system=42, component=7)
    try:
        acks = other.command(31999, use_int=use_int)
        assert len(acks) == 1
        ack = acks[0]
        assert ack.command == 31999 and ack.result == M.MAV_RESULT_UNSUPPORTED
        assert (ack.target_system, ack.target_component) == (42, 7)
        assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
        flying.serve(0.05)
        assert other.take("COMMAND_ACK") == []  # exactly one
        assert flying.gcs.take("COMMAND_ACK") == []  # the other GCS got none
        assert any("31999" in t for t in other.texts())
    finally:
        other.close()


@pytest.mark.parametrize("use_int", [False, True])
def test_arm_and_disarm_acked_and_effective(flying, use_int):
    g = flying.gcs
    [ack] = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, use_int=use_int)
    assert ack.result == M.MAV_RESULT_ACCEPTED and flying.fc.commander.armed
    assert (ack.target_system, ack.target_component) == (255, 190)
    [ack] = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, use_int=use_int)
    assert ack.result == M.MAV_RESULT_ACCEPTED and not flying.fc.commander.armed


def test_arm_refused_without_state_and_with_stale_state(bench):
    g = bench.gcs
    [ack] = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack.result == M.MAV_RESULT_DENIED and not bench.fc.commander.armed
    assert any("no vehicle state" in t for t in g.texts())
    bench.step()
    bench.wall += 1.0  # the simulator went quiet for a wall second
    [ack] = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack.result == M.MAV_RESULT_DENIED
    bench.step()
    [ack] = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED


def test_arm_param1_neither_0_nor_1_denied(flying):
    [ack] = flying.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.5)
    assert ack.result == M.MAV_RESULT_DENIED and not flying.fc.commander.armed


def test_set_mode_needs_custom_mode_enabled(flying):
    g = flying.gcs
    g.send(
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    [ack] = g.command(M.MAV_CMD_DO_SET_MODE, 1.0 * M.MAV_MODE_FLAG_SAFETY_ARMED, 6, 0)
    assert ack.result == M.MAV_RESULT_DENIED
    assert flying.fc.commander.mode is FlightMode.HOLD
    texts = g.texts()
    assert any("CUSTOM_MODE_ENABLED" in t for t in texts), texts
    [ack] = g.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED and flying.fc.commander.mode is FlightMode.OFFBOARD
    flying.step()
    g.take("HEARTBEAT")
    [ack] = g.command(M.MAV_CMD_REQUEST_MESSAGE, float(M.MAVLINK_MSG_ID_HEARTBEAT))
    assert ack.result == M.MAV_RESULT_ACCEPTED
    [hb] = g.take("HEARTBEAT")
    assert hb.custom_mode == 0x00060000 and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize("main,sub", [(4, 9), (1, 0), (math.nan, 0)])
def test_unknown_mode_denied_with_text(flying, main, sub):
    g = flying.gcs
    [ack] = g.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, main, sub)
    assert ack.result == M.MAV_RESULT_DENIED
    assert flying.fc.commander.mode is FlightMode.HOLD
    assert g.texts()


def test_offboard_refused_without_stream(flying):
    [ack] = flying.gcs.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0)
    assert ack.result == M.MAV_RESULT_DENIED
    assert any("no target stream" in t for t in flying.gcs.texts())


@pytest.mark.parametrize("target", [(2, 1), (2, 0), (1, 2), (0, 99)])
def test_message_for_another_system_or_component_is_ignored(flying, target):
    g = flying.gcs
    ignored = flying.fc.counters["ignored"]
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=target) == []
    flying.serve(0.05)
    assert g.take("COMMAND_ACK") == []
    assert not flying.fc.commander.armed
    assert flying.fc.counters["ignored"] == ignored + 1
    # Nor does a PARAM_SET for someone else change anything.
    g.send(M.MAVLink_param_set_message(*target, b"MIS_TAKEOFF_ALT", 9.0, M.MAV_PARAM_TYPE_REAL32))
    assert flying.params["MIS_TAKEOFF_ALT"] == 2.5
    assert g.take("PARAM_VALUE") == []


@pytest.mark.parametrize("target", [(0, 0), (1, 0), (0, 1)])
def test_broadcast_is_honoured(flying, target):
    [ack] = flying.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=target)
    assert ack.result == M.MAV_RESULT_ACCEPTED and flying.fc.commander.armed


def test_request_message_autopilot_version(flying):
    g = flying.gcs
    [ack] = g.command(M.MAV_CMD_REQUEST_MESSAGE, float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert ack.result == M.MAV_RESULT_ACCEPTED
    [version] = g.take("AUTOPILOT_VERSION")
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    [ack] = g.command(M.MAV_CMD_REQUEST_MESSAGE, 12345.0)
    assert ack.result == M.MAV_RESULT_DENIED


def test_set_message_interval_over_mavlink(flying):
    g = flying.gcs
    aq = M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    [ack] = g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, float(aq), -1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    flying.step(100)
    got = [m.get_type() for m in g.read()]
    assert "ATTITUDE_QUATERNION" not in got and "LOCAL_POSITION_NED" in got
    g.inbox.clear()
    [ack] = g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, float(aq), 10_000.0)  # 100 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED
    flying.step(100)
    assert 9 <= len(g.take("ATTITUDE_QUATERNION")) <= 11
    for bad in ((float(aq), -5.0), (float(aq), math.nan), (99999.0, 1000.0)):
        [ack] = g.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, *bad)
        assert ack.result == M.MAV_RESULT_DENIED


# -- parameters ----------------------------------------------------------------------------------


def test_param_set_out_of_range_answers_unchanged_value_and_text(flying):
    g = flying.gcs
    g.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 5000.0, M.MAV_PARAM_TYPE_REAL32))
    [pv] = g.take("PARAM_VALUE")
    assert pv.param_id == "MIS_TAKEOFF_ALT" and pv.param_value == 2.5
    assert flying.params["MIS_TAKEOFF_ALT"] == 2.5
    assert any("MIS_TAKEOFF_ALT" in t and "5000" in t for t in g.texts())
    g.send(M.MAVLink_param_set_message(1, 1, b"REF_ORDER", 3.5, M.MAV_PARAM_TYPE_REAL32))
    [pv] = g.take("PARAM_VALUE")
    assert pv.param_value == 3.0


def test_param_set_nan_refused(flying):
    g = flying.gcs
    g.send(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", math.nan, M.MAV_PARAM_TYPE_REAL32))
    [pv] = g.take("PARAM_VALUE")
    assert pv.param_value == 0.5 and flying.params["COM_OF_LOSS_T"] == 0.5


def test_param_set_accepted_is_announced(flying):
    g = flying.gcs
    g.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 4.0, M.MAV_PARAM_TYPE_REAL32))
    [pv] = g.take("PARAM_VALUE")
    assert pv.param_value == 4.0 and flying.params["MIS_TAKEOFF_ALT"] == 4.0
    assert pv.param_index == flying.params.index("MIS_TAKEOFF_ALT")
    assert pv.param_type == M.MAV_PARAM_TYPE_REAL32


def test_param_set_unknown_name_refused_without_change(flying):
    g = flying.gcs
    before = flying.params.as_dict()
    g.send(M.MAVLink_param_set_message(1, 1, b"NOPE", 1.0, M.MAV_PARAM_TYPE_REAL32))
    assert flying.params.as_dict() == before
    assert any("NOPE" in t for t in g.texts())


def test_param_request_list_returns_every_value_with_indices(flying):
    g = flying.gcs
    g.send(M.MAVLink_param_request_list_message(1, 1))
    values = g.take("PARAM_VALUE")
    n = len(flying.params)
    assert len(values) == n
    assert sorted(v.param_index for v in values) == list(range(n))
    for v in values:
        assert v.param_count == n
        assert v.param_id == flying.params.name_at(v.param_index)
        assert v.param_value == pytest.approx(flying.params[v.param_id], rel=1e-6)


def test_param_request_read_by_name_and_index(flying):
    g = flying.gcs
    g.send(M.MAVLink_param_request_read_message(1, 1, b"COM_DL_LOSS_T", -1))
    [pv] = g.take("PARAM_VALUE")
    assert pv.param_id == "COM_DL_LOSS_T" and pv.param_value == 10.0
    g.send(M.MAVLink_param_request_read_message(1, 1, b"", 0))
    [pv] = g.take("PARAM_VALUE")
    assert pv.param_index == 0 and pv.param_id == flying.params.name_at(0)
    g.send(M.MAVLink_param_request_read_message(1, 1, b"", 9999))
    assert g.take("PARAM_VALUE") == []
    assert g.texts()


# -- the simulator link ---------------------------------------------------------------------------


def test_hil_actuator_controls_disarmed(bench):
    bench.time_us = 123_456_000
    reply = bench.step()
    assert reply.time_usec == 123_456_000
    assert list(reply.controls) == [0.0] * 16
    assert reply.mode == 0
    assert reply.flags & M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP


def test_hil_actuator_controls_armed(flying):
    [ack] = flying.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    for _ in range(20):
        t = flying.time_us
        reply = flying.step()
        assert reply.time_usec == t
        assert reply.mode & M.MAV_MODE_FLAG_SAFETY_ARMED and reply.mode == 128
        assert reply.flags & M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        assert list(reply.controls[12:]) == [0.0] * 4
        assert all(0.0 <= c <= 1.0 for c in reply.controls[:12])
    # Holding against gravity takes thrust.
    assert sum(reply.controls[:12]) > 0.1
    [ack] = flying.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    reply = flying.step()
    assert list(reply.controls) == [0.0] * 16 and reply.mode == 0


def test_hello_heartbeat_before_the_first_state(bench):
    bench.fc.poll(0.01)
    data, _ = bench.sim.recvfrom(1024)
    [hb] = M.MAVLink(None).parse_buffer(data)
    assert hb.get_type() == "HEARTBEAT" and hb.type == M.MAV_TYPE_DODECAROTOR
    data, _ = bench.gcs_out.recvfrom(1024)
    [hb] = M.MAVLink(None).parse_buffer(data)
    assert hb.get_type() == "HEARTBEAT" and hb.autopilot == M.MAV_AUTOPILOT_GENERIC


def test_bad_simulator_state_refused_and_loop_survives(flying):
    bad = list(REST)
    bad[6:10] = [0.5, 0.0, 0.0, 0.0]  # not a unit quaternion
    flying.sim.sendto(flying.odometry(bad).pack(flying.sim_mav), flying.fc.sim.address)
    flying.fc.poll(0.2)
    assert flying._sim_reply() is None
    assert flying.fc.counters["refused"] >= 1
    assert flying.step() is not None


def test_older_state_ignored(flying):
    steps = flying.fc.steps
    flying.sim.sendto(flying.odometry(time_us=0).pack(flying.sim_mav), flying.fc.sim.address)
    flying.fc.poll(0.2)
    assert flying.fc.steps == steps and flying.fc.counters["late_states"] == 1


def test_telemetry_goes_to_the_configured_output_in_vehicle_time(flying):
    got: dict[str, int] = {}
    for _ in range(20):  # drain as we go: a loopback socket buffer holds only so many datagrams
        flying.step(50)
        while True:
            try:
                data, _ = flying.gcs_out.recvfrom(65535)
            except BlockingIOError:
                break
            for m in M.MAVLink(None).parse_buffer(data) or []:
                got[m.get_type()] = got.get(m.get_type(), 0) + 1
    assert 49 <= got["LOCAL_POSITION_NED"] <= 51
    assert 49 <= got["ACTUATOR_OUTPUT_STATUS"] <= 51
    assert 1 <= got["HEARTBEAT"] <= 2


def test_position_target_before_any_state_refused(bench):
    g = bench.gcs
    g.send(
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    assert any("no vehicle state" in t for t in g.texts())
    assert not bench.fc.commander.offboard_streaming(0.0, bench.wall)


def test_refused_target_does_not_keep_the_stream_alive(flying):
    g = flying.gcs
    g.send(
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, math.nan, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    assert any("x = nan" in t for t in g.texts())
    [ack] = g.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0)
    assert ack.result == M.MAV_RESULT_DENIED


def test_offboard_flight_to_z_minus_2_ned_climbs(flying):
    """End to end in process: LOCAL_NED z = −2 is 2 m up in the reference the controller gets."""
    g = flying.gcs
    msg = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, 1.0, 0.5, -2.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    g.send(msg)
    [ack] = g.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, 6, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    [ack] = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    flying.step(300)
    ref = flying.fc.reference.current
    assert ref.vel_enu_mps[2] > 0.0 and 0.0 < ref.pos_enu_m[2] < 2.0
    assert ref.vel_enu_mps[0] > 0.0 and ref.vel_enu_mps[1] > 0.0  # east 0.5, north 1.0
    assert flying.fc.commander.mode is FlightMode.OFFBOARD
    # No more targets: after COM_OF_LOSS_T in both clocks (the fake wall clock ran along) → HOLD.
    flying.step(300)
    assert flying.fc.commander.mode is FlightMode.HOLD
    assert any("offboard stream lost" in t for t in g.texts())


def test_sys_status_reports_malformed_frames(flying):
    for _ in range(3):
        flying.gcs.sock.sendto(b"\xfd garbage", flying.fc.gcs.address)
    flying.serve()
    assert flying.fc.gcs.counters.malformed >= 3
    flying.gcs.command(M.MAV_CMD_REQUEST_MESSAGE, float(M.MAVLINK_MSG_ID_SYS_STATUS))
    [status] = flying.gcs.take("SYS_STATUS")
    assert status.errors_comm >= 3


def test_resent_state_is_answered_without_a_second_control_step(flying):
    [ack] = flying.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    tilted = list(REST)
    tilted[2] = -0.05  # a little below the held pose: the integrators are working
    flying.step(5, state=tilted)
    frame = flying.odometry(tilted).pack(flying.sim_mav)
    steps = flying.fc.steps
    replies = []
    for _ in range(2):
        flying.sim.sendto(frame, flying.fc.sim.address)
        flying.fc.poll(0.2)
        replies.append(flying._sim_reply())
    assert replies[0] is not None and replies[1] is not None
    assert replies[0].time_usec == replies[1].time_usec
    assert list(replies[1].controls) == list(replies[0].controls)
    assert flying.fc.steps == steps + 1


def test_simulator_link_loss_zeroes_the_outputs_reports_it_and_recovers(flying):
    """COM_SIM_LOSS_T of wall time without a state: disarmed (outputs zero), a failsafe is
    pending (no re-arming), STATUSTEXT says so; a new state restores the link."""
    flying.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert flying.fc.commander.armed
    flying.wall += flying.params["COM_SIM_LOSS_T"] + 0.01
    flying.fc.poll(0.0)  # nothing arrives: the wall-clock housekeeping notices
    assert not flying.fc.commander.armed
    assert flying.fc.commander.failsafe == "simulator link lost"
    assert any("simulator link lost" in t for t in flying.gcs.texts())
    reply = flying.step()
    assert all(c == 0.0 for c in reply.controls) and reply.mode == 0
    assert flying.fc.commander.failsafe is None
    assert any("simulator link restored" in t for t in flying.gcs.texts())


def test_a_state_far_ahead_is_refused_and_never_moves_the_clock(flying):
    """Issue 7: one state 1000 s ahead moved vehicle time to 1008 s and the FC then ignored
    every genuine state. Now it is refused, counted and reported, and the next genuine state
    steps as if it never came."""
    flying.gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    before_us, steps = flying.fc.state_time_us, flying.fc.steps
    jump = flying.odometry(time_us=before_us + 1_000_000_000).pack(flying.sim_mav)
    flying.sim.sendto(jump, flying.fc.sim.address)
    flying.fc.poll(0.2)
    assert flying._sim_reply() is None  # not answered: answering would tell the sim it stepped
    assert flying.fc.state_time_us == before_us and flying.fc.steps == steps
    c = flying.fc.counters
    assert (c["time_jumps"], c["refused_states"]) == (1, 1)
    assert any("1000.0" in t and "ahead" in t for t in flying.gcs.texts())
    reply = flying.step()
    assert reply.time_usec == before_us + 1000 and flying.fc.commander.armed
    # One second ahead is still a step (a paced sim skips the states the FC missed).
    flying.time_us += 999_000
    assert flying.step().time_usec == before_us + 1_001_000 and c["time_jumps"] == 1


GCS_HEARTBEAT = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def _statustexts_with(bench, needle):
    return [t for t in bench.gcs.texts() if needle in t]


def test_a_new_session_number_is_a_new_vehicle_at_the_new_state(flying):
    """A restarted simulator names a new session: the FC resets to a disarmed vehicle at the
    new state, says so, and flies the new session's steps at once; it can be armed again."""
    g = flying.gcs
    g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    flying.step(1500, session=17)  # telemetry streams are well past t = 0 now
    g.send(GCS_HEARTBEAT)  # heard lately: a live peer that gets the broadcasts
    g.read()
    g.inbox.clear()
    sessions = flying.fc.counters["sim_sessions"]
    flying.time_us = 0
    moved = list(REST)
    moved[0] = 3.0  # the new sim's vehicle stands elsewhere
    reply = flying.step(state=moved, session=99)
    assert reply.time_usec == 0 and reply.mode == 0  # stepped, disarmed, outputs zero
    assert flying.fc.state_time_us == 0 and flying.fc.state[0] == 3.0
    assert not flying.fc.commander.armed and flying.fc.commander.mode == FlightMode.HOLD
    assert flying.fc.counters["sim_sessions"] == sessions + 1
    assert _statustexts_with(flying, "new simulator session (session number 17 became 99)")
    flying.step(25, state=moved, session=99)
    positions = g.take("LOCAL_POSITION_NED")
    assert positions and positions[0].time_boot_ms <= 1 and positions[-1].y == pytest.approx(3.0)
    [ack] = g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("lead_us", [-5_000_000, +5_000_000], ids=["back", "ahead"])
def test_time_back_or_ahead_after_the_link_was_lost_is_a_new_session(flying, lead_us):
    """A restarted sim that drew the same session number (or sends none) is told by its time:
    back (or far ahead) after the link was lost. Without the loss the same state is late (or
    refused), never a new session."""
    flying.step(6000)
    resume = flying.fc.state_time_us + lead_us
    flying.sim.sendto(flying.odometry(time_us=resume).pack(flying.sim_mav), flying.fc.sim.address)
    flying.fc.poll(0.2)
    assert flying.fc.counters["sim_sessions"] == 0
    flying.wall += flying.params["COM_SIM_LOSS_T"] + 0.01
    flying.fc.poll(0.0)  # the link is lost
    flying.gcs.send(GCS_HEARTBEAT)
    flying.time_us = resume
    assert flying.step().time_usec == resume
    assert flying.fc.counters["sim_sessions"] == 1 and flying.fc.commander.failsafe is None
    assert _statustexts_with(flying, "after the link was lost")
