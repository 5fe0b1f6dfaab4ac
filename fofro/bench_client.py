"""``python -m fofro.bench_client ADDRESS SECONDS``: the ground station of the bench's
user's-case row, run as a process of its own.

It is what a user's ground station does in lockstep: connect, arm, stream the paper mission's
position and attitude targets at 50 Hz of vehicle time in OFFBOARD, and parse every telemetry
message the vehicle sends by default (:class:`~ground.client.GroundClient` decodes them all).
On stdout it prints ``{"event": "ready"}`` once it is loaded (the parent starts the stack
then: the paper scenario has disturbances and no ground, so a vehicle left disarmed in
lockstep while a ground station is still starting tumbles, and its arming is refused), one
JSON line when the measured window opens (``{"event": "start", ...}``),
one when it closes (``"end"``) and one as it disconnects (``"done"``), each with vehicle time
and wall time, so that the parent can sample the processes' CPU times at the same moments. The
window runs from the first progress report of the mission (OFFBOARD engaged, targets flowing)
to its last.
"""

from __future__ import annotations

import json
import sys
import time

from ground.client import GroundClient
from ground.mission import fly_paper_mission

WINDOW_START_MISSION_S = 0.5  # the first progress report: the OFFBOARD switch is behind us


def _say(event: str, vehicle_s: float | None) -> None:
    print(json.dumps({"event": event, "vehicle_s": vehicle_s, "wall_s": time.monotonic()}), flush=True)


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python -m fofro.bench_client ADDRESS SECONDS", file=sys.stderr)
        return 2
    address, seconds = argv[0], float(argv[1])
    _say("ready", None)
    with GroundClient.connect(address, heartbeat_timeout_s=20.0) as client:
        said: list[str] = []

        duration_s = seconds + WINDOW_START_MISSION_S

        def progress(mission_t: float) -> None:
            if not said and mission_t >= WINDOW_START_MISSION_S:
                said.append("start")
                _say("start", client.vehicle_time_s)
            elif said == ["start"] and mission_t >= duration_s:
                said.append("end")
                _say("end", client.vehicle_time_s)

        fly_paper_mission(client, duration_s=duration_s, progress=progress)
        _say("done", client.vehicle_time_s)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
