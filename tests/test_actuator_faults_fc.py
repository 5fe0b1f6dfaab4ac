"""The FC's side of issue 10's rotor faults, without processes: ESC telemetry in (sim_session),
the actuator monitor (failures, sustained saturation, health), the re-orientation gate and
the reference generator it sits in front of, the SYS_STATUS motor-outputs bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from fofro_core import airframe
from fofro_core.constants import DT_S, ESC_RPM_PER_SPEED_UNIT
from fofro_core.quaternion import IDENTITY, angle_between
from fofro_core.state import REST
from fofro_core.udp_link import MavlinkCodec
from fofro_core.wire import ODOMETRY
from fofro_fc.actuator_monitor import SATURATION_SUSTAINED_S, ActuatorMonitor
from fofro_fc.commander import Commander
from fofro_fc.control import ControlOutput
from fofro_fc.hover_feasibility import body_up, hover_margin_lp, nearest_hover_attitude
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.recording import NullRecorder
from fofro_fc.reorientation import BEST_MARGIN_SHARE, HoverReorientation
from fofro_fc.sim_session import SimSession
from fofro_fc.telemetry import TelemetryStreams, VehicleSnapshot
from sim_bridge.plant import RigidBodyPlant, initial_state
from sim_bridge.sensing import esc_status_frames

ZERO3 = (0.0, 0.0, 0.0)


class Texts:
    """Collects STATUSTEXTs and events."""

    def __init__(self) -> None:
        self.texts: list[tuple[int, str]] = []
        self.events: list[dict[str, object]] = []

    def notify(self, severity: int, text: str) -> None:
        self.texts.append((severity, text))

    def event(self, value: dict[str, object]) -> None:
        self.events.append(value)


def output(saturated: bool) -> ControlOutput:
    return ControlOutput((0.0, 0.0, 60.0), ZERO3, (5.0,) * 12, (0.0, 0.0, 40.0), ZERO3, saturated)


# -- ESC telemetry in -----------------------------------------------------------------------


def test_esc_status_in_a_state_datagram_reaches_the_session_in_order():
    """The sim's datagram (sim_bridge.sensing.esc_status_frames + ODOMETRY) decodes to the
    state and the three ESC samples, speeds scaled back exactly to the thousandth."""
    sim = MavlinkCodec(1, 25)
    speeds = [2.5 + 1.0001 * i for i in range(12)]
    odometry = ODOMETRY.pack(sim.mav, 20_000, *([0.0] * 3), 1.0, 0.0, 0.0, 0.0, *([0.0] * 6),
                             *([math.nan] * 42), 1, 12, 0, 0, 100)  # fmt: skip
    datagram = esc_status_frames(sim.mav, 20_000, speeds) + odometry

    def no_new_session(*_: object) -> None:
        pytest.fail("decoding alone never starts a session")

    no_commander = None  # decode only
    session = SimSession(
        MavlinkCodec(1, 1),
        ("127.0.0.1", 0),
        NullRecorder(),
        {},
        25.0,
        no_commander,
        print,
        no_new_session,
    )
    fields = session.decode(datagram)
    assert fields is not None and fields[0] == 20_000
    assert [(t, i) for t, i, _ in session.esc_samples] == [(20_000, 0), (20_000, 4), (20_000, 8)]
    measured = [r / ESC_RPM_PER_SPEED_UNIT for _, _, rpm in session.esc_samples for r in rpm]
    assert measured == pytest.approx(speeds, abs=0.5 / ESC_RPM_PER_SPEED_UNIT)
    session.decode(odometry)  # a state alone has no ESC samples
    assert session.esc_samples == ()


def test_the_sim_sends_esc_only_when_its_plant_models_motors():
    paper = RigidBodyPlant(airframe.paper(), initial_state())
    realistic = RigidBodyPlant(airframe.realistic(), initial_state())
    assert not paper.models_motors and realistic.models_motors


# -- the actuator monitor ---------------------------------------------------------------------


def test_a_stopped_rotor_is_reported_once_by_name_and_the_motors_turn_unhealthy():
    af = airframe.realistic()
    log = Texts()
    monitor = ActuatorMonitor(af, log.notify, log.event)
    hover = [7.2] * 12

    def measured(rotor: int, t_s: float) -> float:
        """Rotor 11 stops at 0.1 s and spins down through the airframe's lag."""
        stopped = rotor == 11 and t_s > 0.1
        return 7.2 * math.exp(-(t_s - 0.1) / af.motor_time_constant_s) if stopped else 7.2

    newly: list[int] = []
    for k in range(200):
        t_us = k * 1000
        if k % 10 == 0:
            for index in (0, 4, 8):
                rpm = [round(ESC_RPM_PER_SPEED_UNIT * measured(index + j + 1, k * DT_S)) for j in range(4)]
                newly += monitor.on_esc(t_us, t_us, index, rpm)
        monitor.on_step(t_us * 1e-6, hover, None)
    assert newly == [11] and monitor.failed == {11} and not monitor.healthy
    critical = [text for severity, text in log.texts if severity == M.MAV_SEVERITY_CRITICAL]
    assert len(critical) == 1 and critical[0].startswith("rotor 11 failed")
    (event,) = [e for e in log.events if e["type"] == "rotor_failure"]
    assert event["rotor"] == 11 and 0.1 < float(str(event["time_s"])) <= 0.15  # within 50 ms


