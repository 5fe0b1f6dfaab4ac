"""QGroundControl's initial connect, played step by step against a real FC process with
QGC's own timeouts and retries, checking that no step times out (and that none needs a
retry on loopback) and that the connect leaves no warning behind.

QGC's sources (InitialConnectStateMachine, Vehicle, RequestMessageCoordinator, StandardModes,
ComponentInformationManager, ParameterManager, PlanManager) give the order and the numbers:

1. REQUEST_MESSAGE AUTOPILOT_VERSION, then PROTOCOL_VERSION (QGC falls back to MAVLink 1 if
   that one fails, which would lose the mission_type of fence and rally transfers);
2. component information: REQUEST_MESSAGE COMPONENT_METADATA, then COMPONENT_INFORMATION;
   without FTP the answer is MAV_RESULT_UNSUPPORTED, at once;
3. standard modes: REQUEST_MESSAGE AVAILABLE_MODES with param2 = 1, 2, ... until
   mode_index reaches number_modes;
4. PARAM_REQUEST_LIST: the first PARAM_VALUE within 5 s, each next one within 3 s; then
   QGC sends its clock (SYSTEM_TIME);
5. MISSION_REQUEST_LIST for the mission, the fence and the rally points: MISSION_COUNT within
   1.5 s, each item within 250 ms of its MISSION_REQUEST_INT, 5 retries, then MISSION_ACK.

Commands: an ACK within 3 s, 3 attempts; a requested message within 1 s of its ACK.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
from mavlink_peer import RawGcs, of
from pymavlink.dialects.v20 import development as D

from fofro_core.mavlink_ext import MAVLINK_MSG_ID_PROTOCOL_VERSION
from fofro_core.modes import FlightMode
from fofro_fc.mission_items import MissionType
from fofro_fc.params import SPECS
from ground.client import GroundClient
from ground.mission_plan import PlanItem, load_plan

pytestmark = pytest.mark.timeout(120)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "missions"
# Vehicle::_mavCommandAckTimeoutMSecs, _mavCommandMaxRetryCount
COMMAND_ACK_TIMEOUT_S, COMMAND_ATTEMPTS = 3.0, 3
MESSAGE_AFTER_ACK_S = 1.0  # RequestMessageCoordinator: messageWaitTimeoutMs
PARAM_FIRST_S, PARAM_NEXT_S = 5.0, 3.0  # ParameterManager: initial request, waiting-param timers
PLAN_ACK_S, PLAN_ITEM_S, PLAN_RETRIES = 1.5, 0.25, 5  # PlanManager


class Qgc:
    """The connect sequence; each step records how many attempts it took."""

    def __init__(self, gcs: RawGcs) -> None:
        self.gcs = gcs
        self.attempts: dict[str, int] = {}

    def request_message(self, msg_id: int, param2: float = 0.0, name: str = "") -> tuple[int, object | None]:
        """(MAV_RESULT, the message) as QGC's requestMessage sees it; fails if it times out."""
        gcs, name = self.gcs, name or str(msg_id)
        is_ack = of("COMMAND_ACK", command=D.MAV_CMD_REQUEST_MESSAGE)
        for attempt in range(COMMAND_ATTEMPTS):
            gcs.send(
                D.MAVLink_command_long_message(
                    1, 1, D.MAV_CMD_REQUEST_MESSAGE, attempt, msg_id, param2, 0, 0, 0, 0, 0
                )
            )
            # The message may come before its ACK or after it; QGC takes both orders.
            message, ack = None, None
            deadline = time.monotonic() + COMMAND_ACK_TIMEOUT_S
            while ack is None:
                got = gcs.wait(lambda m: is_ack(m) or m.get_msgId() == msg_id, deadline - time.monotonic())
                if got is None:
                    break
                if is_ack(got[1]):
                    ack = got[1]
                else:
                    message = got[1]
            if ack is None:
                continue
            self.attempts[name] = attempt + 1
            if ack.result != D.MAV_RESULT_ACCEPTED:
                return ack.result, None
            if message is None:
                got = gcs.wait(lambda m: m.get_msgId() == msg_id, MESSAGE_AFTER_ACK_S)
                assert got is not None, f"{name}: accepted but not sent within {MESSAGE_AFTER_ACK_S} s"
                message = got[1]
            return D.MAV_RESULT_ACCEPTED, message
        pytest.fail(f"{name}: no COMMAND_ACK in {COMMAND_ATTEMPTS} attempts of {COMMAND_ACK_TIMEOUT_S} s")

    def parameters(self) -> dict[str, float]:
        gcs = self.gcs
        gcs.send(D.MAVLink_param_request_list_message(1, 1))
        values: dict[int, object] = {}
        count, timeout = None, PARAM_FIRST_S
        while count is None or len(values) < count:
            got = gcs.wait(of("PARAM_VALUE"), timeout)
            assert got is not None, f"parameters: {len(values)} of {count} within QGC's {timeout} s"
            count, timeout = got[1].param_count, PARAM_NEXT_S
            values[got[1].param_index] = got[1]
        self.attempts["parameters"] = 1
        return {m.param_id: m.param_value for m in values.values()}  # type: ignore[attr-defined]  # PARAM_VALUE fields

    def plan(self, mission_type: int) -> list[object]:
        gcs, name = self.gcs, f"plan {mission_type}"
        for attempt in range(PLAN_RETRIES + 1):
            gcs.send(D.MAVLink_mission_request_list_message(1, 1, mission_type))
            got = gcs.wait(of("MISSION_COUNT", mission_type=mission_type), PLAN_ACK_S)
            if got is not None:
                self.attempts[name] = attempt + 1
                break
        else:
            pytest.fail(f"{name}: MISSION_COUNT timed out {PLAN_RETRIES + 1} times")
        items = []
        for seq in range(got[1].count):
            for attempt in range(PLAN_RETRIES + 1):
                gcs.send(D.MAVLink_mission_request_int_message(1, 1, seq, mission_type))
                item = gcs.wait(of("MISSION_ITEM_INT", seq=seq, mission_type=mission_type), PLAN_ITEM_S)
                if item is not None:
                    self.attempts[f"{name} item {seq}"] = attempt + 1
                    break
            else:
                pytest.fail(f"{name}: item {seq} timed out {PLAN_RETRIES + 1} times")
            items.append(item[1])
        gcs.send(D.MAVLink_mission_ack_message(1, 1, 0, mission_type))
        return items


