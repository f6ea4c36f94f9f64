"""RK4 with projection onto the manifold is fourth order: measured against a fine-step solution.

(Agreement with the independent formulation at dt = 1 ms is in test_vm_reference_agreement.py.)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vehicle_model import Environment, State, TetheredMulticopter, TetherParams, VehicleParams, Wind

DURATION = 0.5
STEPS = (0.01, 0.005, 0.0025, 0.00125)


def _case() -> tuple[TetheredMulticopter, State, float, np.ndarray]:
    tether = TetherParams(links=4, node_mass=[0.1, 0.05, 0.08, 0.12], link_length=[0.4, 0.3, 0.5, 0.35],
                          stiffness=0.2, damping=0.1, root_stiffness=0.3, root_damping=0.05)
    # Drag in a steady wind is smooth as long as no node moves with the air, which holds here.
    env = Environment(ground_contact=False, wind=Wind(mean=[4.0, -2.0, 0.0]))
    model = TetheredMulticopter(VehicleParams(), tether, env)
    Q = np.array([[0.3, 0.1, 1.0], [0.6, -0.4, 0.7], [0.0, 0.8, 0.6], [-0.5, 0.2, 0.9]])
    Q /= np.linalg.norm(Q, axis=1)[:, None]
    W = np.array([[0.5, -1.0, 0.2], [1.5, 0.3, -0.8], [-0.7, 0.9, 1.1], [0.4, 1.2, -0.3]])
    W -= np.sum(W * Q, axis=1)[:, None] * Q
    state = State(position=[0, 0, -10], velocity=[0.4, -0.2, 0.1],
                  attitude=Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_matrix(),
                  body_rates=[0.5, -0.4, 0.9],
                  link_directions=Q, link_rates=W)
    return model, state, 0.9 * 9.796 * model.total_mass(), np.array([0.02, -0.01, 0.01])


def _run(model: TetheredMulticopter, state: State, dt: float, thrust: float,
         moment: np.ndarray) -> np.ndarray:
    s = state
    for _ in range(round(DURATION / dt)):
        s = model.step(s, dt, thrust, moment)
    return np.concatenate([model.node_positions(s).ravel(), s.attitude.ravel()])


def _orders(errors: list[float]) -> np.ndarray:
    return np.log2(np.array(errors[:-1]) / np.array(errors[1:]))


def test_fourth_order_convergence_against_fine_steps() -> None:
    model, state, thrust, moment = _case()
    fine = _run(model, state, STEPS[-1] / 8, thrust, moment)
    errors = [float(np.max(np.abs(_run(model, state, dt, thrust, moment) - fine))) for dt in STEPS]
    orders = _orders(errors)
    slope = np.polyfit(np.log(STEPS), np.log(errors), 1)[0]
    print(f"errors at dt = {STEPS}: {[f'{e:.1e}' for e in errors]}; observed orders {np.round(orders, 2)}, "
          f"fitted {slope:.2f}")
    assert np.all((orders > 3.5) & (orders < 4.5))
    assert 3.7 < slope < 4.3
