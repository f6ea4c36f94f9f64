"""ArduPilot's JSON SITL protocol, physics side, as bytes in and bytes out (no sockets here).

ArduPilot (`libraries/SITL/SIM_JSON.cpp`, `JSON::output_servos`) sends one binary servo packet per
frame over UDP: little-endian `uint16 magic, uint16 frame_rate, uint32 frame_count, uint16 pwm[16]`
(magic 18458), or `pwm[32]` with magic 29569 (SERVO_32_ENABLE). The physics answers each with one
JSON object on a line (`libraries/SITL/examples/JSON/readme.md`): timestamp (s), imu.gyro (rad/s,
body), imu.accel_body (m/s^2, body), position and velocity (NED, m and m/s), quaternion, and
optional sensors. `JSON::parse_sensors` is not a general JSON parser: it finds each key with
`strstr` and reads a vector with `sscanf("[%f, %f, %f]")` right after `"key":`, so the line must be
compact (no space after a colon), which `encode_state` guarantees.

Motor mapping: ArduCopter numbers a quad-X's motors (`AP_MotorsMatrix::setup_quad_matrix`,
MOTOR_FRAME_TYPE_X) 1 at +45 deg CCW, 2 at -135 deg CCW, 3 at -45 deg CW, 4 at +135 deg CW (angles
from forward, clockwise seen from above); servo output i carries motor i (SERVOi_FUNCTION = 33 + i - 1
by default). `motor_map` finds each of those motors among `vehicle_model.rotors`' frame by position
and spin, so the geometry has one home and a mismatch is an error, not a silent mix-up.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass

import numpy as np

from vehicle_model import rotors

MAGIC_16 = 18458
MAGIC_32 = 29569
_HEADER = struct.Struct("<HHI")
PACKET_16 = struct.Struct("<HHI16H")
PACKET_32 = struct.Struct("<HHI32H")
DEFAULT_PORT = 9002

PWM_MIN_US = 1000.0  # ArduCopter's MOT_PWM_MIN / MOT_PWM_MAX defaults in SITL: 1000..2000 us
PWM_MAX_US = 2000.0
PWM_PLAUSIBLE_US = (800, 2200)  # a motor channel outside this (and not 0, "no output") is nonsense

# Kinds of bad input, the keys of ServoDecoder.issues.
WRONG_MAGIC = "wrong_magic"
WRONG_LENGTH = "wrong_length"
BAD_FRAME_RATE = "bad_frame_rate"
ABSURD_PWM = "absurd_pwm"
ISSUE_KINDS = (WRONG_MAGIC, WRONG_LENGTH, BAD_FRAME_RATE, ABSURD_PWM)

# ArduCopter's motor tables: (angle from forward in degrees, clockwise seen from above; spin).
ARDUCOPTER_FRAMES: dict[str, list[tuple[float, float]]] = {
    "quad_x": [(45.0, rotors.CCW), (-135.0, rotors.CCW), (-45.0, rotors.CW), (135.0, rotors.CW)],
}


@dataclass(frozen=True)
class ServoPacket:
    """One decoded servo packet: the frame it asks for and every channel's pulse width (us)."""

    frame_rate: int  # Hz: the physics should step 1 / frame_rate
    frame_count: int
    pwm: tuple[int, ...]  # 16 or 32 channels


class ServoDecoder:
    """Checks and decodes servo packets; bad ones are counted by kind and return None."""

    def __init__(self, motor_channels: int) -> None:
        self.motor_channels = motor_channels
        self.issues: Counter[str] = Counter({kind: 0 for kind in ISSUE_KINDS})
        self.last_issue = ""

    def decode(self, data: bytes) -> tuple[ServoPacket | None, str]:
        """(packet, "") or (None, why it was refused)."""
        if len(data) < _HEADER.size:
            return self._bad(WRONG_LENGTH, f"{len(data)} bytes, shorter than the 8-byte header")
        magic, frame_rate, frame_count = _HEADER.unpack_from(data)
        if magic == MAGIC_16:
            layout = PACKET_16
        elif magic == MAGIC_32:
            layout = PACKET_32
        else:
            return self._bad(WRONG_MAGIC, f"magic {magic}, expected {MAGIC_16} or {MAGIC_32}")
        if len(data) != layout.size:
            return self._bad(
                WRONG_LENGTH, f"{len(data)} bytes with magic {magic}, expected {layout.size}"
            )
        if frame_rate == 0:
            return self._bad(BAD_FRAME_RATE, "frame_rate 0")
        fields = layout.unpack(data)
        pwm = fields[3:]
        low, high = PWM_PLAUSIBLE_US
        for channel, value in enumerate(pwm[: self.motor_channels], start=1):
            if value != 0 and not low <= value <= high:
                why = f"channel {channel} pulse {value} us, expected 0 or {low}..{high}"
                return self._bad(ABSURD_PWM, why)
        return ServoPacket(frame_rate, frame_count, pwm), ""

    def _bad(self, kind: str, why: str) -> tuple[None, str]:
        self.issues[kind] += 1
        self.last_issue = kind
        return None, why


