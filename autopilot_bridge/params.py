"""The autopilot's parameter table: typed, ranged, in a fixed order, PX4 names where PX4 has one.

The table is invariant (same names, order and count for the whole run) because the MAVLink
parameter protocol addresses parameters by index and announces a constant param_count. A value
that is out of range, of the wrong type, not one of the allowed choices, or that would break a
relation between parameters (MPC_THR_MIN < MPC_THR_MAX ...) is refused with a reason and the old
value stays. Every module reads its numbers from here, never from the simulator.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

FLOAT = "FLOAT"
INT32 = "INT32"

# Failsafe actions shared by NAV_DLL_ACT, TET_FAIL_ACT and COM_EST_FAIL_ACT (PX4's NAV_DLL_ACT numbers).
ACTION_NONE, ACTION_HOLD, ACTION_RTL, ACTION_LAND = 0, 1, 2, 3
# COM_OBL_RC_ACT uses PX4's own numbering: 0 position mode, 3 return, 4 land, 5 hold.
OBL_POSCTL, OBL_RTL, OBL_LAND, OBL_HOLD = 0, 3, 4, 5
# TET_ANCHOR_MODE: where the tether's anchor is.
ANCHOR_FIXED, ANCHOR_ON_TARGET = 0, 1


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its name (at most 16 characters, the MAVLink limit), type, default and limits."""

    name: str
    kind: str
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str
    choices: tuple[int, ...] | None = None  # for INT32 enumerations: the allowed values

    def __post_init__(self) -> None:
        if len(self.name) > 16:
            raise ValueError(f"parameter name {self.name!r} is longer than 16 characters")
        if self.kind not in (FLOAT, INT32):
            raise ValueError(f"{self.name}: kind must be FLOAT or INT32")
        reason = self.check(self.default)
        if reason:
            raise ValueError(f"{self.name}: default {self.default!r} is invalid: {reason}")

    def check(self, value: float) -> str | None:
        """None if `value` is acceptable for this parameter, else the reason it is not."""
        if not math.isfinite(value):
            return "not a finite number"
        if self.kind == INT32 and value != int(value):
            return "must be an integer"
        if value < self.minimum or value > self.maximum:
            return f"out of range [{self.minimum:g}, {self.maximum:g}]"
        if self.choices is not None and int(value) not in self.choices:
            return f"must be one of {list(self.choices)}"
        return None


def _f(name: str, default: float, lo: float, hi: float, unit: str, text: str) -> ParamSpec:
    return ParamSpec(name, FLOAT, default, lo, hi, unit, text)


def _i(
    name: str, default: int, lo: int, hi: int, text: str, choices: tuple[int, ...] | None = None
) -> ParamSpec:
    return ParamSpec(name, INT32, default, lo, hi, "", text, choices)


_ACTIONS = (ACTION_NONE, ACTION_HOLD, ACTION_RTL, ACTION_LAND)

