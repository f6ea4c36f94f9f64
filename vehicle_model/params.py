"""Parameters as plain data: the vehicle, the tether, the environment. SI units, NED/FRD frames.

Every field carries its unit in the comment beside it. Validation happens once, at construction,
and names the field that is wrong, so a bad configuration never reaches the integrator.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vehicle_model.base_motion import BaseMotion, FixedBase, Ship, Truck, UniformBase
from vehicle_model.wind import Wind

TETHER_MODELS = ("geometric", "paper")


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return value


def _positive(name: str, value: float) -> float:
    value = _finite(name, value)
    if value <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return value


def _non_negative(name: str, value: float) -> float:
    value = _finite(name, value)
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value


def _vector(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric with shape {shape}: {exc}") from None
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return array


# What each scalar check accepts, as one array test: the winch builds a model for every new cut of its
# tether (the truth's), and checking a 60-link table value by value was most of that build.
_ACCEPTS = {
    _finite: np.isfinite,
    _positive: lambda a: np.isfinite(a) & (a > 0.0),
    _non_negative: lambda a: np.isfinite(a) & (a >= 0.0),
}


def _per_link(name: str, value: float | Sequence[float], links: int, check) -> np.ndarray:
    """A scalar broadcast to every link, or one value per link (a new array either way)."""
    if np.ndim(value) == 0:
        return np.full(links, check(name, value))
    values = np.array(value, dtype=float).ravel()
    accepts = _ACCEPTS.get(check)
    if accepts is None or not np.all(accepts(values)):
        for i, v in enumerate(values):  # the first value refused names itself
            check(f"{name}[{i}]", v)
    if len(values) != links or np.ndim(value) != 1:
        raise ValueError(f"{name} must be a scalar or a sequence of {links} values (one per link)")
    return values


@dataclass(frozen=True)
class VehicleParams:
    """The multicopter as a rigid body, its drag and its landing gear. Defaults: the paper's Table 1."""

    mass: float = 2.132  # kg
    inertia: np.ndarray = field(default_factory=lambda: np.diag([0.043, 0.055, 0.092]))  # kg m^2, body FRD
    arm_length: float = 0.36  # m, centre to rotor axis
    drag_area: float = 0.05  # m^2, drag coefficient times frontal area (quadratic drag)
    # Landing gear: feet in body FRD coordinates (m), each a spring-damper against the ground.
    gear_points: np.ndarray = field(
        default_factory=lambda: np.array(
            [[0.15, 0.15, 0.12], [0.15, -0.15, 0.12], [-0.15, 0.15, 0.12], [-0.15, -0.15, 0.12]]
        )
    )
    gear_stiffness: float = 5000.0  # N/m per foot
    gear_damping: float = 75.0  # N s/m per foot
    gear_friction: float = 0.8  # Coulomb friction coefficient of a foot on the ground

    def __post_init__(self) -> None:
        _positive("VehicleParams.mass", self.mass)
        inertia = _vector("VehicleParams.inertia", self.inertia, (3, 3))
        if not np.allclose(inertia, inertia.T) or np.any(np.linalg.eigvalsh(inertia) <= 0.0):
            raise ValueError("VehicleParams.inertia must be symmetric positive definite")
        object.__setattr__(self, "inertia", inertia)
        _positive("VehicleParams.arm_length", self.arm_length)
        _non_negative("VehicleParams.drag_area", self.drag_area)
        gear = np.array(self.gear_points, dtype=float)
        if gear.ndim != 2 or gear.shape[1] != 3 or not np.all(np.isfinite(gear)):
            raise ValueError(f"VehicleParams.gear_points must have shape (k, 3), got {gear.shape}")
        object.__setattr__(self, "gear_points", gear)
        _non_negative("VehicleParams.gear_stiffness", self.gear_stiffness)
        _non_negative("VehicleParams.gear_damping", self.gear_damping)
        _non_negative("VehicleParams.gear_friction", self.gear_friction)

    @property
    def gear_height(self) -> float:
        """Height of the centre of mass above flat ground when the vehicle stands level (m)."""
        return float(np.max(self.gear_points[:, 2])) if len(self.gear_points) else 0.0


