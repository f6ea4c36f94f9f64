"""A small stand-in physics server for protocol tests: PX4 simulator protocol over TCP, lockstep.

It listens, accepts one autopilot at a time, sends HIL_SENSOR every 4 ms of simulated time (plus
HIL_GPS at 10 Hz and HIL_STATE_QUATERNION at 50 Hz) and steps the physics of tests' ClosedLoop only
after the HIL_ACTUATOR_CONTROLS for the last sensor frame arrives. It records every actuator message.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
from closed_loop import HOME, Physics
from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge import geo
from autopilot_bridge.rotation import to_quaternion


class FakeSimulator(threading.Thread):
    def __init__(self, port: int = 0, lockstep_timeout: float = 2.0, **loop_kwargs) -> None:
        super().__init__(daemon=True)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", port))
        self.server.listen(1)
        self.server.settimeout(0.2)
        self.port = self.server.getsockname()[1]
        self.loop = Physics(**loop_kwargs)
        self.lockstep_timeout = lockstep_timeout
        self.actuators: list = []  # every HIL_ACTUATOR_CONTROLS received, in order
        self.sent_times: list[int] = []  # time_usec of every HIL_SENSOR sent
        self.lockstep_since = -1  # time_usec of the first frame answered with the lockstep flag
        self.sensor_frames = 0
        self.drop_requested = threading.Event()
        self.connections = 0
        self.stopping = threading.Event()
        self.lock = threading.Lock()

    def stop(self) -> None:
        self.stopping.set()
        self.join(timeout=5)
        self.server.close()

    def run(self) -> None:
        while not self.stopping.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.connections += 1
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(self.lockstep_timeout)
            try:
                self._serve(conn)
            except OSError:
                pass
            finally:
                conn.close()
                self.loop.commands = np.zeros(4)

    def _frame(self, mav: mavlink.MAVLink) -> bytes:
        loop = self.loop
        out = b""
        imu = loop.imu()
        if loop.steps % 25 == 0:
            g = loop.gps()
            out += mav.hil_gps_encode(
                g.time_usec,
                3,
                round(g.latitude_deg * 1e7),
                round(g.longitude_deg * 1e7),
                round(g.altitude_m * 1000),
                30,
                40,
                0,
                *(round(v * 100) for v in g.velocity_ned),
                65535,
                12,
            ).pack(mav)
        if loop.steps % 5 == 0:
            s = loop.state
            lat, lon, alt = geo.to_geodetic(*s.position, *HOME)
            out += mav.hil_state_quaternion_encode(
                loop.time_usec,
                to_quaternion(s.attitude).tolist(),
                *map(float, s.body_rates),
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt * 1000),
                *(round(v * 100) for v in s.velocity),
                0,
                0,
                0,
                0,
                0,
            ).pack(mav)
        out += mav.hil_sensor_encode(
            imu.time_usec, *imu.accel, *imu.gyro, *imu.mag, imu.pressure_hpa, 0.0, 0.0, 20.0, 8191
        ).pack(mav)
        return out

    def drop(self) -> None:
        """Close the current connection and start time over, as a restarted server would."""
        self.drop_requested.set()

    def _serve(self, conn: socket.socket) -> None:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        lockstep = False
        while not self.stopping.is_set():
            if self.drop_requested.is_set():
                self.drop_requested.clear()
                self.loop.time_usec = 1_000_000
                return
            sent_time = self.loop.time_usec
            conn.sendall(self._frame(mav))
            with self.lock:
                self.sent_times.append(sent_time)
            self.sensor_frames += 1
            got = None  # the answer to this frame; a late answer to an earlier one is recorded only
            deadline = time.monotonic() + (self.lockstep_timeout if lockstep else 0.004)
            while got is None and time.monotonic() < deadline:
                try:
                    conn.settimeout(max(deadline - time.monotonic(), 0.0005))
                    data = conn.recv(4096)
                except (TimeoutError, BlockingIOError):
                    continue
                if not data:
                    return
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                        with self.lock:
                            self.actuators.append(m)
                        if m.time_usec == sent_time:
                            got = m
            if got is None and lockstep:
                return  # a silent lockstep autopilot is a fault
            if got is not None:
                if not lockstep and got.flags & 1:
                    lockstep, self.lockstep_since = True, sent_time
                self.loop.commands = np.array(got.controls[:4]) if got.mode & 128 else np.zeros(4)
            self.loop.advance(self.loop.commands)
