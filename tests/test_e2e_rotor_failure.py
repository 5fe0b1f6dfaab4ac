"""Issue 10's rotor failures end to end: real `fofro sim` and `fofro fc` processes in lockstep on
fofro-realistic, level hover at 5 m in OFFBOARD, a rotor stopped by the sim at a vehicle time.

Rotor 11 is the hard case: without it no body +z lift can be made without yaw torque, so level
hover is infeasible (margin -0.094 by the LP) and the FC must re-orient (to 135.7°, the nearest
attitude with FD_HOVER_MARGIN = 0.05, where rotor 9 keeps 5 % of its speed² range above idle).
On the paper airframe the best any attitude keeps is 0.021 (upside down), so the test flies the
realistic one, whose limit, idle and lag are what the FC has to live with anyway. Rotor 9 is
not needed for level hover: the FC excludes it and stays put.
"""

from __future__ import annotations

import json
import math
import re
import signal
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from fofro.stack import Stack, free_udp_port
from fofro_core import airframe, frames
from fofro_core.quaternion import angle_between
from fofro_fc.recording import Kind
from ground.client import GroundClient
from logs.actuator_plot import ACTUATOR_PNG, esc_speeds, plot_actuators
from logs.mcap_log import read_log
from logs.plot import step_table
from logs.replay import replay
from sim_bridge.contact import ContactModel

pytestmark = pytest.mark.timeout(240)

AF = airframe.realistic()
HOVER_NED = (0.0, 0.0, -5.0)
FAIL_AT_S = 8.0  # vehicle time; the climb to the hover must be done by then, however long connecting took
WATCH_S = 8.0  # after the failure
MOTOR_OUTPUTS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


