"""Time one RK4 step of vehicle_model against MuJoCo's RK4 on the equivalent chain, in the same run.

Why: the issues set speed floors relative to MuJoCo (issue 2: a fifth of its step at n = 20, a
fiftieth at n = 100; issue 13: a tenth at n = 20, a hundredth at n = 100) and ask for linear
growth (time(200) / time(50) <= 4.5). Both simulators are driven the way a user drives them, one
call per step from a Python loop, so Python and dispatch overhead count.

The MuJoCo model: a free body with the vehicle's mass and inertia, then n nested bodies, each on a
ball joint (stiffness and damping of the tether joints) with a point mass one link length below the
joint. Each node body gets a small rotational inertia (1e-3 kg m^2 by default): MuJoCo's ball joint
has a twist degree of freedom, and its damper on a massless twist makes explicit RK4 unstable.

Run:  .venv/bin/python benchmarks/tether_step.py [--quick] [--json FILE] [--strict]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import statistics
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import host_cpu
import mujoco
import numba
import numpy as np
from numba import njit

from vehicle_model import (
    Environment,
    State,
    TetheredMulticopter,
    TetherParams,
    VehicleParams,
    dynamics,
    initial,
)

log = logging.getLogger("benchmarks.tether_step")

DT = 0.001  # s, both integrators
LINKS = (2, 10, 20, 50, 100, 200)
QUICK_LINKS = (2, 20, 100)
NODE_MASS = 0.1  # kg
LINK_LENGTH = 0.4  # m
STIFFNESS = 0.2  # N m/rad
DAMPING = 0.1  # N m s/rad
NODE_INERTIA = 1e-3  # kg m^2, MuJoCo node bodies only (see the module docstring)
HOVER_DEPTH = 100.0  # m above the ground: the vehicle hangs well clear of it
MIN_ITERATIONS = 5

# The floors of issue 2 (MuJoCo / tethersim at least), then of issue 13 (model.step / MuJoCo at most:
# 0.10 at n = 20 is MuJoCo / tethersim >= 10, 0.01 at n = 100 is >= 100).
RATIO_FLOORS = ((20, 5.0), (100, 50.0), (20, 10.0), (100, 100.0))
SCALING_PAIR = (50, 200)
SCALING_CEILING = 4.5
BEND_RAD = 0.05  # BentTetherLoop: the angle at every joint


# ----------------------------------------------------------------------------- models under test
def bare_environment() -> Environment:
    """No drag, no ground: the same physics MuJoCo's chain has."""
    return Environment(air_density=0.0, ground_contact=False)


def tether_model(links: int, environment: Environment) -> TetheredMulticopter:
    return TetheredMulticopter(
        VehicleParams(),
        TetherParams(links=links, node_mass=NODE_MASS, link_length=LINK_LENGTH, stiffness=STIFFNESS,
                     damping=DAMPING),
        environment,
    )


def hover_thrust(model: TetheredMulticopter) -> float:
    """Thrust (N) that holds the hanging vehicle and tether still: total weight."""
    return model.total_mass() * model.environment.gravity


def chain_mjcf(links: int, node_inertia: float = NODE_INERTIA, height: float = HOVER_DEPTH) -> str:
    """MJCF of the vehicle (free body) and n nested ball-jointed point masses hanging below it.

    MuJoCo's world is z up; the chain hangs along -z. Numbers come from the same parameter classes
    as the tethersim model so the two cannot drift apart.
    """
    vehicle = VehicleParams()
    gravity = Environment().gravity
    root = ET.Element("mujoco", model=f"tether_chain_{links}")
    ET.SubElement(root, "option", integrator="RK4", timestep=repr(DT), gravity=f"0 0 {-gravity!r}")
    world = ET.SubElement(root, "worldbody")
    body = ET.SubElement(world, "body", name="vehicle", pos=f"0 0 {height!r}")
    ET.SubElement(body, "freejoint", name="vehicle")
    diag = " ".join(repr(float(x)) for x in np.diag(vehicle.inertia))
    ET.SubElement(body, "inertial", pos="0 0 0", mass=repr(vehicle.mass), diaginertia=diag)
    offset = "0 0 0"  # joint 0 sits at the vehicle's centre of mass, as in tethersim
    for i in range(1, links + 1):
        body = ET.SubElement(body, "body", name=f"node{i}", pos=offset)
        ET.SubElement(body, "joint", name=f"joint{i - 1}", type="ball", stiffness=repr(STIFFNESS),
                      damping=repr(DAMPING))
        ET.SubElement(body, "inertial", pos=f"0 0 {-LINK_LENGTH!r}", mass=repr(NODE_MASS),
                      diaginertia=" ".join([repr(node_inertia)] * 3))
        offset = f"0 0 {-LINK_LENGTH!r}"
    return ET.tostring(root, encoding="unicode")


