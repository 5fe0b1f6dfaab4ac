"""The mission protocol of a real FC process, from a raw pymavlink peer: the spec's timeouts
and retries, out-of-order items, the legacy messages, and every refusal with its MISSION_ACK
and STATUSTEXT. Wall-clock checks are lower bounds only (a loaded machine may be slower,
never faster)."""

from __future__ import annotations

import itertools
import math

import pytest
from mavlink_peer import RawGcs, of
from pymavlink.dialects.v20 import development as D

from fofro_core import frames
from fofro_fc import mission_items as mi
from fofro_fc.mission_protocol import FIRST_ITEM_TIMEOUT_S, ITEM_TIMEOUT_S, MAX_RETRIES

pytestmark = pytest.mark.timeout(120)

ORIGIN = (47.397742, 8.545594, 488.0)
ANSWER_S = 5.0  # how long a test waits for an answer on a loaded machine
EPSILON_S = 0.01  # clock granularity between the FC's and the test's monotonic readings


@pytest.fixture
def gcs(sitl_stack):
    stack, _ = sitl_stack
    peer = RawGcs(stack.gcs_bind_port)
    try:
        peer.hello()
        yield peer
    finally:
        peer.close()


def item(seq: int, north_m: float = 0.0, **overrides) -> D.MAVLink_mission_item_int_message:
    lat, lon, _ = frames.ned_to_geodetic((north_m, 0.0, 0.0), ORIGIN)
    f = dict(frame=mi.FRAME_GLOBAL_RELATIVE_ALT_INT, command=mi.NAV_WAYPOINT, p1=0.0, p4=math.nan,
             x=round(lat * 1e7), y=round(lon * 1e7), z=5.0, mission_type=0) | overrides  # fmt: skip
    return D.MAVLink_mission_item_int_message(
        1,
        1,
        seq,
        f["frame"],
        f["command"],
        0,
        1,
        f["p1"],
        0.0,
        0.0,
        f["p4"],
        f["x"],
        f["y"],
        f["z"],
        f["mission_type"],
    )


def request(seq: int):
    return of("MISSION_REQUEST_INT", seq=seq, target_system=255, target_component=190)


def upload(gcs: RawGcs, items: list) -> object:
    """Answer every request; the final MISSION_ACK."""
    gcs.drain()
    gcs.send(D.MAVLink_mission_count_message(1, 1, len(items), 0))
    while True:
        got = gcs.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), ANSWER_S)
        assert got is not None, "no answer to the upload"
        msg = got[1]
        if msg.get_type() == "MISSION_ACK":
            return msg
        gcs.send(items[msg.seq])


def stored_count(gcs: RawGcs) -> int:
    gcs.send(D.MAVLink_mission_request_list_message(1, 1, 0))
    got = gcs.wait(of("MISSION_COUNT", mission_type=0), ANSWER_S)
    assert got is not None
    gcs.send(D.MAVLink_mission_ack_message(1, 1, 0, 0))
    return got[1].count


def texts(gcs: RawGcs, settle_s: float = 0.5) -> list[str]:
    """The vehicle's STATUSTEXTs so far (after a moment for the last one to arrive)."""
    gcs.wait(lambda m: False, settle_s)
    return list(gcs.statustexts)


def test_requests_are_resent_at_the_spec_timeouts_and_the_upload_cancelled(gcs):
    t_count = gcs.send(D.MAVLink_mission_count_message(1, 1, 2, 0))
    first = gcs.wait(request(0), ANSWER_S)
    assert first is not None
    again = gcs.wait(request(0), FIRST_ITEM_TIMEOUT_S + ANSWER_S)  # unanswered: asked again
    assert again is not None and again[0] - first[0] >= FIRST_ITEM_TIMEOUT_S - EPSILON_S
    assert first[0] - t_count < ANSWER_S
    gcs.send(item(0))
    times = [gcs.wait(request(1), ANSWER_S)[0]]  # type: ignore[index]  # None fails the test here
    while (
        got := gcs.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), ANSWER_S)
    ) is not None:
        at, msg = got
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == mi.OPERATION_CANCELLED
            assert at - times[-1] >= ITEM_TIMEOUT_S - EPSILON_S
            break
        times.append(at)
    else:
        pytest.fail("the FC neither re-requested nor cancelled")
    assert len(times) == 1 + MAX_RETRIES  # the request, then 5 retries
    assert all(b - a >= ITEM_TIMEOUT_S - EPSILON_S for a, b in itertools.pairwise(times))
    assert any("not received after 5 retries" in t for t in texts(gcs))
    assert stored_count(gcs) == 0  # nothing half-uploaded


