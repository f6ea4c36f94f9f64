"""A parameter sweep from Python: the paper's Figure 4 over joint stiffness and damping, on 2 workers.

    .venv/bin/python examples/sweep_in_code.py [OUT_DIR]

The same as `tethersim scenario sweep paper_fig4 --set tether.stiffness=... --set tether.damping=...`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from scenarios import Scenario
from scenarios.sweep import parse_settings, run_sweep

LIBRARY = Path(__file__).resolve().parents[1] / "scenarios" / "library"


def main() -> int:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs") / "sweep_fig4"
    scenario = Scenario.load(LIBRARY / "paper_fig4.toml")
    grid = parse_settings(["tether.stiffness=0,0.2,0.4", "tether.damping=0.05,0.1,0.2"])
    outcome = run_sweep(scenario, grid, out, workers=2)
    for row in sorted(outcome.rows, key=lambda r: (r["tether.stiffness"], r["tether.damping"])):
        print(
            f"K = {row['tether.stiffness']:<4} C = {row['tether.damping']:<5} settled (+-5 deg) after "
            f"{row['settle_time_5deg_s']:.2f} s, passed {row['passed']}"
        )
    print(f"results: {outcome.results}; figures: {[p.name for p in outcome.figures]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
