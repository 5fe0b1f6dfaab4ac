"""Shared fixtures: the ``fofro`` command as a subprocess, and a real sim + FC stack in lockstep
on free loopback ports."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import settings

from fofro.inprocess import PaperRun, run_paper_scenario
from fofro.stack import Stack, free_udp_port
from fofro_fc.recording import STEP_FIELDS, STEP_RECORD, Kind
from ground.client import GroundClient
from sim_bridge.plant import Disturbances

# A suite started in the background by a shell without job control (`cmd &` in a script, as
# CI runners and nohup do) inherits SIGINT ignored, and so would every process it starts: the
# tests that stop a child with SIGINT, as Ctrl-C does, would then wait for it in vain. A
# handler (unlike SIG_IGN) is reset to the default in a child, so restoring Python's own makes
# every child take SIGINT again (tests/test_suite_signals.py).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# The property tests draw the same examples in every run, so that the suite passes or fails the
# same way each time: a randomly drawn example once failed one loaded run in twenty (a
# tolerance, tests/test_hover_feasibility.py). HYPOTHESIS_PROFILE=explore draws new ones.
settings.register_profile("suite", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "suite"))

# A `fofro` run that has not finished by then is hung, not slow: the longest (`fofro paper`,
# 12 s of flight) takes ~10 s on an idle core and stays well inside this with both cores busy.
FOFRO_TIMEOUT_S = 180.0
TERM_GRACE_S = 5.0


def stop_process(proc: subprocess.Popen, grace_s: float = TERM_GRACE_S) -> int:
    """SIGTERM ``proc`` by PID, then SIGKILL its process group (it runs in its own session,
    see :meth:`FofroCommand.popen`) if it outlives ``grace_s``; returns its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


class FofroCommand:
    """The ``fofro`` command line as a subprocess, the one way every test starts it.

    ``fofro("log", "info", path)`` runs it to completion and returns the completed process
    (text output captured), bounded by ``timeout_s``; :meth:`popen` starts one the test talks
    to and :meth:`stop` ends; :meth:`argv` is the command line. The executable is the console script
    installed beside this interpreter, the entry point users run.
    """

    def __init__(self) -> None:
        beside = Path(sys.executable).with_name("fofro")
        exe = str(beside) if beside.exists() else shutil.which("fofro")
        assert exe is not None, "the `fofro` console script is not installed (pip install -e .)"
        self.executable = exe
        self.timeout_s = FOFRO_TIMEOUT_S

    def argv(self, *args: str) -> list[str]:
        return [self.executable, *args]

    def popen(self, *args: str, **popen_kwargs: Any) -> subprocess.Popen:
        """``fofro ARGS`` in its own session, so that a hung run's children go with it. The
        caller stops it (:func:`stop_process`)."""
        return subprocess.Popen(self.argv(*args), start_new_session=True, **popen_kwargs)

    @staticmethod
    def stop(proc: subprocess.Popen, grace_s: float = TERM_GRACE_S) -> int:
        """Stop a :meth:`popen` process (:func:`stop_process`); its exit code."""
        return stop_process(proc, grace_s)

    @staticmethod
    def finish(proc: subprocess.Popen, timeout_s: float) -> tuple[Any, Any]:
        """``proc.communicate()`` within ``timeout_s``, for a process told to stop. One still
        running then is stopped (:func:`stop_process`) before TimeoutExpired goes on, so a
        test never leaves it behind (one that ignored its SIGINT once ran on for good)."""
        try:
            return proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            stop_process(proc)
            raise

    def __call__(
        self,
        *args: str,
        timeout_s: float = FOFRO_TIMEOUT_S,
        input: str | None = None,
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
    ) -> subprocess.CompletedProcess[str]:
        """Run ``fofro ARGS`` to completion. A run still going after ``timeout_s`` is stopped
        (SIGTERM, then SIGKILL of its process group) and the test fails with its output."""
        proc = self.popen(
            *args, stdin=subprocess.PIPE if input is not None else subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd,
        )  # fmt: skip
        try:
            out, err = proc.communicate(input, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            stop_process(proc)
            out, err = proc.communicate()
            command = " ".join(args)
            pytest.fail(f"`fofro {command}` did not finish within {timeout_s} s:\n{out[-1000:]}{err[-2000:]}")
        return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.fixture(scope="session")
def fofro() -> FofroCommand:
    """The ``fofro`` command as a subprocess (see :class:`FofroCommand`)."""
    return FofroCommand()


@pytest.fixture
def sitl_stack(request: pytest.FixtureRequest) -> Iterator[tuple[Stack, int]]:
    """``fofro sim`` and ``fofro fc`` as processes in lockstep, as fast as possible.

    Yields the stack and the loopback port its telemetry goes to. Pass simulator options
    with ``@pytest.mark.sim_args("--scenario", "paper")`` and a pace other than lockstep
    with ``@pytest.mark.sitl_speed("1")``. On teardown both processes must
    exit cleanly (code 0) within the stack's grace period.
    """
    marker = request.node.get_closest_marker("sim_args")
    speed = request.node.get_closest_marker("sitl_speed")
    gcs_port = free_udp_port()
    stack = Stack(
        speed=speed.args[0] if speed else "max",
        gcs_outputs=(f"127.0.0.1:{gcs_port}",),
        extra_sim_args=tuple(marker.args) if marker else (),
    )
    stack.start()
    try:
        yield stack, gcs_port
    finally:
        failed = stack.failed()
        codes = stack.stop()
    assert not failed, f"a part of the stack died during the test: {failed}"
    assert all(code in (0, -signal.SIGTERM) for code in codes.values()), f"unclean exit: {codes}"


@pytest.fixture
def vehicle(sitl_stack: tuple[Stack, int]) -> Iterator[GroundClient]:
    """A ground client connected to a freshly booted vehicle (heartbeat received)."""
    _, port = sitl_stack
    client = GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=60.0)
    try:
        # The FC says hello before the simulator's first state; wait for real telemetry.
        client.wait_until(
            lambda t: t.position_ned_m is not None, 5.0, wall_timeout_s=60.0, what="first state"
        )
        yield client
    finally:
        client.close()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "sim_args(*args): extra `fofro sim` options for sitl_stack")
    config.addinivalue_line("markers", "sitl_speed(speed): `fofro sim --speed` for sitl_stack (default max)")


