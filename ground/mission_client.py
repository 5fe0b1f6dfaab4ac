"""The ground side of the MAVLink mission protocol, over a :class:`~ground.client.GroundClient`.

Upload, download, clear and set current for missions, fences and rally points, with the
timeouts and retries the spec recommends (1.5 s, 250 ms for items, 5 retries), and the
mission's progress (MISSION_CURRENT, MISSION_ITEM_REACHED) until it is finished. Waits are
wall time for the protocol (the vehicle answers a transfer at once whatever its speed) and
vehicle time for the flight (:meth:`MissionClient.wait_finished`).
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.modes import FlightMode
from fofro_fc import mission_items as mi
from fofro_fc.mission_items import MissionItem, MissionType, item_from_message
from ground.errors import GroundError, VehicleTimeout
from ground.mission_plan import Plan, PlanItem, load_plan

if TYPE_CHECKING:
    from ground.client import GroundClient, StatusText

PlanSource = str | Path | Plan | Sequence[PlanItem | MissionItem]

M = mavlink
TIMEOUT_S = 1.5
ITEM_TIMEOUT_S = 0.25
RETRIES = 5
MISSION_STATE_ACTIVE = 3
MISSION_STATE_COMPLETE = 5
MISSION_STATE_NAMES = {
    0: "unknown",
    1: "no mission",
    2: "not started",
    3: "active",
    4: "paused",
    5: "complete",
}


def wire_items(source: PlanSource, mission_type: MissionType) -> list[MissionItem]:
    """The items of ``mission_type`` that ``source`` holds, numbered from 0 as they go to the
    vehicle: a plan file's path, a :class:`Plan`, or a list of items."""
    if isinstance(source, str | Path):
        source = load_plan(source)
    if isinstance(source, Plan):
        return source.wire(mission_type)
    return [
        i.to_wire(seq, mission_type, seq == 0) if isinstance(i, PlanItem) else i
        for seq, i in enumerate(source)
    ]


class MissionRefused(GroundError):
    """A MISSION_ACK with a result other than MAV_MISSION_ACCEPTED; ``str()`` names the result and
    the vehicle's reason, e.g. ``mission upload refused: MAV_MISSION_INVALID_PARAM7: mission item
    1 (NAV_WAYPOINT): param7 (altitude) = nan: a number is needed``."""

    def __init__(self, what: str, result: int, reason: str | None) -> None:
        self.result = result
        entry = M.enums["MAV_MISSION_RESULT"].get(result)
        name = entry.name if entry is not None else f"MAV_MISSION_RESULT {result}"
        super().__init__(f"{what} refused: {name}" + (f": {reason}" if reason else ""))


@dataclass(frozen=True)
class Reached:
    """One MISSION_ITEM_REACHED, with the vehicle's position (NED, m) and time (s) in the
    LOCAL_POSITION_NED that came just before it."""

    seq: int
    vehicle_time_s: float | None
    position_ned_m: tuple[float, float, float] | None


@dataclass(frozen=True)
class MissionStatus:
    """The latest MISSION_CURRENT: current item, item count, MISSION_STATE, in mission mode."""

    seq: int
    total: int
    state: int
    in_mission_mode: bool

    @property
    def state_name(self) -> str:
        return MISSION_STATE_NAMES.get(self.state, str(self.state))


_TYPES = (
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_ACK",
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "STATUSTEXT",
)