def test_out_of_order_items_are_asked_for_again_and_legacy_messages_work(gcs):
    gcs.send(D.MAVLink_mission_count_message(1, 1, 3, 0))
    assert gcs.wait(request(0), ANSWER_S)
    gcs.send(item(0))
    assert gcs.wait(request(1), ANSWER_S)
    gcs.send(item(2, north_m=2.0))  # too early: dropped, item 1 asked for again
    assert gcs.wait(request(1), ANSWER_S)
    lat, lon, _ = frames.ned_to_geodetic((1.0, 0.0, 0.0), ORIGIN)
    gcs.send(D.MAVLink_mission_item_message(  # the deprecated float form
        1, 1, 1, mi.FRAME_GLOBAL_RELATIVE_ALT, mi.NAV_WAYPOINT, 0, 1, 0, 0, 0, math.nan, lat, lon, 5.0, 0
    ))  # fmt: skip
    assert gcs.wait(request(2), ANSWER_S)
    gcs.send(item(2, north_m=2.0))
    got = gcs.wait(of("MISSION_ACK"), ANSWER_S)
    assert got is not None and got[1].type == mi.ACCEPTED
    gcs.send(D.MAVLink_mission_request_message(1, 1, 1, 0))  # legacy request → MISSION_ITEM_INT
    back = gcs.wait(of("MISSION_ITEM_INT", seq=1), ANSWER_S)
    assert back is not None and abs(back[1].x - round(lat * 1e7)) <= 10  # float32 degrees on the way up


@pytest.mark.parametrize(
    ("bad", "result", "words"),
    [
        (item(1, command=183), mi.UNSUPPORTED, "mission item 1 (command 183): command 183 is not supported"),
        (item(1, frame=10), mi.UNSUPPORTED_FRAME, "mission item 1 (NAV_WAYPOINT): frame 10 is not supported"),
        (item(1, z=math.nan), mi.INVALID_PARAM7, "mission item 1 (NAV_WAYPOINT): param7 (altitude) = nan"),
        (item(1, p1=-3.0), mi.INVALID_PARAM1, "mission item 1 (NAV_WAYPOINT): param1 (hold time) = -3"),
    ],
)
def test_refusals_answer_with_the_result_name_the_item_and_keep_the_old_mission(gcs, bad, result, words):
    assert upload(gcs, [item(0), item(1), item(2)]).type == mi.ACCEPTED
    gcs.drain()
    ack = upload(gcs, [item(0), bad])
    assert ack.type == result
    assert any(words in t for t in texts(gcs)), words
    assert stored_count(gcs) == 3


def test_count_over_capacity_and_request_out_of_range(gcs):
    gcs.send(D.MAVLink_mission_count_message(1, 1, mi.CAPACITY[mi.MissionType.MISSION] + 1, 0))
    got = gcs.wait(of("MISSION_ACK"), ANSWER_S)
    assert got is not None and got[1].type == mi.NO_SPACE
    assert any("exceed the capacity of 1000" in t for t in texts(gcs))
    gcs.send(D.MAVLink_mission_request_int_message(1, 1, 4, 0))
    got = gcs.wait(of("MISSION_ACK"), ANSWER_S)
    assert got is not None and got[1].type == mi.INVALID_SEQUENCE


def test_set_current_by_message_and_by_command(gcs):
    assert upload(gcs, [item(0), item(1), item(2)]).type == mi.ACCEPTED
    gcs.send(D.MAVLink_mission_set_current_message(1, 1, 2))
    got = gcs.wait(of("MISSION_CURRENT", seq=2), ANSWER_S)
    assert got is not None and got[1].total == 3 and got[1].mission_state == 2  # not started
    gcs.send(D.MAVLink_mission_set_current_message(1, 1, 7))
    assert any("set current refused: item 7 does not exist (3 items)" in t for t in texts(gcs))
    gcs.send(D.MAVLink_command_long_message(1, 1, D.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 1, 0, 0, 0, 0, 0, 0))
    ack = gcs.wait(of("COMMAND_ACK", command=D.MAV_CMD_DO_SET_MISSION_CURRENT), ANSWER_S)
    assert ack is not None and ack[1].result == D.MAV_RESULT_ACCEPTED
    assert gcs.wait(of("MISSION_CURRENT", seq=1), ANSWER_S) is not None
    gcs.send(D.MAVLink_command_long_message(1, 1, D.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 5, 0, 0, 0, 0, 0, 0))
    ack = gcs.wait(of("COMMAND_ACK", command=D.MAV_CMD_DO_SET_MISSION_CURRENT), ANSWER_S)
    assert ack is not None and ack[1].result == D.MAV_RESULT_DENIED


def test_an_item_below_the_ground_is_refused_once_the_vehicle_knows_the_ground(gcs):
    """Before: mission items were checked against the target limits but not the ground, so a
    waypoint 5 m below home uploaded, and the vehicle slid along the ground towards it."""
    # The land detector's dwell (1 s of vehicle time at rest) tells the FC where the ground is.
    assert gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms >= 1500, 30.0)
    assert upload(gcs, [item(0), item(1), item(2)]).type == mi.ACCEPTED
    gcs.drain()
    ack = upload(gcs, [item(0, z=2.0), item(1, z=-5.0)])  # relative altitude: 5 m below home
    assert ack.type == mi.INVALID_PARAM7
    words = "mission item 1 (NAV_WAYPOINT): position z = 5 m (NED) is below the ground"
    assert any(words in t for t in texts(gcs)), texts(gcs)
    assert stored_count(gcs) == 3
    assert upload(gcs, [item(0, z=0.0), item(1, z=2.0)]).type == mi.ACCEPTED  # at home height: fine
