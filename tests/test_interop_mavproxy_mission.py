"""Interop: MAVProxy's ``wp`` module, headless, loads a QGC WPL 110 file into the vehicle and
lists it back (see test_interop_mavproxy.py for how MAVProxy is run).

MAVProxy uploads a .waypoints file as it is, home line included (it is item 0 on the vehicle,
as it would be on PX4), with MISSION_ITEM_INT (lat/lon ×1e7, truncated, in the file's frames).
An independent ground client downloads what the vehicle stored.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from test_interop_mavproxy import WAIT_S, MavProxy

from ground.client import GroundClient
from ground.mission_plan import load_plan

pytestmark = pytest.mark.timeout(300)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "missions"


# In real time, as MAVProxy is used. In lockstep the telemetry comes several times faster than
# MAVProxy reads it on a loaded machine: its socket dropped 2101 datagrams, the MISSION_COUNT
# that `wp list` waits for among them, and the test failed.
@pytest.mark.sitl_speed("1")
def test_mavproxy_wp_load_and_list(sitl_stack, tmp_path):
    stack, gcs_port = sitl_stack
    plan_file = tmp_path / "square.waypoints"
    shutil.copy(EXAMPLES / "square.waypoints", plan_file)
    plan = load_plan(plan_file)
    count = len(plan.mission) + 1  # the home line goes up too
    mavproxy = MavProxy(f"udpin:127.0.0.1:{gcs_port}", tmp_path, modules="wp,mode,misc,cmdlong")
    client = GroundClient.connect(f"udpout:127.0.0.1:{stack.gcs_bind_port}", heartbeat_timeout_s=20.0)
    try:
        mavproxy.expect(r"Detected vehicle 1:1", WAIT_S)
        mavproxy.send(f"wp load {plan_file}")
        mavproxy.expect(rf"Loaded {count} waypoints from", WAIT_S)
        mavproxy.expect(rf"Sent all {count} waypoints", WAIT_S)

        stored = client.download_mission()
        assert len(stored) == count
        home = stored[0]
        assert (home.command, home.frame, home.z) == (16, 0, plan.home[2])
        for mine, theirs in zip(plan.mission, stored[1:]):
            assert (theirs.command, theirs.frame) == (mine.command, mine.frame)
            assert theirs.x == pytest.approx(mine.x, abs=2e-7) and theirs.y == pytest.approx(mine.y, abs=2e-7)
            assert theirs.z == pytest.approx(mine.z)

        mavproxy.send("wp list")
        mavproxy.expect(rf"Requesting {count} waypoints", WAIT_S)
        # MAVProxy prints each item: command frame lat lon alt ...; the takeoff is item 1.
        mavproxy.expect(r"^16 0 47\.39774\d+ 8\.54559\d+ 488\.000000", WAIT_S)
        mavproxy.expect(r"^22 3 47\.39774\d+ 8\.54559\d+ 5\.000000")
        mavproxy.expect(r"^20 2 0\.0+ 0\.0+ 0\.000000")
        assert mavproxy.proc.poll() is None, "MAVProxy exited early"
    finally:
        client.close()
        mavproxy.stop()