def mujoco_chain(links: int, node_inertia: float = NODE_INERTIA) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The compiled chain, hanging at rest, with an upward force on the vehicle equal to total weight."""
    model = mujoco.MjModel.from_xml_string(chain_mjcf(links, node_inertia))
    data = mujoco.MjData(model)
    vehicle_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "vehicle")
    total_mass = float(np.sum(model.body_mass))
    data.xfrc_applied[vehicle_id, 2] = total_mass * -model.opt.gravity[2]
    mujoco.mj_forward(model, data)
    return model, data


# ----------------------------------------------------------------------------- timing
@dataclass
class Timing:
    """Per-step cost of one case: median over repeats, and every repeat (microseconds)."""

    median_us: float
    repeats_us: list[float]
    iterations: int


def calibrate(run: Callable[[int], None], target_seconds: float) -> int:
    """Warm run up, then pick the step count that makes one repeat last about target_seconds."""
    run(3)  # warm-up: caches, first-call paths
    probe = 0.02 * max(target_seconds, 0.05)
    count, elapsed = 1, 0.0
    while count < 1 << 22:
        start = time.perf_counter()
        run(count)
        elapsed = time.perf_counter() - start
        if elapsed >= probe:
            break
        count *= 2
    return max(MIN_ITERATIONS, math.ceil(target_seconds * count / max(elapsed, 1e-9)))


def measure_together(runs: dict[str, Callable[[int], None]], target_seconds: float,
                     repeats: int) -> dict[str, Timing]:
    """Time every run(k) (k steps), the cases interleaved repeat by repeat so that a change in the
    machine's load (other jobs share its two cores) hits all of them alike. Median per case.
    """
    counts = {name: calibrate(run, target_seconds) for name, run in runs.items()}
    samples: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            start = time.perf_counter()
            run(counts[name])
            samples[name].append((time.perf_counter() - start) / counts[name] * 1e6)
    return {name: Timing(statistics.median(samples[name]), [round(x, 3) for x in samples[name]],
                         counts[name]) for name in runs}


class TetherLoop:
    """model.step called from a Python loop, the state carried from call to call."""

    def __init__(self, model: TetheredMulticopter) -> None:
        self.model = model
        self.state = initial.hanging(model, [0.0, 0.0, -HOVER_DEPTH])
        self.thrust = hover_thrust(model)
        self.moment = np.zeros(3)

    def __call__(self, count: int) -> None:
        step, s, f, M = self.model.step, self.state, self.thrust, self.moment
        for _ in range(count):
            s = step(s, DT, f, M)
        self.state = s


class BentTetherLoop(TetherLoop):
    """The same loop from a tether bent into an arc, BEND_RAD at every joint, let go to swing.

    The hanging chain's joints are straight, where the bending law's theta / sin(theta) is a series;
    a bent joint takes an arctangent, so this is what a step costs in flight (not a floor: MuJoCo's
    chain is timed hanging)."""

    def __init__(self, model: TetheredMulticopter) -> None:
        super().__init__(model)
        s = self.state
        angles = BEND_RAD * np.arange(1, model.links + 1)
        links = np.column_stack([np.sin(angles), np.zeros_like(angles), np.cos(angles)])  # NED, down + z
        self.state = State(s.position, s.velocity, s.attitude, s.body_rates, links, np.zeros_like(links),
                           s.time)


class MujocoLoop:
    """mujoco.mj_step called from a Python loop."""

    def __init__(self, links: int) -> None:
        self.model, self.data = mujoco_chain(links)
        self.links = links

    def __call__(self, count: int) -> None:
        step, m, d = mujoco.mj_step, self.model, self.data
        for _ in range(count):
            step(m, d)


# ----------------------------------------------------------------------------- sanity
def tether_hanging_error(loop: TetherLoop) -> dict:
    """How far the timed tethersim run strayed from the hanging equilibrium it started in."""
    s = loop.state
    return {
        "time_s": round(s.time, 3),
        "vehicle_drift_m": float(np.linalg.norm(s.position - [0.0, 0.0, -HOVER_DEPTH])),
        "worst_link_tilt_rad": float(np.max(loop.model.link_angles(s))) if loop.model.links else 0.0,
        "finite": bool(np.all(np.isfinite(loop.model.node_positions(s)))),
    }


def mujoco_hanging_error(loop: MujocoLoop) -> dict:
    """Finite, vehicle in place, every point mass one link length below the previous (world -z)."""
    m, d = loop.model, loop.data
    mujoco.mj_kinematics(m, d)
    points = d.xipos[1:]  # vehicle centre of mass, then node point masses
    expected = points[0] + np.outer(np.arange(loop.links + 1), [0.0, 0.0, -LINK_LENGTH])
    return {
        "time_s": round(float(d.time), 3),
        "vehicle_drift_m": float(np.linalg.norm(points[0] - [0.0, 0.0, HOVER_DEPTH])),
        "worst_node_offset_m": float(np.max(np.linalg.norm(points - expected, axis=1))),
        "max_speed": float(np.max(np.abs(d.qvel))) if m.nv else 0.0,
        "finite": bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))) and not unstable(d),
    }


def unstable(data: mujoco.MjData) -> bool:
    """MuJoCo met a NaN or huge acceleration; it then resets the state, which would look finite."""
    return int(data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number) > 0


def hanging_ok(report: dict) -> bool:
    offset = report.get("worst_node_offset_m", report.get("worst_link_tilt_rad", 0.0))
    return report["finite"] and report["vehicle_drift_m"] < 1e-6 and offset < 1e-6


def swing_comparison(links: int = 10, tilt: float = 0.3, duration: float = 1.0,
                     node_inertias: tuple[float, ...] = (NODE_INERTIA, 3e-4)) -> dict:
    """Both chains released from the same bent shape (joint 0 at `tilt` rad, the links straight
    beyond it) under hover thrust along the body axis: where the tip is relative to the vehicle
    after `duration` s. The tether swings through the vertical meanwhile, so this shows MuJoCo's chain
    is the same system as ours; the gap should shrink with the node inertia only MuJoCo has.
    No drag, no ground. MuJoCo's thrust is re-aimed along the body axis before every step.
    """
    model = tether_model(links, bare_environment())
    thrust = hover_thrust(model)
    direction = [math.sin(tilt), 0.0, math.cos(tilt)]  # NED: north and down
    start = initial.with_links([0.0, 0.0, -HOVER_DEPTH], np.tile(direction, (links, 1)))
    steps = round(duration / DT)
    s = start
    for _ in range(steps):
        s = model.step(s, DT, thrust)
    # NED to MuJoCo's world (x north, y west, z up): diag(1, -1, -1), a proper rotation.
    to_mujoco = np.array([1.0, -1.0, -1.0])
    start_nodes, nodes = model.node_positions(start), model.node_positions(s)
    at_start = (start_nodes[-1] - start_nodes[0]) * to_mujoco
    ours = (nodes[-1] - nodes[0]) * to_mujoco
    result: dict = {"links": links, "tilt_rad": tilt, "duration_s": duration,
                    "tethersim_tip_start_m": at_start.round(5).tolist(),
                    "tethersim_tip_m": ours.round(5).tolist(), "mujoco": []}
    for inertia in node_inertias:
        m, d = mujoco_chain(links, inertia)
        vehicle_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "vehicle")
        # Joint 0 turns link 1 about the world y axis by -tilt: (0, 0, -1) -> (sin t, 0, -cos t).
        first = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "joint0")]
        d.qpos[first:first + 4] = [math.cos(-tilt / 2), 0.0, math.sin(-tilt / 2), 0.0]
        mujoco.mj_forward(m, d)
        for _ in range(steps):
            d.xfrc_applied[vehicle_id, :3] = thrust * d.xmat[vehicle_id].reshape(3, 3)[:, 2]
            mujoco.mj_step(m, d)
        theirs = d.xipos[-1] - d.xipos[vehicle_id]
        result["mujoco"].append({"node_inertia": inertia, "tip_m": theirs.round(5).tolist(),
                                 "gap_m": float(np.linalg.norm(theirs - ours)),
                                 "finite": bool(np.all(np.isfinite(d.qpos))) and not unstable(d)})
    return result


# ----------------------------------------------------------------------------- where the time goes
KERNEL_NAME = "rk4_step"  # the compiled function in vehicle_model.dynamics that model.step calls


def captured_kernel_call(model: TetheredMulticopter, s: State, thrust: float) -> tuple[Callable, tuple]:
    """The compiled kernel and the exact arguments model.step hands it, caught by wrapping the kernel
    for one call. Nothing here hard-codes the kernel's signature, which its owner may change.
    """
    kernel = getattr(dynamics, KERNEL_NAME)
    captured: list[tuple] = []

    def recorder(*args: object) -> object:
        captured.append(args)
        return kernel(*args)

    setattr(dynamics, KERNEL_NAME, recorder)
    try:
        model.step(s, DT, thrust, np.zeros(3))
    finally:
        setattr(dynamics, KERNEL_NAME, kernel)
    if len(captured) != 1:
        raise RuntimeError(f"model.step called dynamics.{KERNEL_NAME} {len(captured)} times, expected once")
    return kernel, captured[0]


def compiled_loop(kernel: Callable) -> Callable:
    """An njit loop that calls kernel(*args) count times without leaving compiled code."""

    @njit
    def loop(count, args):
        result = kernel(*args)
        for _ in range(count - 1):
            result = kernel(*args)
        return result

    return loop


@njit
def _noop_any(*args):
    """Takes any arguments, does nothing: what numba's dispatch (type checks, unboxing) costs alone."""
    return 0


