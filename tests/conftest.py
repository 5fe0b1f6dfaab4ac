"""Shared fixtures: a real sim + FC stack in lockstep on free loopback ports."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from fofro_fc.sitl import Stack, free_udp_port
from ground.client import GroundClient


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
    client = GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0)
    try:
        # The FC says hello before the simulator's first state; wait for real telemetry.
        client.wait_until(lambda t: t.position_ned_m is not None, 5.0, what="first state")
        yield client
    finally:
        client.close()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "sim_args(*args): extra `fofro sim` options for sitl_stack")
    config.addinivalue_line("markers", "sitl_speed(speed): `fofro sim --speed` for sitl_stack (default max)")


@pytest.fixture(scope="session")
def short_flight_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real flight log: ``fofro sitl --mission paper --speed max --duration 6`` run once per
    session on free loopback ports (about 3 s of wall time); returns the ``.mcap`` path."""
    log_dir = tmp_path_factory.mktemp("short_flight_log")
    cmd = [
        sys.executable, "-m", "fofro_fc.cli", "sitl", "--mission", "paper", "--speed", "max",
        "--duration", "6", "--log-dir", str(log_dir),
        "--sim-port", str(free_udp_port()), "--gcs-bind-port", str(free_udp_port()),
        "--gcs-out", f"127.0.0.1:{free_udp_port()}",
    ]  # fmt: skip
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"fofro sitl did not finish within {exc.timeout} s")
    logs = sorted(log_dir.glob("fofro-*.mcap"))
    if done.returncode != 0 or len(logs) != 1:
        pytest.fail(f"fofro sitl exited {done.returncode} with logs {logs}:\n{done.stderr[-2000:]}")
    return logs[0]
