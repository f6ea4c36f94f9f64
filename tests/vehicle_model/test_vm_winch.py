"""The winch (vehicle_model.winch): the drum's energy balance with the tether, each mode's steady
behaviour, and the limits of motor, brake and drum."""

from __future__ import annotations

import numpy as np
import pytest
from vm_control import HoverPD

from vehicle_model import Environment, State, TetherParams, VehicleParams, initial
from vehicle_model import winch as W
from vehicle_model.reeling import ReelingTether, ReelParams

REEL = ReelParams(linear_density=0.03, link_length=0.5)
DRUM = W.DrumParams()


def _tether(environment: Environment, damped: bool = True) -> ReelingTether:
    tether = TetherParams(links=1, stiffness=0.2, damping=0.1 if damped else 0.0, root_stiffness=0.2,
                          root_damping=0.0, anchor=np.zeros(3), anchor_damping=5.0 if damped else 0.0)
    return ReelingTether(VehicleParams(), tether, environment, REEL)


def _hanging(tether: ReelingTether, height: float) -> State:
    """The vehicle `height` m above the winch, the tether straight down to it."""
    links, last = tether.layout(height)
    s = initial.hanging(tether.exact_model(links, last), [0.0, 0.0, -height])
    return tether.start(s, last, 0.0)


def _fly(tether: ReelingTether, s: State, command: W.WinchCommand, seconds: float, target,
         drum: W.DrumParams = DRUM):
    """Hold the vehicle at target(t) with a PD hover controller, the winch in the loop; the history."""
    control = HoverPD(VehicleParams().mass + REEL.linear_density * 5.0, VehicleParams().inertia,
                      tether.environment.gravity, np.zeros(3))
    rows = []
    for _ in range(round(seconds / 1e-3)):
        control.target = np.asarray(target(s.time), dtype=float)
        thrust, moment = control(s.position, s.velocity, s.attitude, s.body_rates)
        s, decision, tension = W.step(tether, drum, command, s, 1e-3, max(thrust, 0.0), moment)
        rows.append((s.time, -s.position[2], tether.deployed_length(s), s.reel_rate, tension, decision.torque,
                     decision.mode))
    return s, rows


def _column(rows, index: int, after: float = 0.0, before: float = np.inf) -> np.ndarray:
    return np.array([r[index] for r in rows if after <= r[0] < before])


HEAVY = ReelParams(linear_density=0.25, link_length=0.4)


def _drum_balance_terms(tether: ReelingTether, st: State, terms: np.ndarray, thrust: float) -> float:
    """Power into tether and drum other than the motor's (W): thrust, the cable's gravity and joining
    loss, the drum's drag. The cable's kinetic energy at the rim is the drum's, so it is not counted."""
    inertia = terms[0] - terms[1] * st.reel_length
    known = (DRUM.radius * terms[3] - DRUM.viscous_drag * st.reel_rate) / inertia
    p = tether.power(st, thrust, None, known, DRUM.radius**2 / inertia)
    rate = st.reel_rate
    drag = DRUM.viscous_drag * (rate / DRUM.radius) ** 2
    thrust_power = -thrust * float(st.attitude[:, 2] @ st.velocity)
    carried = p["inflow"] - 0.5 * HEAVY.linear_density * rate**3
    return thrust_power + carried - p["joining"] - drag


def _tether_and_drum_energy(tether: ReelingTether, st: State) -> float:
    return tether.energy(st) + DRUM.energy(HEAVY.linear_density, tether.deployed_length(st), st.reel_rate)