@njit
def _noop() -> int:
    return 0


def cost_breakdown(links: int, target_seconds: float, repeats: int) -> dict:
    """Split tethersim's step at n links (default environment) into Python, dispatch and compute.

    The kernel is called again and again on the hanging equilibrium, which it maps onto itself, so
    every call does the same work as a step of the timed run.
    """
    model = tether_model(links, Environment())
    loop = TetherLoop(model)
    kernel, args = captured_kernel_call(model, loop.state, loop.thrust)
    in_compiled_code = compiled_loop(kernel)

    def from_python(count: int) -> None:
        for _ in range(count):
            kernel(*args)

    def compiled(count: int) -> None:
        in_compiled_code(count, args)

    def dispatch(count: int) -> None:
        for _ in range(count):
            _noop_any(*args)

    def empty_call(count: int) -> None:
        for _ in range(count):
            _noop()

    mj = MujocoLoop(links)

    def mujoco_nstep(count: int) -> None:
        mujoco.mj_step(mj.model, mj.data, nstep=count)

    timings = measure_together({
        "model_step": loop, "kernel_from_python": from_python, "kernel_in_compiled_loop": compiled,
        "numba_dispatch_same_arguments": dispatch, "numba_dispatch_no_arguments": empty_call,
        "mujoco_python_loop": mj, "mujoco_nstep_loop": mujoco_nstep}, target_seconds, repeats)
    figures = {name: timing.median_us for name, timing in timings.items()}
    figures["numba_call_overhead"] = figures["kernel_from_python"] - figures["kernel_in_compiled_loop"]
    figures["model_step_python_part"] = figures["model_step"] - figures["kernel_from_python"]
    return {"links": links, "kernel": f"vehicle_model.dynamics.{KERNEL_NAME}", "arguments": len(args),
            "us": {k: round(v, 3) for k, v in figures.items()}}


