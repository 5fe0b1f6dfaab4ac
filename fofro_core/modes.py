"""Flight modes and PX4's custom-mode encoding, shared by the vehicle and the ground side.

PX4 packs ``custom_mode`` as ``main_mode << 16 | sub_mode << 24``; we use its numbering for
the modes we have so that QGroundControl, MAVSDK and MAVProxy can switch them. Each mode
also has its MAVLink standard mode (mavlink.io "Standard Flight Modes"), which names it for
ground stations that do not know PX4's numbers.
"""

from __future__ import annotations

from enum import Enum

# MAV_STANDARD_MODE
STANDARD_NON_STANDARD = 0
STANDARD_POSITION_HOLD = 1
STANDARD_SAFE_RECOVERY = 5
STANDARD_MISSION = 6
STANDARD_LAND = 7
STANDARD_TAKEOFF = 8
# MAV_MODE_PROPERTY
PROPERTY_ADVANCED = 1
PROPERTY_NOT_USER_SELECTABLE = 2


class FlightMode(Enum):
    """(main mode, sub mode) in PX4's numbering; the declaration order is the order of the
    modes in AVAILABLE_MODES (index 1 first)."""

    HOLD = (4, 3)
    TAKEOFF = (4, 2)
    LAND = (4, 6)
    MISSION = (4, 4)
    RTL = (4, 5)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def standard_mode(self) -> int:
        """MAV_STANDARD_MODE. HOLD is POSITION_HOLD: it holds position and altitude, which
        is what a ground station's "pause" asks for; OFFBOARD has no standard equivalent."""
        return _STANDARD[self]

    @property
    def display_name(self) -> str:
        """The name in AVAILABLE_MODES (at most 35 characters)."""
        return "Return" if self is FlightMode.RTL else self.name.capitalize()

    @property
    def properties(self) -> int:
        """MAV_MODE_PROPERTY flags: OFFBOARD needs a target stream, so a user cannot just
        select it (as in PX4)."""
        if self is FlightMode.OFFBOARD:
            return PROPERTY_ADVANCED | PROPERTY_NOT_USER_SELECTABLE
        return 0

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode:
        """Decode a heartbeat ``custom_mode``; raises ValueError for unknown modes."""
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> FlightMode:
        """Mode from DO_SET_MODE's param2/param3; raises ValueError naming the numbers."""
        for mode in cls:
            if mode.value == (main, sub):
                return mode
        raise ValueError(f"unknown mode: main mode {main}, sub mode {sub}")

    @classmethod
    def from_standard_mode(cls, standard_mode: int) -> FlightMode:
        """Mode from DO_SET_STANDARD_MODE's param1; ValueError for a standard mode we lack."""
        for mode in cls:
            if standard_mode != STANDARD_NON_STANDARD and mode.standard_mode == standard_mode:
                return mode
        raise ValueError(f"standard mode {standard_mode} is not available on this vehicle")

    @classmethod
    def from_name(cls, name: str) -> FlightMode:
        try:
            return cls[name.strip().upper()]
        except KeyError:
            known = ", ".join(m.name.lower() for m in cls)
            raise ValueError(f"unknown mode {name!r} (known: {known})") from None


_STANDARD = {
    FlightMode.HOLD: STANDARD_POSITION_HOLD,
    FlightMode.TAKEOFF: STANDARD_TAKEOFF,
    FlightMode.LAND: STANDARD_LAND,
    FlightMode.MISSION: STANDARD_MISSION,
    FlightMode.RTL: STANDARD_SAFE_RECOVERY,
    FlightMode.OFFBOARD: STANDARD_NON_STANDARD,
}