def test_drum_and_tether_energy_balance() -> None:
    """Undamped tether, a constant motor torque, the drum's drag on: the motor's work equals the change
    of the tether's and the drum's (with its wound cable) energy plus the drum's drag loss, the cable's
    joining losses, the gravity of the cable lumped at node n-1 and the thrust's work."""
    env = Environment(air_density=0.0, ground_contact=False)
    params = TetherParams(links=1, stiffness=0.2, damping=0.0, root_stiffness=0.2, root_damping=0.0,
                          anchor=np.zeros(3), anchor_damping=0.0)
    tether = ReelingTether(VehicleParams(), params, env, HEAVY)
    torque, thrust = -0.2, 1.3 * 9.796 * (VehicleParams().mass + 0.75)
    residuals = []
    for dt in (1e-3, 5e-4):
        s = _hanging(tether, 3.1)
        s.body_rates = [0.2, -0.1, 0.3]
        terms = DRUM.kernel_terms(HEAVY.linear_density, s.links, HEAVY.link_length, torque)
        e0, motor, supplied = _tether_and_drum_energy(tether, s), 0.0, 0.0
        prev = _drum_balance_terms(tether, s, terms, thrust)
        for _ in range(round(0.3 / dt) // 2):
            mid = tether.step(s, dt, thrust, drum=terms)
            end = tether.step(mid, dt, thrust, drum=terms)
            assert end.links == s.links
            # The torque is held, so its work is torque x the drum's turn, exactly.
            motor += torque * (tether.deployed_length(end) - tether.deployed_length(s)) / DRUM.radius
            now = _drum_balance_terms(tether, end, terms, thrust)
            supplied += dt / 3.0 * (prev + 4.0 * _drum_balance_terms(tether, mid, terms, thrust) + now)
            s, prev = end, now
        residuals.append(abs(_tether_and_drum_energy(tether, s) - e0 - motor - supplied))
    print(f"drum balance: motor work {motor:.4f} J, payout {s.reel_rate:.3f} m/s; residual "
          f"{residuals[0]:.1e} J at 1 ms, {residuals[1]:.1e} J at 0.5 ms")
    assert s.reel_rate > 0.05  # the vehicle pulled cable off against the motor
    assert abs(motor) > 0.01
    # At round-off already at 1 ms (the drum adds no stiff mode); a model error would not shrink.
    assert residuals[0] < 1e-9 and residuals[1] < 1e-9


def test_constant_tension_holds_the_tension_and_pays_out_as_the_vehicle_climbs() -> None:
    tether = _tether(Environment())
    command = W.WinchCommand(mode="tension", tension=3.0)
    _, rows = _fly(tether, _hanging(tether, 5.0), command, 8.0,
                   lambda t: [0.0, 0.0, -5.0 - min(max(t - 3.0, 0.0), 4.0)])  # hover 3 s, climb 1 m/s
    tension, height, deployed = _column(rows, 4), _column(rows, 1), _column(rows, 2)
    hover = _column(rows, 4, 2.0)[:1000]
    print(f"constant tension: hover {hover.mean():.3f} N (set 3), climbing {tension[-1500:].mean():.2f} N; "
          f"deployed {deployed[-1]:.2f} m at {height[-1]:.2f} m")
    assert hover.mean() == pytest.approx(3.0, abs=0.05)
    assert _column(rows, 3, 4.5, 7.0).mean() == pytest.approx(1.0, abs=0.05)  # pays out at the climb rate
    assert deployed[-1] == pytest.approx(height[-1], abs=0.1)  # taut, straight above the winch
    assert np.all(tension[1000:] > 0.5) and np.all(tension[1000:] < 8.0)


@pytest.mark.parametrize(("command", "check"), [
    (W.WinchCommand(mode="rate", rate=0.4),
     lambda rows: _column(rows, 3, 1.0) == pytest.approx(0.4, abs=0.01)),
    (W.WinchCommand(mode="length", length=5.6),
     lambda rows: _column(rows, 2, 4.0) == pytest.approx(5.6, abs=0.02)),
    (W.WinchCommand(mode="retract", retract_rate=0.3),
     lambda rows: _column(rows, 3, 1.0) == pytest.approx(-0.3, abs=0.02)),
], ids=["rate", "length", "retract"])
def test_speed_controlled_modes_reach_their_set_point(command: W.WinchCommand, check) -> None:
    tether = _tether(Environment())
    # The vehicle follows the cable down when reeled in; otherwise it hovers.
    descend = command.mode == "retract"
    _, rows = _fly(tether, _hanging(tether, 5.0), command, 5.0,
                   lambda t: [0.0, 0.0, -5.0 + (0.3 * t if descend else 0.0)])
    assert check(rows)
    assert np.max(np.abs(_column(rows, 5))) <= DRUM.max_torque + 1e-12


def test_lock_holds_the_length_while_the_vehicle_pulls_and_relax_lets_it_go() -> None:
    tether = _tether(Environment())
    start = _hanging(tether, 5.0)
    up = lambda t: [0.0, 0.0, -5.0 - 0.3]  # noqa: E731  a pull: 30 cm above the taut length
    _, locked = _fly(tether, start, W.WinchCommand(mode="lock"), 3.0, up)
    _, relaxed = _fly(tether, start, W.WinchCommand(mode="relax"), 3.0, up)
    print(f"lock: length {_column(locked, 2)[-1]:.4f} m, tension {_column(locked, 4)[-1]:.1f} N; relax: "
          f"length {_column(relaxed, 2)[-1]:.3f} m, tension {_column(relaxed, 4, 2.0).mean():.3f} N")
    assert np.ptp(_column(locked, 2, 0.5)) < 2e-3 and _column(locked, 4)[-1] > 3.0  # the PD's pull
    assert np.all(np.abs(_column(locked, 5)) <= DRUM.brake_torque + 1e-12)
    assert _column(relaxed, 2)[-1] > 5.25  # free spool: the vehicle took the cable it wanted
    # Only the drum's inertia and drag act: far less than the lock's pull. (The spinning drum overruns
    # once the vehicle stops, and the rigid links then carry a little compression: a known limit.)
    assert abs(_column(relaxed, 4, 2.0).mean()) < 0.25 * _column(locked, 4)[-1]


def test_the_end_of_the_cable_locks_the_drum() -> None:
    drum = W.DrumParams(max_length=6.0)
    tether = _tether(Environment())
    _, rows = _fly(tether, _hanging(tether, 5.0), W.WinchCommand(mode="tension", tension=3.0), 6.0,
                   lambda t: [0.0, 0.0, -5.0 - min(t, 2.0)], drum)
    assert _column(rows, 2).max() < 6.1  # the brake stops 1 m/s of payout within centimetres
    assert rows[-1][6] == "lock" and abs(rows[-1][3]) < 0.02  # held, up to the pull's vibration


@pytest.mark.parametrize(("command", "words"), [
    (W.WinchCommand(mode="spin"), "mode"),
    (W.WinchCommand(rate=float("nan")), "rate"),
    (W.WinchCommand(rate=3.0), "beyond the motor"),
    (W.WinchCommand(length=-1.0), "outside the drum"),
    (W.WinchCommand(length=150.0), "outside the drum"),
    (W.WinchCommand(tension=80.0), "beyond the motor"),
    (W.WinchCommand(retract_rate=0.0), "retract rate"),
])
def test_commands_a_drum_cannot_carry_out_are_refused_with_the_reason(command, words) -> None:
    with pytest.raises(ValueError, match=words):
        W.check_command(DRUM, command)
    assert W.check_command(DRUM, W.WinchCommand()) == W.WinchCommand()


def test_bad_drum_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="radius"):
        W.DrumParams(radius=0.0)
    with pytest.raises(ValueError, match="min_length"):
        W.DrumParams(min_length=10.0, max_length=5.0)
