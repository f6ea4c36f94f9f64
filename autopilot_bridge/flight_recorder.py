"""One armed period as a ULog byte stream: what to record and when, without touching a file.

`start` returns the header and the definitions (formats, info, every parameter's value at arming,
the subscriptions); each `step` returns the data due at that sensor sample (topics at their rates,
the GPS fix when a new one arrived, parameter changes, a sync message every second); `text` returns
one logged string per STATUSTEXT. flight_log.py writes the bytes; this module only computes them.
"""

from __future__ import annotations

from autopilot_bridge import log_topics, ulog
from autopilot_bridge.flight_stack import FlightStack
from autopilot_bridge.log_topics import FlightContext
from autopilot_bridge.params import INT32
from autopilot_bridge.scheduler import RateDivider
from autopilot_bridge.topics import ImuSample, LandedState

SYNC_INTERVAL_US = 1_000_000
SOFTWARE_VERSION = "0.1.0"


class FlightRecorder:
    def __init__(self, stack: FlightStack) -> None:
        self.stack = stack
        self.logged = (*log_topics.LOGGED, log_topics.GPS)
        # (ULog message id, topic, its divider) of the topics logged at a rate; the rest on a new fix
        self._timed = [(msg_id, item, RateDivider(item.rate_hz))
                       for msg_id, item in enumerate(self.logged) if item.rate_hz > 0]
        self._on_new_fix = [(msg_id, item) for msg_id, item in enumerate(self.logged) if item.rate_hz <= 0]
        self._last_step_us = -1
        self._next_due_us = -1  # the earliest divider's next time: no topic is due before it
        self.param_values: list[float] = []
        self.param_version = -1
        self.last_gps_usec = -1
        self.next_sync_us = 0
        self.context: FlightContext | None = None

    def start(self, now_us: int, start_utc: str) -> bytes:
        """Header and definitions section; `start_utc` (ISO 8601) goes into the info messages."""
        params = self.stack.params
        out = [ulog.header(now_us), ulog.flag_bits()]
        out += [ulog.format_definition(item.topic) for item in self.logged]
        out += [
            ulog.info("sys_name", "tethersim"),
            ulog.info("ver_hw", "SITL"),
            ulog.info("ver_sw", SOFTWARE_VERSION),
            ulog.info("sys_toolchain", "CPython"),
            ulog.info("time_ref_utc", 0),
            ulog.info("tethersim_start_utc", start_utc),
        ]
        self.param_values = [params.value_at(i) for i in range(len(params))]
        self.param_version = params.version
        out += [self._param(i) for i in range(len(params))]
        out += [ulog.subscription(msg_id, item.topic) for msg_id, item in enumerate(self.logged)]
        self.next_sync_us = now_us + SYNC_INTERVAL_US
        self.context = FlightContext(self.stack, ImuSample(), now_us, armed_us=now_us)
        return b"".join(out)

    def _param(self, index: int) -> bytes:
        spec = self.stack.params.specs[index]
        return ulog.parameter(spec.name, self.param_values[index], spec.kind == INT32)

    def step(self, imu: ImuSample, now_us: int) -> bytes:
        """The records due at this sensor sample (simulated time `imu.time_usec`, log time `now_us`)."""
        c = self.context
        if c is None:
            raise RuntimeError("FlightRecorder.step before start")
        c.imu, c.now_us = imu, now_us
        if not c.takeoff_us and self.stack.commander.landed_state != LandedState.ON_GROUND:
            c.takeoff_us = now_us
        out = []
        params = self.stack.params
        if params.version != self.param_version:
            self.param_version = params.version
            for i in range(len(params)):
                value = params.value_at(i)
                if value != self.param_values[i]:
                    self.param_values[i] = value
                    out.append(self._param(i))
        now = imu.time_usec
        # Between two steps on a clock going forward, no RateDivider is due (nor re-anchors) before
        # its next time: the rate topics are looked at only from the earliest of those on.
        if not self._last_step_us < now < self._next_due_us:
            for msg_id, item, divider in self._timed:
                if divider.due(now):
                    values = item.sample(c)
                    if values is not None:
                        out.append(ulog.data(msg_id, item.topic, values))
            self._next_due_us = min(divider.next_us for _, _, divider in self._timed)
        self._last_step_us = now
        gps = self.stack.last_gps
        if gps is not None and gps.time_usec != self.last_gps_usec:
            self.last_gps_usec = gps.time_usec
            for msg_id, item in self._on_new_fix:
                values = item.sample(c)
                if values is not None:
                    out.append(ulog.data(msg_id, item.topic, values))
        if now_us >= self.next_sync_us:
            self.next_sync_us = now_us + SYNC_INTERVAL_US
            out.append(ulog.sync())
        return b"".join(out)

    def text(self, severity: int, text: str, now_us: int) -> bytes:
        return ulog.logged_string(severity, now_us, text)
