"""`tethersim scenario`: run a scenario, check files, list the library, sweep parameters.

Exit status: 0 every criterion passed, 1 a criterion failed (or a run stopped early), 2 a file or an
option is wrong (nothing was run), 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

from scenarios.errors import ScenarioError

LIBRARY = Path(__file__).parent / "library"


def resolve(name: str) -> Path:
    """A scenario file: a path, or the name of one in the library (`hover`, `paper_fig3`)."""
    path = Path(name)
    if path.exists() or path.suffix == ".toml" or "/" in name:
        return path
    candidate = LIBRARY / f"{name}.toml"
    return candidate if candidate.exists() else path


def _speed(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"expected a multiple of real time > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="tethersim scenario",
        description="Run scripted hover scenarios, check them, "
        "sweep their parameters. Files: docs/scenarios.md; library: tethersim scenario list.",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="fly one scenario and write its report")
    r.add_argument("file", help="scenario TOML file, or the name of a library scenario (e.g. paper_fig3)")
    r.add_argument("--out", type=Path, help="output directory (default runs/scenarios/NAME)")
    r.add_argument("--mode", choices=["sitl", "direct"], help="override the scenario's mode")
    r.add_argument(
        "--speed",
        type=_speed,
        help="sitl: pace at this multiple of real time (default: lockstep, as fast as it goes)",
    )
    r.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    r.add_argument("--no-mcap", action="store_true", help="skip flight.mcap (the Foxglove recording)")
    r.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    v = sub.add_parser("check", help="check scenario files without running them")
    v.add_argument("files", nargs="+")
    sub.add_parser("list", help="list the scenario library")
    s = sub.add_parser("sweep", help="run a scenario over a grid of parameter values")
    s.add_argument("file")
    s.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        dest="settings",
        help="a swept key (tether.stiffness, params.MPC_XY_P, seed, ...) and its values; repeatable: "
        "the grid is the product",
    )
    s.add_argument("--out", type=Path, help="output directory (default runs/sweeps/NAME)")
    s.add_argument("--mode", choices=["sitl", "direct"], help="override the scenario's mode")
    s.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    s.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run on this Dask distributed scheduler instead (needs the 'sweep' extra)",
    )
    s.add_argument("--speed", type=_speed, help="sitl pacing, as for run")
    s.add_argument("--plots", action="store_true", help="also draw every run's figures (slow)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return ap


def _load(name: str):
    from scenarios.spec import Scenario

    return Scenario.load(resolve(name))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        # SIGTERM unwinds like Ctrl-C: `finally` blocks stop the stack a sitl run started.
        signal.signal(signal.SIGTERM, _terminate)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        if args.command == "list":
            return _list()
        if args.command == "check":
            return _check(args.files)
        if args.command == "run":
            return _run(args)
        return _sweep(args)
    except ScenarioError as exc:
        print(f"tethersim scenario: {exc}", file=sys.stderr)
        print("nothing was run.", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ntethersim scenario: interrupted", file=sys.stderr)
        return 130


def _terminate(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def _list() -> int:
    from scenarios.spec import Scenario

    for path in sorted(LIBRARY.glob("*.toml")):
        try:
            s = Scenario.load(path)
            first = s.description.strip().split(". ")[0].replace("\n", " ")
            print(f"{path.stem:<28} {s.mode:<7} {first[:90]}")
        except ScenarioError as exc:
            print(f"{path.stem:<28} BROKEN  {exc}")
    return 0


def _check(files: list[str]) -> int:
    status = 0
    for name in files:
        try:
            s = _load(name)
            contents = f"{len(s.steps)} steps, {len(s.criteria)} criteria"
            if s.vehicles:
                contents = f"{len(s.vehicles)} vehicles"
            print(f"{resolve(name)}: ok ({s.name}, mode {s.mode}, {contents})")
        except ScenarioError as exc:
            print(str(exc), file=sys.stderr)
            status = 2
    return status


def _run(args: argparse.Namespace) -> int:
    from scenarios.runner import describe, run

    scenario = _load(args.file)
    out = args.out or Path("runs") / "scenarios" / scenario.name
    result = run(
        scenario,
        out,
        mode=args.mode,
        speed=args.speed,
        progress=not args.quiet,
        plots=False if args.no_plots else None,
        mcap=False if args.no_mcap else None,
    )
    print(describe(result))
    return result.exit_code


def _sweep(args: argparse.Namespace) -> int:
    from scenarios import sweep

    scenario = _load(args.file)
    grid = sweep.parse_settings(args.settings)
    out = args.out or Path("runs") / "sweeps" / scenario.name
    if args.workers < 1:
        raise ScenarioError("--workers", f"expected a number of workers >= 1, got {args.workers}")
    outcome = sweep.run_sweep(
        scenario,
        grid,
        out,
        mode=args.mode,
        workers=args.workers,
        dask_address=args.dask,
        speed=args.speed,
        plots=args.plots,
        progress=not args.quiet,
    )
    print(sweep.describe(outcome))
    if outcome.interrupted:
        return 130
    return 0 if outcome.all_passed else 1
