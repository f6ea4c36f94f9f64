"""TetheredMulticopter: the public face of the dynamics. Pure: every method maps a State to a result."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from vehicle_model import dynamics
from vehicle_model import forces as F
from vehicle_model.base_motion import anchor_point, anchor_track
from vehicle_model.joints import geometric_joint_energy, paper_joint_energy
from vehicle_model.params import Environment, TetherParams, VehicleParams
from vehicle_model.rotors import Rotors
from vehicle_model.state import State, flat_size

_STATUS_TEXT = {
    dynamics.NONFINITE_VEHICLE: "vehicle position or velocity is not finite (axis {index})",
    dynamics.NONFINITE_ATTITUDE: "vehicle attitude or body rates are not finite",
    dynamics.NONFINITE_TETHER: "link {link} direction or rate is not finite",
    # model.step and ReelingTether.step refuse such inputs with a ValueError first; a frame's thrust and
    # moment come from the rotors, so this is a rotor state that left the finite numbers.
    dynamics.BAD_INPUT: "a step's dt, thrust, moment or reel acceleration is not finite",
}


def diverged(status: int, index: int, time: float) -> SimulationDiverged:
    """The error for a kernel status code (dynamics.OK excluded)."""
    return SimulationDiverged(_STATUS_TEXT[status].format(index=index, link=index + 1), time)


_FLOAT = np.dtype(np.float64)  # numpy's one native float64 descriptor: `is` tests it in a step's time
_OK = dynamics.OK
_wrap = State.from_flat  # bound once, not looked up at every step


def _as_moment(moment: np.ndarray | None) -> np.ndarray:
    """A body moment as the kernels take it: a float 3-vector (a fresh zero one for None)."""
    if moment is None:
        return np.zeros(3)
    array = np.asarray(moment, dtype=float)
    if array.shape != (3,):
        raise ValueError(f"moment must be a 3-vector (N m, body axes), got shape {array.shape}")
    return array


class SimulationDiverged(RuntimeError):
    """The state left the physical domain: the integrator stops and says where and when."""

    def __init__(self, quantity: str, time: float) -> None:
        super().__init__(f"simulation diverged at t = {time:.4f} s: {quantity}")
        self.quantity = quantity
        self.time = time


class TetheredMulticopter:
    """A multicopter carrying a tether of n rigid links, with joint springs and dampers.

    All vectors are NED unless they say body (FRD). Thrust f (N) acts as -f R e3; moment M (N m) is in
    body axes. See docs/physics.md for the equations and the paper's errata.
    """

    def __init__(self, vehicle: VehicleParams | None = None, tether: TetherParams | None = None,
                 environment: Environment | None = None) -> None:
        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        self.tether = tether if tether is not None else TetherParams()
        self.environment = environment if environment is not None else Environment()
        n = self.tether.links
        self.links = n
        self.node_mass = np.concatenate([[self.vehicle.mass], self.tether.node_mass])
        self._links = self._pack_links()
        self._scalars = self._pack_scalars()
        self._J = np.array(self.vehicle.inertia, dtype=float)
        self._J_inv = np.linalg.inv(self._J)
        self._gear = np.ascontiguousarray(self.vehicle.gear_points, dtype=float)
        self._work = dynamics.make_work(n)  # scratch for accelerations()
        self._steady_wind = self.environment.wind.velocity(0.0) if self.environment.wind.is_steady else None
        self._steady_winds: dict[int, np.ndarray] = {}  # step_frame's wind rows of a steady wind, by steps
        self._flat_size = flat_size(n)
        # model.step's scratch, one per model: the kernel holds the GIL for the whole call (numba's
        # default, no nogil), so no two threads are ever inside it at once.
        self._step_buffer = np.empty(int(dynamics.step_buffer_size(self._flat_size, n)))
        # What every step kernel takes after the state and the inputs, in its order.
        self._constants = (self._links, self.node_mass, self._scalars, self._J, self._J_inv, self._gear)
        self._moving_base = self.tether.moving_base

    # ----------------------------------------------------------------- packing for the kernels
    def _pack_links(self) -> np.ndarray:
        t, env = self.tether, self.environment
        table = np.zeros((t.links, F.N_LINK_COLUMNS))
        table[:, F.LINK_MASS] = t.node_mass
        table[:, F.LINK_LENGTH] = t.link_length
        table[:, F.LINK_STIFFNESS] = t.joint_stiffness()
        table[:, F.LINK_DAMPING] = t.joint_damping()
        table[:, F.LINK_DRAG] = 0.5 * env.air_density * t.drag_coefficient * t.diameter * t.link_length
        return table

    def _pack_scalars(self) -> np.ndarray:
        v, t, env = self.vehicle, self.tether, self.environment
        s = np.zeros(F.N_SCALARS)
        s[F.GRAVITY] = env.gravity
        s[F.VEHICLE_MASS] = v.mass
        s[F.VEHICLE_DRAG] = 0.5 * env.air_density * v.drag_area
        s[F.GROUND] = 1.0 if env.ground_contact else 0.0
        s[F.GEAR_STIFFNESS] = v.gear_stiffness
        s[F.GEAR_DAMPING] = v.gear_damping
        s[F.GEAR_FRICTION] = v.gear_friction
        s[F.NODE_CONTACT_K] = env.node_contact_frequency**2
        s[F.NODE_CONTACT_C] = 2.0 * env.node_contact_damping_ratio * env.node_contact_frequency
        s[F.NODE_FRICTION] = t.ground_friction
        s[F.FRICTION_VELOCITY] = env.friction_velocity
        if t.anchor is not None:
            s[F.ANCHOR] = 1.0
            s[F.ANCHOR_X:F.ANCHOR_Z + 1] = t.anchor
        s[F.ANCHOR_STIFFNESS] = t.anchor_stiffness
        s[F.ANCHOR_DAMPING] = t.anchor_damping
        s[F.ANCHOR_LENGTH] = t.anchor_length
        s[F.TETHER_MODEL] = 0.0 if t.model == "geometric" else 1.0
        s[F.PAPER_EPSILON] = t.paper_epsilon
        return s

    def anchor_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The anchor's position (m) and velocity (m/s), NED, at time t: on its base, or fixed."""
        if self.tether.moving_base:
            point = anchor_point(self.tether.base, t)
            return point[:3], point[3:]
        return np.array(self.tether.anchor, dtype=float), np.zeros(3)

    def scalars_at(self, t: float, anchor: np.ndarray | None = None) -> np.ndarray:
        """The kernels' scalar vector with the anchor where its base has it at time t (`anchor`: that
        row, anchor_point's, when the caller has it already)."""
        if not self.tether.moving_base:
            return self._scalars
        scal = self._scalars.copy()
        row = anchor_point(self.tether.base, t) if anchor is None else anchor
        scal[F.ANCHOR_X:F.ANCHOR_Z + 1] = row[:3]
        scal[F.ANCHOR_VX:F.ANCHOR_VZ + 1] = row[3:]
        return scal

    def anchor_track(self, t: float, dt: float) -> np.ndarray | None:
        """The anchor at the RK4 stage times of a step from t (base_motion.anchor_track); None if fixed."""
        return anchor_track(self.tether.base, t, dt) if self.tether.moving_base else None

    def wind_at(self, t: float) -> np.ndarray:
        """Wind velocity (NED, m/s) at time t."""
        return self._steady_wind if self._steady_wind is not None else self.environment.wind.velocity(t)

    # ----------------------------------------------------------------- dynamics
    def step(self, s: State, dt: float, thrust: float = 0.0, moment: np.ndarray | None = None) -> State:
        """One fixed RK4 step of length dt (s) with thrust f (N) and body moment M (N m) held constant.

        The wind is sampled once per step, at its midpoint. Raises SimulationDiverged when the new
        state is not finite.
        """
        # The hot path of a user's loop (a microsecond of Python around 5 - 30 us of kernel): the kernel
        # checks that dt, thrust and moment are finite (a BAD_INPUT status), so Python checks only what
        # would make it read the wrong memory, and converts a number only when it is not a float.
        if type(moment) is not np.ndarray or moment.dtype is not _FLOAT or moment.shape != (3,):
            moment = _as_moment(moment)  # None among them
        y0 = s.flat
        size = self._flat_size
        if y0.shape[0] != size:
            raise self._unsteppable(s)
        if type(dt) is not float:
            dt = float(dt)
        if type(thrust) is not float:
            thrust = float(thrust)
        out = np.empty(size)
        wind = self._steady_wind
        if wind is None:
            wind = self.wind_at(s.time + 0.5 * dt)
        if self._moving_base:  # the anchor follows its base at every stage
            status, index = dynamics.rk4_step_moving(
                y0, dt, thrust, moment, wind, *self._constants,
                anchor_track(self.tether.base, s.time, dt), out)
        else:
            status, index = dynamics.rk4_step(y0, dt, thrust, moment, wind, *self._constants, out,
                                              self._step_buffer)
        time = s.time + dt
        if status != _OK:
            if status == dynamics.BAD_INPUT:
                raise ValueError(f"step needs a finite dt > 0, thrust and 3-vector moment; got dt={dt!r}, "
                                 f"thrust={thrust!r}, moment={moment!r}")
            raise diverged(status, index, time)
        return _wrap(out, self.links, time)

    def _unsteppable(self, s: State) -> ValueError:
        """Why `step` refuses a state whose flat vector is not this model's size."""
        if s.reeling:
            return ValueError("a reeling state (last link of varying length) steps with ReelingTether.step")
        return ValueError(f"state has {s.links} links, the model {self.links}")

    def step_frame(self, s: State, dt: float, steps: int, rotors: Rotors, commands: np.ndarray,
                   step: Callable[[State, float, float, np.ndarray], State] | None = None,
                   ) -> tuple[State, float, np.ndarray]:
        """`steps` RK4 steps of dt, each after one step of the rotors' lag toward `commands` (held): one
        sensor frame of the physics server, or of a direct run. Returns the new state and the last
        step's thrust and moment; `rotors.speeds` ends where the last step taken left them.

        A fixed anchor takes one compiled call for the whole frame (dynamics.rk4_frame: the same
        arithmetic as the loop); a moving base, a reeling state or another `step` (the winch's) loop in
        Python. Raises SimulationDiverged as step does.
        """
        if step is not None or self.tether.moving_base or s.reeling:
            step = self.step if step is None else step
            thrust, moment = 0.0, np.zeros(3)
            for _ in range(steps):
                rotors.step(commands, dt)
                thrust, moment = rotors.wrench()
                s = step(s, dt, thrust, moment)
            return s, thrust, moment
        commands = np.asarray(commands, dtype=float)
        if not (math.isfinite(dt) and dt > 0.0 and steps >= 1 and commands.shape == rotors.speeds.shape):
            raise ValueError(f"step_frame needs a finite dt > 0, steps >= 1 and one command per rotor; got "
                             f"dt={dt!r}, steps={steps!r}, commands={commands!r}")
        if s.links != self.links:
            raise ValueError(f"state has {s.links} links, the model {self.links}")
        dt = float(dt)
        times = [s.time]
        for _ in range(steps):
            times.append(times[-1] + dt)  # as step advances time, one addition per step
        if self._steady_wind is None:
            winds = np.array([self.wind_at(t + 0.5 * dt) for t in times[:-1]])
        else:  # the same rows every frame: built once per number of steps (the kernel only reads them)
            winds = self._steady_winds.get(steps)
            if winds is None:
                winds = self._steady_winds[steps] = np.array([self._steady_wind] * steps)
        alpha, alpha_down = rotors.lag(dt)
        max_thrust, health, allocation = rotors.kernel_arguments()
        out, speeds, wrench = np.empty(self._flat_size), np.empty(rotors.speeds.shape[0]), np.empty(4)
        status, index, taken = dynamics.rk4_frame(
            s.flat, dt, commands, rotors.speeds, alpha, alpha_down, max_thrust, health, allocation, winds,
            *self._constants, out, speeds, wrench)
        rotors.speeds = speeds
        if status != dynamics.OK:
            raise diverged(status, index, times[taken])
        return State.from_flat(out, self.links, times[-1]), float(wrench[0]), wrench[1:4]

    def accelerations(self, s: State, thrust: float = 0.0, moment: np.ndarray | None = None,
                      reel_acceleration: float = 0.0, density: float = 0.0,
                      drum_compliance: float = 0.0) -> dict:
        """The right-hand side at s: node accelerations (n+1, 3), dOmega/dt (body), dw/dt (n, 3), tensions.

        For a reeling state (see vehicle_model.reeling) the model must be the one built for its current
        last-link length; `reel_acceleration` is l-ddot (plus `drum_compliance` t_n when a drum turns with
        the tension) and `density` the cable's kg/m.
        """
        n = self.links
        if s.links != n:  # the compiled kernel does not bounds-check: a mismatch reads past the arrays
            raise ValueError(f"state has {s.links} links, the model {n}")
        accel, d_omega, d_w, tension = np.empty((n + 1, 3)), np.empty(3), np.empty((n, 3)), np.empty(n)
        _, anchor_tension = dynamics.rates(
            s.position, s.velocity, s.attitude, s.body_rates, s.link_directions, s.link_rates,
            float(thrust), np.zeros(3) if moment is None else np.asarray(moment, dtype=float),
            self.wind_at(s.time), self._links, self.node_mass, self.scalars_at(s.time), self._J, self._J_inv,
            self._gear, self._work, accel, d_omega, d_w, tension, s.reeling, s.reel_rate,
            float(reel_acceleration), float(density), float(drum_compliance))
        shear = self._work[4].copy()
        return {"node_accelerations": accel, "body_angular_acceleration": d_omega,
                "link_angular_accelerations": d_w, "tensions": tension, "shear": shear,
                "anchor_tension": anchor_tension}

    def tether_observables(self, s: State, thrust: float = 0.0, moment: np.ndarray | None = None,
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(node_positions, link_angles, tether_force, anchor_force) of s, the same values bit for bit:
        what the ground truth reports at every sample, where thirty-odd numpy calls with cold caches cost
        far more than the arithmetic. Positions and forces come from one compiled call; the angles stay
        numpy's (its arccos is its own SIMD code, which differs from libm's acos in the last bit)."""
        n = self.links
        if n == 0 or s.links != n:
            return (self.node_positions(s), self.link_angles(s), self.tether_force(s, thrust, moment),
                    self.anchor_force(s))
        nodes, on_vehicle, on_last = np.empty((n + 1, 3)), np.empty(3), np.empty(3)
        dynamics.tether_observables(
            s.flat, float(thrust), np.zeros(3) if moment is None else np.asarray(moment, dtype=float),
            self.wind_at(s.time), self._links, self.node_mass, self.scalars_at(s.time), self._J, self._J_inv,
            self._gear, s.reeling, s.reel_rate, nodes, on_vehicle, on_last)
        return nodes, self.link_angles(s), on_vehicle, on_last

    def tether_force(self, s: State, thrust: float = 0.0, moment: np.ndarray | None = None) -> np.ndarray:
        """Force the tether exerts on the vehicle (N, NED): t_1 q_1 + s_1; zeros without a tether."""
        if self.links == 0:
            return np.zeros(3)
        acc = self.accelerations(s, thrust, moment)
        return acc["tensions"][0] * s.link_directions[0] + acc["shear"][0]

    def link_tensions(self, s: State, thrust: float = 0.0, moment: np.ndarray | None = None) -> np.ndarray:
        """Axial tension t_i in every link (N); negative means the rod is in compression."""
        return self.accelerations(s, thrust, moment)["tensions"]

    def anchor_force(self, s: State, positions: np.ndarray | None = None) -> np.ndarray:
        """Force the anchor segment exerts on the last node (N, NED); zeros when free or slack.

        `positions`: node_positions(s), when the caller has it already (the truth payload does).
        """
        out = np.zeros((self.links + 1, 3))
        if self.tether.anchor is None or self.links == 0:
            return np.zeros(3)
        positions = self.node_positions(s) if positions is None else positions
        F.anchor_force(positions, self.node_velocities(s), self.scalars_at(s.time), out)
        return out[-1].copy()

    def base_power(self, s: State) -> float:
        """Work rate of the moving base on the tether (W): the anchor's force on the last node dotted
        with the anchor's velocity (docs/physics.md, section 10); 0 on a fixed base."""
        if not self.tether.moving_base or self.links == 0:
            return 0.0
        return float(self.anchor_force(s) @ self.anchor_at(s.time)[1])

    # ----------------------------------------------------------------- kinematics and energy
    def node_positions(self, s: State) -> np.ndarray:
        """(n+1, 3) NED positions, row 0 the vehicle's centre of mass (m)."""
        steps = s.link_directions * self.tether.link_length[:, None]
        return np.vstack([s.position, s.position + np.cumsum(steps, axis=0)])

    def node_velocities(self, s: State) -> np.ndarray:
        """(n+1, 3) NED velocities, row 0 the vehicle (m/s)."""
        w, q = s.link_rates, s.link_directions
        # w x q by columns: np.cross's own products and differences, without its Python set-up
        rel = np.empty_like(q)
        rel[:, 0] = w[:, 1] * q[:, 2] - w[:, 2] * q[:, 1]
        rel[:, 1] = w[:, 2] * q[:, 0] - w[:, 0] * q[:, 2]
        rel[:, 2] = w[:, 0] * q[:, 1] - w[:, 1] * q[:, 0]
        rel *= self.tether.link_length[:, None]
        if s.reeling:  # the last link lengthens at the payout rate
            rel[-1] += s.reel_rate * s.link_directions[-1]
        return np.vstack([s.velocity, s.velocity + np.cumsum(rel, axis=0)])

    def link_angles(self, s: State) -> np.ndarray:
        """Polar angle of every link from the downward vertical, acos(q_i . e3) (rad)."""
        return np.arccos(np.clip(s.link_directions[:, 2], -1.0, 1.0))

    def energy(self, s: State) -> float:
        """Kinetic + gravity + joint springs + anchor spring + ground-contact springs (J)."""
        g = self.environment.gravity
        pos = self.node_positions(s)
        vel = self.node_velocities(s)
        kinetic = 0.5 * float(np.sum(self.node_mass * np.sum(vel**2, axis=1)))
        kinetic += 0.5 * float(s.body_rates @ self._J @ s.body_rates)
        gravity = -g * float(np.sum(self.node_mass * pos[:, 2]))
        stiffness = self.tether.joint_stiffness()
        if self.tether.model == "geometric":
            springs = geometric_joint_energy(s.attitude, s.link_directions, stiffness)
        else:
            springs = paper_joint_energy(s.link_directions, stiffness, self.tether.paper_epsilon)
        anchor_point = self.anchor_at(s.time)[0] if self.tether.anchor is not None else None
        anchor = F.anchor_energy(pos, anchor_point, self.tether.anchor_stiffness,
                                 self.tether.anchor_length)
        return kinetic + gravity + springs + anchor + self.contact_energy(s)

    def contact_energy(self, s: State) -> float:
        """Elastic energy stored in the ground contacts (J); zero in the air or without ground."""
        if not self.environment.ground_contact:
            return 0.0
        feet_z = s.position[2] + self.vehicle.gear_points @ s.attitude[2, :]
        depth = np.clip(feet_z, 0.0, None)
        energy = 0.5 * self.vehicle.gear_stiffness * float(np.sum(depth**2))
        node_depth = np.clip(self.node_positions(s)[1:, 2], 0.0, None)
        energy += 0.5 * self.environment.node_contact_frequency**2 * float(
            np.sum(self.tether.node_mass * node_depth**2))
        return energy

    def total_mass(self) -> float:
        return float(np.sum(self.node_mass))


def hat(x: np.ndarray) -> np.ndarray:
    """The skew matrix of x: hat(x) @ y == cross(x, y)."""
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def rotation_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body FRD to NED rotation from Z-Y-X Euler angles (rad), the aerospace convention."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def load_kernels() -> None:
    """Load the compiled kernels a run of a fixed-anchor model calls (one step, one frame, the forces the
    truth reports) into this process, from numba's cache or by compiling them.

    The first call of each kernel in a process costs about a second in all; a process that forks
    workers calls this first, so that its workers start with the kernels loaded (and share them).
    """
    from vehicle_model.initial import hanging  # it imports this module
    from vehicle_model.rotors import quad_x

    model = TetheredMulticopter(VehicleParams(), TetherParams(links=2), Environment())
    s = hanging(model, np.array([0.0, 0.0, -5.0]))
    s = model.step(s, 1e-3, 1.0, np.zeros(3))
    s, thrust, moment = model.step_frame(s, 1e-3, 2, Rotors(quad_x()), np.zeros(4))
    model.tether_force(s, thrust, moment)
    model.anchor_force(s)
