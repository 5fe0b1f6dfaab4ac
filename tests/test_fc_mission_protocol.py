"""The vehicle side of the mission protocol, driven message by message with injected time."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as M

from fofro_core import frames
from fofro_fc import mission_items as mi
from fofro_fc.mission_items import MissionType, PlanLimits, check_plan
from fofro_fc.mission_protocol import (
    FIRST_ITEM_TIMEOUT_S,
    ITEM_TIMEOUT_S,
    MAX_RETRIES,
    MissionProtocol,
    MissionStore,
)

ORIGIN = (47.397742, 8.545594, 488.0)
GCS = ("127.0.0.1", 14550)
OTHER = ("127.0.0.1", 14551)
LIMITS = PlanLimits(ORIGIN, 10_000.0, 50.0)
_packer = M.MAVLink(None, 255, 190)
_parser = M.MAVLink(None)


def wire(msg: M.MAVLink_message, src: int = 255, comp: int = 190) -> M.MAVLink_message:
    """``msg`` as the vehicle receives it: packed by a ground station and parsed."""
    _packer.srcSystem, _packer.srcComponent = src, comp
    return _parser.decode(bytearray(msg.pack(_packer)))


class Harness:
    def __init__(self) -> None:
        self.store = MissionStore()
        self.sent: list[tuple[M.MAVLink_message, tuple[str, int]]] = []
        self.texts: list[str] = []
        self.refusals: list[str] = []
        self.current_set: list[int] = []
        self.proto = MissionProtocol(
            self.store,
            lambda m, a: self.sent.append((m, a)),
            lambda sev, text: self.texts.append(text),
            self.refusals.append,
            lambda t, items: check_plan(items, t, LIMITS),
            self._set_current,
        )

    def _set_current(self, seq: int) -> str | None:
        n = len(self.store.items(MissionType.MISSION))
        if not 0 <= seq < n:
            return f"item {seq} does not exist ({n} items)"
        self.current_set.append(seq)
        return None

    def feed(self, msg: M.MAVLink_message, wall_s: float = 0.0, addr=GCS, src: int = 255) -> list:
        self.sent.clear()
        self.proto.handle(wire(msg, src), addr, wall_s)
        return [m for m, _ in self.sent]

    def tick(self, wall_s: float) -> list:
        self.sent.clear()
        if self.proto.due(wall_s):
            self.proto.tick(wall_s)
        return [m for m, _ in self.sent]


def waypoint(seq: int, north_m: float = 0.0, alt_m: float = 5.0, mission_type: int = 0, **fields):
    lat, lon, _ = frames.ned_to_geodetic((north_m, 0.0, 0.0), ORIGIN)
    values = dict(frame=mi.FRAME_GLOBAL_RELATIVE_ALT_INT, command=mi.NAV_WAYPOINT, param1=0.0, param2=0.0,
                  param3=0.0, param4=math.nan, x=round(lat * 1e7), y=round(lon * 1e7), z=alt_m)  # fmt: skip
    values.update(fields)
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, values["frame"], values["command"], 0, 1, values["param1"], values["param2"],
        values["param3"], values["param4"], values["x"], values["y"], values["z"], mission_type,
    )  # fmt: skip


def upload(h: Harness, items: list, mission_type: int = 0) -> list:
    out = h.feed(M.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    for item in items:
        out = h.feed(item)
    return out


def test_upload_requests_each_item_in_order_then_acks_and_replaces():
    h = Harness()
    [req] = h.feed(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 0
    assert (req.target_system, req.target_component) == (255, 190)  # MAVProxy checks this
    for seq in range(3):
        assert h.store.items(MissionType.MISSION) == ()  # nothing replaced before the end
        out = h.feed(waypoint(seq, north_m=seq))
        expected = "MISSION_REQUEST_INT" if seq < 2 else "MISSION_ACK"
        assert [m.get_type() for m in out] == [expected]
    assert out[0].type == mi.ACCEPTED and out[0].mission_type == 0
    assert [i.seq for i in h.store.items(MissionType.MISSION)] == [0, 1, 2]


def test_legacy_mission_item_is_taken_as_its_int_form():
    h = Harness()
    h.feed(M.MAVLink_mission_count_message(1, 1, 1, 0))
    out = h.feed(M.MAVLink_mission_item_message(
        1, 1, 0, mi.FRAME_GLOBAL_RELATIVE_ALT, mi.NAV_WAYPOINT, 0, 1, 0, 0, 0, math.nan,
        47.3978, 8.5457, 5.0, 0,
    ))  # fmt: skip
    assert out[0].get_type() == "MISSION_ACK" and out[0].type == mi.ACCEPTED
    [item] = h.store.items(MissionType.MISSION)
    # MISSION_ITEM carries float32 degrees (why it is deprecated): 47.3978 arrives as 47.39780044.
    f32 = [struct.unpack("<f", struct.pack("<f", v))[0] for v in (47.3978, 8.5457)]
    assert (item.x, item.y) == (round(f32[0] * 1e7), round(f32[1] * 1e7))
    assert abs(item.x - 473978000) < 10 and abs(item.y - 85457000) < 10


def test_legacy_request_is_answered_with_mission_item_int():
    h = Harness()
    upload(h, [waypoint(0), waypoint(1)])
    [answer] = h.feed(M.MAVLink_mission_request_message(1, 1, 1, 0))
    assert answer.get_type() == "MISSION_ITEM_INT" and answer.seq == 1


def test_out_of_order_item_is_dropped_and_the_expected_one_requested_again():
    h = Harness()
    h.feed(M.MAVLink_mission_count_message(1, 1, 3, 0))
    h.feed(waypoint(0))
    [again] = h.feed(waypoint(2))
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 1
    [dup] = h.feed(waypoint(0))
    assert dup.seq == 1
    h.feed(waypoint(1))
    [ack] = h.feed(waypoint(2))
    assert ack.type == mi.ACCEPTED and len(h.store.items(MissionType.MISSION)) == 3


def test_requests_are_resent_at_the_spec_timeouts_then_the_upload_is_cancelled():
    h = Harness()
    h.feed(M.MAVLink_mission_count_message(1, 1, 2, 0), wall_s=10.0)
    # The first request waits 1.5 s; nothing is resent before.
    assert h.tick(10.0 + FIRST_ITEM_TIMEOUT_S - 1e-3) == []
    [again] = h.tick(10.0 + FIRST_ITEM_TIMEOUT_S)
    assert again.seq == 0
    h.feed(waypoint(0), wall_s=12.0)
    # Later items wait 250 ms each, and are asked for 5 more times.
    t = 12.0
    for _ in range(MAX_RETRIES):
        assert h.tick(t + ITEM_TIMEOUT_S - 1e-3) == []
        t += ITEM_TIMEOUT_S
        [again] = h.tick(t)
        assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 1
    [cancel] = h.tick(t + ITEM_TIMEOUT_S)
    assert cancel.get_type() == "MISSION_ACK" and cancel.type == mi.OPERATION_CANCELLED
    assert not h.proto.uploading and h.store.items(MissionType.MISSION) == ()
    assert any("not received after 5 retries" in t for t in h.texts)


@pytest.mark.parametrize(
    ("item", "result", "words"),
    [
        (waypoint(1, command=4242), mi.UNSUPPORTED, "command 4242 is not supported"),
        (waypoint(1, frame=mi.FRAME_MISSION), mi.UNSUPPORTED_FRAME, "frame 2"),
        (waypoint(1, z=math.nan), mi.INVALID_PARAM7, "param7 (altitude) = nan"),
        (waypoint(1, param1=math.inf), mi.INVALID_PARAM1, "param1 (hold time) = inf"),
        (waypoint(1, param2=-1.0), mi.INVALID_PARAM2, "param2 (acceptance radius) = -1 must be ≥ 0"),
        (waypoint(1, x=950_000_000), mi.INVALID_PARAM5_X, "latitude 95°"),
        (waypoint(1, north_m=20_000.0), mi.INVALID_PARAM5_X, "beyond TGT_MAX_DIST"),
        (waypoint(1, command=mi.DO_JUMP, frame=2, param1=7.0, param2=1.0), mi.INVALID_PARAM1, "not an item"),
        (waypoint(1, command=mi.DO_JUMP, frame=2, param1=1.0, param2=1.0), mi.INVALID_PARAM1, "loops"),
        (waypoint(1, command=mi.DO_CHANGE_SPEED, frame=2, param2=80.0), mi.INVALID_PARAM2, "TGT_MAX_VEL"),
        (waypoint(1, command=mi.ORIENTATION, frame=2, param1=math.nan), mi.INVALID_PARAM1, "roll"),
        (waypoint(1, command=mi.FENCE_CIRCLE_INCLUSION, param1=10.0), mi.UNSUPPORTED, "MISSION upload"),
    ],
)
def test_bad_items_are_refused_naming_the_item_and_the_old_plan_stays(item, result, words):
    h = Harness()
    upload(h, [waypoint(0), waypoint(1)])
    before = h.store.items(MissionType.MISSION)
    [ack] = upload(h, [waypoint(0), item])
    assert ack.get_type() == "MISSION_ACK" and ack.type == result
    assert h.store.items(MissionType.MISSION) == before
    assert len(h.refusals) == 1 and "item 1" in h.refusals[0] and words in h.refusals[0], h.refusals


def test_count_over_capacity_is_refused_with_no_space():
    h = Harness()
    [ack] = h.feed(M.MAVLink_mission_count_message(1, 1, mi.CAPACITY[MissionType.MISSION] + 1, 0))
    assert ack.type == mi.NO_SPACE and "capacity of 1000" in h.refusals[0]


def test_request_out_of_range_is_refused_with_invalid_sequence():
    h = Harness()
    upload(h, [waypoint(0)])
    [ack] = h.feed(M.MAVLink_mission_request_int_message(1, 1, 5, 0))
    assert ack.get_type() == "MISSION_ACK" and ack.type == mi.INVALID_SEQUENCE
    assert "item 5 does not exist (1 items)" in h.refusals[0]


def test_download_returns_what_was_uploaded_with_the_current_flag():
    h = Harness()
    items = [waypoint(0), waypoint(1, north_m=3.0, param4=90.0)]
    upload(h, items)
    h.store.current_seq = lambda: 1
    [count] = h.feed(M.MAVLink_mission_request_list_message(1, 1, 0))
    assert count.count == 2
    got = [h.feed(M.MAVLink_mission_request_int_message(1, 1, s, 0))[0] for s in range(2)]
    for sent, back in zip(items, got):
        for name in ("seq", "frame", "command", "x", "y", "z", "param1", "param2"):
            assert getattr(back, name) == getattr(sent, name)
    assert [g.current for g in got] == [0, 1]


def test_three_types_are_kept_apart_and_clear_all_clears_each_or_all():
    h = Harness()
    upload(h, [waypoint(0)])
    fence = [waypoint(i, command=mi.FENCE_CIRCLE_INCLUSION, param1=30.0, mission_type=1) for i in range(1)]
    assert upload(h, fence, 1)[0].type == mi.ACCEPTED
    rally = [waypoint(0, command=mi.RALLY_POINT, mission_type=2)]
    assert upload(h, rally, 2)[0].type == mi.ACCEPTED
    assert [len(h.store.items(t)) for t in MissionType] == [1, 1, 1]
    [ack] = h.feed(M.MAVLink_mission_clear_all_message(1, 1, 1))
    assert ack.type == mi.ACCEPTED and ack.mission_type == 1
    assert [len(h.store.items(t)) for t in MissionType] == [1, 0, 1]
    h.feed(M.MAVLink_mission_clear_all_message(1, 1, mi.MISSION_TYPE_ALL))
    assert [len(h.store.items(t)) for t in MissionType] == [0, 0, 0]


def test_polygon_vertices_must_add_up():
    h = Harness()
    vertex = dict(command=mi.FENCE_POLYGON_INCLUSION, param1=4.0, mission_type=1)
    [ack] = upload(h, [waypoint(i, north_m=i, **vertex) for i in range(3)], 1)
    assert ack.type == mi.INVALID_PARAM1 and "polygon of 4 vertices" in h.refusals[0]


def test_a_second_ground_station_cannot_interleave_an_upload():
    h = Harness()
    h.feed(M.MAVLink_mission_count_message(1, 1, 2, 0))
    [ack] = h.feed(M.MAVLink_mission_count_message(1, 1, 1, 0), addr=OTHER, src=254)
    assert ack.type == mi.DENIED and ack.target_system == 254
    assert h.feed(waypoint(0))[0].seq == 1  # the first upload goes on


def test_lost_final_ack_is_sent_again_for_a_repeated_last_item():
    h = Harness()
    upload(h, [waypoint(0), waypoint(1)])
    [ack] = h.feed(waypoint(1))
    assert ack.get_type() == "MISSION_ACK" and ack.type == mi.ACCEPTED


def test_unknown_mission_type_and_set_current_refusals():
    h = Harness()
    [ack] = h.feed(M.MAVLink_mission_request_list_message(1, 1, 7))
    assert ack.type == mi.UNSUPPORTED and "mission type 7" in h.refusals[-1]
    upload(h, [waypoint(0), waypoint(1)])
    assert h.feed(M.MAVLink_mission_set_current_message(1, 1, 1)) == [] and h.current_set == [1]
    h.feed(M.MAVLink_mission_set_current_message(1, 1, 9))
    assert "set current refused: item 9 does not exist (2 items)" in h.refusals[-1]


def test_empty_count_clears():
    h = Harness()
    upload(h, [waypoint(0)])
    [ack] = h.feed(M.MAVLink_mission_count_message(1, 1, 0, 0))
    assert ack.type == mi.ACCEPTED and h.store.items(MissionType.MISSION) == ()
