"""The vehicle side of the MAVLink mission protocol (mavlink.io "Mission Protocol").

Pure protocol logic: messages in, messages out through ``send(message, address)``, wall
time passed in. It serves all three mission types (mission, fence, rally) from one
:class:`MissionStore`:

- **upload**: MISSION_COUNT, then one MISSION_REQUEST_INT per item, in order, each answered
  by MISSION_ITEM_INT (or the deprecated MISSION_ITEM, taken as its ``_INT`` form); then
  MISSION_ACK. A request unanswered is sent again after 1.5 s for the first item and 250 ms
  for the others, up to 5 times, then the upload is cancelled. An item out of order is
  dropped and the expected one requested again. The plan replaces the stored one only once
  every item has arrived and passed :func:`~fofro_fc.mission_items.check_plan`: an upload is
  all or nothing. A MISSION_COUNT of 0 clears;
- **download**: MISSION_REQUEST_LIST → MISSION_COUNT; each MISSION_REQUEST_INT (or
  MISSION_REQUEST) → MISSION_ITEM_INT, with ``current`` set on the current mission item;
- **clear**: MISSION_CLEAR_ALL (one type, or all) → MISSION_ACK;
- **set current**: MISSION_SET_CURRENT, through ``set_current``.

Every refusal is a MISSION_ACK with its MAV_MISSION_RESULT and a STATUSTEXT naming the item.
Why a timed-out transfer is answered with MAV_MISSION_OPERATION_CANCELLED: the ground station
may still be waiting, and the spec's cancel is the one answer that returns both ends to idle.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TypeAlias

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.udp_link import Address
from fofro_fc.mission_items import (
    ACCEPTED,
    CAPACITY,
    DENIED,
    INVALID_SEQUENCE,
    MISSION_TYPE_ALL,
    NO_SPACE,
    OPERATION_CANCELLED,
    UNSUPPORTED,
    MissionItem,
    MissionRefusal,
    MissionType,
    item_from_message,
)

M = mavlink
FIRST_ITEM_TIMEOUT_S = 1.5  # the spec's default timeout
ITEM_TIMEOUT_S = 0.25  # the spec's timeout for mission items
MAX_RETRIES = 5
WARNING = 4  # MAV_SEVERITY_WARNING
INFO = 6

_TYPE_HELP = "mission type {} is not supported (0 mission, 1 fence, 2 rally)"

Message: TypeAlias = mavlink.MAVLink_message
Send = Callable[[Message, Address], None]
Notify = Callable[[int, str], None]
PlanCheck = Callable[[MissionType, Sequence[MissionItem]], None]
SetCurrent = Callable[[int], str | None]  # None on success, else why not


class MissionStore:
    """The vehicle's three plans, each replaced whole. ``on_change(type)`` hears of every
    replacement, after it is made."""

    def __init__(self) -> None:
        self._plans: dict[MissionType, tuple[MissionItem, ...]] = {t: () for t in MissionType}
        self.listeners: list[Callable[[MissionType], None]] = []
        self.current_seq: Callable[[], int] = lambda: 0

    def items(self, mission_type: MissionType) -> tuple[MissionItem, ...]:
        return self._plans[mission_type]

    def replace(self, mission_type: MissionType, items: Sequence[MissionItem]) -> None:
        self._plans[mission_type] = tuple(items)
        for listener in self.listeners:
            listener(mission_type)


@dataclass
class _Upload:
    peer: Address
    system: int
    component: int
    mission_type: MissionType
    count: int
    items: list[MissionItem] = field(default_factory=list)
    retries: int = 0
    deadline_wall: float = 0.0

    @property
    def next_seq(self) -> int:
        return len(self.items)

    def from_sender(self, msg: Message, addr: Address) -> bool:
        return (addr, msg.get_srcSystem(), msg.get_srcComponent()) == (self.peer, self.system, self.component)


class MissionProtocol:
    """Serves the mission protocol for one vehicle.

    Args:
        store: the plans.
        send: sends one message to one ground station.
        notify: STATUSTEXT ``(severity, text)``.
        refusal: says why an input is refused, and counts it (STATUSTEXT, rate-limited).
        check_plan: raises MissionRefusal for a plan the vehicle will not take.
        set_current: makes a mission item current (MISSION_SET_CURRENT).
    """

    def __init__(
        self,
        store: MissionStore,
        send: Send,
        notify: Notify,
        refusal: Callable[[str], None],
        check_plan: PlanCheck,
        set_current: SetCurrent,
    ) -> None:
        self.store = store
        self._send = send
        self._notify = notify
        self._refusal = refusal
        self._check_plan = check_plan
        self._set_current = set_current
        self._upload: _Upload | None = None
        self._last_done: tuple[Address, MissionType, int] | None = None
        self._handlers: dict[int, Callable[[Message, Address, float], None]] = {
            M.MAVLINK_MSG_ID_MISSION_COUNT: self._on_count,
            M.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._on_item,
            M.MAVLINK_MSG_ID_MISSION_ITEM: self._on_item,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_request,
            M.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_request,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_request_list,
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_clear_all,
            M.MAVLINK_MSG_ID_MISSION_ACK: self._on_ack,
            M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self._on_set_current,
        }
        self.message_ids = frozenset(self._handlers)  # looked up for every ground-station message

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def handle(self, msg: Message, addr: Address, wall_s: float) -> None:
        """One mission-protocol message addressed to the vehicle."""
        self._handlers[msg.get_msgId()](msg, addr, wall_s)

    # -- time --------------------------------------------------------------------------------

    def due(self, wall_s: float) -> bool:
        """Whether :meth:`tick` has something to do at ``wall_s``."""
        return self._upload is not None and wall_s >= self._upload.deadline_wall

    def tick(self, wall_s: float) -> None:
        """Resend an unanswered request, or cancel the upload after the last retry."""
        up = self._upload
        if up is None or wall_s < up.deadline_wall:
            return
        if up.retries >= MAX_RETRIES:
            self._upload = None
            self._notify(
                WARNING,
                f"{up.mission_type.name.lower()} upload cancelled: item {up.next_seq} of {up.count} "
                f"not received after {MAX_RETRIES} retries",
            )
            self._ack(up.peer, up.system, up.component, up.mission_type, OPERATION_CANCELLED)
            return
        up.retries += 1
        self._request_next(up, wall_s)

    # -- upload ------------------------------------------------------------------------------

    def _on_count(self, msg: Message, addr: Address, wall_s: float) -> None:
        mission_type = self._mission_type(msg, addr)
        if mission_type is None:
            return
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        up = self._upload
        if up is not None and not up.from_sender(msg, addr):
            self._refuse(addr, src, comp, mission_type, MissionRefusal(
                DENIED, f"{mission_type.name.lower()} upload refused: another upload is in progress"
            ))  # fmt: skip
            return
        count = int(msg.count)
        if count > CAPACITY[mission_type]:
            self._upload = None
            self._refuse(addr, src, comp, mission_type, MissionRefusal(
                NO_SPACE, f"{mission_type.name.lower()} upload refused: {count} items exceed the capacity "
                f"of {CAPACITY[mission_type]}",
            ))  # fmt: skip
            return
        if count == 0:
            self._upload = None
            self.store.replace(mission_type, ())
            self._ack(addr, src, comp, mission_type, ACCEPTED)
            return
        # A repeated MISSION_COUNT from the same ground station restarts its upload.
        self._upload = _Upload(addr, src, comp, mission_type, count)
        self._request_next(self._upload, wall_s)

    def _on_item(self, msg: Message, addr: Address, wall_s: float) -> None:
        up = self._upload
        mission_type = int(getattr(msg, "mission_type", 0))
        if up is None or not up.from_sender(msg, addr) or mission_type != up.mission_type:
            last = self._last_done
            if last is not None and last == (addr, mission_type, int(msg.seq) + 1):
                # Our final ACK was lost and the last item came again: acknowledge it again.
                self._ack(
                    addr, msg.get_srcSystem(), msg.get_srcComponent(), MissionType(mission_type), ACCEPTED
                )
            return
        if int(msg.seq) != up.next_seq:
            up.retries += 1  # bounded: a sender stuck on the wrong item ends like a silent one
            if up.retries > MAX_RETRIES:
                up.deadline_wall = wall_s
                self.tick(wall_s)
            else:
                self._request_next(up, wall_s)
            return
        try:
            up.items.append(item_from_message(msg))
        except MissionRefusal as exc:
            self._upload = None
            self._refuse(addr, up.system, up.component, up.mission_type, exc)
            return
        up.retries = 0
        if up.next_seq < up.count:
            self._request_next(up, wall_s)
            return
        self._upload = None
        try:
            self._check_plan(up.mission_type, up.items)
        except MissionRefusal as exc:
            self._refuse(addr, up.system, up.component, up.mission_type, exc)
            return
        self.store.replace(up.mission_type, up.items)
        self._last_done = (addr, up.mission_type, up.count)
        self._ack(addr, up.system, up.component, up.mission_type, ACCEPTED)
        self._notify(INFO, f"{up.mission_type.name.lower()} uploaded: {up.count} items")

    def _request_next(self, up: _Upload, wall_s: float) -> None:
        seq = up.next_seq
        up.deadline_wall = wall_s + (FIRST_ITEM_TIMEOUT_S if seq == 0 else ITEM_TIMEOUT_S)
        self._send(
            M.MAVLink_mission_request_int_message(up.system, up.component, seq, up.mission_type), up.peer
        )

    # -- download, clear, set current ------------------------------------------------------------

    def _on_request_list(self, msg: Message, addr: Address, wall_s: float) -> None:
        mission_type = self._mission_type(msg, addr)
        if mission_type is not None:
            count = len(self.store.items(mission_type))
            self._send(
                M.MAVLink_mission_count_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), count, mission_type
                ),
                addr,
            )

    def _on_request(self, msg: Message, addr: Address, wall_s: float) -> None:
        mission_type = self._mission_type(msg, addr)
        if mission_type is None:
            return
        items = self.store.items(mission_type)
        seq = int(msg.seq)
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if not 0 <= seq < len(items):
            self._refuse(addr, src, comp, mission_type, MissionRefusal(
                INVALID_SEQUENCE,
                f"{mission_type.name.lower()} request refused: "
                f"item {seq} does not exist ({len(items)} items)",
            ))  # fmt: skip
            return
        item = items[seq]
        current = int(mission_type is MissionType.MISSION and seq == self.store.current_seq())
        self._send(
            M.MAVLink_mission_item_int_message(
                src, comp, item.seq, item.frame, item.command, current, item.autocontinue,
                item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z, item.mission_type,
            ),
            addr,
        )  # fmt: skip

    def _on_clear_all(self, msg: Message, addr: Address, wall_s: float) -> None:
        raw = int(getattr(msg, "mission_type", 0))
        if raw == MISSION_TYPE_ALL:
            for each in MissionType:
                self.store.replace(each, ())
            self._ack(addr, msg.get_srcSystem(), msg.get_srcComponent(), raw, ACCEPTED)
            return
        mission_type = self._mission_type(msg, addr)
        if mission_type is not None:
            self.store.replace(mission_type, ())
            self._ack(addr, msg.get_srcSystem(), msg.get_srcComponent(), mission_type, ACCEPTED)

    def _on_ack(self, msg: Message, addr: Address, wall_s: float) -> None:
        """The end of a download (nothing to do), or a ground station cancelling its upload."""
        up = self._upload
        if up is not None and up.from_sender(msg, addr) and int(msg.type) != ACCEPTED:
            self._upload = None
            self._notify(WARNING, f"{up.mission_type.name.lower()} upload cancelled by the ground station")

    def _on_set_current(self, msg: Message, addr: Address, wall_s: float) -> None:
        problem = self._set_current(int(msg.seq))
        if problem is not None:
            self._refusal(f"set current refused: {problem}")

    # -- answers -------------------------------------------------------------------------------

    def _mission_type(self, msg: Message, addr: Address) -> MissionType | None:
        raw = int(getattr(msg, "mission_type", 0))
        try:
            return MissionType(raw)
        except ValueError:
            self._refuse(
                addr, msg.get_srcSystem(), msg.get_srcComponent(), raw,
                MissionRefusal(UNSUPPORTED, _TYPE_HELP.format(raw)),
            )  # fmt: skip
            return None

    def _refuse(
        self, addr: Address, system: int, component: int, mission_type: int, exc: MissionRefusal
    ) -> None:
        self._refusal(str(exc))
        self._ack(addr, system, component, mission_type, exc.result)

    def _ack(self, addr: Address, system: int, component: int, mission_type: int, result: int) -> None:
        self._send(M.MAVLink_mission_ack_message(system, component, result, mission_type), addr)
