"""Interop: MAVProxy, headless, as a real process driven through its stdin.

MAVProxy connects, shows the vehicle's mode and armed state, fetches the full parameter
list over the PARAM protocol, sets a parameter and arms. An independent pymavlink peer on
the FC's own GCS socket confirms the arming and the parameter change from the vehicle side.

Headless notes (MAVProxy 1.8.x): no ``--console``/``--map`` and no DISPLAY are needed. With
``--daemon``/``--non-interactive`` MAVProxy ignores stdin, so it runs interactively with a
pipe for stdin; closing the pipe (EOF) ends its input loop, SIGTERM alone does not. The module
list leaves out ``ftp`` (the FC has no MAVLink FTP; MAVProxy would wait for the FTP fetch to time
out before falling back to PARAM_REQUEST_LIST); the mission module is tested on its own
(test_interop_mavproxy_mission.py).

The stack runs in real time, as a vehicle does for a ground station. In lockstep the FC sends
its 50-Hz telemetry 5-9× faster, 1500-2500 datagrams a second, and MAVProxy reads them in one
Python thread through a default 208 KiB socket buffer (about 300 of these small datagrams):
whenever a busy machine holds MAVProxy off the CPU for a tenth of a second the kernel drops
datagrams at its socket (seen: 334 in one run with both cores busy), and MAVProxy sends
``arm`` once and never again, so a dropped COMMAND_ACK was the "no ACK in 10 s" flake. At 1×
the same buffer holds a second of telemetry. The waits are generous failure detectors (a
loaded machine may take seconds just to start MAVProxy), and a failure reports the socket's
drop counter, so a loss can never pass for a missing answer again.
"""

from __future__ import annotations

import os
import queue
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from fofro_core.modes import FlightMode
from fofro_fc.params import SPECS

pytestmark = pytest.mark.timeout(300)
WAIT_S = 60.0  # for any one expected line or message: a hung peer, not a slow one

M = mavutil.mavlink
MODULES = "param,arm,mode,misc,cmdlong"
HOLD = FlightMode.HOLD.custom_mode


class MavProxy:
    """``mavproxy.py`` as a child process: commands on stdin, output lines in a queue."""

    def __init__(self, master: str, state_dir: Path, modules: str = MODULES) -> None:
        self.port = int(master.rsplit(":", 1)[1])  # the UDP port MAVProxy listens on (udpin:)
        exe = Path(sys.executable).with_name("mavproxy.py")
        cmd = [str(exe) if exe.exists() else "mavproxy.py", f"--master={master}",
               f"--state-basedir={state_dir}", f"--default-modules={modules}",
               "--source-system=255", "--source-component=190"]  # fmt: skip
        env = dict(os.environ, PYTHONUNBUFFERED="1", HOME=str(state_dir))  # no ~/.mavinit.scr
        env.pop("DISPLAY", None)
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, cwd=state_dir, start_new_session=True,
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        self.transcript: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.transcript.append(f">>> {command}")
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = WAIT_S) -> re.Match[str]:
        """The first new output line matching ``pattern`` (a regex), within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        regex = re.compile(pattern)
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=min(left, 0.2))
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            self.transcript.append(line)
            if match := regex.search(line):
                return match
        tail = "\n".join(self.transcript[-40:])
        pytest.fail(
            f"MAVProxy did not print /{pattern}/ within {timeout_s} s (exit code {self.proc.poll()}, "
            f"{udp_drops(self.port)} datagrams dropped at its socket); its output:\n{tail}"
        )

    def stop(self) -> int:
        """EOF on stdin ends MAVProxy's input loop; SIGTERM, then SIGKILL, by PID if it lingers."""
        proc = self.proc
        if proc.poll() is None:
            try:
                proc.send_signal(15)
                proc.stdin.close()  # type: ignore[union-attr]  # started with stdin=PIPE
            except (BrokenPipeError, OSError):
                pass
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        return proc.returncode


