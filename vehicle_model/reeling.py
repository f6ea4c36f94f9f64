"""A tether paid out and reeled in at its anchor end: the winch side of the chain, exact and O(n).

The last link runs from node n-1 to the drum node n (the node the anchor segment holds at the winch).
Its length l(t) is part of the state with its rate l-dot; the winch sets l-ddot, held over a step like
the thrust. Every other link keeps the length `ReelParams.link_length`. The last link's cable is lumped
at its inboard end, node n-1, which moves with the span (so paid-out cable joins it at the drum rim's
velocity, -l-dot q_n, without an axial jolt); the drum node is the fairlead, a fixed mass that is not
cable. When l grows past
`longest` the span splits off a link of `link_length` at node n-1; when it shrinks below `shortest` node
n-1 is taken out and the span reaches from node n-2. docs/physics.md, section 8, derives the equations,
the mass flux, the energy balance and the events.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from vehicle_model import dynamics, initial
from vehicle_model import forces as F
from vehicle_model.model import TetheredMulticopter, diverged
from vehicle_model.params import Environment, TetherParams, VehicleParams
from vehicle_model.state import State

_NO_DRUM = np.zeros(5)  # l-ddot is prescribed


@dataclass(frozen=True)
class ReelParams:
    """Cable on the drum: linear density, the length of the links it is cut into, the event bounds, and
    the fairlead the drum node stands for (the cable's exit, held by the anchor segment: not cable)."""

    linear_density: float = 0.25  # kg/m
    link_length: float = 0.4  # m, every link but the last
    shortest: float = 0.25  # fraction of link_length: below it the last link merges with its neighbour
    longest: float = 1.5  # fraction of link_length: above it the last link splits off a full link
    # kg, the drum node. It must not be light: the last joint's damper and the anchor segment act on it
    # over the short span, at rates c / (m l^2) and sqrt(k / m) that the 1 ms step must resolve.
    fairlead_mass: float = 0.05

    def __post_init__(self) -> None:
        for name in ("linear_density", "link_length", "shortest", "longest", "fairlead_mass"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0.0:
                raise ValueError(f"ReelParams.{name} must be a finite number > 0, got {value!r}")
        if self.longest - self.shortest <= 1.0:
            # After a split the span is longest - 1, after a merge shortest + 1 (in link lengths): both
            # must lie strictly inside (shortest, longest), or one event would trigger the next.
            raise ValueError(f"ReelParams.longest - shortest must exceed 1 (got {self.longest} - "
                             f"{self.shortest}): a split or merge would immediately undo itself")


class ReelingTether:
    """A TetheredMulticopter whose tether is paid out and reeled in at the anchor.

    `tether` supplies everything but the chain's cut: joint springs and dampers, variant, diameter, drag
    coefficient, the anchor (required: the drum is there) and its segment. Its links, node masses and
    link lengths are replaced by those that follow from the deployed length and `reel`.
    """

    def __init__(self, vehicle: VehicleParams | None, tether: TetherParams, environment: Environment | None,
                 reel: ReelParams) -> None:
        if tether.anchor is None:
            raise ValueError("ReelingTether needs TetherParams.anchor: the drum is at the anchor")
        self.vehicle = vehicle if vehicle is not None else VehicleParams()
        self.tether = tether
        self.environment = environment if environment is not None else Environment()
        self.reel = reel
        self._drag_per_length = 0.5 * self.environment.air_density * tether.drag_coefficient * tether.diameter
        self._models: dict[int, TetheredMulticopter] = {}

    # ----------------------------------------------------------------- the chain's cut
    def layout(self, deployed: float) -> tuple[int, float]:
        """Link count and last-link length for a deployed length (m), the last within its bounds."""
        L, r = self.reel.link_length, self.reel
        if not (math.isfinite(deployed) and deployed >= r.shortest * L):
            raise ValueError(f"deployed length must be at least {r.shortest * L:g} m (ReelParams.shortest "
                             f"x link_length), got {deployed!r}")
        links = max(1, round(deployed / L))
        last = deployed - (links - 1) * L
        if last < r.shortest * L and links > 1:
            links, last = links - 1, last + L
        elif last > r.longest * L:
            links, last = links + 1, last - L
        return links, last

    def span_base(self, links: int) -> float:
        """Mass of node n-1 minus density x l: its own link's cable, or the vehicle."""
        return self.vehicle.mass if links == 1 else self.reel.linear_density * self.reel.link_length

    def span_mass(self, links: int, last: float) -> float:
        """Mass of node n-1 (kg), evaluated exactly as the compiled step does."""
        return self.span_base(links) + self.reel.linear_density * last

    def exact_model(self, links: int, last: float) -> TetheredMulticopter:
        """The fixed-length model of this very cut: n links, the last of length `last` (for analysis)."""
        r = self.reel
        lengths = np.full(links, r.link_length)
        lengths[-1] = last
        masses = np.full(links, r.linear_density * r.link_length)
        masses[-1] = r.fairlead_mass
        vehicle = self.vehicle
        if links == 1:
            vehicle = dataclasses.replace(vehicle, mass=self.span_mass(1, last))
        else:
            masses[-2] = self.span_mass(links, last)
        return TetheredMulticopter(vehicle, self.tether.with_links(masses, lengths), self.environment)

    def model(self, links: int) -> TetheredMulticopter:
        """The cached model for n links; the compiled step overwrites its last link and node n-1 mass."""
        if links not in self._models:
            self._models[links] = self.exact_model(links, self.reel.link_length)
        return self._models[links]

    def model_of(self, s: State) -> TetheredMulticopter:
        return self.exact_model(s.links, s.reel_length)

    def anchor_track(self, s: State, dt: float) -> np.ndarray | None:
        """The moving base's anchor at the RK4 stages of a step of dt from s (None: a fixed anchor)."""
        return self.model(s.links).anchor_track(s.time, float(dt))

    # ----------------------------------------------------------------- states
    def start(self, s: State, last: float, rate: float = 0.0) -> State:
        """A reeling state from a state of `exact_model(s.links, last)`, paying out at `rate` (m/s)."""
        if s.links < 1:
            raise ValueError("a reeling tether needs at least one link")
        r = self.reel
        if not (math.isfinite(last) and r.shortest * r.link_length <= last <= r.longest * r.link_length):
            raise ValueError(f"the last link must be {r.shortest * r.link_length:g} to "
                             f"{r.longest * r.link_length:g} m long, got {last!r}")
        if not math.isfinite(rate):
            raise ValueError(f"the payout rate must be finite, got {rate!r}")
        return State(s.position, s.velocity, s.attitude, s.body_rates, s.link_directions, s.link_rates,
                     s.time, reel=(float(last), float(rate)))

    def landed(self, deployed: float, position_ne: tuple[float, float] = (0.0, 0.0)) -> State:
        """The vehicle on its gear with `deployed` m of cable laid on the ground in an arc to the drum."""
        links, last = self.layout(deployed)
        return self.start(initial.landed(self.exact_model(links, last), np.asarray(position_ne, float)), last)

    def hanging(self, deployed: float, position: np.ndarray) -> State:
        """The vehicle level at `position` with `deployed` m hanging straight down, at rest."""
        links, last = self.layout(deployed)
        return self.start(initial.hanging(self.exact_model(links, last), np.asarray(position, float)), last)

    def deployed_length(self, s: State) -> float:
        """Cable between the vehicle and the drum (m)."""
        return (s.links - 1) * self.reel.link_length + s.reel_length

    def tether_mass(self, s: State) -> float:
        """Mass of the deployed cable (kg): linear density x deployed length, lumped on the nodes."""
        return float(np.sum(self.model_of(s).node_mass)) - self.vehicle.mass - self.reel.fairlead_mass

    def momentum(self, s: State) -> np.ndarray:
        """Linear momentum of vehicle and tether (kg m/s, NED)."""
        m = self.model_of(s)
        return np.sum(m.node_mass[:, None] * m.node_velocities(s), axis=0)

    def energy(self, s: State) -> float:
        """Mechanical energy of vehicle and deployed tether (J), as TetheredMulticopter.energy."""
        return self.model_of(s).energy(s)

    def power(self, s: State, thrust: float = 0.0, moment: np.ndarray | None = None,
              reel_acceleration: float = 0.0, drum_compliance: float = 0.0) -> dict:
        """The winch's power terms at s (W): what makes d(energy)/dt besides thrust, drag and dampers.

        winch: -t_n l-dot, the tension's work on the drum. inflow: energy the cable brings along,
        m-dot (|u|^2 / 2 - g z_{n-1}) with u the rim velocity paying out, node n-1's own velocity reeling
        in. joining: m-dot |u - v_{n-1}|^2 / 2, lost as paid-out cable takes up the span's motion;
        drum_joining: the same loss on the drum's side as reeled-in cable takes up the rim's motion.
        l_ddot: the last link's length acceleration (reel_acceleration + drum_compliance t_n).
        """
        m = self.model_of(s)
        acc = m.accelerations(s, thrust, moment, reel_acceleration, self.reel.linear_density,
                              drum_compliance)
        rate = s.reel_rate
        inflow_rate = self.reel.linear_density * rate
        n = s.links
        node = m.node_positions(s)[n - 1]
        v_in = m.node_velocities(s)[n - 1]
        g = self.environment.gravity
        u = m.anchor_at(s.time)[1] - rate * s.link_directions[-1]  # the rim's velocity, on a moving base too
        slip = 0.5 * abs(inflow_rate) * float((u - v_in) @ (u - v_in))
        if rate > 0.0:
            inflow = inflow_rate * (0.5 * float(u @ u) - g * node[2])
            joining, drum_joining = slip, 0.0
        else:
            inflow = inflow_rate * (0.5 * float(v_in @ v_in) - g * node[2])
            joining, drum_joining = 0.0, slip
        tension = float(acc["tensions"][-1])
        return {"winch": -tension * rate, "inflow": inflow, "joining": joining, "drum_joining": drum_joining,
                "tension": tension, "l_ddot": reel_acceleration + drum_compliance * tension,
                "gravity_of_inflow": -inflow_rate * g * node[2]}

    def tension(self, s: State, thrust: float = 0.0, moment: np.ndarray | None = None,
                reel_acceleration: float = 0.0, drum: np.ndarray | None = None,
                anchor: np.ndarray | None = None) -> float:
        """Tension of the last link t_n (N) at s: what a load cell at the drum reads (fast path).
        `anchor`: the moving base's anchor row at s.time, when the caller has it (anchor_track's first)."""
        n, last = s.links, s.reel_length
        m = self.model(n)
        links, mass = m._links.copy(), m.node_mass.copy()
        links[n - 1, F.LINK_LENGTH] = last
        links[n - 1, F.LINK_DRAG] = self._drag_per_length * last
        mass[n - 1] = self.span_mass(n, last)
        compliance, known = 0.0, float(reel_acceleration)
        if drum is not None and drum[0] > 0.0:
            inertia = drum[0] - drum[1] * last
            compliance = drum[2] ** 2 / inertia
            known = (drum[2] * drum[3] - drum[4] * s.reel_rate) / inertia
        accel, d_omega, d_w, tension = np.empty((n + 1, 3)), np.empty(3), np.empty((n, 3)), np.empty(n)
        dynamics.rates(s.position, s.velocity, s.attitude, s.body_rates, s.link_directions, s.link_rates,
                       float(thrust), np.zeros(3) if moment is None else np.asarray(moment, dtype=float),
                       m.wind_at(s.time), links, mass, m.scalars_at(s.time, anchor), m._J, m._J_inv, m._gear,
                       m._work, accel, d_omega, d_w, tension, True, s.reel_rate, known,
                       self.reel.linear_density, compliance)
        return float(tension[-1])

    # ----------------------------------------------------------------- dynamics
    def step(self, s: State, dt: float, thrust: float = 0.0, moment: np.ndarray | None = None,
             reel_acceleration: float = 0.0, drum: np.ndarray | None = None,
             track: np.ndarray | None = None) -> State:
        """One RK4 step with l-ddot = reel_acceleration (m/s^2) held, then a split or merge if due.

        With `drum` (the five numbers vehicle_model.winch.Drum.kernel_terms gives), l-ddot comes from
        the drum turned by the tension and its motor instead (docs/physics.md, section 9). `track`: the
        moving base's anchor_track(s.time, dt), when the caller has it.
        """
        if not s.reeling:
            raise ValueError("ReelingTether.step needs a reeling state (see ReelingTether.start)")
        moment = np.zeros(3) if moment is None else np.asarray(moment, dtype=float)
        if not (math.isfinite(thrust) and math.isfinite(dt) and dt > 0.0 and moment.shape == (3,)
                and math.isfinite(moment[0] + moment[1] + moment[2]) and math.isfinite(reel_acceleration)):
            raise ValueError(f"step needs a finite dt > 0, thrust, 3-vector moment and reel acceleration; "
                             f"got dt={dt!r}, thrust={thrust!r}, moment={moment!r}, "
                             f"reel_acceleration={reel_acceleration!r}")
        n = s.links
        m = self.model(n)
        args = (s.flat, float(dt), float(thrust), moment, m.wind_at(s.time + 0.5 * dt), *m._constants,
                float(reel_acceleration), self.reel.linear_density, self.span_base(n), self._drag_per_length,
                _NO_DRUM if drum is None else drum)
        if track is None:
            track = m.anchor_track(s.time, float(dt))  # the drum on a moving base (base_motion)
        out = np.empty_like(s.flat)
        if track is None:
            status, index = dynamics.rk4_step_reeling(*args, out)
        else:
            status, index = dynamics.rk4_step_reeling_moving(*args, track, out)
        time = s.time + dt
        if status != dynamics.OK:
            raise diverged(status, index, time)
        return self.remesh(State.from_flat(out, n, time))

    def remesh(self, s: State) -> State:
        """Split or merge the last link when its length left its bounds; otherwise s itself."""
        L, r = self.reel.link_length, self.reel
        if s.reel_length > r.longest * L:
            return self.split(s)
        if s.reel_length < r.shortest * L:
            if s.links > 1:
                return self.merge(s)
            if s.reel_length <= 0.5 * r.shortest * L:
                raise ValueError(f"the tether is reeled in to the drum at t = {s.time:.4f} s "
                                 f"({s.reel_length:.3f} m out): the winch must stop before")
        return s

    def split(self, s: State) -> State:
        """The span leaves a link of link_length behind at node n-1: every node keeps its place and
        velocity; the new node sits on the span, moving with node n-1, and takes up node n-1's share of
        the span's cable (so mass and momentum are unchanged)."""
        L = self.reel.link_length
        last, rate = s.reel_length, s.reel_rate
        q, w = s.link_directions[-1], s.link_rates[-1]
        Q = np.vstack([s.link_directions, q])
        W = np.vstack([s.link_rates[:-1], np.zeros(3), w * (last / (last - L))])
        return State(s.position, s.velocity, s.attitude, s.body_rates, Q, W, s.time, reel=(last - L, rate))

    def merge(self, s: State) -> State:
        """Node n-1 goes: the span reaches from node n-2 to the drum node (its chord, so a kink's slack of
        (L + l - chord) is reeled in with it). Node n-1's remaining cable joins node n-2 with its momentum;
        then impulses along the links, internal and so momentum-free, restore every link's rate."""
        n, L = s.links, self.reel.link_length
        rate = s.reel_rate
        m = self.model_of(s)
        P, V, mass = m.node_positions(s), m.node_velocities(s), m.node_mass.copy()
        chord = P[n] - P[n - 2]
        last = float(np.linalg.norm(chord))
        new_mass = np.delete(mass, n - 1)
        new_mass[n - 2] = self.span_mass(n - 1, last)
        kept = new_mass[n - 2] - mass[n - 2]  # of node n-1's cable; the rest is reeled in
        V_new = np.delete(V, n - 1, axis=0)
        V_new[n - 2] = (mass[n - 2] * V[n - 2] + kept * V[n - 1]) / new_mass[n - 2]
        Q = np.vstack([s.link_directions[:n - 2], chord / last])
        lengths = np.full(n - 1, L)
        lengths[-1] = last
        V_new = _restore_link_rates(Q, lengths, new_mass, V_new, rate)
        W = np.cross(Q, np.diff(V_new, axis=0)) / lengths[:, None]
        return State(s.position, V_new[0], s.attitude, s.body_rates, Q, W, s.time, reel=(last, rate))


def _restore_link_rates(Q: np.ndarray, lengths: np.ndarray, mass: np.ndarray, V: np.ndarray,
                        rate: float) -> np.ndarray:
    """Node velocities after impulses t_i along the links (equal and opposite on their two nodes, so the
    momentum is unchanged) that make every link rigid again and the last one lengthen at `rate`.

    The same tridiagonal system as the tensions (dynamics.solve_tensions), with momenta in place of forces
    and the rate in place of l-ddot: the velocity change of least kinetic energy in the mass metric.
    """
    n = Q.shape[0]
    table = np.zeros((n, F.N_LINK_COLUMNS))
    table[:, F.LINK_LENGTH] = lengths
    momenta = mass[:, None] * V
    zeros = np.zeros((n, 3))
    impulse = np.zeros(n)
    dynamics.solve_tensions(Q, zeros, table, 1.0 / mass, momenta, zeros, np.zeros(n), np.zeros(n),
                            np.zeros(n), impulse, True, float(rate), 0.0)
    pushes = impulse[:, None] * Q
    change = np.zeros_like(V)
    change[:-1] += pushes
    change[1:] -= pushes
    return V + change / mass[:, None]
