"""The physics server's configuration: one frozen dataclass per section, loaded from one TOML file.

Every parameter of the vehicle, rotors, tether, environment, wind, sensors, rates, home, links and
Zenoh lives here with its unit beside it, so `tethersim sim --print-config` shows all of them. A file
only needs the keys it changes; everything else comes from a preset ("field", the default tethered
drone, or "paper", the Table 1 bench case). Errors name the file, the key and what was expected, and
nothing half-loaded reaches the server.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import tomli_w

PRESETS = ("field", "paper", "iris")
FRAMES = ("quad_x", "octo_x")
TETHER_MODELS = ("geometric", "paper")
TETHER_LAYOUTS = ("ground", "hanging")
LOCKSTEP_MODES = ("auto", "on", "off")
ZENOH_MODES = ("peer", "client")
MAG_FIELD_MODELS = ("wmm", "fixed")
BASE_KINDS = ("fixed", "truck", "ship")
TRUCK_PATHS = ("line", "circle", "rectangle")
FOLLOW_TARGET_MODES = ("auto", "on", "off")


class ConfigError(ValueError):
    """A configuration value is wrong: says where (file and key), what was expected and what was found."""

    def __init__(self, source: str, key: str, message: str) -> None:
        super().__init__(f"{source}: {key}: {message}" if key else f"{source}: {message}")
        self.source = source
        self.key = key


def _doc(text: str, **kwargs: Any) -> Any:
    """A dataclass field whose help text (unit first) is printed beside it by --print-config."""
    if "default" not in kwargs and "default_factory" not in kwargs:
        raise TypeError("_doc needs a default")
    return field(metadata={"doc": text}, **kwargs)


@dataclass(frozen=True)
class HomeConfig:
    """Where NED (0, 0, 0) is on the WGS84 ellipsoid: the ground under the vehicle's start point."""

    latitude_deg: float = _doc("deg, WGS84", default=47.397742)
    longitude_deg: float = _doc("deg, WGS84", default=8.545594)
    altitude_m: float = _doc(
        "m above mean sea level of the ground at home (geoid = ellipsoid here)", default=488.0
    )


@dataclass(frozen=True)
class StartConfig:
    """Where the vehicle starts: landed on its gear at (north, east), or hanging in the air."""

    north_m: float = _doc("m, NED", default=0.0)
    east_m: float = _doc("m, NED", default=0.0)
    yaw_deg: float = _doc("deg, heading of the body x axis from north", default=0.0)
    altitude_m: float = _doc(
        "m above ground of the centre of mass; used only with tether.layout = 'hanging'", default=0.0
    )


@dataclass(frozen=True)
class VehicleConfig:
    """The multicopter as a rigid body (defaults: the paper's Table 1 quad-X)."""

    mass: float = _doc("kg", default=2.132)
    inertia: tuple[float, float, float] = _doc(
        "kg m^2, principal moments about body x, y, z (FRD)", default=(0.043, 0.055, 0.092)
    )
    arm_length: float = _doc("m, centre to rotor axis", default=0.36)
    frame: str = _doc("rotor layout: 'quad_x' or 'octo_x' (PX4 motor order)", default="quad_x")
    rotor_positions: tuple[tuple[float, float], ...] = _doc(
        "m, (x, y) of each rotor in body FRD, PX4 motor order; empty: a ring of arm_length", default=()
    )
    drag_area: float = _doc("m^2, drag coefficient times frontal area (quadratic drag)", default=0.05)
    gear_points: tuple[tuple[float, float, float], ...] = _doc(
        "m, landing-gear feet in body FRD",
        default=((0.15, 0.15, 0.12), (0.15, -0.15, 0.12), (-0.15, 0.15, 0.12), (-0.15, -0.15, 0.12)),
    )
    gear_stiffness: float = _doc("N/m per foot", default=5000.0)
    gear_damping: float = _doc("N s/m per foot", default=75.0)
    gear_friction: float = _doc("Coulomb friction coefficient of a foot on the ground", default=0.8)


@dataclass(frozen=True)
class RotorConfig:
    """Every motor of the frame: command u in [0, 1] is normalised speed, thrust = max_thrust u^2."""

    max_thrust: float = _doc("N per motor at command 1", default=12.0)
    torque_coefficient: float = _doc("m, drag torque (N m) per newton of thrust", default=0.016)
    time_constant: float = _doc("s, first-order lag of rotor speed behind the command", default=0.03)
    time_constant_down: float = _doc(
        "s, lag when a rotor slows down (Gazebo's timeConstantDown); 0: the same as time_constant",
        default=0.0,
    )
    max_speed_rad_s: float = _doc(
        "rad/s, rotor speed at command 1 (only reported: ArduPilot JSON motor rpm)", default=1100.0
    )


