"""Standard flight modes (mavlink.io "Standard Flight Modes"): the messages that name the
vehicle's modes for any ground station.

- AVAILABLE_MODES: one per mode, on request (REQUEST_MESSAGE 435 with param2 the 1-based
  index, or 0 for all), with the mode's name, MAV_STANDARD_MODE and PX4 custom mode;
- CURRENT_MODE: streamed, and sent whenever the mode changes;
- AVAILABLE_MODES_MONITOR: streamed at the spec's low rate; the set of modes never changes,
  so its sequence number stays 0.
"""

from __future__ import annotations

from fofro_core.mavlink_ext import AvailableModes, AvailableModesMonitor, CurrentMode
from fofro_core.modes import FlightMode

MODES: tuple[FlightMode, ...] = tuple(FlightMode)  # AVAILABLE_MODES order: index 1 is MODES[0]
MODES_SEQ = 0
MONITOR_INTERVAL_US = 3_333_333  # "nominally 0.3 Hz"


def available_modes(index: int) -> AvailableModes:
    """AVAILABLE_MODES for the mode at 1-based ``index``; ValueError out of range."""
    if not 1 <= index <= len(MODES):
        raise ValueError(f"mode index {index} is out of range [1, {len(MODES)}]")
    mode = MODES[index - 1]
    return AvailableModes(
        len(MODES), index, mode.standard_mode, mode.custom_mode, mode.properties, mode.display_name.encode()
    )


def current_mode(mode: FlightMode, intended: FlightMode) -> CurrentMode:
    """CURRENT_MODE: the mode flown and the one last asked for (they differ after a failsafe)."""
    return CurrentMode(mode.standard_mode, mode.custom_mode, intended.custom_mode)


def monitor() -> AvailableModesMonitor:
    return AvailableModesMonitor(MODES_SEQ)
