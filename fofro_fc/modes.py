"""Flight modes and PX4's custom-mode encoding, shared by the vehicle and the ground side.

PX4 packs ``custom_mode`` as ``main_mode << 16 | sub_mode << 24``; we use its numbering for
the modes we have so that QGroundControl, MAVSDK and MAVProxy can switch them.
"""

from __future__ import annotations

from enum import Enum


class FlightMode(Enum):
    """(main mode, sub mode) in PX4's numbering."""

    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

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
    def from_name(cls, name: str) -> FlightMode:
        try:
            return cls[name.strip().upper()]
        except KeyError:
            known = ", ".join(m.name.lower() for m in cls)
            raise ValueError(f"unknown mode {name!r} (known: {known})") from None
