"""TelemetryStreams (fofro_fc.telemetry): message builders and the vehicle-time scheduler."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M
from pymavlink.dialects.v20 import development

from fofro_core import frames
from fofro_core.constants import DEFAULT_ORIGIN, DT_S
from fofro_core.modes import FlightMode
from fofro_core.quaternion import axis_angle, normalized
from fofro_fc.commander import Commander
from fofro_fc.control import ControlOutput
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.reference import Reference
from fofro_fc.telemetry import DEFAULT_INTERVALS_US, TelemetryStreams, VehicleSnapshot

ORIGIN = DEFAULT_ORIGIN
ZERO3 = (0.0, 0.0, 0.0)
REST = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
FIFTY_HZ = [
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
]
ONE_HZ = [M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE]


def make(prearm=True, state=None):
    params = Parameters()
    ref = PoseReferenceGenerator(3, 1.0, 1.0, DT_S, REST)
    commander = Commander(params, ref, lambda s, t: None)
    tel = TelemetryStreams(commander, ORIGIN, lambda: prearm)
    snap = VehicleSnapshot(
        time_us=0,
        state=state or list(REST),
        reference=ref.current,
        output=ControlOutput((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), tuple(float(i + 1) for i in range(12))),
        counters={"malformed": 3, "refused": 2, "ignored": 1},
    )
    return tel, snap, commander


def pack(msg):
    """Pack with a MAVLink 2 encoder and decode it back: the message must survive the wire."""
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    data = msg.pack(mav)
    parser = development.MAVLink(None)  # common plus the standard-modes messages
    out = parser.parse_char(bytearray(data))
    assert out is not None and out.get_msgId() == msg.get_msgId()
    return out


def count(tel, snap, seconds=1.0, step_us=1000, start_us=0):
    counts: dict[int, int] = {}
    for k in range(round(seconds * 1e6 / step_us)):
        snap.time_us = start_us + k * step_us
        for msg in tel.due(snap):
            counts[msg.get_msgId()] = counts.get(msg.get_msgId(), 0) + 1
    return counts


# -- scheduler ----------------------------------------------------------------------------------


def test_streams_emit_at_their_rates_in_vehicle_time():
    tel, snap, _ = make()
    counts = count(tel, snap, 1.0)
    for msg_id in FIFTY_HZ:
        assert 49 <= counts.get(msg_id, 0) <= 51, (msg_id, counts)
    for msg_id in ONE_HZ:
        assert counts.get(msg_id, 0) == 1
    assert counts.get(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 0) == 50
    assert counts.get(M.MAVLINK_MSG_ID_HOME_POSITION, 0) == 1  # every 5 s, first at 0
    # Over 3 s: 3 heartbeats, 150 of each 50 Hz stream
    tel, snap, _ = make()
    counts = count(tel, snap, 3.0)
    assert counts[M.MAVLINK_MSG_ID_HEARTBEAT] == 3
    assert all(149 <= counts[m] <= 151 for m in FIFTY_HZ)


def test_rates_follow_vehicle_time_not_the_number_of_calls():
    """At a 4 ms control period the 50 Hz streams still come at 50 Hz of vehicle time, and
    a jump in vehicle time skips ahead instead of bursting."""
    tel, snap, _ = make()
    counts = count(tel, snap, 1.0, step_us=4000)
    assert all(49 <= counts[m] <= 51 for m in FIFTY_HZ)
    snap.time_us = 60_000_000  # a minute later
    burst = tel.due(snap)
    assert sum(1 for m in burst if m.get_msgId() == M.MAVLINK_MSG_ID_HEARTBEAT) == 1
    assert len(burst) == len(DEFAULT_INTERVALS_US)


def test_set_message_interval_semantics():
    tel, snap, _ = make()
    aq = M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    tel.set_interval(aq, 100_000, 0)  # 10 Hz
    assert count(tel, snap, 1.0)[aq] == 10
    tel.set_interval(aq, -1, 1_000_000)  # stop
    assert aq not in count(tel, snap, 1.0, start_us=1_000_000)
    tel.set_interval(aq, 0, 2_000_000)  # default again: 50 Hz
    assert 49 <= count(tel, snap, 1.0, start_us=2_000_000)[aq] <= 51
    # A non-default stream can be started and stopped, too.
    att = M.MAVLINK_MSG_ID_ATTITUDE
    tel.set_interval(att, 250_000, 3_000_000)
    assert count(tel, snap, 1.0, start_us=3_000_000)[att] == 4
    tel.set_interval(M.MAVLINK_MSG_ID_HEARTBEAT, 200_000, 4_000_000)
    assert count(tel, snap, 1.0, start_us=4_000_000)[M.MAVLINK_MSG_ID_HEARTBEAT] == 5


def test_interval_change_takes_effect_immediately():
    tel, snap, _ = make()
    count(tel, snap, 0.5)
    tel.set_interval(M.MAVLINK_MSG_ID_HEARTBEAT, 100_000, 500_000)
    snap.time_us = 500_000
    assert any(m.get_msgId() == M.MAVLINK_MSG_ID_HEARTBEAT for m in tel.due(snap))


def test_stopping_every_stream_emits_nothing():
    tel, snap, _ = make()
    for msg_id in list(tel.intervals_us):
        tel.set_interval(msg_id, -1, 0)
    assert count(tel, snap, 2.0) == {}


def test_without_state_only_state_free_messages_are_built():
    tel, snap, _ = make()
    snap.state = None
    counts = count(tel, snap, 1.0)
    assert set(counts) == {
        M.MAVLINK_MSG_ID_HEARTBEAT,
        M.MAVLINK_MSG_ID_SYS_STATUS,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        M.MAVLINK_MSG_ID_HOME_POSITION,
        M.MAVLINK_MSG_ID_MISSION_CURRENT,
        436,  # CURRENT_MODE
        437,  # AVAILABLE_MODES_MONITOR
    }


# -- builders -----------------------------------------------------------------------------------


def test_heartbeat_fields_disarmed_and_armed():
    tel, snap, commander = make()
    hb = pack(tel.heartbeat(snap))
    assert hb.type == M.MAV_TYPE_DODECAROTOR == 29
    # MAV_AUTOPILOT_GENERIC is 0 in common.xml (8 is MAV_AUTOPILOT_INVALID, which GCSes use
    # for themselves and which QGroundControl does not treat as a vehicle).
    assert hb.autopilot == M.MAV_AUTOPILOT_GENERIC == 0
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == FlightMode.HOLD.custom_mode
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.mavlink_version == 3
    commander.armed = True
    commander.mode = FlightMode.OFFBOARD
    hb = pack(tel.heartbeat(snap))
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == 0x00060000
    assert hb.system_status == M.MAV_STATE_ACTIVE
    commander.on_sim_link_lost()
    assert pack(tel.heartbeat(snap)).system_status == M.MAV_STATE_CRITICAL


def test_sys_status_prearm_bit_and_error_counters():
    for ok in (True, False):
        tel, snap, _ = make(prearm=ok)
        s = pack(tel.sys_status(snap))
        assert s.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
        assert bool(s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK) == ok
        assert (s.errors_comm, s.errors_count1, s.errors_count2) == (3, 2, 1)
        assert s.battery_remaining == -1


def test_actuator_output_status():
    tel, snap, _ = make()
    a = pack(tel.actuator_output_status(snap))
    assert a.active == 0xFFF
    assert list(a.actuator[:12]) == [float(i + 1) for i in range(12)]
    assert list(a.actuator[12:]) == [0.0] * 20
    assert a.time_usec == snap.time_us
    snap.output = None
    assert list(pack(tel.actuator_output_status(snap)).actuator) == [0.0] * 32


def test_global_position_int_north_111_km_is_one_degree_latitude():
    state = list(REST)
    state[1] = 111_194.93  # north (ENU Y) = one degree of the 6371 km sphere
    state[2] = 20.0  # up
    state[4] = 3.0  # north velocity
    tel, snap, _ = make(state=state)
    snap.time_us = 12_345_000
    g = pack(tel.global_position_int(snap))
    assert g.time_boot_ms == 12_345
    assert g.lat / 1e7 == pytest.approx(ORIGIN[0] + 1.0, abs=1e-5)
    assert g.lon / 1e7 == pytest.approx(ORIGIN[1], abs=1e-7)
    assert g.alt == pytest.approx((ORIGIN[2] + 20.0) * 1000, abs=1)
    assert g.relative_alt == 20_000
    assert (g.vx, g.vy, g.vz) == (300, 0, 0)
    # Identity ENU/FLU (nose east) is heading 90°
    assert g.hdg == 9000


def test_global_position_east_and_down():
    state = list(REST)
    state[0] = 1000.0  # east
    state[2] = -5.0
    tel, snap, _ = make(state=state)
    g = pack(tel.global_position_int(snap))
    dlon = 1000.0 / (6371000.0 * math.cos(math.radians(ORIGIN[0])))
    assert g.lon / 1e7 == pytest.approx(ORIGIN[1] + math.degrees(dlon), abs=2e-7)
    assert g.lat / 1e7 == pytest.approx(ORIGIN[0], abs=2e-6)  # second order only (~8e-7°)
    assert g.relative_alt == -5000


def test_home_position_is_the_origin():
    tel, snap, _ = make()
    h = pack(tel.home_position(snap))
    assert (h.latitude, h.longitude, h.altitude) == (473977420, 85455940, 488000)


def test_local_position_and_attitude_are_ned_frd():
    state = list(REST)
    state[0:3] = [1.0, 2.0, 3.0]  # E, N, U
    state[3:6] = [0.1, 0.2, 0.3]
    q_north = axis_angle((0.0, 0.0, 1.0), math.pi / 2)  # nose north = NED yaw 0
    state[6:10] = q_north
    state[10:13] = [0.01, 0.02, 0.03]  # FLU rates
    tel, snap, _ = make(state=state)
    snap.time_us = 2_000_999
    lp = pack(tel.local_position_ned(snap))
    assert lp.time_boot_ms == 2000
    assert (lp.x, lp.y, lp.z) == pytest.approx((2.0, 1.0, -3.0))
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx((0.2, 0.1, -0.3))
    a = pack(tel.attitude(snap))
    assert (a.roll, a.pitch, a.yaw) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    assert (a.rollspeed, a.pitchspeed, a.yawspeed) == pytest.approx((0.01, -0.02, -0.03), abs=1e-7)
    aq = pack(tel.attitude_quaternion(snap))
    assert abs(abs(aq.q1) - 1.0) < 1e-6  # NED yaw 0, level: identity quaternion


def test_targets_report_the_reference_in_ned():
    tel, snap, _ = make()
    q = normalized((0.9, 0.1, 0.2, -0.3))
    snap.reference = Reference((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.0, 0.0, 1.0), q, (0.5, 0.6, 0.7), ZERO3)
    pt = pack(tel.position_target_local_ned(snap))
    assert pt.coordinate_frame == M.MAV_FRAME_LOCAL_NED
    assert (pt.x, pt.y, pt.z) == pytest.approx((2.0, 1.0, -3.0))
    assert (pt.vx, pt.vy, pt.vz) == pytest.approx((0.2, 0.1, -0.3))
    assert (pt.afx, pt.afy, pt.afz) == pytest.approx((0.0, 0.0, -1.0))
    at = pack(tel.attitude_target(snap))
    assert list(at.q) == pytest.approx(list(frames.quat_enu_flu_to_ned_frd(q)), abs=1e-7)
    assert (at.body_roll_rate, at.body_pitch_rate, at.body_yaw_rate) == pytest.approx((0.5, -0.6, -0.7))
    snap.reference = None
    assert tel.attitude_target(snap) is None and tel.position_target_local_ned(snap) is None


def test_extended_sys_state_and_autopilot_version():
    tel, snap, _ = make()
    e = pack(tel.extended_sys_state(snap))
    assert e.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    v = pack(tel.autopilot_version(snap))
    for cap in (
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
        M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
    ):
        assert v.capabilities & cap
    # Honest: downloads are MISSION_ITEM_INT only, and there is no FTP, terrain or termination.
    for cap in (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT,
        M.MAV_PROTOCOL_CAPABILITY_FTP,
        M.MAV_PROTOCOL_CAPABILITY_TERRAIN,
        M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION,
        M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
    ):
        assert not v.capabilities & cap


def test_every_builder_packs():
    tel, snap, _ = make()
    snap.time_us = 5_000_000
    for msg_id in list(tel._builders):
        msg = tel.build(msg_id, snap)
        assert msg is not None, msg_id
        pack(msg)


@given(
    st.tuples(*[st.floats(-1e4, 1e4, allow_nan=False)] * 6),
    st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: sum(c * c for c in q) > 0.01),
)
@settings(max_examples=60, deadline=None)
def test_every_state_packs(pv, q_raw):
    state = [*pv, *normalized(q_raw), 0.1, -0.2, 0.3]
    tel, snap, _ = make(state=state)
    for msg_id in list(tel._builders):
        pack(tel.build(msg_id, snap))
