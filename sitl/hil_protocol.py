"""The PX4 simulator protocol, simulator side, as bytes in and bytes out (no sockets here).

Encodes HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, HEARTBEAT and COMMAND_ACK with one reusable
pymavlink MAVLink 2 object (common dialect), the three sent every frame through `mavlink_wire`'s
precompiled packing (the same bytes), and decodes the autopilot's byte stream with pymavlink's
parser in robust mode (HIL_ACTUATOR_CONTROLS through `mavlink_wire`'s fast path): malformed bytes,
bad CRCs, unknown messages and NaN or out-of-range actuator values are counted by kind and discarded
or clamped, and the parser resynchronises on the next frame.
The socket side is `sitl.hil_link`.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavlink_wire import HotEncoder, HotParser

# HIL_SENSOR fields_updated groups (PX4 takes a group only when all its bits are set).
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111 << 3
FIELDS_MAG = 0b111 << 6
FIELDS_BARO = (1 << 9) | (1 << 11) | (1 << 12)  # abs pressure, pressure altitude, temperature
FIELDS_ALL_SIMULATED = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO  # no airspeed sensor

MODE_FLAG_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED in HIL_ACTUATOR_CONTROLS.mode
FLAG_LOCKSTEP = 1  # HIL_ACTUATOR_CONTROLS.flags bit 0: the autopilot runs in lockstep
CG = 9.80665  # m/s^2, the "g" of milli-g fields

# Kinds of bad input, the keys of HilDecoder.issues.
MALFORMED_BYTES = "malformed_bytes"
BAD_CRC = "bad_crc"
BAD_FRAME = "bad_frame"
UNKNOWN_MESSAGE = "unknown_message"
NAN_ACTUATOR = "nan_actuator"
OUT_OF_RANGE_ACTUATOR = "out_of_range_actuator"
ISSUE_KINDS = (MALFORMED_BYTES, BAD_CRC, BAD_FRAME, UNKNOWN_MESSAGE, NAN_ACTUATOR, OUT_OF_RANGE_ACTUATOR)


@dataclass(frozen=True)
class ActuatorControls:
    """One decoded, validated HIL_ACTUATOR_CONTROLS: motor commands 0..1 (zeros when disarmed)."""

    time_usec: int
    commands: np.ndarray  # (motor count,) in [0, 1]
    armed: bool
    lockstep: bool


@dataclass(frozen=True)
class MessageIntervalRequest:
    """MAV_CMD_SET_MESSAGE_INTERVAL: interval_us -1 stops the message, 0 restores its default."""

    message_id: int
    interval_us: float
    source_system: int
    source_component: int


@dataclass(frozen=True)
class UnsupportedCommand:
    command: int
    source_system: int
    source_component: int


@dataclass(frozen=True)
class AutopilotHeartbeat:
    system_id: int
    component_id: int
    base_mode: int


def _floats(values) -> list[float]:
    """An array's (or a sequence's) elements as Python floats."""
    return values.tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]


def _int16(value: float) -> int:
    return int(max(-32768, min(32767, round(value))))


def _uint16(value: float) -> int:
    return int(max(0, min(65535, round(value))))


def course_over_ground_cdeg(north: float, east: float) -> int:
    """Course over ground (cdeg, 0..35999), 65535 (unknown) when slower than 0.1 m/s."""
    if math.hypot(north, east) < 0.1:
        return 65535
    return round(math.degrees(math.atan2(east, north)) % 360.0 * 100.0) % 36000


# sent every sensor frame (HIL_GPS at the GPS rate): packed without pymavlink's per-message objects
_HOT_OUT = (
    mavlink.MAVLink_hil_sensor_message,
    mavlink.MAVLink_hil_gps_message,
    mavlink.MAVLink_hil_state_quaternion_message,
)


class HilEncoder:
    """Turns simulator values into MAVLink 2 bytes; one MAVLink object keeps the sequence numbers."""

    def __init__(self, system_id: int, component_id: int) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._hot = HotEncoder(self._mav, _HOT_OUT)

    def hil_sensor(
        self,
        time_usec: int,
        accel: np.ndarray,
        gyro: np.ndarray,
        mag: np.ndarray,
        pressure_hpa: float,
        pressure_alt_m: float,
        temperature_c: float,
    ) -> bytes:
        """accel m/s^2 (specific force, FRD), gyro rad/s, mag gauss, pressure hPa, altitude m, degC."""
        return self._hot.pack(
            mavlink.MAVLink_hil_sensor_message,
            time_usec,
            accel[0],
            accel[1],
            accel[2],
            gyro[0],
            gyro[1],
            gyro[2],
            mag[0],
            mag[1],
            mag[2],
            pressure_hpa,
            0.0,
            pressure_alt_m,
            temperature_c,
            FIELDS_ALL_SIMULATED,
            0,
        )

    def hil_gps(
        self,
        time_usec: int,
        fix_type: int,
        latitude_deg: float,
        longitude_deg: float,
        altitude_m: float,
        velocity_ned: tuple[float, float, float],
        eph_m: float,
        epv_m: float,
        satellites: int,
    ) -> bytes:
        """A fix in WGS84 (degE7, mm MSL, cm/s, cdeg); without a fix every value is sent as unknown."""
        pack, gps = self._hot.pack, mavlink.MAVLink_hil_gps_message
        if fix_type < 2:
            return pack(gps, time_usec, fix_type, 0, 0, 0, 65535, 65535, 65535, 0, 0, 0, 65535, 0, 0, 0)
        vn, ve, vd = velocity_ned
        return pack(
            gps,
            time_usec,
            fix_type,
            round(latitude_deg * 1e7),
            round(longitude_deg * 1e7),
            round(altitude_m * 1000.0),
            _uint16(eph_m * 100.0),
            _uint16(epv_m * 100.0),
            _uint16(math.hypot(vn, ve) * 100.0),
            _int16(vn * 100.0),
            _int16(ve * 100.0),
            _int16(vd * 100.0),
            course_over_ground_cdeg(vn, ve),
            satellites,
            0,
            0,
        )

    def hil_state_quaternion(
        self,
        time_usec: int,
        quaternion: np.ndarray,
        body_rates: np.ndarray,
        latitude_deg: float,
        longitude_deg: float,
        altitude_m: float,
        velocity_ned: np.ndarray,
        airspeed: float,
        specific_force: np.ndarray,
    ) -> bytes:
        """Ground truth: quaternion (w, x, y, z) body FRD to NED, rad/s, degE7, mm, cm/s, milli-g."""
        vn, ve, vd = _floats(velocity_ned)  # Python floats: numpy scalars' arithmetic costs 5x
        fx, fy, fz = _floats(specific_force)
        return self._hot.pack(
            mavlink.MAVLink_hil_state_quaternion_message,
            time_usec,
            _floats(quaternion),
            *_floats(body_rates),
            round(latitude_deg * 1e7),
            round(longitude_deg * 1e7),
            round(altitude_m * 1000.0),
            _int16(vn * 100.0),
            _int16(ve * 100.0),
            _int16(vd * 100.0),
            _uint16(airspeed * 100.0),
            _uint16(airspeed * 100.0),
            _int16(fx / CG * 1000.0),
            _int16(fy / CG * 1000.0),
            _int16(fz / CG * 1000.0),
        )

    def heartbeat(self) -> bytes:
        m = self._mav
        return m.heartbeat_encode(
            mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
        ).pack(m)

    def command_ack(self, command: int, result: int, target_system: int, target_component: int) -> bytes:
        m = self._mav
        return m.command_ack_encode(command, result, 0, 0, target_system, target_component).pack(m)


class HilDecoder:
    """Parses the autopilot's byte stream into validated events; counts what it had to discard.

    `issues` counts each kind of bad input; `new_issues` lists kinds seen for the first time since the
    last call to `take_new_issues`, so the caller can log each kind once.
    """

    def __init__(self, motor_count: int, system_id: int) -> None:
        self.motor_count = motor_count
        self.system_id = system_id
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._hot = HotParser(self._parser, (mavlink.MAVLink_hil_actuator_controls_message,))
        self.issues: Counter[str] = Counter()
        self.messages = 0
        self._new: list[tuple[str, str]] = []

    def _issue(self, kind: str, detail: str, amount: int = 1) -> None:
        if self.issues[kind] == 0:
            self._new.append((kind, detail))
        self.issues[kind] += amount

    def take_new_issues(self) -> list[tuple[str, str]]:
        new, self._new = self._new, []
        return new

    def feed(self, data: bytes) -> list[object]:
        """Events decoded from `data` (any chunking of the stream; partial frames wait for more bytes)."""
        try:
            messages = self._hot.parse_records(data)  # HIL_ACTUATOR_CONTROLS as a record: fields only
        except Exception as exc:  # robust mode should not raise; if it does, drop the chunk, not the link
            self._issue(BAD_FRAME, f"parser error: {exc}", len(data))
            return []
        events: list[object] = []
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                if "CRC" in reason:
                    self._issue(BAD_CRC, reason)
                elif reason.startswith("Bad prefix"):
                    self._issue(MALFORMED_BYTES, reason, max(1, len(getattr(msg, "data", b"")) or 1))
                else:
                    self._issue(BAD_FRAME, reason)
                continue
            if kind.startswith("UNKNOWN_"):
                self._issue(UNKNOWN_MESSAGE, kind)
                continue
            self.messages += 1
            event = self._decode(msg, kind)
            if event is not None:
                events.append(event)
        return events

    def _decode(self, msg: object, kind: str) -> object | None:
        if kind == "HIL_ACTUATOR_CONTROLS":
            return self._actuators(msg)
        if kind == "HEARTBEAT":
            return AutopilotHeartbeat(msg.get_srcSystem(), msg.get_srcComponent(), int(msg.base_mode))
        if kind == "COMMAND_LONG" and msg.target_system in (0, self.system_id):
            if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                return MessageIntervalRequest(
                    int(msg.param1), float(msg.param2), msg.get_srcSystem(), msg.get_srcComponent()
                )
            return UnsupportedCommand(int(msg.command), msg.get_srcSystem(), msg.get_srcComponent())
        return None  # a valid message the simulator has no use for

    def _actuators(self, msg: object) -> ActuatorControls:
        raw = list(msg.controls[: self.motor_count])  # plain floats: cheaper than numpy for 4..8 values
        raw += [0.0] * (self.motor_count - len(raw))
        bad = [x for x in raw if not math.isfinite(x)]
        if bad:
            self._issue(NAN_ACTUATOR, f"non-finite motor command {raw}", len(bad))
            raw = [x if math.isfinite(x) else 0.0 for x in raw]
        outside = [x for x in raw if x < 0.0 or x > 1.0]
        if outside:
            self._issue(OUT_OF_RANGE_ACTUATOR, f"motor command outside 0..1 {raw}", len(outside))
            raw = [min(max(x, 0.0), 1.0) for x in raw]
        armed = bool(msg.mode & MODE_FLAG_ARMED)
        commands = np.array(raw) if armed else np.zeros(self.motor_count)
        return ActuatorControls(int(msg.time_usec), commands, armed, bool(msg.flags & FLAG_LOCKSTEP))
