"""`fofro sim`'s fault and realism options (issue 10): bad values refused, the start line, and
the degraded state on the wire."""

from __future__ import annotations

import math
import select
import signal
import socket
import subprocess
import threading

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fofro_core import airframe
from sim_bridge.plant import Disturbances, RigidBodyPlant, initial_state
from sim_bridge.sensing import StateNoise, StateReport
from sim_bridge.server import SimServer, open_socket

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("args, names", [
    (["--fail-rotor", "13@5"], "13"), (["--fail-rotor", "0@5"], "rotor 0"), (["--fail-rotor", "11@-1"], "-1"),
    (["--fail-rotor", "11@nan"], "nan"), (["--fail-rotor", "11"], "'11'"), (["--fail-rotor", "x@1"], "'x'"),
    (["--fail-rotor", "1@1", "--fail-rotor", "12@inf"], "inf"),
    (["--wind", "1,2"], "'1,2'"), (["--wind", "1,nan,2"], "1,nan,2"),
    (["--turbulence", "violent"], "'violent'"),
    (["--seed", "x"], "'x'"), (["--mismatch", "wingspan=+3%"], "'wingspan'"),
    (["--mismatch", "mass=-100%"], "mass=-100%"), (["--mismatch", "Jxx=-90%"], "Jxx=-90%"),
    (["--state-noise", "pos=-1"], "'pos=-1'"), (["--state-noise", "vel=1"], "'vel=1'"),
    (["--state-delay-ms", "2.5"], "2.5"), (["--state-delay-ms", "-1"], "-1"),
    (["--state-delay-ms", "nan"], "nan"), (["--wind", "1,0,0", "--no-drag"], "--wind"),
    (["--turbulence", "light", "--no-disturbances"], "--turbulence"),
])  # fmt: skip
def test_bad_values_exit_2_naming_the_value(args, names, fofro):
    res = fofro("sim", *args)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert "error" in last and names in last, res.stderr


def test_start_line_names_every_fault(fofro):
    proc = fofro.popen(
        "sim", "--port", "0", "--airframe", "realistic",
        "--fail-rotor", "11@5", "--fail-rotor", "3@7.5", "--wind", "1,2,0", "--turbulence", "light",
        "--seed", "4", "--mismatch", "mass=+10%", "--state-noise", "pos=0.01,att=0.2",
        "--state-delay-ms", "3",
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        ready, _, _ = select.select([proc.stderr], [], [], 60.0)  # a hung sim, not a slow start
        assert ready, "no start line"
        line = proc.stderr.readline()  # type: ignore[union-attr]  # started with stderr=PIPE
        for part in ("fofro-realistic (mass=+10%)", "rotor 11 fails at 5 s", "rotor 3 fails at 7.5 s",
                     "wind 1,2,0 m/s NED", "light turbulence (seed 4)", "state noise 0.01 m, 0.2°",
                     "state delay 3 ms"):  # fmt: skip
            assert part in line, line
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def run_free_fall(report: StateReport | None, steps: int) -> list[mavlink2.MAVLink_odometry_message]:
    """A sim in lockstep with rotors off and no drag, served in a thread to a peer on loopback."""
    af = airframe.paper()
    plant = RigidBodyPlant(af, initial_state((0.0, 0.0, 100.0)), Disturbances.none())
    server = SimServer(plant, open_socket(0), duration_s=steps * plant.dt_s, state_report=report)
    port = server.sock.getsockname()[1]
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(5.0)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    received = []
    try:
        peer.sendto(mav.heartbeat_encode(mavlink2.MAV_TYPE_DODECAROTOR, mavlink2.MAV_AUTOPILOT_GENERIC,
                                         0, 0, 0).pack(mav), ("127.0.0.1", port))  # fmt: skip
        while len(received) < steps:
            msg = mav.decode(bytearray(peer.recvfrom(2048)[0]))
            if received and msg.time_usec == received[-1].time_usec:
                continue  # a resend
            received.append(msg)
            controls = [0.0] * 16
            peer.sendto(mav.hil_actuator_controls_encode(msg.time_usec, controls, 0, 1).pack(mav),
                        ("127.0.0.1", port))  # fmt: skip
    finally:
        server.stop()
        thread.join(5.0)
        server.close()
        peer.close()
    return received


def test_state_delay_reaches_the_wire():
    """Free fall from 100 m: the ODOMETRY stamped k ms reports the height of k − 5 ms,
    100 − g t²/2 (RK4 is exact for it), as NED D = −Z."""
    g = airframe.paper().gravity_mps2
    msgs = run_free_fall(StateReport(delay_steps=5), 120)
    for k, msg in enumerate(msgs):
        assert msg.time_usec == 1000 * k  # stamped now
        t = max(0, k - 5) * 0.001
        assert msg.z == pytest.approx(-(100.0 - 0.5 * g * t * t), rel=1e-7)  # float32 on the wire
    # Not the current state: at 120 ms the 5 ms delay is 5.6 mm of fall.
    now = 0.119
    assert abs(msgs[-1].z + (100.0 - 0.5 * g * now * now)) > 5e-3


def test_state_noise_reaches_the_wire():
    g = airframe.paper().gravity_mps2
    msgs = run_free_fall(StateReport(StateNoise(pos_m=0.05), seed=2), 200)
    errors = [msg.z + (100.0 - 0.5 * g * (0.001 * k) ** 2) for k, msg in enumerate(msgs)]
    spread = math.sqrt(sum(e * e for e in errors) / len(errors))
    # 200 draws: the sample RMS of N(0, 0.05²) is within 5 standard errors (1/√(2n)) of 0.05.
    assert spread == pytest.approx(0.05, rel=5.0 / math.sqrt(400))
