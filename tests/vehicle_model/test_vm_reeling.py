"""The variable-length tether (vehicle_model.reeling), tested as the fixed model is.

An independent maximal-coordinate formulation with the last link's length prescribed (vm_reference.py),
the energy balance (winch work = change of mechanical energy + losses), momentum and mass across a split
and a merge, fourth-order convergence between events, the constraints, and the fixed-length model
reproduced bit for bit when the length does not change.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_vm_convergence import _case as convergence_case
from vm_reference import Chain, MaximalModel

from vehicle_model import Environment, State, TetherParams, VehicleParams, Wind, initial
from vehicle_model.reeling import ReelingTether, ReelParams

FREE_SPACE = Environment(air_density=0.0, ground_contact=False)
REEL = ReelParams(linear_density=0.25, link_length=0.4)
K, C, K0, C0 = 0.2, 0.05, 0.3, 0.05
ANCHOR_K, ANCHOR_C = 1000.0, 5.0


def _winch(damped: bool = True, environment: Environment = FREE_SPACE,
           anchor=(0.0, 0.0, 0.0)) -> ReelingTether:
    tether = TetherParams(links=1, stiffness=K, damping=C if damped else 0.0, root_stiffness=K0,
                          root_damping=C0 if damped else 0.0, anchor=np.asarray(anchor, dtype=float),
                          anchor_stiffness=ANCHOR_K, anchor_damping=ANCHOR_C if damped else 0.0)
    return ReelingTether(VehicleParams(), tether, environment, REEL)


def _swinging(winch: ReelingTether, links: int, last: float, rate: float, seed: int = 5,
              stretch: float = 0.0) -> tuple[State, float]:
    """A tilted, spinning vehicle above a bent, moving chain whose drum node sits on the anchor (or
    `stretch` m short of it, along the last link).

    Returns the state and a thrust close to the weight.
    """
    rng = np.random.default_rng(seed)
    Q = np.tile([0.0, 0.0, 1.0], (links, 1)) + 0.35 * rng.normal(size=(links, 3))
    Q[:, 2] = np.abs(Q[:, 2]) + 0.5
    Q /= np.linalg.norm(Q, axis=1)[:, None]
    lengths = np.full(links, REEL.link_length)
    lengths[-1] = last
    anchor = winch.tether.anchor
    position = anchor - np.sum(lengths[:, None] * Q, axis=0) - stretch * Q[-1]
    W = 0.6 * rng.normal(size=(links, 3))
    W -= np.sum(W * Q, axis=1)[:, None] * Q
    # The drum node starts at rest on the anchor: the last link's rates cancel the others' motion.
    state = State(position=position, velocity=[0.0, 0.0, 0.0],
                  attitude=Rotation.from_euler("xyz", [0.1, -0.15, 0.3]).as_matrix(),
                  body_rates=[0.3, -0.2, 0.6], link_directions=Q, link_rates=W)
    model = winch.exact_model(links, last)
    state.velocity = -np.sum(lengths[:, None] * np.cross(W, Q), axis=0) - rate * Q[-1]
    thrust = 1.02 * float(np.sum(model.node_mass)) * winch.environment.gravity
    return winch.start(state, last, rate), thrust


def _chain(winch: ReelingTether, links: int, l0: float, rate: float, accel: float) -> Chain:
    """The same system for the maximal-coordinate reference, its parameters written out here."""
    density, L = REEL.linear_density, REEL.link_length
    lengths = np.full(links, L)
    lengths[-1] = l0
    node_mass = np.full(links, density * L)
    node_mass[-1] = REEL.fairlead_mass
    span_base = density * L
    stiffness = np.array([K0] + [K] * (links - 1))
    damping = np.array([C0] + [C] * (links - 1))
    return Chain(VehicleParams().mass, VehicleParams().inertia, node_mass, lengths, stiffness, damping,
                 winch.environment.gravity, anchor=winch.tether.anchor, anchor_stiffness=ANCHOR_K,
                 anchor_damping=ANCHOR_C, reel=(l0, rate, accel, density, span_base))


def _maximal_state(ref: MaximalModel, winch: ReelingTether, s: State) -> np.ndarray:
    m = winch.model_of(s)
    return ref.pack(m.node_positions(s), m.node_velocities(s), s.attitude, s.body_rates)


@pytest.mark.parametrize(("rate", "accel", "duration"), [(0.4, -0.3, 0.6), (-0.2, 0.05, 0.6)],
                         ids=["paying-out", "reeling-in"])
def test_agrees_with_maximal_coordinates_with_prescribed_length(rate: float, accel: float,
                                                                 duration: float) -> None:
    """4 links, the last of length l(t) = l0 + rate t + accel t^2/2, springs, dampers, the anchor spring,
    a spinning tilted vehicle: every node within 1e-6 m of the independent solution (which builds the
    l-dot and l-ddot terms from |p_n - p_{n-1}|^2 = l(t)^2 and the mass flux on its own)."""
    winch = _winch()
    l0 = 0.3
    s, thrust = _swinging(winch, 4, l0, rate)
    ref = MaximalModel(_chain(winch, 4, l0, rate, accel), thrust, np.zeros(3))
    times = np.linspace(0.0, duration, 7)
    reference = ref.integrate(_maximal_state(ref, winch, s), times, rtol=1e-10, atol=1e-11)
    dt = 5e-4
    steps = round((times[1] - times[0]) / dt)
    worst = moved = 0.0
    start = winch.model_of(s).node_positions(s)
    for row in range(1, len(times)):
        for _ in range(steps):
            s = winch.step(s, dt, thrust, reel_acceleration=accel)
        assert s.links == 4  # no event inside this window: the comparison is of the equations alone
        P_ref, V_ref, R_ref, _ = ref.unpack(reference[row])
        P = winch.model_of(s).node_positions(s)
        worst = max(worst, float(np.max(np.abs(P - P_ref))))
        assert np.max(np.abs(winch.model_of(s).node_velocities(s) - V_ref)) < 1e-5
        assert np.max(np.abs(s.attitude - R_ref)) < 1e-6
        moved = max(moved, float(np.max(np.abs(P - start))))
    assert s.reel_length == pytest.approx(l0 + rate * duration + 0.5 * accel * duration**2, abs=1e-12)
    print(f"reeling {rate:+.1f} m/s: max node error vs maximal coordinates {worst:.1e} m (nodes moved "
          f"{moved:.2f} m)")
    assert moved > 0.1
    assert worst < 1e-6


def _thrust_power(s: State, thrust: float) -> float:
    return -thrust * float(s.attitude[:, 2] @ s.velocity)


def _balance(winch: ReelingTether, s: State, thrust: float, accel: float, dt: float, steps: int):
    """Energy change and the integral (composite Simpson over pairs of steps) of every power term."""
    def total_power(state: State) -> tuple[float, dict]:
        terms = winch.power(state, thrust, None, accel)
        return terms["winch"] + terms["inflow"] - terms["joining"] + _thrust_power(state, thrust), terms

    e0 = winch.energy(s)
    p_prev, _ = total_power(s)
    supplied = winch_work = 0.0
    for _ in range(steps // 2):
        mid = winch.step(s, dt, thrust, reel_acceleration=accel)
        end = winch.step(mid, dt, thrust, reel_acceleration=accel)
        assert end.links == s.links
        (p_mid, t_mid), (p_end, t_end) = total_power(mid), total_power(end)
        supplied += dt / 3.0 * (p_prev + 4.0 * p_mid + p_end)
        winch_work += dt / 3.0 * (winch.power(s, thrust, None, accel)["winch"] + 4.0 * t_mid["winch"]
                                  + t_end["winch"])
        s, p_prev = end, p_end
    return winch.energy(s) - e0, supplied, winch_work, s


@pytest.mark.parametrize(("rate", "accel"), [(0.3, 0.4), (-0.25, -0.2)], ids=["paying-out", "reeling-in"])
def test_energy_balance_without_damping(rate: float, accel: float) -> None:
    """No dampers, gravity on, the anchor spring holding the drum node: the mechanical energy changes by
    exactly the work of thrust and winch plus the energy the cable carries in, less what its joining
    the span costs. The residual is the integration error (it falls 16-fold when the step halves)."""
    winch = _winch(damped=False)
    residuals = []
    for dt in (1e-3, 5e-4):
        s, thrust = _swinging(winch, 3, 0.35, rate, seed=11)
        change, supplied, work, _ = _balance(winch, s, thrust, accel, dt, round(0.4 / dt))
        residuals.append(abs(change - supplied))
    print(f"reeling {rate:+.2f} m/s: energy change {change:.4f} J, winch work {work:.4f} J; balance residual "
          f"{residuals[0]:.1e} J at 1 ms, {residuals[1]:.1e} J at 0.5 ms")
    assert abs(work) > 0.05  # the winch did real work
    assert residuals[0] < 1e-7 * max(1.0, abs(work))
    assert residuals[1] < residuals[0] / 8.0 or residuals[1] < 1e-12


def _p(winch: ReelingTether, s: State) -> np.ndarray:
    return winch.momentum(s)


@pytest.mark.parametrize("links", [3, 1], ids=["3-links", "from-the-vehicle"])
def test_split_keeps_mass_momentum_positions_and_velocities(links: int) -> None:
    """(With one link, node n-1 is the vehicle: it carries the span's cable and hands it on.)"""
    winch = _winch()
    s, _ = _swinging(winch, links, 0.59, 0.7)
    s.flat[-2] = 0.61  # just past longest x link_length
    after = winch.remesh(s)
    before_model, after_model = winch.model_of(s), winch.model_of(after)
    assert after.links == links + 1 and after.reel_length == pytest.approx(0.21, abs=1e-12)
    assert winch.deployed_length(after) == pytest.approx(winch.deployed_length(s), abs=1e-14)
    assert winch.tether_mass(after) == pytest.approx(winch.tether_mass(s), abs=1e-14)
    assert np.max(np.abs(_p(winch, after) - _p(winch, s))) < 1e-14
    P0, P1 = before_model.node_positions(s), after_model.node_positions(after)
    V0, V1 = before_model.node_velocities(s), after_model.node_velocities(after)
    keep = [*range(links), links + 1]  # the new node is `links`
    assert np.max(np.abs(P1[keep] - P0)) < 1e-14 and np.max(np.abs(V1[keep] - V0)) < 1e-14
    assert np.max(np.abs(V1[links] - V0[links - 1])) < 1e-14  # it moves with node n-1, whose cable it takes
    # Only gravity sees the event: node n-1's share of the span's cable now sits one link further on.
    moved = REEL.linear_density * 0.61
    drop = -winch.environment.gravity * moved * REEL.link_length * s.link_directions[-1, 2]
    assert winch.energy(after) - winch.energy(s) == pytest.approx(drop, abs=1e-12)


@pytest.mark.parametrize("links", [4, 2], ids=["4-links", "to-the-vehicle"])
def test_merge_keeps_momentum_but_for_the_slack_it_reels_in(links: int) -> None:
    """Node n-1 leaves: momentum is unchanged but for the cable of the kink's slack, which leaves with
    node n-1's velocity; every link is rigid again and the last one still lengthens at l-dot."""
    winch = _winch()
    s, _ = _swinging(winch, links, 0.11, -0.6, seed=8)
    s.flat[-2] = 0.09  # just below shortest x link_length
    model = winch.model_of(s)
    v_leaving = model.node_velocities(s)[links - 1]
    after = winch.remesh(s)
    assert after.links == links - 1
    slack = winch.deployed_length(s) - winch.deployed_length(after)
    assert 0.0 <= slack < 0.01
    lost = REEL.linear_density * slack
    assert winch.tether_mass(s) - winch.tether_mass(after) == pytest.approx(lost, abs=1e-14)
    assert np.max(np.abs(_p(winch, after) - (_p(winch, s) - lost * v_leaving))) < 1e-12
    m = winch.model_of(after)
    P, V = m.node_positions(after), m.node_velocities(after)
    kept = [*range(links - 1), links]
    assert np.max(np.abs(P - model.node_positions(s)[kept])) < 1e-14
    d = np.diff(P, axis=0)
    rel = np.sum(d * np.diff(V, axis=0), axis=1) / np.linalg.norm(d, axis=1)
    assert np.all(np.abs(rel[:-1]) < 1e-12) and rel[-1] == pytest.approx(-0.6, abs=1e-12)
    assert np.max(np.abs(np.sum(after.link_rates * after.link_directions, axis=1))) < 1e-14


def test_payout_and_reel_in_across_many_events_momentum_is_continuous() -> None:
    """Pay out 1.5 m and reel in 1.5 m through splits and merges: at no event does the momentum jump
    beyond what the forces give in one step elsewhere; constraints hold; mass is density x length."""
    winch = _winch()
    s, thrust = _swinging(winch, 3, 0.3, 0.0, seed=2)
    dt = 1e-3
    # l-ddot per step: up to 0.5 m/s out, 2 s at that rate, over to 0.5 m/s in, 2 s, back to rest.
    plan = [1.0] * 500 + [0.0] * 2000 + [-1.0] * 1000 + [0.0] * 2000 + [1.0] * 500
    events, steady, jumps = 0, [], []
    p_prev = _p(winch, s)
    for accel in plan:
        nxt = winch.step(s, dt, thrust, reel_acceleration=accel)
        p = _p(winch, nxt)
        (jumps if nxt.links != s.links else steady).append(float(np.max(np.abs(p - p_prev))))
        events += nxt.links != s.links
        p_prev, s = p, nxt
        assert np.max(np.abs(np.linalg.norm(s.link_directions, axis=1) - 1.0)) < 1e-14
        assert np.max(np.abs(np.sum(s.link_directions * s.link_rates, axis=1))) < 1e-13
    assert abs(s.reel_rate) < 1e-12
    assert winch.tether_mass(s) == pytest.approx(REEL.linear_density * winch.deployed_length(s), abs=1e-13)
    print(f"{events} events; momentum change per step {np.median(steady):.2e} typical, {max(steady):.2e} "
          f"largest without an event, {max(jumps):.2e} largest across one")
    assert events >= 5
    assert max(jumps) < 2.0 * max(steady)


def test_fourth_order_convergence_while_reeling() -> None:
    winch = _winch(environment=Environment(ground_contact=False, wind=Wind(mean=[3.0, -1.0, 0.0])))

    def run(dt: float) -> np.ndarray:
        # The anchor segment pulls only when stretched, and its direction is singular on the anchor: keep
        # it stretched (1.6 x the weight pulls on it), as a flying tether keeps it, so the run is smooth.
        s, thrust = _swinging(winch, 3, 0.3, 0.4, seed=4, stretch=0.015)
        for _ in range(round(0.4 / dt)):
            s = winch.step(s, dt, 1.6 * thrust, reel_acceleration=-0.5)
        assert s.links == 3
        return winch.model_of(s).node_positions(s).ravel()

    steps = (0.002, 0.001, 0.0005, 0.00025)  # the anchor mode is 280 rad/s: 4 ms is not yet asymptotic
    fine = run(steps[-1] / 8)
    errors = [float(np.max(np.abs(run(dt) - fine))) for dt in steps]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    print(f"reeling: errors {[f'{e:.1e}' for e in errors]}, orders {np.round(orders, 2)}")
    assert errors[0] > 1e-10  # far above round-off: the orders are measured, not noise
    assert np.all((orders > 3.5) & (orders < 4.5))


def test_fixed_length_model_is_bit_identical() -> None:
    """(1) The fixed-length path reproduces, bit for bit, the final state the code before the winch
    computed for the convergence case (sha256 recorded then, and again when the kernel came to multiply
    by reciprocal masses and pivots instead of dividing, which moved that state by 1.6e-15 at most).
    (2) A reeling tether whose length does not change steps exactly like the fixed-length model of the
    same cut, ground, anchor, drag and wind on."""
    model, state, thrust, moment = convergence_case()
    for _ in range(500):
        state = model.step(state, 1e-3, thrust, moment)
    assert hashlib.sha256(state.flat.tobytes()).hexdigest() == \
        "96deec4df4948bc5f250233a525785275b871f3f9e224866ad9a5c8c44018be3"

    env = Environment(wind=Wind(mean=[2.0, 1.0, 0.0]))
    winch = _winch(environment=env, anchor=(1.5, 0.5, 0.0))
    fixed = winch.exact_model(6, 0.45)
    s = initial.landed(fixed)
    reeling = winch.start(s, 0.45, 0.0)
    thrust = 1.2 * 9.796 * float(np.sum(fixed.node_mass))
    for _ in range(400):
        s = fixed.step(s, 1e-3, thrust, np.array([0.01, 0.0, 0.0]))
        reeling = winch.step(reeling, 1e-3, thrust, np.array([0.01, 0.0, 0.0]))
    assert s.position[2] < -0.3  # it took off, dragging the tether: contact, friction, anchor all active
    assert np.array_equal(reeling.flat[:-2], s.flat)


def test_bad_input_is_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="longest - shortest"):
        ReelParams(shortest=0.5, longest=1.2)
    with pytest.raises(ValueError, match="linear_density"):
        ReelParams(linear_density=float("nan"))
    with pytest.raises(ValueError, match="anchor"):
        ReelingTether(VehicleParams(), TetherParams(links=2), FREE_SPACE, REEL)
    winch = _winch()
    with pytest.raises(ValueError, match="deployed length"):
        winch.layout(0.01)
    s, thrust = _swinging(winch, 2, 0.3, 0.0)
    with pytest.raises(ValueError, match="reel acceleration"):
        winch.step(s, 1e-3, thrust, reel_acceleration=float("inf"))
    for bad in ([0.0, float("nan"), 0.0], [float("inf"), 0.0, 0.0], [0.0, 0.0, -float("inf")]):
        with pytest.raises(ValueError, match="3-vector moment"):
            winch.step(s, 1e-3, thrust, np.array(bad))
    with pytest.raises(ValueError, match="last link"):
        winch.start(State([0, 0, -1], [0, 0, 0], np.eye(3), [0, 0, 0], [[0, 0, 1.0]], [[0, 0, 0.0]]), 5.0)
    with pytest.raises(ValueError, match=r"ReelingTether\.step"):
        winch.exact_model(2, 0.3).step(s, 1e-3)


