"""The vehicle's own reasons reach the user (issue 12), end to end against a real sim + FC:

- ``fofro gcs goto 1e9 0 -5`` fails with the refusal of the target itself ("position
  magnitude 1e+09 m exceeds the limit"), not with the OFFBOARD refusal that follows it ("no
  target stream");
- a target below the ground is refused with a reason once the vehicle has rested on the
  ground, and the vehicle does not move; with no ground (``--scenario paper``) the same target
  is flown;
- ``gcs status`` prints the landed state by name.
"""

from __future__ import annotations

import math

import pytest

from fofro.cli import main
from fofro.stack import Stack
from fofro_core.modes import FlightMode
from ground.client import GroundClient
from ground.errors import TargetRefused


def gcs(port: int, *argv: str) -> int:
    return main(["gcs", *argv, "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "20"])


@pytest.fixture
def rested(sitl_stack: tuple[Stack, int]) -> int:
    """A stack whose vehicle has sat on the ground for longer than the land detector's dwell
    time (it then knows the ground); returns its telemetry port."""
    _, port = sitl_stack
    with GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0) as client:
        client.wait_until(lambda t: (t.vehicle_time_s or 0.0) >= 1.5, 20.0, what="1.5 s on the ground")
    return port


def test_goto_far_away_shows_the_targets_refusal(rested: int, capsys: pytest.CaptureFixture[str]) -> None:
    assert gcs(rested, "arm") == 0
    capsys.readouterr()
    assert gcs(rested, "goto", "1e9", "0", "-5") == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [
        "fofro gcs goto: error: position target refused: position magnitude 1e+09 m exceeds the limit 10000 m"
    ]


def test_goto_below_the_ground_is_refused_and_the_vehicle_stays(
    rested: int, capsys: pytest.CaptureFixture[str]
) -> None:
    assert gcs(rested, "arm") == 0
    capsys.readouterr()
    assert gcs(rested, "goto", "0", "0", "5") == 1
    err = capsys.readouterr().err
    assert "fofro gcs goto: error: position target refused: position z = 5 m (NED) is below the ground" in err
    assert "no target may be more than 0.5 m (L1 + L2) lower" in err
    with GroundClient.connect(f"udpin:127.0.0.1:{rested}", heartbeat_timeout_s=20.0) as client:
        tel = client.wait_vehicle_time(1.0)
        assert tel.mode is FlightMode.HOLD
        north, east, down = tel.position_ned_m
        assert math.hypot(north, east) < 0.01 and -0.3 < down < 0.0  # still resting at the origin
        # A target above the ground is flown.
        client.goto_ned(0.0, 0.0, -2.0, timeout_s=30.0)
    assert gcs(rested, "status") == 0
    assert "landed    IN_AIR" in capsys.readouterr().out


def test_status_prints_the_landed_state_by_name(rested: int, capsys: pytest.CaptureFixture[str]) -> None:
    assert gcs(rested, "status") == 0
    out = capsys.readouterr().out
    assert "mode      HOLD, disarmed" in out
    assert "landed    ON_GROUND" in out


@pytest.mark.sim_args("--scenario", "paper")
def test_without_a_ground_a_low_target_is_flown(vehicle: GroundClient) -> None:
    vehicle.arm()
    tel = vehicle.goto_ned(0.0, 0.0, 5.0, timeout_s=40.0)
    assert tel.position_ned_m[2] == pytest.approx(5.0, abs=0.2)


def test_the_library_raises_the_targets_refusal(vehicle: GroundClient) -> None:
    vehicle.arm()
    with pytest.raises(TargetRefused, match="position magnitude 1e\\+09 m exceeds the limit"):
        vehicle.goto_ned(1e9, 0.0, -5.0)
    assert not vehicle.streaming  # the refused target is not streamed on
    # Already in OFFBOARD, a refused target fails at once instead of timing out.
    vehicle.goto_ned(0.0, 0.0, -1.0, timeout_s=30.0)
    with pytest.raises(TargetRefused, match="position magnitude"):
        vehicle.goto_ned(0.0, 2e4, -1.0, timeout_s=300.0)
    # The vehicle flies on in OFFBOARD to the target before (HEARTBEAT comes at 1 Hz).
    tel = vehicle.wait_vehicle_time(1.5)
    assert vehicle.streaming and tel.mode is FlightMode.OFFBOARD
    assert tel.position_ned_m == pytest.approx((0.0, 0.0, -1.0), abs=0.2)