def test_stale_or_misindexed_esc_samples_are_ignored():
    monitor = ActuatorMonitor(airframe.realistic(), print, print)
    assert monitor.on_esc(1_000_000, 800_000, 0, [0, 0, 0, 0]) == []  # 200 ms old
    assert monitor.on_esc(1_000_000, 1_000_000, 2, [0, 0, 0, 0]) == []  # not 0, 4 or 8
    assert monitor.on_esc(1_000_000, 1_001_000, 0, [0, 0, 0, 0]) == []  # from the future
    assert monitor.esc_ignored == 3 and monitor.healthy


def steps(monitor: ActuatorMonitor, pattern: list[bool], start_s: float = 0.0) -> float:
    t = start_s
    for saturated in pattern:
        monitor.on_step(t, (5.0,) * 12, output(saturated))
        t += DT_S
    return t


def test_saturation_is_sustained_after_a_tenth_of_a_second_and_over_after_two_tenths():
    log = Texts()
    monitor = ActuatorMonitor(airframe.realistic(), log.notify, log.event)
    n = round(SATURATION_SUSTAINED_S / DT_S)
    t = steps(monitor, [True] * (n - 1))
    assert not monitor.saturation_sustained and monitor.healthy
    t = steps(monitor, [True] * 2, t)
    assert monitor.saturation_sustained and not monitor.healthy
    assert log.texts[-1][0] == M.MAV_SEVERITY_WARNING and "short by 20.0 N, 0.0 N m" in log.texts[-1][1]
    t = steps(monitor, [False] * (2 * n - 2), t)
    assert monitor.saturation_sustained  # 0.2 s without saturation: not yet empty
    steps(monitor, [False] * 3, t)
    assert not monitor.saturation_sustained and monitor.healthy
    assert [e["sustained"] for e in log.events] == [True, False]


@pytest.mark.parametrize("share, sustained", [(0.30, False), (0.40, True)])
def test_intermittent_saturation_counts_above_a_third_of_the_steps(share, sustained):
    monitor = ActuatorMonitor(airframe.realistic(), print, print)
    pattern = [(k * share) % 1.0 + share > 1.0 - 1e-9 for k in range(3000)]  # evenly spread
    assert abs(sum(pattern) / len(pattern) - share) < 0.01
    steps(monitor, pattern)
    assert monitor.saturation_sustained is sustained


# -- re-orientation --------------------------------------------------------------------------


def test_without_a_failure_the_gate_returns_the_target_itself():
    gate = HoverReorientation(airframe.realistic(), 0.05, print)
    q = (0.5, 0.5, 0.5, 0.5)
    assert gate.gate(q) is q


def test_rotor_11_lost_level_becomes_the_nearest_attitude_that_hovers_with_margin():
    """The gated attitude hovers with the margin by the linear program over Γ₀'s remaining
    columns (an independent computation), is as near as nearest_hover_attitude says, and is
    told once however often the target comes."""
    af = airframe.realistic()
    log = Texts()
    gate = HoverReorientation(af, 0.05, log.notify)
    gate.set_failed({11})
    assert hover_margin_lp(af, body_up(IDENTITY), {11}) < 0.0  # level cannot hover
    chosen = gate.gate(IDENTITY)
    assert hover_margin_lp(af, body_up(chosen), {11}) == pytest.approx(0.05, abs=1e-6)
    nearest = nearest_hover_attitude(af, IDENTITY, {11}, 0.05)
    assert nearest is not None and angle_between(chosen, IDENTITY) == pytest.approx(
        nearest.angle_rad, abs=1e-9
    )
    for _ in range(100):
        assert gate.gate(IDENTITY) == chosen
    assert len(log.texts) == 1 and "re-oriented by 135.7 deg" in log.texts[0][1]