@pytest.fixture(scope="session")
def short_flight_log(tmp_path_factory: pytest.TempPathFactory, fofro: FofroCommand) -> Path:
    """A real flight log: ``fofro sitl --mission paper --speed max --duration 6`` run once per
    session on free loopback ports (about 3 s of wall time); returns the ``.mcap`` path."""
    log_dir = tmp_path_factory.mktemp("short_flight_log")
    done = fofro(
        "sitl", "--mission", "paper", "--speed", "max", "--duration", "6", "--log-dir", str(log_dir),
        "--sim-port", str(free_udp_port()), "--gcs-bind-port", str(free_udp_port()),
        "--gcs-out", f"127.0.0.1:{free_udp_port()}",
    )  # fmt: skip
    logs = sorted(log_dir.glob("fofro-*.mcap"))
    if done.returncode != 0 or len(logs) != 1:
        pytest.fail(f"fofro sitl exited {done.returncode} with logs {logs}:\n{done.stderr[-2000:]}")
    return logs[0]


class StepRecords:
    """Every control step's record of an in-process run (``fofro_fc.recording.STEP_FIELDS``),
    captured through the run's ``log`` hook: one row per 1-ms step."""

    def __init__(self) -> None:
        self._rows: list[tuple[float, ...]] = []
        self.values = np.empty((0, len(STEP_FIELDS)))

    def write(self, kind: int, step: int, time_us: int, payload: bytes) -> None:
        if kind == Kind.STEP:
            self._rows.append(STEP_RECORD.unpack(payload))

    def finish(self) -> StepRecords:
        self.values = np.array(self._rows)
        return self

    def col(self, *names: str) -> np.ndarray:
        """The named fields as columns: (steps,) for one name, (steps, len(names)) for more."""
        index = [STEP_FIELDS.index(n) for n in names]
        return self.values[:, index[0]] if len(index) == 1 else self.values[:, index]

    def state(self) -> np.ndarray:
        return self.col("X", "Y", "Z", "Vx", "Vy", "Vz", "q0", "q1", "q2", "q3", "wx", "wy", "wz")

    def sliding(self) -> np.ndarray:
        return self.col("S_1", "S_2", "S_3", "Sp_1", "Sp_2", "Sp_3")

    def wrench(self) -> np.ndarray:
        return self.col("F_x", "F_y", "F_z", "M_x", "M_y", "M_z")

    def rotor_speeds(self) -> np.ndarray:
        return self.col(*(f"Omega_{i}" for i in range(1, 13)))


def _fly_section_vi(
    duration_s: float, disturbances: Disturbances | None = None
) -> tuple[PaperRun, StepRecords]:
    steps = StepRecords()
    run = run_paper_scenario(duration_s=duration_s, disturbances=disturbances, log=steps)
    return run, steps.finish()


@pytest.fixture(scope="session")
def fly_section_vi() -> Callable[..., tuple[PaperRun, StepRecords]]:
    """``fly_section_vi(duration_s, disturbances=None)``: ``run_paper_scenario``'s 10-ms table
    and the record of every step of the same run."""
    return _fly_section_vi


@pytest.fixture(scope="session")
def section_vi() -> tuple[PaperRun, StepRecords]:
    """The paper's 12-s Section VI flight in process (``fofro paper``'s run), once per session."""
    return _fly_section_vi(12.0)
