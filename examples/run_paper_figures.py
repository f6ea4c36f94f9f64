"""Fly the paper's Figures 3 and 4 from the scenario library and print what each claim measured.

    .venv/bin/python examples/run_paper_figures.py [OUT_DIR]

Each run writes timeseries.csv, summary.json, the figures and report.md into OUT_DIR/<name>/;
link_angles.png is our version of the paper's figure.
"""

from __future__ import annotations

import sys
from pathlib import Path

from scenarios import Scenario, run

LIBRARY = Path(__file__).resolve().parents[1] / "scenarios" / "library"


def main() -> int:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs") / "paper"
    status = 0
    for name in ("paper_fig3", "paper_fig4", "paper_fig3_geometric", "paper_fig4_geometric"):
        result = run(Scenario.load(LIBRARY / f"{name}.toml"), out / name, progress=False)
        print(f"{name}: {'PASS' if result.passed else 'FAIL'}  ({result.paths['report']})")
        for verdict in result.verdicts:
            print(f"    {verdict.name:<28} {verdict.measured!s:<22} threshold {verdict.threshold}")
        print(
            f"    settling time within +-2/5/10 deg: {result.metrics['settle_time_2deg_s']:.2f} / "
            f"{result.metrics['settle_time_5deg_s']:.2f} / {result.metrics['settle_time_10deg_s']:.2f} s"
        )
        status |= result.exit_code
    return status


if __name__ == "__main__":
    sys.exit(main())