# ----------------------------------------------------------------------------- the run
@dataclass
class Row:
    links: int
    tethersim_default_us: float
    tethersim_bare_us: float
    mujoco_us: float
    ratio: float  # MuJoCo / tethersim (default environment)
    ratio_bare: float
    detail: dict = field(default_factory=dict)
    tethersim_bent_us: float = math.nan  # the default environment, every joint bent (BentTetherLoop)


def run_case(links: int, target_seconds: float, repeats: int) -> Row:
    default = TetherLoop(tether_model(links, Environment()))
    bare = TetherLoop(tether_model(links, bare_environment()))
    bent = BentTetherLoop(tether_model(links, Environment()))
    mj = MujocoLoop(links)
    timings = measure_together({"default": default, "bare": bare, "bent": bent, "mujoco": mj}, target_seconds,
                               repeats)
    detail = {
        "tethersim_default": {**asdict(timings["default"]), "hanging": tether_hanging_error(default)},
        "tethersim_bare": {**asdict(timings["bare"]), "hanging": tether_hanging_error(bare)},
        "mujoco": {**asdict(timings["mujoco"]), "nv": int(mj.model.nv), "hanging": mujoco_hanging_error(mj)},
        "tethersim_bent": {**asdict(timings["bent"]), "finite": bool(np.all(np.isfinite(bent.state.flat)))},
    }
    t_default, t_bare, t_mujoco = (timings[k].median_us for k in ("default", "bare", "mujoco"))
    log.info("n = %d: tethersim %.1f us (bare %.1f us), MuJoCo %.1f us", links, t_default, t_bare, t_mujoco)
    return Row(links, t_default, t_bare, t_mujoco, t_mujoco / t_default, t_mujoco / t_bare, detail,
               timings["bent"].median_us)