@pytest.fixture
def qgc(sitl_stack):
    stack, _ = sitl_stack
    # A plan on the vehicle, so that QGC's downloads have items to fetch.
    with GroundClient.connect(f"udpout:127.0.0.1:{stack.gcs_bind_port}", heartbeat_timeout_s=20.0) as client:
        client.upload_mission(EXAMPLES / "fenced.plan")
        client.upload_fence(EXAMPLES / "fenced.plan")
        rally = load_plan(EXAMPLES / "fenced.plan").mission[0]
        point = PlanItem(5100, 3, x=rally.x, y=rally.y, z=15.0)
        client.missions.upload([point.to_wire(0, MissionType.RALLY)], MissionType.RALLY)
    gcs = RawGcs(stack.gcs_bind_port, system=255, component=190)
    closing = threading.Event()

    def heartbeats() -> None:  # QGC's GCS heartbeat, 1 Hz
        while not closing.wait(1.0):
            gcs.send(D.MAVLink_heartbeat_message(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 192, 0, 4, 3))

    beat = threading.Thread(target=heartbeats, daemon=True)
    try:
        gcs.hello()
        beat.start()
        yield Qgc(gcs)
    finally:
        closing.set()
        if beat.is_alive():
            beat.join(2.0)
        gcs.close()