def test_rotor_11_fails_the_fc_re_orients_and_holds_position(tmp_path: Path) -> None:
    gcs = free_udp_port()
    stats = tmp_path / "sim-stats.json"
    stack = Stack(
        speed="max",
        gcs_outputs=(f"127.0.0.1:{gcs}",),
        log_dir=str(tmp_path),
        extra_sim_args=(
            "--airframe",
            "realistic",
            "--fail-rotor",
            f"11@{FAIL_AT_S:g}",
            "--stats",
            str(stats),
        ),
        extra_fc_args=("--airframe", "realistic"),
    )
    samples: list[tuple[float, tuple[float, float, float], tuple[float, float, float, float]]] = []
    peak_output = [0.0]
    motor_health: list[bool] = []
    stack.start()
    try:
        client = GroundClient.connect(f"udpin:127.0.0.1:{gcs}", heartbeat_timeout_s=20.0)
        client.wait_until(lambda t: t.position_ned_m is not None, 5.0, what="first state")
        client.arm()
        client.goto_ned(*HOVER_NED, tolerance_m=0.02, timeout_s=FAIL_AT_S)
        seen = {"LOCAL_POSITION_NED": -1, "ACTUATOR_OUTPUT_STATUS": -1}

        def watch(tel) -> bool:
            pos, att = tel.get("LOCAL_POSITION_NED"), tel.get("ATTITUDE_QUATERNION")
            if pos is not None and att is not None and pos.time_boot_ms != seen["LOCAL_POSITION_NED"]:
                seen["LOCAL_POSITION_NED"] = pos.time_boot_ms
                q = (att.q1, att.q2, att.q3, att.q4)
                samples.append((pos.time_boot_ms * 1e-3, (pos.x, pos.y, pos.z), q))
            out = tel.get("ACTUATOR_OUTPUT_STATUS")
            if out is not None and out.time_usec != seen["ACTUATOR_OUTPUT_STATUS"]:
                seen["ACTUATOR_OUTPUT_STATUS"] = out.time_usec
                peak_output[0] = max(peak_output[0], max(out.actuator[:12]))
            status = tel.get("SYS_STATUS")
            if status is not None:
                motor_health.append(bool(status.onboard_control_sensors_health & MOTOR_OUTPUTS))
            return (tel.vehicle_time_s or 0.0) >= FAIL_AT_S + WATCH_S

        client.wait_until(watch, FAIL_AT_S + WATCH_S + 5.0, what="the flight after the failure")
        texts = [s.text for s in client.statustexts()]
        target = client.latest("ATTITUDE_TARGET")
        client.close()
    finally:
        failed = stack.failed()
        codes = stack.stop()
    assert not failed and all(code in (0, -signal.SIGTERM) for code in codes.values()), (failed, codes)

    # Never below 3.5 m, hull never on the ground, back within 0.5 m within 5 s.
    after = [(t, p, q) for t, p, q in samples if t >= FAIL_AT_S]
    assert after and after[-1][0] >= FAIL_AT_S + WATCH_S - 0.1
    lowest = min(-p[2] for _, p, _ in after)
    assert lowest > -HOVER_NED[2] - 1.5
    contact = ContactModel.for_airframe(AF)
    for _, p, q in after:
        enu_z = -p[2]
        assert contact.lowest_point_m(enu_z, frames.quat_ned_frd_to_enu_flu(q)) > 0.0
    far = [t for t, p, _ in after if math.dist(p, HOVER_NED) > 0.5]
    assert far and max(far) < FAIL_AT_S + 5.0, f"last > 0.5 m at {max(far) if far else None}"
    assert all(math.dist(p, HOVER_NED) <= 0.5 for t, p, _ in after if t >= FAIL_AT_S + 5.0)

    # The ground station is told: the rotor by name, the attitude taken, the motor health bit.
    assert any(t.startswith("rotor 11 failed") for t in texts), texts
    told = [re.search(r"re-oriented by ([0-9.]+) deg", t) for t in texts]
    angles = [float(m.group(1)) for m in told if m is not None]
    assert len(angles) == 1 and angles[0] == pytest.approx(135.7, abs=0.5), "\n".join(texts)
    assert motor_health[0] and not motor_health[-1]
    level = frames.quat_enu_flu_to_ned_frd((1.0, 0.0, 0.0, 0.0))  # the attitude it armed in
    q_target = (target.q[0], target.q[1], target.q[2], target.q[3])
    assert math.degrees(angle_between(q_target, level)) == pytest.approx(135.7, abs=0.5)
    assert peak_output[0] <= AF.omega_max  # ACTUATOR_OUTPUT_STATUS

    # The log: detected within 50 ms, every command and every measured speed within Ω_max, the
    # sim never saw a command above full scale, and the flight replays bit for bit.
    (log_path,) = tmp_path.glob("fofro-*.mcap")
    log = read_log(log_path)
    events = [json.loads(r.payload) for r in log.of(Kind.EVENT)]
    (failure,) = [e for e in events if e["type"] == "rotor_failure"]
    assert failure["rotor"] == 11 and 0.0 < failure["time_s"] - FAIL_AT_S <= 0.050
    table = step_table(log.records)
    assert table.rotor_speeds().max() <= AF.omega_max
    assert table.col("Omega_11")[table.t_s > failure["time_s"]].max() == 0.0  # excluded
    assert table.col("saturated").any()
    esc_t, esc = esc_speeds(log)
    assert np.nanmax(esc) <= AF.omega_max and np.median(np.diff(esc_t)) == pytest.approx(0.01)  # 100 Hz
    assert json.loads(stats.read_text())["saturated"] == 0
    assert [p.name for p in plot_actuators(log, tmp_path / "plots")] == [ACTUATOR_PNG]
    result = replay(log)
    assert result.identical, result.divergence


def test_rotor_9_fails_in_level_hover_and_the_position_stays_within_5_cm(tmp_path: Path, fofro) -> None:
    """Through the command line: `fofro sitl --mission hover` with the failure passed on."""
    summary = tmp_path / "hover.json"
    done = fofro(
        "sitl", "--mission", "hover", "--speed", "max", "--no-log",
        "--airframe", "realistic", "--fail-rotor", "9@4", "--duration", "6", "--out", str(summary),
        "--sim-port", str(free_udp_port()), "--gcs-bind-port", str(free_udp_port()),
        "--gcs-out", f"127.0.0.1:{free_udp_port()}",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(summary.read_text())
    assert result["vehicle_time_start_s"] < 4.0  # the hold began before the failure
    assert result["position_error_m"]["max"] <= 0.05
    assert any(t.startswith("rotor 9 failed") for t in result["statustexts"])
    assert not any("re-oriented" in t for t in result["statustexts"])