class MissionClient:
    """Mission transfers and progress for one vehicle."""

    def __init__(self, client: GroundClient) -> None:
        self.client = client
        self._lock = threading.Lock()
        self._progress: contextlib.ExitStack | None = None
        self._progress_inbox: queue.SimpleQueue[Any] | None = None
        self.reached: list[Reached] = []

    def _msg(self, factory: Callable[..., Any], *fields: Any) -> None:
        c = self.client
        c.send_message(factory(c.target_system, c.target_component, *fields))

    # -- transfers ------------------------------------------------------------------------------

    def upload(self, items: Sequence[MissionItem], mission_type: MissionType = MissionType.MISSION) -> None:
        """Upload ``items`` (numbered from 0); :class:`MissionRefused` if the vehicle refuses."""
        what = f"{mission_type.name.lower()} upload"
        with self._lock, self.client.subscribe(*_TYPES) as inbox:
            texts: list[StatusText] = []
            sent_any = False
            for _attempt in range(RETRIES + 1):
                self._msg(M.MAVLink_mission_count_message, len(items), mission_type)
                deadline = time.monotonic() + TIMEOUT_S
                while (msg := self._next(inbox, deadline, texts)) is not None:
                    kind = msg.get_type()
                    if getattr(msg, "mission_type", 0) != mission_type:
                        continue
                    if kind == "MISSION_ACK":
                        self._check_ack(msg, what, inbox, texts)
                        return
                    if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                        if not 0 <= msg.seq < len(items):
                            raise GroundError(f"{what}: the vehicle asked for item {msg.seq} of {len(items)}")
                        self._send_item(items[msg.seq], mission_type, msg.seq)
                        sent_any = True
                        deadline = time.monotonic() + TIMEOUT_S
                if sent_any:
                    break  # the vehicle went quiet mid-transfer: it times out on its side too
            said = f" (the vehicle said: {texts[-1].text})" if texts else ""
            raise VehicleTimeout(f"{what}: no answer to MISSION_COUNT after {RETRIES + 1} attempts{said}")

    def _send_item(self, item: MissionItem, mission_type: MissionType, seq: int) -> None:
        self._msg(
            M.MAVLink_mission_item_int_message, seq, item.frame, item.command, item.current,
            item.autocontinue, item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
            mission_type,
        )  # fmt: skip

    def download(self, mission_type: MissionType = MissionType.MISSION) -> list[MissionItem]:
        """The vehicle's items of ``mission_type``."""
        what = f"{mission_type.name.lower()} download"
        with self._lock, self.client.subscribe(*_TYPES) as inbox:
            texts: list[StatusText] = []
            count = self._retry(
                lambda: self._msg(M.MAVLink_mission_request_list_message, mission_type),
                lambda m: m.get_type() == "MISSION_COUNT" and m.mission_type == mission_type,
                inbox, texts, TIMEOUT_S, f"{what}: MISSION_COUNT", what,
            ).count  # fmt: skip
            items = []
            for seq in range(count):

                def ask(seq: int = seq) -> None:
                    self._msg(M.MAVLink_mission_request_int_message, seq, mission_type)

                def answers(m: Any, seq: int = seq) -> bool:
                    return bool(
                        m.get_type() == "MISSION_ITEM_INT" and m.seq == seq and m.mission_type == mission_type
                    )

                msg = self._retry(ask, answers, inbox, texts, ITEM_TIMEOUT_S, f"{what}: item {seq}", what)
                items.append(item_from_message(msg))
            self._msg(M.MAVLink_mission_ack_message, mi.ACCEPTED, mission_type)
            return items

    def clear(self, mission_type: MissionType | int = MissionType.MISSION) -> None:
        """MISSION_CLEAR_ALL for one type (or 255, all)."""
        what = f"{MissionType(mission_type).name.lower() if mission_type != 255 else 'all'} clear"
        with self._lock, self.client.subscribe(*_TYPES) as inbox:
            texts: list[StatusText] = []
            ack = self._retry(
                lambda: self._msg(M.MAVLink_mission_clear_all_message, mission_type),
                lambda m: m.get_type() == "MISSION_ACK" and m.mission_type == mission_type,
                inbox, texts, TIMEOUT_S, f"{what}: MISSION_ACK", what,
            )  # fmt: skip
            self._check_ack(ack, what, inbox, texts)

    def _next(self, inbox: queue.SimpleQueue[Any], deadline: float, texts: list[StatusText]) -> Any:
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                item = inbox.get(timeout=remaining)
            except queue.Empty:
                return None
            if item.__class__.__name__ == "StatusText":
                texts.append(item)
                continue
            if self.client.is_for_us(item):
                return item
        return None

    def _retry(
        self,
        send: Callable[[], None],
        wanted: Callable[[Any], bool],
        inbox: queue.SimpleQueue[Any],
        texts: list[StatusText],
        timeout_s: float,
        waiting_for: str,
        what: str,
    ) -> Any:
        for _attempt in range(RETRIES + 1):
            send()
            deadline = time.monotonic() + timeout_s
            while (msg := self._next(inbox, deadline, texts)) is not None:
                if wanted(msg):
                    return msg
                if msg.get_type() == "MISSION_ACK" and msg.type != mi.ACCEPTED:
                    self._check_ack(msg, what, inbox, texts)
        said = f" (the vehicle said: {texts[-1].text})" if texts else ""
        raise VehicleTimeout(f"{waiting_for} not received after {RETRIES + 1} attempts{said}")

    def _check_ack(self, ack: Any, what: str, inbox: queue.SimpleQueue[Any], texts: list[StatusText]) -> None:
        if ack.type == mi.ACCEPTED:
            return
        deadline = time.monotonic() + 0.3  # the reason may come just after the ACK
        while not texts and self._next(inbox, deadline, texts) is not None:
            pass
        raise MissionRefused(what, ack.type, texts[-1].text if texts else None)

    # -- flying -------------------------------------------------------------------------------

    def set_current(self, seq: int) -> None:
        """MAV_CMD_DO_SET_MISSION_CURRENT."""
        self.client.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, seq, what=f"set current mission item {seq}")

    def status(self) -> MissionStatus | None:
        m = self.client.latest("MISSION_CURRENT")
        if m is None:
            return None
        return MissionStatus(m.seq, m.total, m.mission_state, m.mission_mode == 1)

    def start(self) -> None:
        """Switch to AUTO.MISSION (arming first if disarmed) and record progress from now."""
        self._stop_progress()
        stack = contextlib.ExitStack()
        self._progress_inbox = stack.enter_context(
            self.client.subscribe("MISSION_ITEM_REACHED", "MISSION_CURRENT", "LOCAL_POSITION_NED")
        )
        self._progress, self.reached = stack, []
        try:
            if not self.client.telemetry().armed:
                self.client.arm()
            self.client.set_mode(FlightMode.MISSION)
        except BaseException:
            self._stop_progress()
            raise

    def _stop_progress(self) -> None:
        if self._progress is not None:
            self._progress.close()
        self._progress, self._progress_inbox = None, None

    def wait_finished(self, timeout_s: float) -> list[Reached]:
        """Wait (vehicle seconds) until MISSION_CURRENT says the mission is complete; return the
        items reached since :meth:`start`, each with the position the vehicle reported just
        before. GroundError if the mission stops short while waiting (the vehicle stays out of
        AUTO.MISSION with the mission unfinished), VehicleTimeout if it takes too long. A pause
        that ended before the call (HOLD, then MISSION again) is not a stop."""
        inbox = self._progress_inbox
        if inbox is None:
            raise GroundError("wait_mission_finished: no mission started (call start_mission first)")
        client = self.client
        start_s = client.vehicle_time_s
        wall_deadline = time.monotonic() + 2.0 * timeout_s + 10.0
        progress = _Progress()
        try:
            backlog = []
            while not inbox.empty():
                backlog.append(inbox.get_nowait())
            for msg in backlog:
                if progress.consume(msg, self.reached, live=False):
                    return list(self.reached)
            while True:
                try:
                    msg = inbox.get(timeout=0.1)
                except queue.Empty:
                    msg = None
                if msg is not None and progress.consume(msg, self.reached, live=True):
                    return list(self.reached)
                if progress.stopped is not None:
                    texts = "; ".join(s.text for s in client.statustexts()[-3:])
                    raise GroundError(progress.stopped + (f": {texts}" if texts else ""))
                now_s = client.vehicle_time_s
                if start_s is not None and now_s is not None and now_s - start_s > timeout_s:
                    raise VehicleTimeout(f"mission not finished within {timeout_s:g} s of vehicle time")
                if time.monotonic() > wall_deadline:
                    raise VehicleTimeout(f"mission not finished within {2 * timeout_s + 10:g} s of wall time")
        finally:
            self._stop_progress()


