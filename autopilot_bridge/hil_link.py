"""The HAL over PX4's simulator protocol: a TCP client of the physics server, as PX4 SITL is.

Receives HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION; sends HEARTBEAT and, for every HIL_SENSOR,
exactly one HIL_ACTUATOR_CONTROLS (controls[0..3] motor commands 0..1, mode 1|128 when armed else 0,
flags 1 = lockstep), which is what lets a lockstep server take its next step. Wire units (degE7, mm,
cm/s, mG) are converted to SI here and nowhere else.
"""

from __future__ import annotations

import logging
import math
import socket

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.hal import Sample
from autopilot_bridge.topics import GpsSample, ImuSample, TruthSample
from mavlink_wire import HotEncoder, HotParser

log = logging.getLogger(__name__)

MODE_ARMED = 1 | 128  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_SAFETY_ARMED
FLAG_LOCKSTEP = 1
RECV_BYTES = 65536
# every sensor frame's messages, framed by mavlink_wire (the same bytes and messages as pymavlink's)
HOT_IN = (
    mavlink.MAVLink_hil_sensor_message,
    mavlink.MAVLink_hil_gps_message,
    mavlink.MAVLink_hil_state_quaternion_message,
)
HOT_OUT = (mavlink.MAVLink_hil_actuator_controls_message,)


def imu_from_message(m: mavlink.MAVLink_hil_sensor_message) -> ImuSample:
    """From the message or its record (mavlink_wire)."""
    return ImuSample(
        time_usec=int(m.time_usec),
        accel=np.array([m.xacc, m.yacc, m.zacc]),
        gyro=np.array([m.xgyro, m.ygyro, m.zgyro]),
        mag=np.array([m.xmag, m.ymag, m.zmag]),
        pressure_hpa=float(m.abs_pressure),
        fields_updated=int(m.fields_updated),
    )


def gps_from_message(m: mavlink.MAVLink_hil_gps_message, clock_usec: int) -> GpsSample:
    """`clock_usec` stamps the fix on the autopilot's clock (the last HIL_SENSOR's time), as PX4's
    `SimulatorMavlink::handle_message_hil_gps` does; HIL_GPS.time_usec is UTC, kept as time_utc_usec."""
    return GpsSample(
        time_usec=clock_usec,
        time_utc_usec=int(m.time_usec),
        latitude_deg=m.lat * 1e-7,
        longitude_deg=m.lon * 1e-7,
        altitude_m=m.alt * 1e-3,
        velocity_ned=np.array([m.vn, m.ve, m.vd]) * 0.01,
        eph_m=math.nan if m.eph == 65535 else m.eph * 0.01,
        epv_m=math.nan if m.epv == 65535 else m.epv * 0.01,
        fix_type=int(m.fix_type),
        satellites=int(m.satellites_visible),
        course_deg=math.nan if m.cog == 65535 else m.cog * 0.01,
        ground_speed=math.nan if m.vel == 65535 else m.vel * 0.01,
    )


def truth_from_message(m: mavlink.MAVLink_hil_state_quaternion_message) -> TruthSample:
    """From the message or its record; the four vectors are slices of one array."""
    cm, milli_g = 0.01, 9.80665e-3
    values = np.array([
        *m.attitude_quaternion, m.rollspeed, m.pitchspeed, m.yawspeed, m.vx * cm, m.vy * cm, m.vz * cm,
        m.xacc * milli_g, m.yacc * milli_g, m.zacc * milli_g,
    ], dtype=float)
    return TruthSample(
        time_usec=int(m.time_usec),
        quaternion=values[0:4],
        body_rates=values[4:7],
        latitude_deg=m.lat * 1e-7,
        longitude_deg=m.lon * 1e-7,
        altitude_m=m.alt * 1e-3,
        velocity_ned=values[7:10],
        accel_body=values[10:13],
    )


class HilLink:
    """Implements hal.Hal. One connection at a time; `connect` is retried by the caller."""

    def __init__(
        self, host: str = "127.0.0.1", port: int = 4560, system_id: int = 1, component_id: int = 1
    ) -> None:
        self.address = (host, port)
        self._sock: socket.socket | None = None
        self._new_mavlink(system_id, component_id)
        self.sensor_count = 0
        self.clock_usec = 0  # time_usec of the last HIL_SENSOR: the autopilot's clock

    def _new_mavlink(self, system_id: int, component_id: int) -> None:
        """A fresh parser (and sequence numbers) per connection."""
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self._parser = HotParser(self._mav, HOT_IN)
        self._encoder = HotEncoder(self._mav, HOT_OUT)

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else -1

    def connect(self) -> bool:
        if self._sock is not None:
            return True
        try:
            sock = socket.create_connection(self.address, timeout=1.0)
        except OSError:
            return False
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._sock = sock
        self._new_mavlink(self._mav.srcSystem, self._mav.srcComponent)
        log.info("connected to the simulator at %s:%d", *self.address)
        self.write_heartbeat()
        return True

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None
            log.warning("simulator link closed")

    def read(self) -> list[Sample]:
        if self._sock is None:
            return []
        try:
            data = self._sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            log.warning("simulator link error: %s", exc)
            self.close()
            return []
        if not data:
            self.close()
            return []
        samples: list[Sample] = []
        for m in self._parser.parse_records(data):
            kind = m.get_type()
            if kind == "HIL_SENSOR":
                if getattr(m, "id", 0) == 0:
                    samples.append(imu_from_message(m))
                    self.sensor_count += 1
                    self.clock_usec = int(m.time_usec)
            elif kind == "HIL_GPS":
                if getattr(m, "id", 0) == 0:
                    samples.append(gps_from_message(m, self.clock_usec))
            elif kind == "HIL_STATE_QUATERNION":
                samples.append(truth_from_message(m))
        return samples

    def _send(self, msg) -> None:
        self._send_bytes(msg.pack(self._mav))

    def _send_bytes(self, data: bytes) -> None:
        if self._sock is None:
            return
        try:
            self._sock.sendall(data)
        except (BlockingIOError, InterruptedError):
            log.warning("simulator link congested: message dropped")
        except OSError as exc:
            log.warning("simulator link error on send: %s", exc)
            self.close()
        self._mav.seq = (self._mav.seq + 1) % 256

    def write_motors(self, time_usec: int, commands: np.ndarray, armed: bool) -> None:
        controls = [0.0] * 16
        if armed:  # on floats, not numpy scalars: the same min/max, a fraction of the cost
            for i, u in enumerate(np.asarray(commands, dtype=float)[:16].tolist()):
                controls[i] = min(max(u, 0.0), 1.0)
        self._send_bytes(self._encoder.pack(
            mavlink.MAVLink_hil_actuator_controls_message,
            time_usec, controls, MODE_ARMED if armed else 0, FLAG_LOCKSTEP,
        ))

    def write_heartbeat(self) -> None:
        self._send(
            self._mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_ACTIVE
            )
        )