@dataclass(frozen=True)
class TetherParams:
    """n rigid links, a point mass at each link's outboard end, springs and dampers at the joints.

    Joint 0 (the root) is between the vehicle and link 1; joint j (1..n-1) between links j and j+1.
    Defaults: the paper's Table 1 (2 links of 0.4 m, 0.1 kg nodes, K = 0.2, C = 0.1).
    """

    links: int = 2
    node_mass: float | Sequence[float] = 0.1  # kg, at the outboard end of each link
    link_length: float | Sequence[float] = 0.4  # m
    stiffness: float = 0.2  # N m/rad, joints between links
    damping: float = 0.1  # N m s/rad, joints between links
    root_stiffness: float = 0.2  # N m/rad, joint 0 (0 switches it off)
    root_damping: float = 0.1  # N m s/rad, joint 0
    model: str = "geometric"  # "geometric" (frame-invariant bending) or "paper" (polar angles, Eq. 8)
    paper_epsilon: float = 0.05  # regularisation of 1/sin(theta) near the vertical, "paper" model only
    diameter: float = 0.006  # m, for drag
    drag_coefficient: float = 1.2  # cylinder in cross-flow
    # Optional ground anchor: the last node tied to this NED point by an elastic segment.
    anchor: np.ndarray | None = None  # m, NED; None leaves the far end free (the paper)
    anchor_stiffness: float = 1000.0  # N/m, axial
    anchor_damping: float = 5.0  # N s/m, axial
    anchor_length: float = 0.0  # m, rest length: the segment pulls only when stretched beyond it
    ground_friction: float = 0.5  # Coulomb friction coefficient of a node lying on the ground
    # Optional moving base (vehicle_model.base_motion): the anchor rides it, `anchor` is then its
    # position at t = 0 (filled in when None). None or FixedBase: the anchor stays at `anchor`.
    base: BaseMotion | None = None

    def __post_init__(self) -> None:
        if isinstance(self.links, bool) or int(self.links) != self.links or self.links < 0:
            raise ValueError(f"TetherParams.links must be a non-negative integer, got {self.links!r}")
        object.__setattr__(self, "links", int(self.links))
        n = self.links
        node_mass = _per_link("TetherParams.node_mass", self.node_mass, n, _positive)
        object.__setattr__(self, "node_mass", node_mass)
        object.__setattr__(
            self, "link_length", _per_link("TetherParams.link_length", self.link_length, n, _positive)
        )
        for name in ("stiffness", "damping", "root_stiffness", "root_damping", "diameter",
                     "drag_coefficient", "anchor_stiffness", "anchor_damping", "anchor_length",
                     "ground_friction"):
            _non_negative(f"TetherParams.{name}", getattr(self, name))
        _positive("TetherParams.paper_epsilon", self.paper_epsilon)
        if self.model not in TETHER_MODELS:
            raise ValueError(f"TetherParams.model must be one of {TETHER_MODELS}, got {self.model!r}")
        if self.base is not None and not isinstance(self.base, FixedBase):
            if not isinstance(self.base, (UniformBase, Truck, Ship)):
                raise ValueError(f"TetherParams.base must be a base_motion FixedBase, UniformBase, Truck or "
                                 f"Ship, got {self.base!r}")
            start = self.base.sample(0.0).position
            if self.anchor is None:
                object.__setattr__(self, "anchor", start)
            elif not np.allclose(np.asarray(self.anchor, dtype=float), start, rtol=0.0, atol=1e-9):
                raise ValueError(f"TetherParams.anchor {np.asarray(self.anchor).tolist()} is not where the "
                                 f"base puts it at t = 0, {start.tolist()}: leave it None with a moving base")
        if self.anchor is not None:
            if n == 0:
                raise ValueError("TetherParams.anchor needs at least one link")
            object.__setattr__(self, "anchor", _vector("TetherParams.anchor", self.anchor, (3,)))

    def with_links(self, node_mass: Sequence[float], link_length: Sequence[float]) -> TetherParams:
        """This tether cut to one link per length, with these node masses: a reeling tether's present
        cut. Only the two sequences are checked; the rest was when this tether was made (checking the
        moving base's place at t = 0 again was most of a cut's cost, and the winch makes one a sample)."""
        links = len(link_length)
        if links == 0 and self.anchor is not None:
            raise ValueError("TetherParams.anchor needs at least one link")
        cut = copy.copy(self)  # a frozen dataclass copied field by field, without __post_init__
        object.__setattr__(cut, "links", links)
        object.__setattr__(cut, "node_mass", _per_link("TetherParams.node_mass", node_mass, links, _positive))
        object.__setattr__(
            cut, "link_length", _per_link("TetherParams.link_length", link_length, links, _positive)
        )
        return cut

    @property
    def moving_base(self) -> bool:
        """True when the anchor rides a moving base (not None, not FixedBase)."""
        return self.base is not None and not isinstance(self.base, FixedBase)

    @property
    def length(self) -> float:
        """Total tether length (m)."""
        return float(np.sum(self.link_length))

    @property
    def mass(self) -> float:
        """Total tether mass (kg)."""
        return float(np.sum(self.node_mass))

    def joint_stiffness(self) -> np.ndarray:
        """Stiffness of joints 0..n-1 (N m/rad): the root, then the joints between links."""
        k = np.full(self.links, float(self.stiffness))
        if self.links:
            k[0] = self.root_stiffness
        return k

    def joint_damping(self) -> np.ndarray:
        """Damping of joints 0..n-1 (N m s/rad): the root, then the joints between links."""
        c = np.full(self.links, float(self.damping))
        if self.links:
            c[0] = self.root_damping
        return c


@dataclass(frozen=True)
class Environment:
    """Gravity, air, wind and the ground (the plane z = 0 in NED, when present)."""

    gravity: float = 9.796  # m/s^2, Table 1
    air_density: float = 1.225  # kg/m^3; 0 switches all drag off
    wind: Wind | Sequence[float] = field(default_factory=Wind)  # a Wind, or a constant NED vector (m/s)
    ground_contact: bool = True
    # Tether nodes touch the ground through a spring-damper set by a natural frequency and damping
    # ratio rather than N/m, so that light and heavy nodes are equally well resolved at dt = 1 ms.
    node_contact_frequency: float = 100.0  # rad/s
    node_contact_damping_ratio: float = 1.0
    friction_velocity: float = 0.05  # m/s, below it Coulomb friction is smoothed into viscous friction

    def __post_init__(self) -> None:
        _non_negative("Environment.gravity", self.gravity)
        _non_negative("Environment.air_density", self.air_density)
        if not isinstance(self.wind, Wind):
            object.__setattr__(self, "wind", Wind(mean=_vector("Environment.wind", self.wind, (3,))))
        _non_negative("Environment.node_contact_frequency", self.node_contact_frequency)
        _non_negative("Environment.node_contact_damping_ratio", self.node_contact_damping_ratio)
        _positive("Environment.friction_velocity", self.friction_velocity)