class _Progress:
    """Reads the mission's messages in arrival order: reached items with the position
    reported just before, and whether the mission completed or stopped."""

    def __init__(self) -> None:
        self.position: tuple[float, float, float] | None = None
        self.time_s: float | None = None
        self.seen_active = False  # a MISSION_CURRENT from before the start may still say "complete"
        self.out_of_mission = 0
        self.stopped: str | None = None

    def consume(self, msg: Any, reached: list[Reached], live: bool) -> bool:
        """True once the mission is complete."""
        if msg.__class__.__name__ == "StatusText":
            return False
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.position, self.time_s = (msg.x, msg.y, msg.z), msg.time_boot_ms / 1000.0
        elif kind == "MISSION_ITEM_REACHED":
            reached.append(Reached(msg.seq, self.time_s, self.position))
        elif not self.seen_active:
            self.seen_active = msg.mission_state == MISSION_STATE_ACTIVE
        elif msg.mission_state == MISSION_STATE_COMPLETE:
            return True
        elif msg.mission_mode != 1:
            # MISSION_CURRENT comes at 1 Hz and on every change: three in a row out of mission
            # mode while waiting is a stop, not the moment of a switch.
            self.out_of_mission += 1
            if live and self.out_of_mission > 2:
                state = MISSION_STATE_NAMES.get(msg.mission_state)
                self.stopped = f"mission stopped at item {msg.seq} ({state})"
        else:
            self.out_of_mission = 0
        return False
