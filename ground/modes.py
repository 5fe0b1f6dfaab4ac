"""Flight modes in PX4's custom-mode numbering (DESIGN.md, issue 3).

The vehicle reports and accepts PX4's main/sub-mode numbers so that clients which speak PX4
(MAVSDK, QGroundControl) can switch modes. The HEARTBEAT ``custom_mode`` packs them as
``(main << 16) | (sub << 24)``; MAV_CMD_DO_SET_MODE carries them unpacked in param2/param3.
"""

from __future__ import annotations

import enum


class FlightMode(enum.Enum):
    """The vehicle's modes; each value is PX4's ``(main mode, sub mode)``."""

    OFFBOARD = (6, 0)
    HOLD = (4, 3)
    TAKEOFF = (4, 2)
    LAND = (4, 6)

    @property
    def main(self) -> int:
        return self.value[0]

    @property
    def sub(self) -> int:
        return self.value[1]

    @property
    def custom_mode(self) -> int:
        """This mode as a HEARTBEAT ``custom_mode``."""
        return encode_custom_mode(self.main, self.sub)


def encode_custom_mode(main: int, sub: int) -> int:
    """PX4's HEARTBEAT ``custom_mode``: main mode in byte 2, sub mode in byte 3."""
    if not (0 <= main <= 0xFF and 0 <= sub <= 0xFF):
        raise ValueError(f"mode numbers must be bytes, got main {main}, sub {sub}")
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """Inverse of :func:`encode_custom_mode`: ``(main, sub)``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_from_custom(custom_mode: int) -> FlightMode | None:
    """The :class:`FlightMode` a HEARTBEAT ``custom_mode`` names, or None if it names none."""
    main_sub = decode_custom_mode(custom_mode)
    return next((m for m in FlightMode if m.value == main_sub), None)


def parse_mode(name: str) -> FlightMode:
    """A mode by name, case-insensitive; ValueError naming the offending text otherwise."""
    try:
        return FlightMode[name.strip().upper()]
    except KeyError:
        known = ", ".join(m.name.lower() for m in FlightMode)
        raise ValueError(f"unknown mode {name!r} (known: {known})") from None