SPECS: tuple[ParamSpec, ...] = (
    # The vehicle as the autopilot believes it to be (defaults: the paper's Table 1 quad-X).
    _f("VEH_MASS", 2.132, 0.1, 50.0, "kg", "vehicle mass without tether"),
    _f("VEH_IXX", 0.043, 1e-4, 10.0, "kg m^2", "roll inertia"),
    _f("VEH_IYY", 0.055, 1e-4, 10.0, "kg m^2", "pitch inertia"),
    _f("VEH_IZZ", 0.092, 1e-4, 10.0, "kg m^2", "yaw inertia"),
    _f("VEH_ARM_LEN", 0.36, 0.05, 3.0, "m", "centre to rotor axis (quad-X, PX4 motor order)"),
    _f("VEH_GRAVITY", 9.796, 9.7, 9.9, "m/s^2", "local gravity"),
    _f("MOT_THRUST_MAX", 12.0, 0.5, 200.0, "N", "thrust of one motor at command 1 (T = Tmax u^2)"),
    _f("MOT_TORQUE_COEF", 0.016, 0.001, 0.2, "m", "rotor drag torque per newton of thrust"),
    _f("MOT_TIME_CONST", 0.03, 0.0, 0.5, "s", "first-order motor lag, used to model the thrust delivered"),
    _f("MOT_SPIN_MIN", 0.15, 0.0, 0.4, "", "motor command while armed on the ground (idle spin)"),
    # Position control: the Santos et al. PD, written in PX4's cascaded gains (see docs/autopilot.md).
    _f("MPC_XY_P", 0.95, 0.0, 5.0, "1/s", "horizontal position error to velocity setpoint"),
    _f("MPC_Z_P", 1.0, 0.0, 5.0, "1/s", "vertical position error to velocity setpoint"),
    _f("MPC_XY_VEL_P_ACC", 1.8, 0.5, 10.0, "1/s", "horizontal velocity error to acceleration"),
    _f("MPC_Z_VEL_P_ACC", 4.0, 1.0, 15.0, "1/s", "vertical velocity error to acceleration"),
    _f("MPC_XY_VEL_I_ACC", 0.0, 0.0, 10.0, "1/s^2", "horizontal integral gain (0: off, the default)"),
    _f("MPC_Z_VEL_I_ACC", 0.0, 0.0, 10.0, "1/s^2", "vertical integral gain (0: off, the default)"),
    _i("MPC_USE_HTE", 1, 0, 1, "hover thrust estimate: learn the extra weight carried (tether) in flight"),
    _f("MPC_XY_CRUISE", 2.0, 0.1, 10.0, "m/s", "horizontal speed in auto modes"),
    _f("MPC_XY_VEL_MAX", 5.0, 0.1, 15.0, "m/s", "horizontal speed limit in every mode"),
    _f("MPC_Z_VEL_MAX_UP", 2.0, 0.1, 8.0, "m/s", "climb rate limit"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.1, 4.0, "m/s", "descent rate limit"),
    _f("MPC_TKO_SPEED", 1.5, 0.1, 5.0, "m/s", "takeoff climb rate"),
    _f("MPC_LAND_SPEED", 0.7, 0.1, 3.0, "m/s", "landing descent rate"),
    _f("MPC_TILTMAX_AIR", 35.0, 5.0, 70.0, "deg", "maximum tilt of the thrust vector"),
    _f("MPC_THR_MIN", 0.1, 0.0, 0.5, "", "minimum collective thrust in flight, fraction of the maximum"),
    _f("MPC_THR_MAX", 0.9, 0.5, 1.0, "", "maximum collective thrust, fraction of the maximum"),
    _f("MPC_XY_ERR_MAX", 2.0, 0.1, 10.0, "m", "integral term clamp expressed as position error"),
    # Attitude control: PD on SO(3) as a P attitude loop feeding a P rate loop (gains x inertia = N m).
    _f("MC_ROLL_P", 6.5, 0.5, 15.0, "1/s", "roll attitude error to rate setpoint"),
    _f("MC_PITCH_P", 6.5, 0.5, 15.0, "1/s", "pitch attitude error to rate setpoint"),
    _f("MC_YAW_P", 2.8, 0.1, 10.0, "1/s", "yaw attitude error to rate setpoint"),
    _f("MC_ROLLRATE_P", 20.0, 1.0, 80.0, "1/s", "roll rate error to angular acceleration (PX4: normalised)"),
    _f("MC_PITCHRATE_P", 20.0, 1.0, 80.0, "1/s", "pitch rate error to angular acceleration"),
    _f("MC_YAWRATE_P", 8.0, 0.5, 40.0, "1/s", "yaw rate error to angular acceleration"),
    _f("MC_ROLLRATE_MAX", 220.0, 10.0, 1800.0, "deg/s", "roll rate setpoint limit"),
    _f("MC_PITCHRATE_MAX", 220.0, 10.0, 1800.0, "deg/s", "pitch rate setpoint limit"),
    _f("MC_YAWRATE_MAX", 90.0, 5.0, 1800.0, "deg/s", "yaw rate setpoint limit"),
    # Estimator.
    _i("EST_USE_TRUTH", 0, 0, 1, "1: use HIL_STATE_QUATERNION ground truth instead of the estimator"),
    _f("ATT_W_ACC", 0.4, 0.0, 5.0, "1/s", "attitude filter: accelerometer correction gain"),
    _f("ATT_W_MAG", 0.2, 0.0, 5.0, "1/s", "attitude filter: magnetometer correction gain"),
    _f("ATT_W_GYRO_BIAS", 0.05, 0.0, 1.0, "1/s^2", "attitude filter: gyro bias learning gain"),
    _f("EKF2_MAG_DECL", 3.0, -180.0, 180.0, "deg", "magnetic declination, east positive (3: Zurich)"),
    _i(
        "EKF2_DECL_TYPE",
        1,
        0,
        1,
        "1: declination from the World Magnetic Model at the GPS origin (as PX4's geo_lookup); "
        "0: EKF2_MAG_DECL",
    ),
    _f("EKF2_ACC_NOISE", 0.35, 0.01, 5.0, "m/s^2", "accelerometer noise for the position filter"),
    _f("EKF2_ACC_B_NOISE", 0.003, 0.0, 1.0, "m/s^3", "accelerometer bias random walk"),
    _f("EKF2_GPS_P_NOISE", 0.5, 0.01, 10.0, "m", "GPS position noise floor"),
    _f("EKF2_GPS_V_NOISE", 0.3, 0.01, 5.0, "m/s", "GPS velocity noise floor"),
    _f("EKF2_BARO_NOISE", 0.5, 0.01, 15.0, "m", "barometric altitude noise"),
    _f("EST_GPS_TIMEOUT", 1.0, 0.1, 10.0, "s", "GPS silence after which the position estimate is unhealthy"),
    # MAVLink identity (read at start, as PX4 reads it at boot: a change applies at the next start).
    _i("MAV_SYS_ID", 1, 1, 250, "MAVLink system id of this vehicle (several vehicles: 1, 2, ...)"),
    # Commander: arming, landing, failsafes.
    _f("COM_DISARM_LAND", 2.0, 0.0, 20.0, "s", "disarm this long after landing (0: never)"),
    _f("COM_DISARM_PRFLT", 10.0, 0.0, 60.0, "s", "disarm if armed on the ground this long without takeoff"),
    _f("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "s", "GCS heartbeat silence that counts as data link loss"),
    _i("NAV_DLL_ACT", ACTION_NONE, 0, 3, "data link loss action: 0 none, 1 hold, 2 RTL, 3 land", _ACTIONS),
    _f("COM_OF_LOSS_T", 1.0, 0.1, 60.0, "s", "offboard setpoint silence that counts as offboard loss"),
    _i(
        "COM_OBL_RC_ACT",
        OBL_POSCTL,
        0,
        5,
        "offboard loss action: 0 position hold, 3 RTL, 4 land, 5 hold",
        (OBL_POSCTL, OBL_RTL, OBL_LAND, OBL_HOLD),
    ),
    _i(
        "COM_EST_FAIL_ACT",
        ACTION_LAND,
        1,
        3,
        "estimator unhealthy in flight: 1 hold, 2 RTL, 3 land",
        (ACTION_HOLD, ACTION_RTL, ACTION_LAND),
    ),
    _f("LNDMC_Z_VEL_MAX", 0.5, 0.05, 3.0, "m/s", "landed detector: vertical speed below this"),
    _f("LNDMC_XY_VEL_MAX", 1.5, 0.05, 5.0, "m/s", "landed detector: horizontal speed below this"),
    _f("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "s", "landed detector: conditions held this long"),
    _f("LNDMC_ALT_GND", 0.5, 0.05, 3.0, "m", "landed detector: height above home below this"),
    # Navigator.
    _f("MIS_TAKEOFF_ALT", 2.5, 0.5, 100.0, "m", "takeoff altitude above home when none is given"),
    _f("NAV_ACC_RAD", 0.5, 0.05, 10.0, "m", "horizontal acceptance radius of a waypoint"),
    _f("NAV_MC_ALT_RAD", 0.3, 0.05, 10.0, "m", "vertical acceptance radius of a waypoint"),
    _f("RTL_RETURN_ALT", 3.0, 0.5, 100.0, "m", "minimum altitude above home for the return leg"),
    # Tether (no sensor: the tension is estimated from thrust and acceleration).
    _f("TET_LENGTH", 10.0, 0.5, 500.0, "m", "tether length; bounds every distance from the anchor"),
    _f("TET_MASS", 0.3, 0.0, 50.0, "kg", "tether mass, used for the first guess of the weight carried"),
    _f("TET_REACH_MARGIN", 1.0, 0.0, 100.0, "m", "keep this much tether in reserve: reach = length - margin"),
    _f("TET_TENSION_MAX", 15.0, 0.5, 500.0, "N", "estimated tension above this is a failsafe"),
    _f("TET_TENSION_T", 1.0, 0.0, 30.0, "s", "tension must stay above the limit this long to trigger"),
    _i("TET_FAIL_ACT", ACTION_RTL, 0, 3, "over-tension action: 0 warn, 1 hold, 2 RTL, 3 land", _ACTIONS),
    _i("TET_FF_EN", 0, 0, 1, "1: feed the estimated tether force forward into the position loop"),
    _f("TET_FF_TAU", 0.5, 0.02, 10.0, "s", "low-pass time constant of the tether force estimate"),
    _f("TET_HTE_TAU", 3.0, 0.1, 60.0, "s", "time constant of the hover thrust (weight) estimate"),
    _f("TET_SUPPLY_V", 24.0, 1.0, 1000.0, "V", "voltage of the ground power supply, reported as battery"),
    # Where the tether is anchored (winch or ground point): the reach is measured from there. NED
    # offsets from the first home of the boot (0, 0, 0: the anchor is that first home).
    _f("TET_ANCHOR_N", 0.0, -1000.0, 1000.0, "m", "tether anchor: north of the first home of the boot"),
    _f("TET_ANCHOR_E", 0.0, -1000.0, 1000.0, "m", "tether anchor: east of the first home of the boot"),
    _f("TET_ANCHOR_ALT", 0.0, -100.0, 100.0, "m", "tether anchor: above the first home of the boot"),
    _i(
        "TET_ANCHOR_MODE",
        ANCHOR_FIXED,
        0,
        1,
        "0: the anchor is fixed (first home + TET_ANCHOR_*); 1: it rides the follow target "
        "(its position + TET_ANCHOR_*)",
        (ANCHOR_FIXED, ANCHOR_ON_TARGET),
    ),
    # The ground winch, as its WINCH_STATUS reports it (winch_status.py).
    _f("TET_WINCH_TOUT", 2.0, 0.2, 60.0, "s", "WINCH_STATUS older than this is stale: back to the estimate"),
    _f("TET_WINCH_SPD", 0.0, 0.0, 20.0, "m/s", "the winch's line-speed limit: climb and descend no faster "
       "(0: no winch limit)"),
    _i("TET_WINCH_AUTO", 1, 0, 1, "1: pay out / reel in a braked winch for take-off and landing (DO_WINCH)"),
    # Follow target (PX4's FlightTaskAutoFollowTarget names; tethersim's defaults suit a short tether).
    _f("FLW_TGT_HT", 5.0, 1.0, 500.0, "m", "follow height above home (FLW_TGT_ALT_M 0, 1) or the target (2)"),
    _f("FLW_TGT_DST", 0.0, 0.0, 500.0, "m", "horizontal distance from the target"),
    _f("FLW_TGT_FA", 180.0, -180.0, 180.0, "deg", "angle from the target's course, clockwise (180: behind)"),
    _i("FLW_TGT_ALT_M", 0, 0, 2, "altitude: 0 above home, 1 above terrain (flat: home), 2 track the target",
       (0, 1, 2)),
    # ArduCopter's FOLLOW (AP_Follow names), read by the ArduCopter personality only.
    _i("FOLL_ENABLE", 0, 0, 1, "ArduCopter FOLLOW: 1 enables the mode"),
    _i("FOLL_SYSID", 0, 0, 255, "ArduCopter FOLLOW: the target's system id (0: the first one heard)"),
    _f("FOLL_OFS_X", 0.0, -100.0, 100.0, "m", "ArduCopter FOLLOW: offset north (forward, FOLL_OFS_TYPE 1)"),
    _f("FOLL_OFS_Y", 0.0, -100.0, 100.0, "m", "ArduCopter FOLLOW: offset east (or right)"),
    _f("FOLL_OFS_Z", 0.0, -100.0, 100.0, "m", "ArduCopter FOLLOW: offset down (negative: above the target)"),
    _i("FOLL_OFS_TYPE", 0, 0, 1, "ArduCopter FOLLOW offsets: 0 north-east-down, 1 along the target's course",
       (0, 1)),
    # What QGroundControl's setup pages read (PX4 SITL's values); they change nothing in flight.
    _i("SYS_AUTOSTART", 4001, 1, 9_999_999, "airframe id: 4001 is PX4's generic quadcopter X"),
    _i("CAL_GYRO0_ID", 1310988, 1, 2**31 - 1, "device id of the calibrated gyro (PX4 SITL's simulated IMU)"),
    _i("CAL_ACC0_ID", 1310988, 1, 2**31 - 1, "device id of the calibrated accelerometer (PX4 SITL's)"),
    _i("CAL_MAG0_ID", 197388, 1, 2**31 - 1, "device id of the calibrated magnetometer (PX4 SITL's)"),
)


def _bits_float(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def _float_bits(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", float(value)))[0]


class ParamTable:
    """The live values. `version` increases on every accepted change, so users cache derived data."""

    def __init__(self, specs: tuple[ParamSpec, ...] = SPECS) -> None:
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError("duplicate parameter names")
        self.specs = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._values = [float(s.default) for s in specs]
        self.version = 0
        reason = self._relations()
        if reason:
            raise ValueError(f"default parameters break a relation: {reason}")

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def index(self, name: str) -> int:
        """Index of `name`, or -1 if there is no such parameter."""
        return self._index.get(name, -1)

    def __getitem__(self, name: str) -> float:
        return self._values[self._index[name]]

    def get_int(self, name: str) -> int:
        return int(self._values[self._index[name]])

    def value_at(self, index: int) -> float:
        return self._values[index]

    def set(self, name: str, value: float) -> str | None:
        """Set one parameter. Returns None on success, else the reason it was refused (nothing changes)."""
        i = self._index.get(name)
        if i is None:
            return f"unknown parameter {name!r}"
        value = float(value)
        reason = self.specs[i].check(value)
        if reason:
            return f"{name} {value:g}: {reason}"
        old = self._values[i]
        self._values[i] = value
        reason = self._relations()
        if reason:
            self._values[i] = old
            return f"{name} {value:g}: {reason}"
        if value != old:
            self.version += 1
        return None

    def _relations(self) -> str | None:
        """Relations between parameters that no single range can express."""
        if self["MPC_THR_MIN"] >= self["MPC_THR_MAX"]:
            return "MPC_THR_MIN must stay below MPC_THR_MAX"
        if self["TET_REACH_MARGIN"] >= self["TET_LENGTH"]:
            return "TET_REACH_MARGIN must stay below TET_LENGTH"
        hover = (self["VEH_MASS"] + self["TET_MASS"]) * self["VEH_GRAVITY"]
        if hover >= 4 * self["MOT_THRUST_MAX"] * self["MPC_THR_MAX"]:
            return "the motors could not lift the vehicle and its tether below MPC_THR_MAX"
        return None

    # MAVLink wire encoding: INT32 values travel bit for bit inside the float field (PX4 "bytewise").
    def wire_value(self, index: int) -> float:
        spec = self.specs[index]
        value = self._values[index]
        return _bits_float(int(value)) if spec.kind == INT32 else value

    def from_wire(self, name: str, wire: float) -> float:
        """The value a PARAM_SET means for parameter `name` (bytewise INT32 decoding)."""
        i = self._index.get(name)
        if i is not None and self.specs[i].kind == INT32:
            return float(_float_bits(wire))
        return float(wire)

    def tether_reach(self, length: float | None = None) -> float:
        """How far from the tether anchor (3D) the vehicle may go: the tether's length (TET_LENGTH, or
        the `length` a winch allows) less the reserve; never negative."""
        available = self["TET_LENGTH"] if length is None else min(length, self["TET_LENGTH"])
        return max(available - self["TET_REACH_MARGIN"], 0.0)
