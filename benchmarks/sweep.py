"""How much a sweep gains from worker processes: the same 8 direct runs on 1 worker, then on 2.

    .venv/bin/python benchmarks/sweep.py [--runs 8] [--workers 1 2] [--out DIR]

The runs are the paper's Figure 4 (10 s of flight, direct mode, no figures) over 8 joint
stiffnesses. One worker runs them in this process; N > 1 workers are forked processes. The figure
printed is wall time and the speed-up over one worker; it depends on the machine and its load,
which is why it is a benchmark and not a test assertion.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from scenarios import Scenario
from scenarios.sweep import run_sweep

LIBRARY = Path(__file__).resolve().parents[1] / "scenarios" / "library"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, help="keep the sweeps here (default: a temporary directory)")
    args = ap.parse_args()
    scenario = Scenario.load(LIBRARY / "paper_fig4.toml")
    values = [round(0.05 * i, 3) for i in range(args.runs)]
    grid = [("tether.stiffness", values)]
    base = args.out or Path(tempfile.mkdtemp(prefix="tethersim-sweep-bench-"))
    print(
        f"{args.runs} direct runs of paper_fig4 (10 s each), {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    times = {}
    for workers in args.workers:
        start = time.perf_counter()
        outcome = run_sweep(scenario, grid, base / f"workers_{workers}", workers=workers, progress=False)
        times[workers] = time.perf_counter() - start
        assert len(outcome.rows) == args.runs
        speedup = times[args.workers[0]] / times[workers]
        print(
            f"  {workers} worker{'s' if workers > 1 else ' '}: {times[workers]:6.2f} s wall "
            f"({times[workers] / args.runs:.2f} s a run), speed-up x{speedup:.2f}"
        )


if __name__ == "__main__":
    main()