def test_layout_covers_the_deployed_length() -> None:
    winch = _winch()
    for deployed in (0.12, 0.5, 2.0, 3.33, 30.0, 100.0):
        links, last = winch.layout(deployed)
        assert REEL.shortest * REEL.link_length <= last <= REEL.longest * REEL.link_length
        assert (links - 1) * REEL.link_length + last == pytest.approx(deployed, abs=1e-12)


def test_landed_start_then_take_off_paying_out_in_constant_tension() -> None:
    """From the ground with 3.3 m laid out to a winch 3 m away, a climb to 6 m in constant tension (the
    issue's take-off): the cable is laid relaxed, the winch takes in the slack, then pays out as the
    vehicle climbs, through splits, and ends taut at the set tension."""
    from vm_control import HoverPD

    from vehicle_model import winch as W

    reel = ReelParams(linear_density=0.03, link_length=0.5)
    params = TetherParams(links=1, stiffness=0.2, damping=0.1, root_stiffness=0.2, root_damping=0.0,
                          anchor=np.array([3.0, 0.0, 0.0]))
    winch = ReelingTether(VehicleParams(), params, Environment(), reel)
    s = winch.landed(3.3)
    links0 = s.links
    assert winch.deployed_length(s) == pytest.approx(3.3, abs=1e-12)
    assert winch.model_of(s).anchor_force(s) == pytest.approx(np.zeros(3), abs=1e-6)
    control = HoverPD(VehicleParams().mass + 0.1, VehicleParams().inertia, 9.796, np.zeros(3))
    drum, command = W.DrumParams(), W.WinchCommand(mode="tension", tension=2.0)
    tensions = []
    for _ in range(10000):
        control.target = np.array([0.0, 0.0, -min(0.1 + 1.0 * s.time, 6.0)])
        thrust, moment = control(s.position, s.velocity, s.attitude, s.body_rates)
        s, _, tension = W.step(winch, drum, command, s, 1e-3, max(thrust, 0.0), moment)
        tensions.append(tension)
    distance = float(np.linalg.norm(s.position - params.anchor))
    late = np.array(tensions[-3000:])
    print(f"take-off in constant tension: {winch.deployed_length(s):.2f} m out at {-s.position[2]:.2f} m, "
          f"{distance:.2f} m from the winch; tension over the last 3 s {late.mean():.2f} N "
          f"({late.min():.2f} to {late.max():.2f}); {links0} -> {s.links} links")
    assert s.position[2] == pytest.approx(-6.0, abs=0.3)
    assert s.links > links0 + 4  # paid out through splits
    assert late.mean() == pytest.approx(2.0, abs=0.3) and late.min() > 0.3
    assert distance - 0.01 < winch.deployed_length(s) < distance + 0.3  # taut: a catenary's sag only


