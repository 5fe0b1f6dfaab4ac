"""Processes that fail safe and tell (issue 7): a dead logger, a killed ``fofro sitl``.

Real processes on loopback: ``fofro sitl`` started as a subprocess, its children found through
/proc, and killed with real signals. Every test cleans up by PID, whatever happens.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as M

from fofro.stack import Stack, free_udp_port
from fofro_core.wire import HIL_ACTUATOR_CONTROLS
from fofro_fc.recording import Kind
from ground.client import GroundClient
from logs.mcap_log import read_log

pytestmark = [
    pytest.mark.timeout(120),
    pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="/proc"),
]


def _parent_and_state(pid: int) -> tuple[int, str] | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # the command name may hold spaces
    return int(fields[1]), fields[0]


def alive(pid: int) -> bool:
    """Running (a zombie has exited: only its parent has not collected it yet)."""
    info = _parent_and_state(pid)
    return info is not None and info[1] != "Z"


def _children(parent: int) -> dict[int, list[str]]:
    """Living children of ``parent``: PID → argument vector."""
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            info = _parent_and_state(int(entry.name))
            if info is not None and info[0] == parent and info[1] != "Z":
                with contextlib.suppress(OSError):
                    found[int(entry.name)] = (entry / "cmdline").read_bytes().decode().split("\0")[:-1]
    return found


def _sitl_parts(sitl_pid: int) -> dict[str, int]:
    """The running parts of one ``fofro sitl``: its children ``python -m fofro sim|fc`` and the
    FC's child ``python -m logs.sink``. Matched on the whole argument, and only among the
    right parent's children, because a process forked but not yet exec'ed carries its parent's
    command line: the FC's short-lived ``git rev-parse`` child once passed for the FC itself."""
    found = {}
    for pid, argv in _children(sitl_pid).items():
        if argv[1:3] == ["-m", "fofro"] and argv[3:4] in (["sim"], ["fc"]):
            found[argv[3]] = pid
    if "fc" in found:
        for pid, argv in _children(found["fc"]).items():
            if argv[1:3] == ["-m", "logs.sink"]:
                found["logger"] = pid
    return found