def udp_drops(port: int) -> int | str:
    """Datagrams the kernel dropped at the loopback UDP socket bound to ``port`` (Linux)."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return "unknown"
    counts = [int(f[-1]) for f in map(str.split, lines) if f[1].endswith(f":{port:04X}")]
    return sum(counts) if counts else "unknown"


class Peer:
    """An independent pymavlink peer on the FC's GCS socket (the FC answers every peer).

    A thread reads all the time, through a 4 MiB socket buffer, so that no datagram is dropped
    while the test waits for MAVProxy.
    """

    KINDS = ("HEARTBEAT", "PARAM_VALUE", "COMMAND_ACK", "STATUSTEXT")

    def __init__(self, port: int) -> None:
        self.mav = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=254, source_component=191
        )
        self.mav.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.messages: queue.Queue[object] = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hello = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hello:  # keeps the FC sending to us
                next_hello = time.monotonic() + 1.0
                self.mav.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = self.mav.recv_match(type=list(self.KINDS), blocking=True, timeout=0.1)  # list, not tuple
            if msg is not None and msg.get_srcSystem() == 1:
                self.messages.put(msg)

    def wait(self, predicate, timeout_s: float = WAIT_S):
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = self.messages.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            if predicate(msg):
                return msg
        pytest.fail(f"the independent peer did not see it within {timeout_s} s")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.mav.close()


def _is(kind: str):
    return lambda m: m.get_type() == kind


@pytest.mark.sitl_speed("1")
def test_mavproxy_headless_sees_fetches_params_and_arms(sitl_stack, tmp_path):
    stack, gcs_port = sitl_stack
    peer = Peer(stack.gcs_bind_port)
    mavproxy = MavProxy(f"udpin:127.0.0.1:{gcs_port}", tmp_path)
    try:
        hb = peer.wait(_is("HEARTBEAT"))
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == HOLD

        # Connect: MAVProxy detects vehicle 1:1 and shows its mode. Autopilot GENERIC has no
        # mode names in MAVProxy, so its prompt carries the raw custom_mode: PX4's HOLD.
        mavproxy.expect(r"Detected vehicle 1:1")
        mavproxy.expect(rf"Mode\({HOLD}\)>")
        mavproxy.send("status HEARTBEAT")
        m = mavproxy.expect(
            r"HEARTBEAT \{type : (\d+), autopilot : (\d+), base_mode : (\d+), "
            r"custom_mode : (\d+)"
        )
        assert [int(g) for g in m.groups()] == [
            M.MAV_TYPE_DODECAROTOR,
            M.MAV_AUTOPILOT_GENERIC,
            M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            HOLD,
        ]

        # The full parameter list over the PARAM protocol, then saved and read back.
        mavproxy.send("param fetch")
        mavproxy.expect(r"Requested parameter list$")
        m = mavproxy.expect(r"Received (\d+) parameters$")
        assert int(m.group(1)) == len(SPECS)
        saved = tmp_path / "fofro.parm"
        mavproxy.send(f"param save {saved}")
        mavproxy.expect(rf"Saved {len(SPECS)} parameters to {re.escape(str(saved))}$")
        values = dict(line.split() for line in saved.read_text().splitlines() if line.strip())
        assert {name: float(v) for name, v in values.items()} == pytest.approx(
            {spec.name: float(spec.default) for spec in SPECS}
        )
        mavproxy.send("param show MIS_TAKEOFF_ALT")
        mavproxy.expect(r"MIS_TAKEOFF_ALT\s+2\.5")

        # A parameter change from MAVProxy reaches the vehicle: every peer hears the new value.
        mavproxy.send("param set MIS_TAKEOFF_ALT 3.5")
        value = peer.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT")
        assert value.param_value == pytest.approx(3.5) and value.param_type == M.MAV_PARAM_TYPE_REAL32
        assert (value.param_count, value.param_index) == (
            len(SPECS),
            [s.name for s in SPECS].index("MIS_TAKEOFF_ALT"),
        )

        # Arm: the FC's ACK, its STATUSTEXT, MAVProxy's armed notice, and the vehicle's heartbeat.
        mavproxy.send("arm throttle")
        mavproxy.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mavproxy.expect(r"(^|> )ARMED$")
        hb = peer.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.custom_mode == HOLD and hb.system_status == M.MAV_STATE_ACTIVE
        mavproxy.send("status HEARTBEAT")
        m = mavproxy.expect(r"HEARTBEAT \{type : 29, autopilot : 0, base_mode : (\d+)")
        assert int(m.group(1)) & M.MAV_MODE_FLAG_SAFETY_ARMED

        # And disarm again (on the ground, so no force needed).
        mavproxy.send("disarm")
        mavproxy.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        peer.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert mavproxy.proc.poll() is None, "MAVProxy exited early"
    finally:
        mavproxy.stop()
        peer.close()