@dataclass(frozen=True)
class TetherConfig:
    """The tether: n rigid links with a point mass at each outer end, springs and dampers at the joints.

    Defaults: the field drone's light power tether, 10 m in 20 links of 0.5 m, 30 g/m, tied to a ground
    winch 1 m north of home. docs/sitl.md explains the stiffness and damping.
    """

    links: int = _doc("number of links (0: no tether)", default=20)
    node_mass: float = _doc("kg at the outer end of each link (0.015 kg per 0.5 m = 30 g/m)", default=0.015)
    link_length: float = _doc("m per link", default=0.5)
    stiffness: float = _doc("N m/rad, bending spring of every joint between links", default=0.2)
    damping: float = _doc("N m s/rad, bending damper of every joint between links", default=0.1)
    root_stiffness: float = _doc(
        "N m/rad, joint between the vehicle's down axis and link 1 (0: a swivel)", default=0.0
    )
    root_damping: float = _doc("N m s/rad, root joint damper", default=0.0)
    model: str = _doc(
        "'geometric' (frame-invariant bending) or 'paper' (polar angles, Eq. 8)", default="geometric"
    )
    paper_epsilon: float = _doc("regularisation of 1/sin(theta), 'paper' model only", default=0.05)
    diameter: float = _doc("m, for air drag", default=0.006)
    drag_coefficient: float = _doc("cylinder in cross-flow", default=1.2)
    anchored: bool = _doc("tie the last node to `anchor` (a ground winch)", default=True)
    anchor: tuple[float, float, float] = _doc(
        "m, NED point of the winch (z = 0 is the ground)", default=(1.0, 0.0, 0.0)
    )
    anchor_stiffness: float = _doc(
        "N/m, axial spring of the segment from last node to anchor", default=1000.0
    )
    anchor_damping: float = _doc("N s/m, axial damper of the anchor segment", default=5.0)
    anchor_length: float = _doc(
        "m, rest length of the anchor segment (pulls only when stretched)", default=0.0
    )
    ground_friction: float = _doc("Coulomb friction coefficient of a node lying on the ground", default=0.5)
    layout: str = _doc(
        "initial shape: 'ground' (laid on the ground, ending at the anchor when anchored) "
        "or 'hanging' (straight down from a vehicle at start.altitude_m)",
        default="ground",
    )


@dataclass(frozen=True)
class WinchConfig:
    """The ground winch at the anchor (sitl.ground_winch): a drum that pays the tether out and reels it in.

    Off by default: the tether then has the fixed length of [tether]. On, the deployed length starts at
    `initial_length`, the tether is cut into links of tether.link_length and its mass follows
    `linear_density`; the drum and its controllers are vehicle_model.winch (docs/physics.md, section 9).
    """

    enabled: bool = _doc("simulate the winch (the tether's length varies)", default=False)
    initial_length: float = _doc("m of cable out at the start", default=3.0)
    linear_density: float = _doc("kg/m of the cable", default=0.03)
    fairlead_mass: float = _doc("kg, the drum node (the cable's exit, not cable)", default=0.05)
    mode: str = _doc("'tension', 'rate', 'length', 'lock', 'relax' or 'retract'", default="tension")
    tension: float = _doc("N, set tension of the 'tension' mode", default=3.0)
    rate: float = _doc("m/s, line speed of the 'rate' mode (positive pays out)", default=0.0)
    length: float = _doc("m, deployed length of the 'length' mode", default=5.0)
    retract_rate: float = _doc("m/s, reel-in speed of the 'retract' mode", default=0.5)
    radius: float = _doc("m, drum radius", default=0.1)
    inertia: float = _doc("kg m^2, drum and motor (the wound cable is added)", default=0.02)
    max_torque: float = _doc("N m, motor torque limit either way", default=5.0)
    max_speed: float = _doc("m/s, motor line-speed limit", default=2.0)
    brake_torque: float = _doc("N m, holding torque of the brake", default=10.0)
    max_length: float = _doc("m, cable on the drum", default=100.0)
    min_length: float = _doc("m, the shortest the winch reels in to", default=0.5)
    viscous_drag: float = _doc("N m s/rad, bearings and free-spool drag", default=0.002)
    status_hz: float = _doc("Hz of simulation time, WINCH_STATUS to the ground station", default=5.0)
    mavlink: bool = _doc("serve the winch's MAVLink component (id 169) on the ground link", default=True)


@dataclass(frozen=True)
class BaseConfig:
    """The base the anchor (the winch) rides: fixed ground, a truck or a ship (vehicle_model.base_motion).

    The base is placed so that the anchor is at tether.anchor at t = 0; it moves from there as a pure
    function of time. `anchor_offset` is the winch's lever arm on the base (body FRD: forward, right,
    down of the truck's road point or the ship's reference point). docs/sitl.md, "The moving base".
    """

    kind: str = _doc("'fixed' (the ground), 'truck' or 'ship'", default="fixed")
    heading_deg: float = _doc("deg from north: the road's start direction, or the ship's course", default=0.0)
    speed: float = _doc("m/s, the truck's cruise speed, or the ship's forward speed", default=5.0)
    anchor_offset: tuple[float, float, float] = _doc(
        "m, the winch on the base, body FRD (forward, right, down) of its reference point",
        default=(-2.0, 0.0, -1.5),
    )
    max_acceleration: float = _doc("m/s^2, truck: speed-up limit", default=1.0)
    max_jerk: float = _doc("m/s^3, truck: jerk limit of its S-curve start", default=1.0)
    path: str = _doc("truck: 'line', 'circle' or 'rectangle' (straights joined by quarter circles)",
                     default="line")
    radius: float = _doc("m, truck: the circle's or the corners' radius (< 0 turns left)", default=50.0)
    length: float = _doc("m, truck: the rectangle's first and third straights", default=100.0)
    width: float = _doc("m, truck: the rectangle's second and fourth straights", default=40.0)
    start_time: float = _doc("s of simulation time the truck sets off (at rest before)", default=0.0)
    significant_height: float = _doc("m, ship: the sea's significant wave height Hs", default=2.0)
    peak_period: float = _doc("s, ship: the spectrum's peak period Tp", default=8.8)
    gamma: float = _doc("ship: JONSWAP peak enhancement (1 = Pierson-Moskowitz)", default=1.0)
    wave_direction_deg: float = _doc("deg from north, ship: where the waves go", default=210.0)
    sea_seed: int = _doc("ship: seed of the wave phases and frequencies", default=0)
    ship_length: float = _doc("m, ship: waterline length", default=40.0)
    beam: float = _doc("m, ship: beam", default=8.0)
    follow_target: str = _doc(
        "FOLLOW_TARGET on the ground link: 'auto' (when the base moves), 'on' or 'off'", default="auto"
    )
    follow_target_hz: float = _doc("Hz of simulation time, FOLLOW_TARGET", default=4.0)
    system_id: int = _doc(
        "MAVLink system id the base reports itself from (0: 100 + link.system_id, wrapping past 255; "
        "never the vehicle's)",
        default=0,
    )

    @property
    def moving(self) -> bool:
        return self.kind != "fixed"