def wait_for(predicate, timeout_s: float, poll_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


@contextlib.contextmanager
def sitl(fofro, *args: str, log_dir: Path) -> Iterator[tuple[subprocess.Popen[str], int, dict[str, int]]]:
    """``fofro sitl`` on free ports; yields it, its telemetry port and the PIDs of its parts
    (sim, fc, logger) once all three run. Kills whatever is left by PID on the way out."""
    gcs_port = free_udp_port()
    proc = fofro.popen(
        "sitl", *args, "--log-dir", str(log_dir),
        "--sim-port", str(free_udp_port()), "--gcs-bind-port", str(free_udp_port()),
        "--gcs-out", f"127.0.0.1:{gcs_port}", stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    parts: dict[str, int] = {}
    try:

        def all_started() -> bool:
            parts.update(_sitl_parts(proc.pid))
            return len(parts) == 3

        assert wait_for(all_started, 30.0), f"sitl parts did not start: {parts}"
        yield proc, gcs_port, dict(parts)
    finally:
        for pid in [proc.pid, *parts.values()]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        proc.wait(10)
        assert proc.stderr is not None
        proc.stderr.close()


def test_sigkill_of_sitl_takes_sim_fc_and_logger_along_within_1_s(tmp_path: Path, fofro) -> None:
    """Before: sim, FC and logger kept running, orphaned, after ``kill -9`` of fofro sitl."""
    with sitl(fofro, "--speed", "max", log_dir=tmp_path) as (proc, gcs_port, parts):
        with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as client:
            client.wait_vehicle_time(0.5)  # flying: the log has something in it
        assert wait_for(lambda: any(tmp_path.glob("fofro-*.mcap")), 20.0), "the logger never started"
        os.kill(proc.pid, signal.SIGKILL)
        gone = wait_for(lambda: not any(alive(pid) for pid in parts.values()), 1.0, poll_s=0.01)
        survivors = {name: pid for name, pid in parts.items() if alive(pid)}
        assert gone, f"still running 1 s after kill -9 of fofro sitl: {survivors}"
    # The FC stopped on SIGTERM, so it closed its log and the logger finished the file.
    (log,) = tmp_path.glob("fofro-*.mcap")
    flight = read_log(log)
    assert flight.truncated is None and flight.records


def _logging_bits(client: GroundClient) -> tuple[bool, bool]:
    """MAV_SYS_STATUS_LOGGING in the next SYS_STATUS: (present and enabled, healthy)."""
    with client.subscribe("SYS_STATUS") as inbox:
        status = inbox.get(timeout=10.0)
    bit = M.MAV_SYS_STATUS_LOGGING
    present = bool(status.onboard_control_sensors_present & status.onboard_control_sensors_enabled & bit)
    return present, bool(status.onboard_control_sensors_health & bit)


def test_dead_logger_leaves_the_fc_flying_and_the_run_failed(tmp_path: Path, fofro) -> None:
    """Before: kill -9 of logs.sink made the FC exit by itself with code 0 (BrokenPipeError)."""
    with sitl(fofro, "--speed", "max", log_dir=tmp_path) as (proc, gcs_port, parts):
        with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as client:
            client.wait_vehicle_time(0.5)
            assert wait_for(lambda: any(tmp_path.glob("fofro-*.mcap")), 20.0), "the logger never started"
            (log,) = tmp_path.glob("fofro-*.mcap")
            assert _logging_bits(client) == (True, True)  # present, healthy
            with client.subscribe("STATUSTEXT") as inbox:
                os.kill(parts["logger"], signal.SIGKILL)
                told = inbox.get(timeout=10.0).text
                client.wait_vehicle_time(3.0)  # the FC flies on without its logger
                later = [inbox.get().text for _ in range(inbox.qsize())]
            assert told == f"logging stopped: logger process {parts['logger']} died: log {log} ends here"
            assert not any(text.startswith("logging stopped") for text in later), later  # once
            assert _logging_bits(client) == (True, False)  # present, not healthy
            assert alive(parts["fc"]) and alive(parts["sim"])
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 1
        assert proc.stderr is not None
        err = proc.stderr.read()
    logger = parts["logger"]
    assert f"fofro fc: logger process {logger} was killed by SIGKILL: log {log} ends early, " in err, err
    assert "fofro sitl: part failed: fc exited with 1" in err, err


def test_logger_follows_a_killed_fc_within_1_s_and_sitl_names_the_fc(tmp_path: Path, fofro) -> None:
    with sitl(fofro, "--speed", "max", log_dir=tmp_path) as (proc, _gcs_port, parts):
        os.kill(parts["fc"], signal.SIGKILL)
        assert wait_for(lambda: not alive(parts["logger"]), 1.0, poll_s=0.01), "logger outlived the FC"
        assert proc.wait(15) == 1
        assert proc.stderr is not None
        err = proc.stderr.read()
    assert f"fofro sitl: part failed: fc exited with {-signal.SIGKILL}" in err, err


# Loaded by every Python process that has its directory on PYTHONPATH (site imports it at
# start): in `fofro fc` alone it makes the controller raise while the fault file exists.
_INJECT_CONTROL_FAULT = """
import os, sys
if sys.argv[1:2] == ["fc"]:
    from fofro_fc import control

    _update = control.PoseController.update
    _flag = os.environ["FOFRO_TEST_CONTROL_FAULT"]

    def update(self, state, reference):
        if os.path.exists(_flag):
            raise RuntimeError("injected controller fault")
        return _update(self, state, reference)

    control.PoseController.update = update
"""


def test_exception_in_a_control_step_answers_it_with_zero_rotors_and_disarms(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Before: the step was dropped; the sim resent the state, the FC answered with the
    previous step's frame, the sim refused it as stale, and lockstep stalled for good."""
    inject, fault, log_dir = tmp_path / "inject", tmp_path / "fault", tmp_path / "logs"
    inject.mkdir()
    (inject / "sitecustomize.py").write_text(_INJECT_CONTROL_FAULT)
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(filter(None, [str(inject), os.environ.get("PYTHONPATH")]))
    )
    monkeypatch.setenv("FOFRO_TEST_CONTROL_FAULT", str(fault))
    gcs_port = free_udp_port()
    stack = Stack(
        speed="max",
        gcs_outputs=(f"127.0.0.1:{gcs_port}",),
        log_dir=str(log_dir),
        extra_sim_args=("--duplicate", "on"),
    ).start()
    try:
        with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as client:
            client.wait_until(lambda t: t.position_ned_m is not None, 10.0, what="first state")
            client.arm()
            client.wait_until(lambda t: t.armed is True, 5.0, what="armed in telemetry")
            with client.subscribe("STATUSTEXT") as inbox:
                fault.touch()
                told = inbox.get(timeout=10.0).text  # the first text after the fault
                fault.unlink()
                client.wait_vehicle_time(1.5)  # lockstep goes on (a heartbeat, 1 Hz, came meanwhile)
                later = []
                while not inbox.empty():
                    later.append(inbox.get().text)
            assert (
                told == "control step failed: RuntimeError: injected controller fault; outputs zero, disarmed"
            )
            assert not any("injected controller fault" in text for text in later), later  # told once
            assert client.telemetry().armed is False
            client.arm()  # the fault has passed: it flies again
            client.wait_vehicle_time(0.5)
    finally:
        codes = stack.stop()
    assert codes["fc"] == 0, codes
    (path,) = log_dir.glob("fofro-*.mcap")
    log = read_log(path)
    (fault_event,) = [r for r in log.records if r.kind == Kind.EVENT and b'"control_fault"' in r.payload]
    assert "RuntimeError: injected controller fault" in json.loads(fault_event.payload)["traceback"]
    # The sim sends every state twice (--duplicate on): the failed step's state is answered,
    # and its copy is answered again, both times with stopped rotors and disarmed, never with
    # the previous step's frame. (Records are tagged with the step that consumes them, so an
    # answer is found by the state time it carries.)
    answers = [
        fields
        for r in log.records
        if r.kind == Kind.SIM_OUT and (fields := HIL_ACTUATOR_CONTROLS.unpack(r.payload)) is not None
    ]
    to_failed_step = [fields for fields in answers if fields[0] == fault_event.time_us]
    assert len(to_failed_step) >= 2, to_failed_step
    for fields in to_failed_step:
        assert all(c == 0.0 for c in fields[2:18]) and fields[18] == 0  # rotors stopped, disarmed


class _BrokenPipe:
    """A sink whose reader is gone."""

    def write(self, data: bytes) -> None:
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self) -> None:
        raise BrokenPipeError(32, "Broken pipe")

    def close(self) -> None:
        raise BrokenPipeError(32, "Broken pipe")


def test_recorder_counts_what_a_dead_sink_cost_and_never_raises() -> None:
    from fofro_fc.recording import Kind
    from logs.recorder import BufferedRecorder

    rec = BufferedRecorder(_BrokenPipe())
    for _ in range(3):
        rec.record(Kind.SIM_IN, b"x" * 10)
    assert rec.failure is None
    rec.flush()  # the three buffered records are lost with the pipe
    assert rec.failure == "log writer failed: Broken pipe" and rec.dropped == 3
    rec.record(Kind.SIM_IN, b"y")
    rec.event({"type": "statustext"})
    rec.maybe_flush()
    rec.close()
    assert rec.dropped == 5
