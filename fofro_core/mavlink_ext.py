"""MAVLink messages the vehicle speaks that pymavlink's ``common`` dialect lacks.

- AVAILABLE_MODES (435), CURRENT_MODE (436) and AVAILABLE_MODES_MONITOR (437), the standard
  modes protocol, are in pymavlink's ``development`` dialect (a superset of ``common``): the
  classes are taken from there.
- PROTOCOL_VERSION (300) is in no dialect of the pymavlink we depend on, yet QGroundControl
  asks for it on every connect and falls back to MAVLink 1 (losing ``mission_type``, so
  fence and rally transfers) when it gets no answer. It is defined here the way pymavlink's
  generator defines a message, with the CRC extra of the MAVLink definition (217, checked
  against pymavlink's own CRC routine in the tests), and registered in the ``development``
  dialect's decoder map so that a ``development`` parser reads it.

Messages from any dialect pack with any pymavlink ``MAVLink`` instance: packing uses the
message's own CRC extra.
"""

from __future__ import annotations

import struct
from typing import ClassVar

from pymavlink.dialects.v20 import common, development

MAVLINK_MSG_ID_PROTOCOL_VERSION = 300
MAVLINK_MSG_ID_AVAILABLE_MODES = development.MAVLINK_MSG_ID_AVAILABLE_MODES
MAVLINK_MSG_ID_CURRENT_MODE = development.MAVLINK_MSG_ID_CURRENT_MODE
MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR = development.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR
MAVLINK_MSG_ID_COMPONENT_INFORMATION = 395
MAVLINK_MSG_ID_COMPONENT_METADATA = 397

AvailableModes = development.MAVLink_available_modes_message
CurrentMode = development.MAVLink_current_mode_message
AvailableModesMonitor = development.MAVLink_available_modes_monitor_message


class ProtocolVersion(common.MAVLink_message):
    """PROTOCOL_VERSION (300): the MAVLink versions a system speaks (version ×100)."""

    id = MAVLINK_MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    # pymavlink's generated classes keep their layout in class attributes of these types.
    fieldnames: ClassVar[list[str]] = [
        "version", "min_version", "max_version", "spec_version_hash", "library_version_hash",
    ]  # fmt: skip
    ordered_fieldnames: ClassVar[list[str]] = fieldnames
    fieldtypes: ClassVar[list[str]] = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: ClassVar[dict[str, str]] = {}
    fieldenums_by_name: ClassVar[dict[str, str]] = {}
    fieldunits_by_name: ClassVar[dict[str, str]] = {}
    native_format: ClassVar[bytearray] = bytearray(b"<HHHBB")
    orders: ClassVar[list[int]] = [0, 1, 2, 3, 4]
    lengths: ClassVar[list[int]] = [1, 1, 1, 8, 8]
    array_lengths: ClassVar[list[int]] = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(
        self,
        version: int,
        min_version: int,
        max_version: int,
        spec_version_hash: list[int] | bytes,
        library_version_hash: list[int] | bytes,
    ) -> None:
        common.MAVLink_message.__init__(self, ProtocolVersion.id, ProtocolVersion.msgname)
        self._fieldnames = ProtocolVersion.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = list(spec_version_hash)
        self.library_version_hash = list(library_version_hash)

    def pack(self, mav: common.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            *self.spec_version_hash,
            *self.library_version_hash,
        )
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


development.mavlink_map.setdefault(MAVLINK_MSG_ID_PROTOCOL_VERSION, ProtocolVersion)
# Message id → class, for every message the vehicle speaks (common's and the ones above).
MESSAGE_CLASSES: dict[int, type[common.MAVLink_message]] = development.mavlink_map