def checks(rows: list[Row]) -> list[dict]:
    """The issue's floors, each PASS, FAIL, or SKIP when its n was not measured."""
    by_n = {row.links: row for row in rows}
    out = []
    for n, floor in RATIO_FLOORS:
        value = by_n[n].ratio if n in by_n else None
        out.append({"check": f"MuJoCo/tethersim at n={n} >= {floor:g}", "value": value,
                    "result": "SKIP" if value is None else ("PASS" if value >= floor else "FAIL")})
    low, high = SCALING_PAIR
    value = by_n[high].tethersim_default_us / by_n[low].tethersim_default_us \
        if low in by_n and high in by_n else None
    out.append({"check": f"tethersim time(n={high})/time(n={low}) <= {SCALING_CEILING:g}", "value": value,
                "result": "SKIP" if value is None else ("PASS" if value <= SCALING_CEILING else "FAIL")})
    return out


def environment_info() -> dict:
    return {
        "python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
        "mujoco": mujoco.__version__, "machine": platform.machine(), "cpus": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "dt_s": DT,
    }


def format_table(rows: list[Row]) -> str:
    head = (f"{'n':>5} {'tethersim us':>13} {'bare us':>10} {'MuJoCo us':>11} {'MuJoCo/ts':>10} "
            f"{'MuJoCo/bare':>12} {'bent us':>8}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.links:>5} {r.tethersim_default_us:>13.2f} {r.tethersim_bare_us:>10.2f} "
                     f"{r.mujoco_us:>11.1f} {r.ratio:>10.1f} {r.ratio_bare:>12.1f} "
                     f"{r.tethersim_bent_us:>8.2f}")
    return "\n".join(lines)


def format_breakdown(b: dict) -> str:
    if "error" in b:
        return f"Where the time goes: {b['error']}"
    us = b["us"]
    step = us["model_step"]
    parts = (
        ("compute: the kernel looped inside compiled code", us["kernel_in_compiled_loop"]),
        ("numba call overhead: kernel from Python minus compute", us["numba_call_overhead"]),
        ("model.step's own Python: model.step minus kernel from Python", us["model_step_python_part"]),
    )
    lines = [f"Where the time goes at n = {b['links']} (default environment; kernel {b['kernel']}), "
             "per step:",
             f"  {'model.step from a Python loop':<62} {step:7.2f} us"]
    lines += [f"  {label:<62} {value:7.2f} us ({100 * value / step:3.0f} %)" for label, value in parts]
    lines.append(f"  {'everything but compute: model.step minus the compiled loop':<62} "
                 f"{step - us['kernel_in_compiled_loop']:7.2f} us")
    lines += [
        f"  for scale: a no-op njit function taking the kernel's {b['arguments']} arguments costs "
        f"{us['numba_dispatch_same_arguments']:.2f} us a call, one taking none "
        f"{us['numba_dispatch_no_arguments']:.2f} us",
        f"  MuJoCo at n = {b['links']}: {us['mujoco_python_loop']:.2f} us from a Python loop, "
        f"{us['mujoco_nstep_loop']:.2f} us in its own C loop (mj_step nstep)",
    ]
    return "\n".join(lines)


def hanging_failures(rows: list[Row]) -> list[str]:
    out = []
    for r in rows:
        for key in ("tethersim_default", "tethersim_bare", "mujoco"):
            report = r.detail[key]["hanging"]
            if not hanging_ok(report):
                out.append(f"n = {r.links} {key}: {report}")
    return out


def collect(links: tuple[int, ...], seconds: float, repeats: int) -> dict:
    """Every measurement of one run, as plain data (what --json writes)."""
    info = environment_info()
    machine_start = host_cpu.snapshot()
    log.info("warming up (numba loads its cache or compiles)")
    try:
        cost_breakdown(min(links), 0.001, 1)
        split_error = None
    except (AttributeError, RuntimeError, TypeError) as exc:  # the kernel moved or changed its shape
        split_error = f"cannot split the cost: {exc}"
        log.warning("%s", split_error)
    rows = [run_case(n, seconds, repeats) for n in links]
    breakdown = {"error": split_error} if split_error else cost_breakdown(min(links), seconds, repeats)
    swing = swing_comparison()
    info["load_average_1min_end"] = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    info["machine_cpu_percent"] = host_cpu.shares(machine_start, host_cpu.snapshot())
    return {"environment": info, "seconds_per_repeat": seconds, "repeats": repeats,
            "rows": [asdict(r) for r in rows], "checks": checks(rows), "breakdown": breakdown,
            "swing": swing, "hanging_failures": hanging_failures(rows)}