@dataclass(frozen=True)
class GroundLinkConfig:
    """The ground hardware's MAVLink link: one UDP socket for the winch (component 169) and the base.

    It sends to the ground station's port and, when `autopilot_address` is set, to the autopilot's GCS
    link too (which then reads WINCH_STATUS and FOLLOW_TARGET as a flight controller does).
    """

    host: str = _doc("address the ground link's UDP socket binds to (loopback by default)",
                     default="127.0.0.1")
    port: int = _doc("UDP port of the ground link's socket (0: any free port)", default=0)
    gcs_address: str = _doc("host:port the ground hardware reports to (the GCS port)",
                            default="127.0.0.1:14550")
    autopilot_address: str = _doc(
        "host:port of the autopilot's GCS link (its --gcs-port) to report to as well; '' = none",
        default="",
    )


@dataclass(frozen=True)
class EnvironmentConfig:
    """Gravity, air and the ground plane z = 0."""

    gravity: float = _doc("m/s^2 (Table 1)", default=9.796)
    air_density: float = _doc("kg/m^3; 0 switches all drag off", default=1.225)
    ground_contact: bool = _doc("the ground plane z = 0 exists", default=True)
    node_contact_frequency: float = _doc(
        "rad/s, natural frequency of a tether node on the ground", default=100.0
    )
    node_contact_damping_ratio: float = _doc("damping ratio of a tether node on the ground", default=1.0)
    friction_velocity: float = _doc(
        "m/s, below it Coulomb friction is smoothed into viscous friction", default=0.01
    )


@dataclass(frozen=True)
class WindConfig:
    """Where the air blows to (NED), plus an optional 1-cosine gust and Dryden-like turbulence."""

    mean: tuple[float, float, float] = _doc("m/s, NED velocity of the air", default=(0.0, 0.0, 0.0))
    gust_amplitude: tuple[float, float, float] = _doc(
        "m/s, NED peak of the gust; zeros: no gust", default=(0.0, 0.0, 0.0)
    )
    gust_start: float = _doc("s of simulation time", default=10.0)
    gust_duration: float = _doc("s", default=2.0)
    turbulence_intensity: float = _doc("m/s RMS per axis; 0: no turbulence", default=0.0)
    turbulence_length_scale: float = _doc("m, Dryden length scale", default=50.0)
    turbulence_reference_speed: float = _doc(
        "m/s, converts the spatial spectrum to time; the speed the frozen turbulence moves downwind",
        default=5.0,
    )
    field_origin: tuple[float, float, float] = _doc(
        "m, NED, where home lies in the turbulence field several vehicles share (tethersim up --vehicles)",
        default=(0.0, 0.0, 0.0),
    )


@dataclass(frozen=True)
class ImuConfig:
    """Accelerometer and gyroscope: white noise, bias random walk, vibration from the rotors."""

    accel_noise_density: float = _doc("m/s^2/sqrt(Hz), white noise", default=0.004)
    accel_bias_random_walk: float = _doc("m/s^3/sqrt(Hz)", default=0.006)
    accel_initial_bias: float = _doc("m/s^2, standard deviation of the bias at start", default=0.02)
    gyro_noise_density: float = _doc("rad/s/sqrt(Hz), white noise", default=0.00035)
    gyro_bias_random_walk: float = _doc("rad/s^2/sqrt(Hz)", default=0.00004)
    gyro_initial_bias: float = _doc("rad/s, standard deviation of the bias at start", default=0.002)
    accel_vibration: float = _doc(
        "m/s^2 RMS at full rotor speed (scales with mean speed^2); 0: none", default=0.3
    )
    gyro_vibration: float = _doc("rad/s RMS at full rotor speed; 0: none", default=0.01)


@dataclass(frozen=True)
class MagConfig:
    """Magnetometer: the Earth's field at home, rotated into the body, plus white noise."""

    field_model: str = _doc(
        "'wmm': the World Magnetic Model 2025 at [home] on the date of sensors.gps.utc_start (the three "
        "values below are then ignored); 'fixed': the three values below",
        default="wmm",
    )
    inclination_deg: float = _doc("deg, dip below the horizontal (positive: field points down)", default=63.3)
    declination_deg: float = _doc("deg, east of true north", default=3.0)
    strength_gauss: float = _doc("gauss, total field", default=0.48)
    noise: float = _doc("gauss RMS per sample", default=0.003)


@dataclass(frozen=True)
class BaroConfig:
    """Barometer: ISA standard atmosphere, white noise and a slow drift (random walk)."""

    noise_pa: float = _doc("Pa RMS per sample", default=1.5)
    drift_pa_per_sqrt_s: float = _doc("Pa/sqrt(s), random walk of the offset", default=0.05)
    temperature_offset_c: float = _doc("degC added to the ISA temperature", default=0.0)


