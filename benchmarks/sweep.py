"""How much a sweep gains from worker processes: the same 8 direct runs on 1 worker, then on 2.

    .venv/bin/python benchmarks/sweep.py [--runs 8] [--workers 1 2] [--repeats 1] [--out DIR] [--strict]

The runs are the paper's Figure 4 (10 s of flight, direct mode, no figures) over 8 joint
stiffnesses. Each sweep runs in a fresh Python process, as `tethersim sweep` does, so every worker
count pays its own start-up (imports, loading the compiled kernels): one worker runs the sweep in
that process, N > 1 workers are processes it forks. With `--repeats K` the worker counts alternate K
times and the median wall time of each is used (the machine is shared). It checks that every sweep's
rows equal the one-worker sweep's (all columns but wall time and directory) and prints the speed-up
of each worker count over one worker with the machine's load, and the CPU time each sweep used (its
process and workers: work a worker repeats shows there even when the load hides it in the wall
time); `--strict` exits 1 unless the rows agree and 2 workers give at least 1.8x.

Before each repeat it measures the machine's own ceiling for two processes: a fixed pure-Python loop
alone, then two copies of it at once (fresh processes). On a host whose two virtual CPUs do not run
two processes at full speed each (this KVM guest gave 1.2 - 2.0x within minutes), no sweep can beat that
ratio, whatever the sweep does; the speed-up is printed against it as well.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import host_cpu

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ROOT / "scenarios" / "library"
FLOOR_2_WORKERS = 1.8
VOLATILE = ("wall_time_s", "out_dir")  # differ between any two sweeps


def child(runs: int, workers: int, out: Path) -> None:
    """One sweep, timed from before the runner's imports; prints {"wall": s, "cpu": s} on the last line
    (CPU of this process and its workers: on a busy machine the wall time says more about the others)."""
    start = time.perf_counter()
    sys.path.insert(0, str(ROOT))
    from scenarios import Scenario
    from scenarios.sweep import run_sweep

    scenario = Scenario.load(LIBRARY / "paper_fig4.toml")
    grid = [("tether.stiffness", [round(0.05 * i, 3) for i in range(runs)])]
    outcome = run_sweep(scenario, grid, out, workers=workers, progress=False)
    assert len(outcome.rows) == runs
    wall = time.perf_counter() - start
    own, workers_cpu = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = own.ru_utime + own.ru_stime + workers_cpu.ru_utime + workers_cpu.ru_stime
    print(json.dumps({"wall": wall, "cpu": cpu}))


def _busy_loop(_: int = 0) -> float:
    """Wall seconds of a fixed pure-Python loop (about half a second on this machine)."""
    start = time.perf_counter()
    total = 0
    for i in range(6_000_000):
        total += i * i
    return time.perf_counter() - start


def machine_ceiling(pairs: int = 3) -> float:
    """The speed-up two processes can have on this machine now: one loop alone against two at once,
    median of `pairs` measurements (1.0: no parallelism; 2.0: two full cores)."""
    context = multiprocessing.get_context("fork")
    ratios = []
    for _ in range(pairs):
        with context.Pool(1) as pool:
            alone = pool.apply(_busy_loop)
        with context.Pool(2) as pool:
            together = pool.map(_busy_loop, [0, 1], chunksize=1)
        ratios.append(2.0 * alone / max(together))
    return statistics.median(ratios)


def rows(results: Path) -> list[dict[str, str]]:
    with open(results, encoding="utf-8", newline="") as handle:
        table = [{k: v for k, v in row.items() if k not in VOLATILE} for row in csv.DictReader(handle)]
    return sorted(table, key=lambda row: int(row["run"]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", type=Path, help="keep the sweeps here (default: a temporary directory)")
    ap.add_argument("--strict", action="store_true")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)  # workers, in the measured process
    args = ap.parse_args()
    base = args.out or Path(tempfile.mkdtemp(prefix="tethersim-sweep-bench-"))
    if args.child is not None:
        child(args.runs, args.child, base)
        return 0
    workers_list = sorted(set(args.workers) | {1})
    print(f"{args.runs} direct runs of paper_fig4 (10 s each), {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f} before")
    walls: dict[int, list[float]] = {w: [] for w in workers_list}
    cpus: dict[int, list[float]] = {w: [] for w in workers_list}
    steals: dict[int, list[float]] = {w: [] for w in workers_list}  # the host's share during each sweep
    agree = True
    reference: list[dict[str, str]] | None = None
    ceilings: list[float] = []
    for repeat in range(args.repeats):
        ceilings.append(machine_ceiling())
        for workers in workers_list:
            out = base / f"workers_{workers}_{repeat}"
            argv = [sys.executable, __file__, "--child", str(workers), "--runs", str(args.runs),
                    "--out", str(out)]
            machine_start = host_cpu.snapshot()
            done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, check=True)
            machine = host_cpu.shares(machine_start, host_cpu.snapshot())
            if machine is not None:
                steals[workers].append(machine["steal"])
            figures = json.loads(done.stdout.strip().splitlines()[-1])
            walls[workers].append(figures["wall"])
            cpus[workers].append(figures["cpu"])
            table = rows(out / "results.csv")
            if reference is None:
                reference = table
            elif table != reference:
                agree = False
                print(f"  MISMATCH: the {workers}-worker sweep's rows differ from the 1-worker sweep's")
    one = statistics.median(walls[1])
    ceiling = statistics.median(ceilings)
    print(f"  the machine's ceiling for 2 processes (a pure-Python loop alone against two at once): "
          f"x{ceiling:.2f} (repeats {', '.join(f'{c:.2f}' for c in ceilings)})")
    for workers in workers_list:
        wall = statistics.median(walls[workers])
        print(f"  {workers} worker{'s' if workers > 1 else ' '}: {wall:6.2f} s wall "
              f"({wall / args.runs:.2f} s a run; repeats {', '.join(f'{w:.2f}' for w in walls[workers])}), "
              f"speed-up x{one / wall:.2f}; CPU {statistics.median(cpus[workers]):.2f} s"
              + (f"; the host's share (steal) {', '.join(f'{x:.1f}' for x in steals[workers])} %"
                 if steals[workers] else ""))
        if workers == 2:
            below = ceiling < FLOOR_2_WORKERS
            print(f"  2 workers' speed-up against the machine's ceiling: {one / wall / ceiling:.2f}"
                  f"{'; the ceiling is below the floor: no sweep can show it in this run' if below else ''}")
    print(f"  rows identical to the 1-worker sweep: {'yes' if agree else 'NO'}; "
          f"load average {os.getloadavg()[0]:.2f} after")
    passed = agree and (2 not in walls or one / statistics.median(walls[2]) >= FLOOR_2_WORKERS)
    return 1 if args.strict and not passed else 0


if __name__ == "__main__":
    sys.exit(main())