def test_an_airframe_without_the_wanted_margin_gets_nine_tenths_of_its_best():
    """Paper airframe, rotor 11 lost: the best margin of any attitude is upside down's, 0.0208
    by the LP; the gate asks for 90 % of it instead of the unreachable 0.05."""
    af = airframe.paper()
    gate = HoverReorientation(af, 0.05, print)
    gate.set_failed({11})
    best = hover_margin_lp(af, (0.0, 0.0, -1.0), {11})
    assert best == pytest.approx(0.0208, abs=1e-4)
    assert gate.margin == pytest.approx(BEST_MARGIN_SHARE * best, rel=1e-3)
    chosen = gate.gate(IDENTITY)
    assert hover_margin_lp(af, body_up(chosen), {11}) == pytest.approx(gate.margin, abs=1e-6)


def test_a_target_that_still_hovers_is_kept():
    af = airframe.realistic()
    gate = HoverReorientation(af, 0.05, print)
    gate.set_failed({9})  # level keeps a margin of 0.074
    assert gate.gate(IDENTITY) == IDENTITY


def test_the_reference_flies_the_gated_target_and_drops_rates_the_gate_changed():
    af = airframe.realistic()
    ref = PoseReferenceGenerator(3, 1.0, 1.0, DT_S, REST)
    gate = HoverReorientation(af, 0.05, print)
    ref.attitude_gate = gate.gate
    ref.set_attitude_with_rates(IDENTITY, (0.0, 0.0, 0.3))
    gate.set_failed({11})
    ref.reapply_attitude_target()
    for _ in range(6000):
        current = ref.step()
    assert angle_between(current.q_d, gate.gate(IDENTITY)) < 1e-6  # held, not turning
    assert current.omega_d_radps == pytest.approx(ZERO3, abs=1e-6)


# -- telemetry -----------------------------------------------------------------------------


@pytest.mark.parametrize("healthy", [True, False])
def test_sys_status_motor_outputs_health_follows_the_monitor(healthy):
    ref = PoseReferenceGenerator(3, 1.0, 1.0, DT_S, REST)
    commander = Commander(Parameters(), ref, lambda s, t: None)
    tel = TelemetryStreams(commander, (0.0, 0.0, 0.0), lambda: True, lambda: healthy)
    msg = tel.sys_status(VehicleSnapshot(state=list(REST), counters={}))
    bit = M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert msg.onboard_control_sensors_present & bit and msg.onboard_control_sensors_enabled & bit
    assert bool(msg.onboard_control_sensors_health & bit) is healthy


def test_actuator_output_status_reports_the_allocated_speeds_within_the_limit():
    """ACTUATOR_OUTPUT_STATUS carries the speeds the allocator made, never above Ω_max."""
    from fofro_fc.control import PoseController, paper_attitude_gains, paper_position_gains
    from fofro_fc.reference import Reference

    af = airframe.realistic()
    ctl = PoseController(af, paper_attitude_gains(), paper_position_gains(), DT_S)
    ref = PoseReferenceGenerator(3, 1.0, 1.0, DT_S, REST)
    tel = TelemetryStreams(Commander(Parameters(), ref, lambda s, t: None), (0.0, 0.0, 0.0), lambda: True)
    far = Reference((50.0, -40.0, 30.0), ZERO3, (9.0, 9.0, 9.0), (0.0, 1.0, 0.0, 0.0), (3.0, 0.0, 0.0), ZERO3)
    out = ctl.update(list(REST), far)
    assert out.saturated
    msg = tel.actuator_output_status(VehicleSnapshot(state=list(REST), output=out))
    assert np.max(msg.actuator[:12]) <= af.omega_max
    assert list(msg.actuator[:12]) == pytest.approx(list(out.rotor_speeds), rel=1e-6)  # float32