@pytest.mark.parametrize("moving", [False, True])
def test_a_cut_of_the_tether_is_the_tether_built_with_those_links(moving: bool) -> None:
    """TetherParams.with_links (a cut made without checking the unchanged fields again) gives the same
    parameters as building the tether anew with those links, and refuses a bad length or mass."""
    import dataclasses

    from vehicle_model.base_motion import Truck

    base = Truck(speed=5.0, max_acceleration=1.0, max_jerk=0.8, heading=0.7, start_time=1.0,
                 start=np.array([1.0, 2.0, -0.5])) if moving else None
    tether = TetherParams(links=3, stiffness=K, damping=C, anchor=None if moving else np.zeros(3), base=base)
    masses, lengths = np.array([0.1, 0.2, 0.05]), np.array([0.4, 0.4, 0.23])
    cut = tether.with_links(masses, lengths)
    rebuilt = dataclasses.replace(tether, links=3, node_mass=masses, link_length=lengths)
    for f in dataclasses.fields(TetherParams):
        a, b = getattr(cut, f.name), getattr(rebuilt, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b, f.name
    assert cut.node_mass is not masses and cut.links == 3 and tether.links == 3
    with pytest.raises(ValueError, match=r"link_length\[1\]"):
        tether.with_links(masses, np.array([0.4, 0.0, 0.2]))
    with pytest.raises(ValueError, match="node_mass"):
        tether.with_links(masses[:2], lengths)
    with pytest.raises(ValueError, match="at least one link"):
        tether.with_links([], [])