@dataclass(frozen=True)
class GpsConfig:
    """GNSS receiver: white noise plus a slowly wandering (Gauss-Markov) error, delay and outage."""

    horizontal_noise_m: float = _doc("m RMS white noise per axis", default=0.1)
    vertical_noise_m: float = _doc("m RMS white noise", default=0.2)
    horizontal_wander_m: float = _doc("m, steady-state RMS of the correlated error per axis", default=0.3)
    vertical_wander_m: float = _doc("m, steady-state RMS of the correlated vertical error", default=0.5)
    wander_time_s: float = _doc("s, correlation time of the wandering error", default=60.0)
    velocity_noise_m_s: float = _doc("m/s RMS per axis", default=0.05)
    eph_m: float = _doc("m, reported horizontal accuracy", default=0.5)
    epv_m: float = _doc("m, reported vertical accuracy", default=0.8)
    satellites: int = _doc("satellites visible with a fix", default=12)
    delay_s: float = _doc("s, age of the solution when it is sent", default=0.0)
    outage_start_s: float = _doc("s of simulation time when a scheduled outage starts", default=0.0)
    outage_duration_s: float = _doc("s; 0: no scheduled outage", default=0.0)
    utc_start: str = _doc(
        "UTC at simulation time 0, ISO 8601 (e.g. '2026-06-01T12:00:00Z'): HIL_GPS.time_usec is this "
        "plus the simulation time; '' = the wall clock at start (give it for bit-identical runs)",
        default="",
    )


@dataclass(frozen=True)
class SensorsConfig:
    """All sensor models. `noise_free` zeroes every noise, bias, drift and vibration (for tests)."""

    noise_free: bool = _doc("exact sensors", default=False)
    instance: int = _doc(
        "fleet instance: each vehicle of a fleet draws its own noise from the one seed "
        "(the wind does not: it is shared); 0: a single vehicle",
        default=0,
    )
    imu: ImuConfig = field(default_factory=ImuConfig)
    mag: MagConfig = field(default_factory=MagConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)


@dataclass(frozen=True)
class RatesConfig:
    """Physics and message rates. Sensor frames are PX4's 4 ms; the physics takes whole steps per frame."""

    physics_hz: int = _doc("Hz, RK4 steps per second (a multiple of sensor_hz)", default=1000)
    sensor_hz: int = _doc("Hz, HIL_SENSOR frames (1e6 / sensor_hz must be whole microseconds)", default=250)
    gps_hz: float = _doc("Hz, HIL_GPS", default=10.0)
    state_hz: float = _doc("Hz, HIL_STATE_QUATERNION (the autopilot may change it)", default=50.0)
    heartbeat_hz: float = _doc("Hz, HEARTBEAT to the autopilot", default=1.0)
    truth_hz: float = _doc("Hz of simulation time, Zenoh truth/state", default=125.0)
    truth_max_wall_hz: float = _doc(
        "Hz of wall time at most, so that faster-than-real-time runs thin the truth "
        "out instead of slowing down; 0: no limit",
        default=125.0,
    )
    realtime_priority: int = _doc(
        "SCHED_FIFO priority 1..99 for the frame loop (Linux, needs the privilege); 0: normal scheduling",
        default=0,
    )
    late_threshold_ms: float = _doc(
        "ms, a frame sent later than this after its deadline counts as late", default=1.0
    )


@dataclass(frozen=True)
class LinkConfig:
    """The PX4 simulator link: the server listens, one autopilot connects."""

    host: str = _doc("address to listen on (loopback by default)", default="127.0.0.1")
    port: int = _doc("TCP port", default=4560)
    lockstep: str = _doc(
        "'auto' (as the autopilot's HIL_ACTUATOR_CONTROLS flag asks), 'on' or 'off'", default="auto"
    )
    speed: float = _doc(
        "pacing as a multiple of real time; 0: as fast as the autopilot answers (lockstep only)", default=1.0
    )
    actuator_timeout_s: float = _doc(
        "s of simulation time without actuator messages before the motors stop (as ESCs do)", default=0.2
    )
    lockstep_timeout_s: float = _doc(
        "s of wall time the server waits for a lockstep answer before it steps on without it "
        "(counted as unanswered_frames; Gazebo's poll timeout is 1 s)",
        default=1.0,
    )
    hold_port: int = _doc(
        "TCP port on which a scenario runner holds frames (sitl/frame_hold.py; the runner sets it); 0: none",
        default=0,
    )
    system_id: int = _doc("MAVLink system id of the simulator", default=1)
    component_id: int = _doc("MAVLink component id of the simulator", default=51)


@dataclass(frozen=True)
class ZenohConfig:
    """The embedded Zenoh session that carries truth and takes commands."""

    enabled: bool = _doc("open a Zenoh session", default=True)
    mode: str = _doc("'peer' or 'client' (of a router)", default="peer")
    listen: tuple[str, ...] = _doc("endpoints to listen on", default=("tcp/127.0.0.1:7447",))
    connect: tuple[str, ...] = _doc("endpoints to connect to (a router in client mode)", default=())
    multicast_scouting: bool = _doc("discover peers by UDP multicast", default=False)
    config_file: str = _doc("a Zenoh JSON5 configuration file; replaces the four keys above", default="")


