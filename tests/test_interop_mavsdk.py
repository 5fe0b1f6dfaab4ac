"""Interop: MAVSDK-Python (the gRPC API, with its bundled ``mavsdk_server``) flies the vehicle.

Connect, arm, an offboard NED position setpoint, ``offboard.start()``, the position read back
from telemetry (GLOBAL_POSITION_INT and LOCAL_POSITION_NED), ``offboard.stop()`` (PX4's
HOLD), then land. MAVSDK sends PX4's mode numbers and wants an ACK for every command.

``mavsdk_server`` is started here as a child process (not by ``System``), so that the test
knows its PID, keeps its log and stops it for sure.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import subprocess
import time
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest

from fofro.stack import free_port

with warnings.catch_warnings():  # "the 'mavsdk' package has been renamed to 'mavsdk-grpc'"
    warnings.simplefilter("ignore", FutureWarning)
    from mavsdk import System
    from mavsdk import bin as mavsdk_bin
    from mavsdk.offboard import PositionNedYaw
    from mavsdk.telemetry import FlightMode

pytestmark = pytest.mark.timeout(300)

ALTITUDE_M = 5.0
TOLERANCE_M = 0.1
STEP_TIMEOUT_S = 60.0  # per step, wall time: a hung peer, not a slow one


def _start_server(udp_port: int, grpc_port: int, log: Path) -> subprocess.Popen[bytes]:
    exe = Path(mavsdk_bin.__file__).with_name("mavsdk_server")
    with log.open("wb") as out:
        return subprocess.Popen(
            [str(exe), "-p", str(grpc_port), "--sysid", "245", "--compid", "190",
             f"udpin://127.0.0.1:{udp_port}"],
            stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip


async def _first(stream, predicate, what: str, timeout_s: float = STEP_TIMEOUT_S):
    """The first item of an async telemetry stream that satisfies ``predicate``."""
    last = None

    async def scan():
        nonlocal last
        async for item in stream:
            last = item
            if predicate(item):
                return item
        return None

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError:
        pytest.fail(f"{what}: not within {timeout_s} s; last value: {last}")


async def _connect(grpc_port: int, texts: list[str]) -> tuple[System, asyncio.Future[None]]:
    """A connected System, and a task that collects the vehicle's STATUSTEXTs into ``texts``."""
    drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)
    await asyncio.wait_for(drone.connect(), STEP_TIMEOUT_S)

    async def collect_texts() -> None:
        async for status in drone.telemetry.status_text():
            texts.append(f"{status.type.name}: {status.text}")

    collector = asyncio.ensure_future(collect_texts())
    await _first(drone.core.connection_state(), lambda s: s.is_connected, "connected")
    return drone, collector


async def _fly(grpc_port: int, texts: list[str]) -> dict[str, object]:
    drone, collector = await _connect(grpc_port, texts)
    try:
        assert await _first(drone.telemetry.armed(), lambda a: True, "armed state") is False
        mode = await _first(drone.telemetry.flight_mode(), lambda m: True, "flight mode")
        assert mode == FlightMode.HOLD, mode  # PX4's AUTO_LOITER numbering, decoded by MAVSDK

        await asyncio.wait_for(drone.action.arm(), STEP_TIMEOUT_S)
        await _first(drone.telemetry.armed(), lambda a: a, "armed")
        ground = await _first(drone.telemetry.position_velocity_ned(), lambda p: True, "position, ground")
        assert abs(ground.position.down_m) < 0.5, ground  # armed in HOLD: still on the ground

        # PX4 requires a setpoint before offboard.start(); MAVSDK then resends it at 20 Hz.
        target = PositionNedYaw(0.0, 0.0, -ALTITUDE_M, 90.0)
        await drone.offboard.set_position_ned(target)
        await asyncio.wait_for(drone.offboard.start(), STEP_TIMEOUT_S)
        await _first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, "OFFBOARD")
        assert await drone.offboard.is_active()

        t0 = time.monotonic()
        pv = await _first(
            drone.telemetry.position_velocity_ned(),
            lambda p: (
                abs(p.position.down_m + ALTITUDE_M) < TOLERANCE_M
                and abs(p.position.north_m) < TOLERANCE_M
                and abs(p.position.east_m) < TOLERANCE_M
                and abs(p.velocity.down_m_s) < 0.1
            ),
            "LOCAL_POSITION_NED at the target",
        )
        climb_wall_s = time.monotonic() - t0
        pos = await _first(drone.telemetry.position(), lambda p: True, "GLOBAL_POSITION_INT")
        assert pos.relative_altitude_m == pytest.approx(ALTITUDE_M, abs=TOLERANCE_M)
        home = await _first(drone.telemetry.home(), lambda h: True, "HOME_POSITION")
        assert pos.latitude_deg == pytest.approx(home.latitude_deg, abs=1e-6)
        assert pos.longitude_deg == pytest.approx(home.longitude_deg, abs=1e-6)
        heading = await _first(drone.telemetry.heading(), lambda h: True, "heading")
        assert heading.heading_deg == pytest.approx(90.0, abs=2.0)  # nose east, as asked

        # offboard.stop() switches to PX4's HOLD; the vehicle stays put and armed.
        await asyncio.wait_for(drone.offboard.stop(), STEP_TIMEOUT_S)
        await _first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, "HOLD after stop")
        assert not await drone.offboard.is_active()
        held = await _first(drone.telemetry.position_velocity_ned(), lambda p: True, "position in HOLD")
        assert held.position.down_m == pytest.approx(-ALTITUDE_M, abs=2 * TOLERANCE_M)
        assert await _first(drone.telemetry.armed(), lambda a: True, "armed state") is True

        # Land: MAV_CMD_NAV_LAND; the FC disarms once it has come to rest on the ground.
        await asyncio.wait_for(drone.action.land(), STEP_TIMEOUT_S)
        await _first(drone.telemetry.armed(), lambda a: not a, "disarmed after landing", 120.0)
        landed = await _first(drone.telemetry.position(), lambda p: True, "position after landing")
        assert landed.relative_altitude_m < 0.5
        return {"climb_wall_s": climb_wall_s, "arrived": pv}
    finally:
        collector.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await collector


def run_with_mavsdk(gcs_port: int, log_dir: Path, flight, timeout_s: float) -> Any:
    """Run ``flight(grpc_port, texts)`` against a fresh ``mavsdk_server`` on ``gcs_port``; on a
    failure print the vehicle's STATUSTEXTs and the server's log; stop the server by PID."""
    grpc_port = free_port(socket.SOCK_STREAM)
    log = log_dir / "mavsdk_server.log"
    server = _start_server(gcs_port, grpc_port, log)
    texts: list[str] = []
    try:
        return asyncio.run(asyncio.wait_for(flight(grpc_port, texts), timeout_s))
    except BaseException:
        print("FC STATUSTEXTs seen by MAVSDK:", *texts, sep="\n  ")
        print("mavsdk_server log (tail):", *log.read_text(errors="replace").splitlines()[-40:], sep="\n  ")
        raise
    finally:
        server.terminate()
        try:
            server.wait(5.0)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(5.0)


def test_mavsdk_offboard_position(sitl_stack, tmp_path):
    _, gcs_port = sitl_stack
    result = run_with_mavsdk(gcs_port, tmp_path, _fly, 240.0)
    print(f"mavsdk {metadata.version('mavsdk')}: climbed in {result['climb_wall_s']:.1f} s wall")