def test_qgroundcontrol_connect_sequence_completes_without_a_timeout(qgc):
    gcs = qgc.gcs
    hb = gcs.wait(of("HEARTBEAT"), 5.0)
    assert hb is not None and hb[1].autopilot == D.MAV_AUTOPILOT_GENERIC
    texts_before = len(gcs.statustexts)

    result, version = qgc.request_message(D.MAVLINK_MSG_ID_AUTOPILOT_VERSION, name="AUTOPILOT_VERSION")
    assert result == D.MAV_RESULT_ACCEPTED
    for bit in ("MISSION_INT", "MISSION_FENCE", "MISSION_RALLY", "COMMAND_INT", "MAVLINK2", "PARAM_FLOAT"):
        assert version.capabilities & getattr(D, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
    result, proto = qgc.request_message(MAVLINK_MSG_ID_PROTOCOL_VERSION, name="PROTOCOL_VERSION")
    assert result == D.MAV_RESULT_ACCEPTED and proto.max_version == 200 and proto.min_version == 100

    for msg_id, name in ((397, "COMPONENT_METADATA"), (395, "COMPONENT_INFORMATION")):
        t0 = time.monotonic()
        result, _ = qgc.request_message(msg_id, name=name)
        assert result == D.MAV_RESULT_UNSUPPORTED, name
        assert time.monotonic() - t0 < COMMAND_ACK_TIMEOUT_S  # answered, not left to time out

    modes, index = [], 1
    while True:
        result, mode = qgc.request_message(
            D.MAVLINK_MSG_ID_AVAILABLE_MODES, index, name=f"AVAILABLE_MODES {index}"
        )
        assert result == D.MAV_RESULT_ACCEPTED and mode.mode_index == index
        modes.append(mode)
        if mode.mode_index >= mode.number_modes:
            break
        index += 1
    assert [m.custom_mode for m in modes] == [f.custom_mode for f in FlightMode]
    assert [m.mode_name for m in modes] == ["Hold", "Takeoff", "Land", "Mission", "Return", "Offboard"]
    assert [m.standard_mode for m in modes] == [
        D.MAV_STANDARD_MODE_POSITION_HOLD, D.MAV_STANDARD_MODE_TAKEOFF, D.MAV_STANDARD_MODE_LAND,
        D.MAV_STANDARD_MODE_MISSION, D.MAV_STANDARD_MODE_SAFE_RECOVERY, D.MAV_STANDARD_MODE_NON_STANDARD,
    ]  # fmt: skip

    params = qgc.parameters()
    assert set(params) == {s.name for s in SPECS}
    status_before = gcs.wait(of("SYS_STATUS"), 3.0)[1]
    gcs.send(D.MAVLink_system_time_message(int(time.time() * 1e6), 0))

    plans = {t: qgc.plan(t) for t in (0, 1, 2)}
    assert [len(plans[t]) for t in (0, 1, 2)] == [3, 5, 1]
    assert plans[0][0].current == 1  # the current item is marked on download

    # No step needed a retry, and the connect left no warning and no refused or ignored input.
    assert set(qgc.attempts.values()) == {1}, qgc.attempts
    gcs.wait(lambda m: False, 1.2)
    status_after = gcs.wait(of("SYS_STATUS"), 3.0)[1]
    assert status_after.errors_count1 == status_before.errors_count1 == 0  # refused
    assert status_after.errors_count2 == status_before.errors_count2  # ignored: SYSTEM_TIME is known
    assert gcs.statustexts[texts_before:] == []
    # The standard-modes streams QGC watches come by themselves.
    current = gcs.wait(of("CURRENT_MODE"), 3.0)
    assert current is not None and current[1].custom_mode == FlightMode.HOLD.custom_mode
    assert gcs.wait(of("AVAILABLE_MODES_MONITOR", seq=0), 5.0) is not None


def test_standard_mode_command_and_current_mode_on_change(qgc):
    gcs = qgc.gcs
    gcs.send(D.MAVLink_command_long_message(
        1, 1, D.MAV_CMD_DO_SET_STANDARD_MODE, 0, D.MAV_STANDARD_MODE_MISSION, 0, 0, 0, 0, 0, 0))  # fmt: skip
    ack = gcs.wait(of("COMMAND_ACK", command=D.MAV_CMD_DO_SET_STANDARD_MODE), COMMAND_ACK_TIMEOUT_S)
    assert ack is not None and ack[1].result == D.MAV_RESULT_ACCEPTED
    changed = gcs.wait(of("CURRENT_MODE", custom_mode=FlightMode.MISSION.custom_mode), 2.0)
    assert changed is not None and changed[1].standard_mode == D.MAV_STANDARD_MODE_MISSION
    assert changed[1].intended_custom_mode == FlightMode.MISSION.custom_mode
    gcs.send(D.MAVLink_command_long_message(
        1, 1, D.MAV_CMD_DO_SET_STANDARD_MODE, 0, D.MAV_STANDARD_MODE_CRUISE, 0, 0, 0, 0, 0, 0))  # fmt: skip
    ack = gcs.wait(of("COMMAND_ACK", command=D.MAV_CMD_DO_SET_STANDARD_MODE), COMMAND_ACK_TIMEOUT_S)
    assert ack is not None and ack[1].result == D.MAV_RESULT_DENIED
    assert any("standard mode 3 is not available" in t for t in gcs.statustexts)