def format_report(doc: dict) -> str:
    info, swing = doc["environment"], doc["swing"]
    rows = [Row(**r) for r in doc["rows"]]
    lines = [
        f"tethersim model.step vs MuJoCo mj_step, RK4, dt = {DT * 1e3:g} ms, one Python call per step; "
        f"median of {doc['repeats']} repeats of ~{doc['seconds_per_repeat']:g} s",
        f"python {info['python']}, numpy {info['numpy']}, numba {info['numba']}, mujoco {info['mujoco']}, "
        f"{info['cpus']} CPUs, 1-min load {info['load_average_1min']} at start, "
        f"{info['load_average_1min_end']} at end",
        *filter(None, [host_cpu.describe(info.get("machine_cpu_percent"))]),
        "tethersim: default environment (drag on, ground present, hanging 100 m up under hover thrust);",
        f"bare: air_density=0, ground_contact=False. MuJoCo: the bare chain, node inertia {NODE_INERTIA:g} "
        "kg m^2.",
        f"bent: the default tether bent {BEND_RAD:g} rad at every joint and let go (a step in flight: a bent "
        "joint takes an arctangent, a straight one a series; not a floor).",
        "",
        format_table(rows),
        "",
    ]
    for c in doc["checks"]:
        value = "-" if c["value"] is None else f"{c['value']:.2f}"
        lines.append(f"{c['result']:4}  {c['check']}: {value}")
    failures = doc["hanging_failures"]
    lines += [
        "",
        "Hanging check (finite, vehicle in place, chain straight down after every timed run): "
        + ("PASS" if not failures else "FAIL\n  " + "\n  ".join(failures)),
        f"Swing check (same system?): n = {swing['links']}, joint 0 bent {swing['tilt_rad']} rad, hover "
        f"thrust, {swing['duration_s']} s; tip relative to the vehicle, MuJoCo axes (m):",
        f"  start {swing['tethersim_tip_start_m']}; tethersim {swing['tethersim_tip_m']}",
    ]
    for entry in swing["mujoco"]:
        lines.append(f"  MuJoCo, node inertia {entry['node_inertia']:g} kg m^2: {entry['tip_m']}, "
                     f"{entry['gap_m'] * 1e3:.2f} mm from tethersim, finite and stable: {entry['finite']}")
    lines += ["", format_breakdown(doc["breakdown"])]
    return "\n".join(lines)


def all_passed(doc: dict) -> bool:
    return (not doc["hanging_failures"] and all(c["result"] == "PASS" for c in doc["checks"])
            and all(entry["finite"] for entry in doc["swing"]["mujoco"]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"n = {QUICK_LINKS}, about 0.1 s per case")
    parser.add_argument("--links", type=int, nargs="+", help=f"tether link counts (default {LINKS})")
    parser.add_argument("--seconds", type=float, help="seconds per repeat (default 0.5, quick 0.1)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats per case; the median is reported")
    parser.add_argument("--json", metavar="FILE", help="write every figure to FILE as JSON")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 unless every check passes (a skipped check is not a pass)")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"],
                        type=str.upper)
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(message)s", stream=sys.stderr)
    links = tuple(args.links) if args.links else (QUICK_LINKS if args.quick else LINKS)
    if any(n < 1 for n in links) or args.repeats < 1:
        parser.error("--links must be >= 1 and --repeats >= 1")
    seconds = args.seconds if args.seconds is not None else (0.1 if args.quick else 0.5)
    if not seconds > 0:
        parser.error("--seconds must be > 0")

    doc = collect(links, seconds, args.repeats)
    print(format_report(doc), flush=True)
    if args.json:
        try:
            with open(args.json, "w", encoding="utf-8") as handle:
                json.dump(doc, handle, indent=2)
        except OSError as exc:
            log.error("cannot write %s: %s", args.json, exc)
            return 2
        log.info("wrote %s", args.json)
    return 1 if args.strict and not all_passed(doc) else 0


if __name__ == "__main__":
    sys.exit(main())
