"""How the PX4 personality introduces itself to ground stations: versions and PROTOCOL_VERSION.

QGroundControl reads these to decide how to talk to the vehicle (its `Vehicle.cc` and
`PX4FirmwarePlugin.cc`): it asks for PROTOCOL_VERSION (message 300) with REQUEST_MESSAGE and falls
back to MAVLink 1 for the session when the request is refused; it warns "QGroundControl supports
PX4 Pro firmware Version 1.4.1 and above" when AUTOPILOT_VERSION's flight_sw_version is older.
PX4 answers PROTOCOL_VERSION with version 200, min 100, max 200 (`mavlink_main.cpp:
Mavlink::send_protocol_version`).

pymavlink 2.4.50 has no PROTOCOL_VERSION in any dialect (it is marked work-in-progress in
minimal.xml), so the message is defined here, laid out from the XML definition; its CRC extra (217)
was computed with pymavlink's own generator (`mavparse.MAVXML`) from that definition.
"""

from __future__ import annotations

import struct
from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink

# The PX4 release this personality behaves like: the behaviours it copies were read in PX4 v1.15
# sources (navigator takeoff, reposition, FTP), and QGC's checks pass from 1.4.1 on.
PX4_VERSION = (1, 15, 0)
FIRMWARE_RELEASE = 255  # FIRMWARE_VERSION_TYPE_OFFICIAL in the lowest byte
TETHERSIM_VERSION = (0, 1, 0)  # ours, carried in flight_custom_version / middleware_custom_version

PROTOCOL_VERSION_ID = 300
MAVLINK_VERSION, MAVLINK_MIN_VERSION, MAVLINK_MAX_VERSION = 200, 100, 200


def packed_version(major: int, minor: int, patch: int, kind: int = FIRMWARE_RELEASE) -> int:
    """AUTOPILOT_VERSION's uint32 layout: major, minor, patch, type, from the top byte down."""
    return (major << 24) | (minor << 16) | (patch << 8) | kind


def custom_version() -> list[int]:
    """Our own version in the 8 bytes PX4 fills with its git hash: ASCII 'ts0.1.0', zero padded."""
    text = "ts" + ".".join(str(n) for n in TETHERSIM_VERSION)
    return list(text.encode("ascii")[:8].ljust(8, b"\x00"))


class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (300): the MAVLink versions this system speaks."""

    id = PROTOCOL_VERSION_ID
    msgname = "PROTOCOL_VERSION"
    fieldnames = ("version", "min_version", "max_version", "spec_version_hash", "library_version_hash")
    ordered_fieldnames = fieldnames
    fieldtypes = ("uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t")
    fielddisplays_by_name: ClassVar[dict[str, str]] = {}
    fieldenums_by_name: ClassVar[dict[str, str]] = {}
    fieldunits_by_name: ClassVar[dict[str, str]] = {}
    native_format = b"<HHHBB"
    orders = (0, 1, 2, 3, 4)
    lengths = (1, 1, 1, 8, 8)
    array_lengths = (0, 0, 0, 8, 8)
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int, spec_hash: bytes, lib_hash: bytes):
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = spec_hash, lib_hash

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        body = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            self.spec_version_hash,
            self.library_version_hash,
        )
        return self._pack(mav, self.crc_extra, body, force_mavlink1=force_mavlink1)


def protocol_version() -> ProtocolVersionMessage:
    return ProtocolVersionMessage(
        MAVLINK_VERSION, MAVLINK_MIN_VERSION, MAVLINK_MAX_VERSION, bytes(8), bytes(8)
    )