@dataclass(frozen=True)
class LogConfig:
    """Where the server writes what it must keep (the last second of truth when the state diverges)."""

    run_dir: str = _doc("directory for run files", default="runs/sim")
    divergence_log: str = _doc(
        "JSON-lines file for the last second of truth; '' = run_dir/divergence.jsonl", default=""
    )


@dataclass(frozen=True)
class SimConfig:
    """The whole configuration of one physics server."""

    preset: str = _doc(
        "'field' (tethered drone at a ground winch), 'paper' (Table 1 bench case) or 'iris' (PX4's "
        "Gazebo-classic iris on the field tether)",
        default="field",
    )
    vehicle_name: str = _doc("the <vehicle> of the Zenoh keys tethersim/<vehicle>/...", default="drone1")
    seed: int = _doc("every random source derives from this", default=0)
    home: HomeConfig = field(default_factory=HomeConfig)
    start: StartConfig = field(default_factory=StartConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    rotors: RotorConfig = field(default_factory=RotorConfig)
    tether: TetherConfig = field(default_factory=TetherConfig)
    winch: WinchConfig = field(default_factory=WinchConfig)
    base: BaseConfig = field(default_factory=BaseConfig)
    ground_link: GroundLinkConfig = field(default_factory=GroundLinkConfig)
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    rates: RatesConfig = field(default_factory=RatesConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    log: LogConfig = field(default_factory=LogConfig)

    @property
    def steps_per_frame(self) -> int:
        return self.rates.physics_hz // self.rates.sensor_hz

    @property
    def frame_us(self) -> int:
        return 1_000_000 // self.rates.sensor_hz

    @property
    def most_links(self) -> int:
        """The most links the tether can have: the configured ones, or with the winch all the drum's cable."""
        if not self.winch.enabled:
            return self.tether.links
        return math.ceil(self.winch.max_length / self.tether.link_length) + 1


# ------------------------------------------------------------------------------------------ presets
# PX4's iris, as Gazebo-classic models it (PX4-SITL_gazebo-classic models/iris/iris.sdf.jinja): base
# link 1.5 kg plus four 5 g rotors, a 15 g IMU and a 10 g GPS link; the base link's inertia; rotor
# joints at (0.13, -0.22), (-0.13, 0.2), (0.13, 0.22), (-0.13, -0.2) m in Gazebo's FLU body frame,
# i.e. front right, rear left, front left, rear right in FRD (PX4's motor order, 1 and 2 CCW);
# motorConstant 5.84e-6 N/(rad/s)^2 at maxRotVelocity 1100 rad/s (7.07 N per rotor), momentConstant
# 0.06 m, timeConstantUp 0.0125 s, timeConstantDown 0.025 s. docs/px4.md cites them.
IRIS_VEHICLE = VehicleConfig(
    mass=1.545,
    inertia=(0.029125, 0.029125, 0.055225),
    arm_length=0.247,  # m, mean distance of the four rotors from the centre (0.2555 front, 0.2385 rear)
    rotor_positions=((0.13, 0.22), (-0.13, -0.20), (0.13, -0.22), (-0.13, 0.20)),
    gear_points=((0.12, 0.12, 0.12), (0.12, -0.12, 0.12), (-0.12, 0.12, 0.12), (-0.12, -0.12, 0.12)),
)
IRIS_ROTORS = RotorConfig(
    max_thrust=5.84e-6 * 1100.0**2,
    torque_coefficient=0.06,
    time_constant=0.0125,
    time_constant_down=0.025,
    max_speed_rad_s=1100.0,
)


def preset(name: str) -> SimConfig:
    """The defaults of a named preset."""
    if name == "field":
        return SimConfig()
    if name == "paper":
        # Table 1: 2 links of 0.4 m, 0.1 kg nodes, K = 0.2 N m/rad, C = 0.1 N m s/rad, free far end.
        tether = TetherConfig(
            links=2,
            node_mass=0.1,
            link_length=0.4,
            stiffness=0.2,
            damping=0.1,
            root_stiffness=0.2,
            root_damping=0.1,
            anchored=False,
        )
        return SimConfig(preset="paper", tether=tether)
    if name == "iris":
        return SimConfig(preset="iris", vehicle=IRIS_VEHICLE, rotors=IRIS_ROTORS)
    raise ConfigError("preset", "preset", f"expected one of {list(PRESETS)}, got {name!r}")


# ------------------------------------------------------------------------------------------ loading
def load(path: str | Path | None = None, preset_name: str | None = None) -> SimConfig:
    """The configuration from a TOML file over a preset (the file's `preset` key, else `preset_name`).

    `preset_name`, when given, wins over the file's `preset` key (the command line beats the file).
    """
    source = str(path) if path is not None else "defaults"
    data: dict[str, Any] = {}
    if path is not None:
        try:
            with open(path, "rb") as handle:
                data = tomllib.load(handle)
        except FileNotFoundError:
            raise ConfigError(source, "", "file not found") from None
        except OSError as exc:
            raise ConfigError(source, "", f"cannot read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(source, "", f"not valid TOML: {exc}") from None
    name = preset_name or data.get("preset", "field")
    if not isinstance(name, str) or name not in PRESETS:
        raise ConfigError(source, "preset", f"expected one of {list(PRESETS)}, got {name!r}")
    base = preset(name)
    data = dict(data)
    data["preset"] = name
    config = _merge(base, data, "", source)
    validate(config, source)
    return config


def from_dict(data: dict[str, Any], source: str = "<dict>") -> SimConfig:
    """The configuration from an already parsed mapping (same rules as a file)."""
    name = data.get("preset", "field")
    if not isinstance(name, str) or name not in PRESETS:
        raise ConfigError(source, "preset", f"expected one of {list(PRESETS)}, got {name!r}")
    config = _merge(preset(name), data, "", source)
    validate(config, source)
    return config


def _merge(base: Any, data: Any, prefix: str, source: str) -> Any:
    """A copy of dataclass `base` with the values of `data` (a TOML table) checked and put in."""
    if not isinstance(data, dict):
        raise ConfigError(source, prefix.rstrip("."), f"expected a table, got {describe_value(data)}")
    hints = typing.get_type_hints(type(base))
    known = {f.name: f for f in dataclasses.fields(base)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        where = f"{prefix}{key}"
        if key not in known:
            raise ConfigError(source, where, f"unknown key; expected one of {sorted(known)}")
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            changes[key] = _merge(getattr(base, key), value, f"{where}.", source)
        else:
            changes[key] = _coerce(kind, value, where, source)
    return dataclasses.replace(base, **changes)


def _coerce(kind: Any, value: Any, where: str, source: str) -> Any:
    """Check one TOML value against the field's type and convert it (ints to floats, lists to tuples)."""
    origin = typing.get_origin(kind)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, where, f"expected true or false, got {describe_value(value)}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, where, f"expected an integer, got {describe_value(value)}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, where, f"expected a number, got {describe_value(value)}")
        if not math.isfinite(value):
            raise ConfigError(source, where, f"expected a finite number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(source, where, f"expected a string, got {describe_value(value)}")
        return value
    if origin is tuple:
        args = typing.get_args(kind)
        if not isinstance(value, list):
            raise ConfigError(source, where, f"expected an array, got {describe_value(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], item, f"{where}[{i}]", source) for i, item in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(source, where, f"expected an array of {len(args)} values, got {len(value)}")
        return tuple(
            _coerce(arg, item, f"{where}[{i}]", source)
            for i, (arg, item) in enumerate(zip(args, value, strict=True))
        )
    if isinstance(kind, types.UnionType):  # pragma: no cover - no optional fields today
        raise ConfigError(source, where, "optional values are not supported")
    raise ConfigError(source, where, f"unsupported field type {kind!r}")  # pragma: no cover


def describe_value(value: Any) -> str:
    """How a TOML value reads in an error message: its kind, and the value itself when it is short."""
    name = {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }.get(type(value), type(value).__name__)
    return f"{name} ({value!r})" if not isinstance(value, (dict, list)) else name


# ------------------------------------------------------------------------------------------ validation
def validate(config: SimConfig, source: str = "config") -> None:
    """Checks that need more than one value or a range; raises ConfigError naming the key."""

    def need(condition: bool, key: str, message: str) -> None:
        if not condition:
            raise ConfigError(source, key, message)

    def positive(section: Any, prefix: str, *names: str) -> None:
        for name in names:
            need(
                getattr(section, name) > 0,
                f"{prefix}.{name}",
                f"expected a number > 0, got {getattr(section, name)!r}",
            )

    def non_negative(section: Any, prefix: str, *names: str) -> None:
        for name in names:
            need(
                getattr(section, name) >= 0,
                f"{prefix}.{name}",
                f"expected a number >= 0, got {getattr(section, name)!r}",
            )

    need(config.preset in PRESETS, "preset", f"expected one of {list(PRESETS)}, got {config.preset!r}")
    need(
        bool(config.vehicle_name) and all(c.isalnum() or c in "-_" for c in config.vehicle_name),
        "vehicle_name",
        f"expected letters, digits, '-' or '_' (a Zenoh key chunk), got {config.vehicle_name!r}",
    )
    need(config.seed >= 0, "seed", f"expected an integer >= 0, got {config.seed!r}")
    home = config.home
    need(
        -90.0 <= home.latitude_deg <= 90.0,
        "home.latitude_deg",
        f"expected -90..90, got {home.latitude_deg!r}",
    )
    need(
        -180.0 <= home.longitude_deg <= 180.0,
        "home.longitude_deg",
        f"expected -180..180, got {home.longitude_deg!r}",
    )
    need(
        -500.0 <= home.altitude_m <= 10000.0,
        "home.altitude_m",
        f"expected -500..10000 m, got {home.altitude_m!r}",
    )
    non_negative(config.start, "start", "altitude_m")

    v = config.vehicle
    positive(v, "vehicle", "mass", "arm_length")
    need(
        all(x > 0 for x in v.inertia), "vehicle.inertia", f"expected three numbers > 0, got {list(v.inertia)}"
    )
    need(v.frame in FRAMES, "vehicle.frame", f"expected one of {list(FRAMES)}, got {v.frame!r}")
    non_negative(v, "vehicle", "drag_area", "gear_stiffness", "gear_damping", "gear_friction")
    positive(config.rotors, "rotors", "max_thrust", "torque_coefficient", "time_constant", "max_speed_rad_s")
    non_negative(config.rotors, "rotors", "time_constant_down")
    if config.vehicle.rotor_positions:
        count = {"quad_x": 4, "octo_x": 8}.get(config.vehicle.frame, 0)
        need(
            len(config.vehicle.rotor_positions) == count,
            "vehicle.rotor_positions",
            f"expected {count} (x, y) pairs for {config.vehicle.frame}, "
            f"got {len(config.vehicle.rotor_positions)}",
        )

    t = config.tether
    need(t.links >= 0, "tether.links", f"expected an integer >= 0, got {t.links!r}")
    positive(t, "tether", "node_mass", "link_length", "paper_epsilon")
    non_negative(
        t,
        "tether",
        "stiffness",
        "damping",
        "root_stiffness",
        "root_damping",
        "diameter",
        "drag_coefficient",
        "anchor_stiffness",
        "anchor_damping",
        "anchor_length",
        "ground_friction",
    )
    need(t.model in TETHER_MODELS, "tether.model", f"expected one of {list(TETHER_MODELS)}, got {t.model!r}")
    need(
        t.layout in TETHER_LAYOUTS,
        "tether.layout",
        f"expected one of {list(TETHER_LAYOUTS)}, got {t.layout!r}",
    )
    if t.anchored:
        need(t.links > 0, "tether.anchored", "an anchored tether needs tether.links >= 1")
        need(t.layout == "ground", "tether.layout", "an anchored tether starts laid on the ground ('ground')")
        need(
            abs(t.anchor[2]) <= 0.05,
            "tether.anchor",
            f"expected a ground point (|z| <= 0.05 m), got z = {t.anchor[2]!r}",
        )
        gap = math.hypot(t.anchor[0] - config.start.north_m, t.anchor[1] - config.start.east_m)
        need(
            t.links * t.link_length > gap + 0.5,
            "tether.anchor",
            f"the tether ({t.links * t.link_length:.2f} m) must be longer than the distance from the start "
            f"point to the anchor ({gap:.2f} m) plus 0.5 m",
        )
    if t.layout == "hanging":
        need(
            config.start.altitude_m > 0,
            "start.altitude_m",
            "a hanging tether needs the vehicle in the air (> 0)",
        )

    _validate_winch(config, need)
    _validate_base(config, need)
    _validate_ground_link(config.ground_link, need)

    e = config.environment
    non_negative(
        e, "environment", "gravity", "air_density", "node_contact_frequency", "node_contact_damping_ratio"
    )
    positive(e, "environment", "friction_velocity")
    w = config.wind
    positive(w, "wind", "gust_duration", "turbulence_length_scale", "turbulence_reference_speed")
    non_negative(w, "wind", "turbulence_intensity")

    s = config.sensors
    non_negative(s.imu, "sensors.imu", *[f.name for f in dataclasses.fields(s.imu)])
    non_negative(s.mag, "sensors.mag", "strength_gauss", "noise")
    need(
        -90 <= s.mag.inclination_deg <= 90,
        "sensors.mag.inclination_deg",
        f"expected -90..90, got {s.mag.inclination_deg!r}",
    )
    non_negative(s.baro, "sensors.baro", "noise_pa", "drift_pa_per_sqrt_s")
    need(0 <= s.instance < 256, "sensors.instance", f"expected 0..255, got {s.instance!r}")
    g = s.gps
    non_negative(
        g,
        "sensors.gps",
        "horizontal_noise_m",
        "vertical_noise_m",
        "horizontal_wander_m",
        "vertical_wander_m",
        "velocity_noise_m_s",
        "eph_m",
        "epv_m",
        "delay_s",
        "outage_start_s",
        "outage_duration_s",
    )
    positive(g, "sensors.gps", "wander_time_s")
    need(0 <= g.satellites <= 255, "sensors.gps.satellites", f"expected 0..255, got {g.satellites!r}")
    need(g.delay_s <= 2.0, "sensors.gps.delay_s", f"expected at most 2 s, got {g.delay_s!r}")
    need(
        config.sensors.mag.field_model in MAG_FIELD_MODELS,
        "sensors.mag.field_model",
        f"expected one of {list(MAG_FIELD_MODELS)}, got {config.sensors.mag.field_model!r}",
    )
    if g.utc_start:
        from sitl.utc import parse_utc

        try:
            parse_utc(g.utc_start)
        except ValueError as exc:
            need(False, "sensors.gps.utc_start", str(exc))

    r = config.rates
    need(
        r.sensor_hz > 0 and 1_000_000 % r.sensor_hz == 0,
        "rates.sensor_hz",
        f"expected a positive divisor of 1000000 (whole microseconds per frame), got {r.sensor_hz!r}",
    )
    need(
        r.physics_hz > 0 and r.physics_hz % max(r.sensor_hz, 1) == 0,
        "rates.physics_hz",
        f"expected a positive multiple of rates.sensor_hz ({r.sensor_hz}), got {r.physics_hz!r}",
    )
    for name in ("gps_hz", "state_hz", "heartbeat_hz", "truth_hz"):
        value = getattr(r, name)
        need(
            0 < value <= r.sensor_hz,
            f"rates.{name}",
            f"expected 0 < rate <= sensor_hz ({r.sensor_hz}), got {value!r}",
        )
    positive(r, "rates", "late_threshold_ms")
    non_negative(r, "rates", "truth_max_wall_hz")
    need(
        0 <= r.realtime_priority <= 99,
        "rates.realtime_priority",
        f"expected 0..99, got {r.realtime_priority!r}",
    )

    link = config.link
    need(0 <= link.port <= 65535, "link.port", f"expected 0..65535, got {link.port!r}")
    need(0 <= link.hold_port <= 65535, "link.hold_port", f"expected 0..65535, got {link.hold_port!r}")
    need(
        link.lockstep in LOCKSTEP_MODES,
        "link.lockstep",
        f"expected one of {list(LOCKSTEP_MODES)}, got {link.lockstep!r}",
    )
    need(link.speed >= 0, "link.speed", f"expected a number >= 0, got {link.speed!r}")
    need(
        link.speed > 0 or link.lockstep != "off",
        "link.speed",
        "speed 0 (as fast as the autopilot answers) needs lockstep: link.lockstep 'on' or 'auto'",
    )
    positive(link, "link", "actuator_timeout_s", "lockstep_timeout_s")
    need(1 <= link.system_id <= 255, "link.system_id", f"expected 1..255, got {link.system_id!r}")
    need(0 <= link.component_id <= 255, "link.component_id", f"expected 0..255, got {link.component_id!r}")

    z = config.zenoh
    need(z.mode in ZENOH_MODES, "zenoh.mode", f"expected one of {list(ZENOH_MODES)}, got {z.mode!r}")
    if z.config_file:
        need(Path(z.config_file).is_file(), "zenoh.config_file", f"file not found: {z.config_file!r}")


def _validate_winch(config: SimConfig, need: Any) -> None:
    """The winch's values through the drum's own checks (vehicle_model.winch), named by key."""
    w = config.winch
    if not w.enabled:
        return
    from sitl import ground_winch  # the drum's checks live with the drum

    need(config.tether.anchored, "winch.enabled", "the winch needs an anchored tether (tether.anchored)")
    need(config.tether.links > 0, "winch.enabled", "the winch needs a tether (tether.links >= 1)")
    need(w.status_hz > 0, "winch.status_hz", f"expected a number > 0, got {w.status_hz!r}")
    problem = ground_winch.config_problem(config)
    if problem is not None:
        need(False, f"winch.{problem[0]}", problem[1])


def _address_ok(address: str) -> bool:
    host, _, port = address.rpartition(":")
    return bool(host) and port.isdigit() and 0 < int(port) <= 65535


def _validate_ground_link(g: GroundLinkConfig, need: Any) -> None:
    need(0 <= g.port <= 65535, "ground_link.port", f"expected 0..65535, got {g.port!r}")
    need(_address_ok(g.gcs_address), "ground_link.gcs_address",
         f"expected 'host:port', got {g.gcs_address!r}")
    need(not g.autopilot_address or _address_ok(g.autopilot_address), "ground_link.autopilot_address",
         f"expected 'host:port' or '' (none), got {g.autopilot_address!r}")


def _validate_base(config: SimConfig, need: Any) -> None:
    """The base's values through base_motion's own checks, named by key."""
    b = config.base
    need(b.kind in BASE_KINDS, "base.kind", f"expected one of {list(BASE_KINDS)}, got {b.kind!r}")
    need(b.follow_target in FOLLOW_TARGET_MODES, "base.follow_target",
         f"expected one of {list(FOLLOW_TARGET_MODES)}, got {b.follow_target!r}")
    need(b.follow_target_hz > 0, "base.follow_target_hz",
         f"expected a number > 0, got {b.follow_target_hz!r}")
    need(0 <= b.system_id <= 255, "base.system_id", f"expected 0..255, got {b.system_id!r}")
    system_id = base_system_id(config)
    need(system_id != config.link.system_id and 1 <= system_id <= 255, "base.system_id",
         f"the base needs a system id of its own in 1..255, not the vehicle's ({config.link.system_id}); "
         f"got {system_id}")
    if not b.moving:
        return
    need(config.tether.anchored, "base.kind", "a moving base carries the tether's anchor: tether.anchored")
    need(b.path in TRUCK_PATHS, "base.path", f"expected one of {list(TRUCK_PATHS)}, got {b.path!r}")
    from sitl import world  # the motion's checks live with the motion

    try:
        world.base_motion(config)
    except ValueError as exc:
        text = str(exc)
        name = text.split()[0].rpartition(".")[2]
        key = {"heading": "heading_deg", "start": "anchor_offset", "direction": "wave_direction_deg",
               "length": "ship_length" if b.kind == "ship" else "length", "seed": "sea_seed"}.get(name, name)
        need(False, f"base.{key}", text)


def base_system_id(config: SimConfig) -> int:
    """The MAVLink system id the base reports itself from (FOLLOW_TARGET, its HEARTBEAT)."""
    return config.base.system_id or (config.link.system_id + 99) % 255 + 1


# ------------------------------------------------------------------------------------------ printing
def to_dict(config: Any) -> dict[str, Any]:
    """Plain data (tables, lists, scalars) for TOML or JSON."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple):
            return [plain(item) for item in value]
        return value

    return plain(config)


def _toml_value(value: Any) -> str:
    """One TOML value on one line (arrays inline, so vectors read as vectors)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    return tomli_w.dumps({"v": value})[4:].rstrip("\n")


def to_toml(config: SimConfig) -> str:
    """TOML text of the configuration, with every key's unit and meaning as a comment above it."""
    lines: list[str] = [
        "# tethersim physics server configuration (`tethersim sim --config FILE`).",
        "# A file needs only the keys it changes; the rest comes from the preset.",
        "",
    ]

    def emit(obj: Any, table: str) -> None:
        nested = []
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                nested.append((f.name, value))
                continue
            doc = f.metadata.get("doc")
            if doc:
                lines.append(f"# {doc}")
            lines.append(f"{f.name} = {_toml_value(to_dict(value))}")
        for name, value in nested:
            full = f"{table}.{name}" if table else name
            lines.append("")
            doc = (type(value).__doc__ or "").strip().splitlines()[0]
            lines.append(f"[{full}]")
            if doc:
                lines.append(f"# {doc}")
            emit(value, full)

    emit(config, "")
    return "\n".join(lines) + "\n"
