"""The vehicle's missions, fence and rally points: the store, the protocol that fills it, the
navigator that flies the mission and the fence the commander checks, wired together, and
the mission telemetry (MISSION_CURRENT, MISSION_ITEM_REACHED).

A new mission replaces the navigator's plan (current item 0, not started); a vehicle flying
the old one is told through ``on_mission_replaced`` and holds. A new fence is placed in the
local frame at once. Rally points are stored and returned, nothing more.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.modes import FlightMode
from fofro_core.udp_link import Address
from fofro_fc.fence import Fence
from fofro_fc.mission_items import MissionItem, MissionType, PlanLimits, check_plan
from fofro_fc.mission_protocol import MissionProtocol, MissionStore
from fofro_fc.navigator import MissionNavigator
from fofro_fc.params import Parameters
from fofro_fc.pose_reference import PoseReferenceGenerator
from fofro_fc.setpoints import Limits

M = mavlink
NO_ITEMS = 0xFFFF  # MISSION_CURRENT.total when there is no mission
IN_MISSION_MODE, SUSPENDED = 1, 2  # MISSION_CURRENT.mission_mode


class Missions:
    """Store, protocol, navigator and fence for one vehicle.

    Args:
        params: the live parameters (speeds for the navigator).
        reference: the reference generator the navigator drives.
        origin: the FC's geodetic origin (lat, lon, alt AMSL).
        send: one message to one ground station; ``broadcast``: to all of them.
        notify: STATUSTEXT; ``refusal``: a counted, rate-limited refusal text.
        mode: the vehicle's current mode, for MISSION_CURRENT.mission_mode.
        target_limits: the limits targets are checked against, the ground among them; items
            are checked against the same.
    """

    def __init__(
        self,
        params: Parameters,
        reference: PoseReferenceGenerator,
        origin: tuple[float, float, float],
        send: Callable[[mavlink.MAVLink_message, Address], None],
        broadcast: Callable[[mavlink.MAVLink_message], None],
        notify: Callable[[int, str], None],
        refusal: Callable[[str], None],
        mode: Callable[[], FlightMode],
        target_limits: Callable[[], Limits],
    ) -> None:
        self.origin = origin
        self._broadcast = broadcast
        self._mode = mode
        self.on_mission_replaced: Callable[[], None] = lambda: None
        self.target_limits = target_limits
        self.store = MissionStore()
        self.navigator = MissionNavigator(params, reference, origin, self._reached, self._current_changed)
        self.fence = Fence()
        self.protocol = MissionProtocol(
            self.store, send, notify, refusal, self._check, self.navigator.set_current
        )
        self.store.listeners.append(self._replaced)
        self.store.current_seq = lambda: self.navigator.current

    def limits(self) -> PlanLimits:
        t = self.target_limits()
        return PlanLimits(self.origin, t.max_distance_m, t.max_speed_mps, t.rest_height_m, t.ground_depth_m)

    def _check(self, mission_type: MissionType, items: Sequence[MissionItem]) -> None:
        check_plan(items, mission_type, self.limits())

    def _replaced(self, mission_type: MissionType) -> None:
        items = self.store.items(mission_type)
        if mission_type is MissionType.MISSION:
            self.navigator.load(items)
            self.on_mission_replaced()
            self.broadcast_current()
        elif mission_type is MissionType.FENCE:
            self.fence = Fence.from_items(items, self.origin)

    # -- telemetry ---------------------------------------------------------------------------

    def mission_current(self, _snapshot: object = None) -> mavlink.MAVLink_message:
        """MISSION_CURRENT with ``total``, ``mission_state`` and ``mission_mode`` filled in."""
        nav = self.navigator
        total = len(nav.items) if nav.items else NO_ITEMS
        mode = IN_MISSION_MODE if self._mode() is FlightMode.MISSION else SUSPENDED
        return M.MAVLink_mission_current_message(nav.current, total, int(nav.state), mode)

    def broadcast_current(self) -> None:
        self._broadcast(self.mission_current())

    def _current_changed(self, seq: int) -> None:
        self.broadcast_current()

    def _reached(self, seq: int) -> None:
        self._broadcast(M.MAVLink_mission_item_reached_message(seq))