def encode_servos(frame_rate: int, frame_count: int, pwm: list[int] | tuple[int, ...]) -> bytes:
    """A servo packet as ArduPilot sends it (16 channels, or 32 when more are given); for tests and tools."""
    channels = list(pwm)
    if len(channels) <= 16:
        return PACKET_16.pack(MAGIC_16, frame_rate, frame_count, *(channels + [0] * (16 - len(channels))))
    return PACKET_32.pack(MAGIC_32, frame_rate, frame_count, *(channels + [0] * (32 - len(channels))))


def motor_map(frame: rotors.Frame) -> list[int]:
    """For ArduCopter motor i (0-based), the index of the same rotor in `frame` (PX4 order)."""
    table = ARDUCOPTER_FRAMES.get(frame.name)
    if table is None:
        raise ValueError(
            f"the ArduPilot JSON backend knows ArduCopter's layout only for {sorted(ARDUCOPTER_FRAMES)}, "
            f"not {frame.name!r}"
        )
    angles = np.degrees(np.arctan2(frame.positions[:, 1], frame.positions[:, 0]))
    mapping = []
    for angle, spin in table:
        gap = np.abs((angles - angle + 180.0) % 360.0 - 180.0)
        # Same quadrant (asymmetric frames such as the iris put rotors up to ~15 deg off the diagonal).
        candidates = [i for i in range(frame.count) if gap[i] < 40.0 and frame.spin[i] == spin]
        if len(candidates) != 1:
            raise ValueError(f"no single rotor of {frame.name} at {angle:g} deg spinning {spin:+g}")
        mapping.append(candidates[0])
    return mapping


def motor_commands(packet: ServoPacket, mapping: list[int]) -> np.ndarray:
    """Normalised rotor speed commands 0..1 in the frame's order from the motor channels' PWM.

    1000 us (or 0, no output) is stopped, 2000 us full; what lies between maps linearly, as the
    normalised command of PX4's outputs does.
    """
    commands = np.zeros(len(mapping))
    for motor, rotor in enumerate(mapping):
        pwm = packet.pwm[motor]
        u = 0.0 if pwm == 0 else (pwm - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US)
        commands[rotor] = min(max(u, 0.0), 1.0)
    return commands


_STATE_FORMAT = (
    '{"timestamp":%r,"imu":{"gyro":[%r,%r,%r],"accel_body":[%r,%r,%r]},'
    '"position":[%r,%r,%r],"velocity":[%r,%r,%r],"quaternion":[%r,%r,%r,%r]'
)


def encode_state(
    time_s: float,
    gyro: np.ndarray,
    accel_body: np.ndarray,
    position_ned: np.ndarray,
    velocity_ned: np.ndarray,
    quaternion: np.ndarray,
    rangefinder_m: float | None = None,
    apparent_wind: tuple[float, float] | None = None,
    rpm: np.ndarray | None = None,
) -> bytes:
    """One JSON line (compact, newline-framed, as `JSON::recv_fdm` splits on '\\n').

    quaternion is (w, x, y, z), body FRD to NED (ArduPilot's q1..q4); apparent_wind is (direction rad,
    clockwise from the nose with 0 = head to wind; speed m/s); rpm in the frame's (PX4) order. Written
    with a format string rather than json.dumps (a third of the frame's cost at 400 Hz); every value
    is a finite Python float (the caller's state is checked for divergence), so the text is JSON.
    """
    vectors = np.concatenate([gyro, accel_body, position_ned, velocity_ned, quaternion]).tolist()
    text = _STATE_FORMAT % (float(time_s), *vectors)
    if rangefinder_m is not None and math.isfinite(rangefinder_m):
        text += f',"rng_1":{float(rangefinder_m)!r}'
    if apparent_wind is not None:
        direction, speed = float(apparent_wind[0]), float(apparent_wind[1])
        text += f',"windvane":{{"direction":{direction!r},"speed":{speed!r}}}'
    if rpm is not None:
        text += ',"motor":{"rpm":[' + ",".join(repr(v) for v in np.asarray(rpm, dtype=float).tolist()) + "]}"
    return ("\n" + text + "}\n").encode()


def apparent_wind(
    attitude: np.ndarray, velocity_ned: np.ndarray, wind_ned: np.ndarray
) -> tuple[float, float]:
    """The wind a vane on the vehicle sees: (direction it comes from, rad clockwise from the nose; m/s).

    The air moves past the vehicle at wind - velocity; rotated into the body, a head wind flows
    backward (-x), which is direction 0.
    """
    flow = attitude.T @ (np.asarray(wind_ned) - np.asarray(velocity_ned))
    speed = math.hypot(float(flow[0]), float(flow[1]))
    if speed < 1e-9:
        return 0.0, 0.0
    return math.atan2(-float(flow[1]), -float(flow[0])), speed


def downward_range(attitude: np.ndarray, height_m: float, max_range_m: float = 40.0) -> float | None:
    """Distance along the body's down axis to the flat ground at `height_m` below; None out of range."""
    down_z = float(attitude[2, 2])  # NED z component of the body z axis
    if down_z < 0.2 or height_m < 0.0:
        return None
    distance = height_m / down_z
    return distance if distance <= max_range_m else None
