"""Lockstep through ``fofro link-proxy`` (issue 7): sim, proxy and FC as real processes on
loopback. Loss, duplication and reordering cost time, never correctness: every state is
stepped exactly once, in order, and no answer is taken for the wrong state. Invariants only;
the real-time factors under loss are figures (``fofro bench --rows loss``)."""

from __future__ import annotations

import itertools
import json
import signal
import time
from pathlib import Path

import pytest

from fofro.stack import Stack, free_udp_port
from ground.client import GroundClient
from logs.info import format_info, link_counters
from logs.mcap_log import read_log

pytestmark = pytest.mark.timeout(90)
# The sim reports its counters to the FC once a second of wall time: flying this long after the
# first state (the sim was running by then) leaves at least one report in the log.
MIN_WALL_S = 2.5


def _fly(
    tmp_path: Path, impairment: tuple[str, ...], sim_args: tuple[str, ...], vehicle_s: float
) -> tuple[dict, list[int], Path]:
    """Arm and hold a hover through the impaired link for ``vehicle_s``, and for at least
    :data:`MIN_WALL_S` of wall time after the first state (so that the sim has reported its
    counters); returns the sim's stats, the time_us of every control step in the FC's log and
    the log's path."""
    port = free_udp_port()
    stats = tmp_path / "sim.json"
    stack = Stack(
        speed="max",
        scenario="paper",
        gcs_outputs=(f"127.0.0.1:{port}",),
        log_dir=str(tmp_path),
        extra_sim_args=("--stats", str(stats), *sim_args),
        link_impairment=impairment,
    )
    with stack:
        with GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0) as gcs:
            gcs.wait_until(lambda t: t.position_ned_m is not None, 10.0, what="first state")
            started = time.monotonic()
            gcs.arm()
            gcs.wait_vehicle_time(vehicle_s)
            time.sleep(max(0.0, MIN_WALL_S - (time.monotonic() - started)))
            assert gcs.telemetry().armed
        failed = stack.failed()
    assert not failed, failed
    assert all(c in (0, -signal.SIGTERM) for c in stack.stop().values())
    (log_path,) = tmp_path.glob("fofro-*.mcap")
    # Every step's time from the actuator frame answering it (the lean log keeps STEP at 50 Hz).
    steps = list(read_log(log_path).step_times().values())
    return json.loads(stats.read_text()), steps, log_path


@pytest.mark.parametrize("duplicate", ["off", "on"])
def test_loss_duplication_and_reordering_never_double_or_skip_a_step(tmp_path: Path, duplicate: str) -> None:
    impairment = ("--loss", "10", "--dup", "20", "--reorder", "20", "--seed", "7")
    stats, times, log_path = _fly(tmp_path, impairment, ("--duplicate", duplicate), vehicle_s=1.5)
    assert len(times) > 1500
    # One control step per state, each one step after the last: none twice, none skipped.
    assert all(b - a == 1000 for a, b in itertools.pairwise(times)), "a state was stepped twice or skipped"
    assert times[0] == 0
    # The sim integrated exactly the states the FC answered (the FC may have answered one
    # more that the sim had not received when it stopped).
    assert len(times) - 1 <= stats["steps"] <= len(times)
    # Copies of earlier answers were recognised as such; no answer named a state never sent.
    assert stats["stale"] == 0 and stats["duplicates"] > 0 and stats["resends"] > 0
    # Both sides' counters are in the log (reported during the flight, so at most the totals).
    counters = link_counters(read_log(log_path))
    assert counters is not None
    sim, fc = counters["sim"], counters["fc"]
    assert 0 < sim["steps"] <= stats["steps"] and sim["resends"] <= stats["resends"]
    assert fc["repeated_states"] > 0  # resends, second copies and the proxy's duplicates
    # Not asserted: late_states > 0. A state the proxy holds back is late at the FC only if a
    # newer one overtook it, which in lockstep needs the sim to have resent and stepped since;
    # whether that happened before the sim's last report depends on timing (loaded run N
    # counted none). tests/test_fc_onboard.py counts a late state exactly.
    assert fc["refused_states"] == fc["time_jumps"] == fc["sim_sessions"] == 0
    text = format_info(read_log(log_path))
    assert f"resends {sim['resends']}" in text and f"repeated states {fc['repeated_states']}" in text


def test_sitl_link_loss_puts_a_lossy_proxy_between_fc_and_sim(fofro) -> None:
    """``fofro sitl --link-loss 10`` flies the paper mission in lockstep through a link-proxy
    dropping 10 % of the datagrams each way, and still stops cleanly with exit 0."""
    ports = [str(free_udp_port()) for _ in range(3)]
    done = fofro(
        "sitl", "--mission", "paper", "--speed", "max", "--duration", "3",
        "--link-loss", "10", "--link-seed", "3", "--resend-timeout", "auto", "--no-log",
        "--sim-port", ports[0], "--gcs-bind-port", ports[1], "--gcs-out", f"127.0.0.1:{ports[2]}",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "through a link-proxy dropping 10.0% each way" in done.stderr
    summary = json.loads(done.stdout)
    assert summary["disarmed"] is False
