"""A scenario built in code instead of a file, flown in direct mode, and its time series used as arrays.

    .venv/bin/python examples/scenario_in_code.py [OUT_DIR]

The dictionary has exactly the shape of a scenario TOML file (docs/scenarios.md), and is checked by
the same rules: a mistake raises ScenarioError naming the key.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from scenarios import Scenario, run

SCENARIO = {
    "name": "side_gust_on_the_paper_vehicle",
    "description": "Table 1 vehicle hovering 2 m up, tether hanging; a 10 m/s gust from the west.",
    "mode": "direct",
    "seed": 3,
    "preset": "paper",
    "initial": {"state": "hovering", "position": [0.0, 0.0, -2.0], "tether": "hanging"},
    "steps": [
        {"action": "hold", "duration": 2.0},
        {"action": "gust", "amplitude": [0.0, 10.0, 0.0], "duration": 2.0},
        {"action": "hold", "duration": 6.0, "name": "after_gust"},
    ],
    "criteria": [
        {"kind": "position_error", "max": 0.5, "name": "held"},
        {"kind": "links_settled", "within": 5.0, "band_deg": 3.0, "during": "after_gust"},
    ],
}


def main() -> int:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs") / "in_code"
    scenario = Scenario.from_dict(SCENARIO)
    result = run(scenario, out, progress=False)
    series = result.series
    swing = np.max(series["theta_1"])
    print(
        f"{scenario.name}: {'PASS' if result.passed else 'FAIL'}; largest swing of link 1: {swing:.1f} deg; "
        f"largest position error {np.nanmax(series['position_error']):.3f} m; report {result.paths['report']}"
    )
    stiffer = run(
        scenario.with_values({"tether.stiffness": 1.0, "tether.root_stiffness": 1.0}),
        out / "stiffer",
        progress=False,
        plots=False,
    )
    print(f"with stiffer joints: largest swing {np.max(stiffer.series['theta_1']):.1f} deg")
    return result.exit_code


if __name__ == "__main__":
    sys.exit(main())
