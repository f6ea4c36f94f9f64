"""Sweeps: one scenario over the product of parameter values, on local processes or a Dask cluster.

Every grid point is checked before the first run starts (a bad value stops everything with exit 2).
Rows go to results.csv as runs finish, flushed at once, so an interrupted sweep keeps what it has.
Each run writes its own directory (DIR/runs/run_NNN); sitl runs take their own free ports.
"""

from __future__ import annotations

import csv
import itertools
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from scenarios import criteria as judge
from scenarios.errors import ScenarioError
from scenarios.spec import Scenario

# Metrics drawn over the grid besides every criterion's measured value (all are in results.csv).
PLOTTED_METRICS = (
    "position_error_max_m",
    "tension_max_n",
    "settle_time_5deg_s",
    "theta_range_last4s_min_deg",
)


def parse_value(text: str) -> Any:
    """A value as TOML reads it (0.1, 3, true, "paper"); a bare word is a string."""
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_settings(settings: list[str]) -> list[tuple[str, list[Any]]]:
    """`KEY=V1,V2,...` options to (key, values); ScenarioError names the option that is wrong."""
    if not settings:
        raise ScenarioError("--set", "a sweep needs at least one --set KEY=V1,V2,...")
    out: list[tuple[str, list[Any]]] = []
    for text in settings:
        key, sep, values = text.partition("=")
        key = key.strip()
        if not sep or not key or not values.strip():
            raise ScenarioError(
                "--set", f"expected KEY=V1,V2,... (e.g. tether.stiffness=0,0.1,0.2), got {text!r}"
            )
        if any(k == key for k, _ in out):
            raise ScenarioError("--set", f"{key} is set twice")
        out.append((key, [parse_value(v) for v in values.split(",")]))
    return out


def grid_points(grid: list[tuple[str, list[Any]]]) -> list[dict[str, Any]]:
    keys = [k for k, _ in grid]
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(v for _, v in grid))]


@dataclass
class Job:
    """One run of the sweep, in plain data so it can travel to another process or machine."""

    index: int
    values: dict[str, Any]
    data: dict[str, Any]
    source: str
    out_dir: str
    mode: str | None
    speed: float | None
    plots: bool


def run_job(job: Job) -> dict[str, Any]:
    """Run one grid point and return its row (parameters, verdicts, metrics). Never raises for a bad run."""
    from scenarios.runner import run

    started = time.monotonic()
    row: dict[str, Any] = {"run": job.index, **job.values}
    try:
        scenario = Scenario.from_dict(job.data, job.source).with_values(job.values, mode=job.mode)
        result = run(scenario, job.out_dir, speed=job.speed, progress=False, plots=job.plots)
        row.update(passed=result.passed, error=result.error or result.failure)
        for v in result.verdicts:
            measured = v.measured
            row[v.name] = (
                float(measured) if isinstance(measured, (int, float)) and measured is not None else ""
            )
            row[f"{v.name}_passed"] = v.passed
        row.update(result.metrics)
    except Exception as exc:  # a run that crashed is a row that says so, not a lost sweep
        row.update(passed=False, error=f"{type(exc).__name__}: {exc}")
    row["wall_time_s"] = round(time.monotonic() - started, 3)
    row["out_dir"] = job.out_dir
    return row


def header(parameters: list[str], scenario: Scenario) -> list[str]:
    names = [*judge.criterion_names(scenario.criteria), "timeline"]
    metric_names = [
        "duration_s",
        "samples",
        "position_error_max_m",
        "position_error_rms_m",
        "altitude_max_m",
        "tilt_max_deg",
        "tension_max_n",
        "theta_range_last4s_min_deg",
        "theta_range_last4s_max_deg",
        *[f"settle_time_{b:g}deg_s" for b in judge.SETTLE_BANDS_DEG],
        "final_landed",
        "final_armed",
    ]
    return [
        "run",
        *parameters,
        "passed",
        *names,
        *[f"{n}_passed" for n in names],
        *metric_names,
        "error",
        "wall_time_s",
        "out_dir",
    ]


@dataclass
class SweepOutcome:
    out_dir: Path
    total: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False
    wall_s: float = 0.0
    results: Path | None = None
    figures: list[Path] = field(default_factory=list)

    @property
    def all_passed(self) -> bool:
        return (
            not self.interrupted and len(self.rows) == self.total and all(r.get("passed") for r in self.rows)
        )


class ProgressBar:
    """`[#####.....] 3/8 runs  2 passed  12 s  eta 20 s` on stderr."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled, self.start = total, enabled, time.monotonic()

    def update(self, done: int, passed: int) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.start
        width = 30
        filled = round(width * done / max(self.total, 1))
        eta = f"  eta {elapsed / done * (self.total - done):.0f} s" if done else ""
        print(
            f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} runs  {passed} passed  "
            f"{elapsed:.0f} s{eta}   ",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr, flush=True)


def _worker_init() -> None:
    """Workers leave Ctrl-C to the parent, and turn SIGTERM into an exit that runs `finally` blocks
    (a sitl run then stops the processes it started)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))


def warm_up() -> None:
    """Import the runner and the direct mode it runs, and load the compiled kernels (about a second of a
    run's start-up otherwise)."""
    from scenarios import direct, runner  # noqa: F401
    from vehicle_model.model import load_kernels

    load_kernels()


def _spawned_worker_init() -> None:
    _worker_init()
    warm_up()


def _figure_worker_init() -> None:
    """A figure worker starts no processes: SIGTERM keeps its default, so a pool can always end it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _can_fork() -> bool:
    """Fork only a process with no other thread: a thread holding a lock at the fork leaves the child
    waiting for it forever, and its pool waiting for the child (a figures pool hung so once in the
    tests, whose process had Dask's offload thread). `tethersim sweep` has none; a notebook has."""
    return "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1


def _local(jobs: list[Job], workers: int) -> Iterable[dict[str, Any]]:
    if workers == 1:
        for job in jobs:
            yield run_job(job)
        return
    # Workers live for the whole sweep and start warm: forked ones inherit the kernels this process
    # loads once here (instead of each loading them itself, competing for the same cores); spawned
    # ones load them in their initializer, before their first run.
    fork = _can_fork()
    if fork:
        warm_up()
    pool = multiprocessing.get_context("fork" if fork else "spawn").Pool(
        processes=workers, initializer=_worker_init if fork else _spawned_worker_init, maxtasksperchild=None
    )
    try:
        results = pool.imap_unordered(run_job, jobs)
        if not fork:
            # spawned workers: this process draws the figures after them (a forked sweep has its figure
            # server), so matplotlib is imported while they run rather than after
            from scenarios import plots  # noqa: F401

        yield from results
        pool.close()
        pool.join()
    finally:
        pool.terminate()  # after Ctrl-C: stop the runs in flight (their rows are not written)
        pool.join()


def _one_figure(task: tuple[list[str], list[dict], str, Path]) -> list[Path]:
    from scenarios import plots

    parameters, rows, metric, out = task
    return plots.sweep_figures(parameters, rows, [metric], out)


def _figures_in_parallel(parameters: list[str], rows: list[dict], metrics: list[str], out: Path,
                         workers: int) -> list[Path]:
    """sweep_figures, one metric per task on forked processes (a few seconds of matplotlib that would
    otherwise run alone after the last run); the same files, in the same order."""
    context = multiprocessing.get_context("fork")
    with context.Pool(processes=min(workers, max(1, len(metrics))), initializer=_figure_worker_init) as pool:
        per_metric = pool.map(_one_figure, [(parameters, rows, metric, out) for metric in metrics])
    return [path for paths in per_metric for path in paths]


class FigureServer:
    """A process that draws the sweep's figures, started before the kernels load.

    This process loads the kernels alone before it forks the run workers (about half a second, the
    other core idle); matplotlib's import takes as long and was made here later, while the workers
    ran, on a core they needed. The server imports it in that idle half second instead, then waits
    for the rows and draws one metric per task on `workers` processes forked from itself. It is a
    plain forked process (no threads here), so the run workers are still forked from one thread.
    """

    def __init__(self, workers: int) -> None:
        context = multiprocessing.get_context("fork")
        self._conn, theirs = context.Pipe()
        self._process = context.Process(target=_serve_figures, args=(theirs, self._conn, workers),
                                        name="sweep-figures")
        self._process.start()
        theirs.close()

    def draw(self, parameters: list[str], rows: list[dict], metrics: list[str], out: Path) -> list[Path]:
        """sweep_figures' files, in its order; the server's error if drawing failed there."""
        try:
            self._conn.send((parameters, rows, metrics, out))
            kind, value = self._conn.recv()
        except (EOFError, BrokenPipeError):
            kind, value = "error", f"the figure server ended (exit code {self._process.exitcode})"
        if kind == "error":
            raise RuntimeError(f"drawing the sweep's figures failed: {value}")
        return value

    def close(self) -> None:
        """End the server (at once if it still waits for rows) and reap it."""
        self._conn.close()  # a server waiting for rows reads end-of-file and exits
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join()


def _serve_figures(conn: Any, sweep_end: Any, workers: int) -> None:
    sweep_end.close()  # the sweep's end of the pipe, inherited: closed, so that its close reads as EOF
    _figure_worker_init()
    from scenarios import plots  # noqa: F401  (the point of starting early)

    try:
        parameters, rows, metrics, out = conn.recv()
    except EOFError:  # the sweep ended without rows, or was stopped
        return
    try:
        conn.send(("paths", _figures_in_parallel(parameters, rows, metrics, out, workers)))
    except Exception as exc:  # the sweep's caller hears of it rather than losing the process silently
        conn.send(("error", f"{type(exc).__name__}: {exc}"))


def _dask(jobs: list[Job], address: str) -> Iterable[dict[str, Any]]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ScenarioError("--dask", "needs Dask distributed: pip install 'tethersim[sweep]'") from None
    client = Client(address, timeout="20s")
    futures = client.map(run_job, jobs, pure=False)
    try:
        for future in as_completed(futures):
            yield future.result()
    finally:
        client.cancel(futures)
        client.close()


def run_sweep(
    scenario: Scenario,
    grid: list[tuple[str, list[Any]]],
    out_dir: str | Path,
    mode: str | None = None,
    workers: int = 1,
    dask_address: str | None = None,
    speed: float | None = None,
    plots: bool = False,
    progress: bool = True,
) -> SweepOutcome:
    """Run the grid; rows land in out_dir/results.csv as runs finish. KeyboardInterrupt keeps them."""
    points = grid_points(grid)
    for point in points:  # every point checked before anything runs
        try:
            scenario.with_values(point, mode=mode)
        except ScenarioError as exc:
            raise ScenarioError(exc.key, f"{exc.message} (with --set values {point})", exc.source) from None
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    parameters = [k for k, _ in grid]
    jobs = [
        Job(
            i,
            point,
            dict(scenario.data),
            scenario.source,
            str(out / "runs" / f"run_{i:03d}"),
            mode,
            speed,
            plots,
        )
        for i, point in enumerate(points)
    ]
    outcome = SweepOutcome(out, len(jobs), results=out / "results.csv")
    columns = header(parameters, scenario)
    bar = ProgressBar(len(jobs), progress)
    # Several local workers forked from this process: the figures are drawn by a server started now
    server = FigureServer(workers) if workers > 1 and not dask_address and _can_fork() else None
    try:
        _run_and_draw(outcome, jobs, columns, parameters, scenario, workers, dask_address, bar, server)
    finally:
        if server is not None:
            server.close()
    return outcome


def _run_and_draw(outcome: SweepOutcome, jobs: list[Job], columns: list[str], parameters: list[str],
                  scenario: Scenario, workers: int, dask_address: str | None, bar: ProgressBar,
                  server: FigureServer | None) -> None:
    started = time.monotonic()
    with open(outcome.results, "w", encoding="utf-8", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, extrasaction="ignore", restval="")
        writer.writeheader()
        handle.flush()
        source = _dask(jobs, dask_address) if dask_address else _local(jobs, workers)
        bar.update(0, 0)
        try:
            for row in source:
                outcome.rows.append(row)
                writer.writerow({k: _csv(v) for k, v in row.items()})
                handle.flush()
                os.fsync(handle.fileno())
                bar.update(len(outcome.rows), sum(1 for r in outcome.rows if r.get("passed")))
        except KeyboardInterrupt:
            outcome.interrupted = True
        finally:
            bar.close()
            close = getattr(source, "close", None)
            if close is not None:
                try:
                    close()
                except KeyboardInterrupt:
                    outcome.interrupted = True
    outcome.wall_s = time.monotonic() - started
    if outcome.rows:
        metrics = [*judge.criterion_names(scenario.criteria), *PLOTTED_METRICS]
        ordered = sorted(outcome.rows, key=lambda r: r["run"])
        if server is not None:
            outcome.figures = server.draw(parameters, ordered, metrics, outcome.out_dir)
        else:
            from scenarios import plots as figures

            outcome.figures = figures.sweep_figures(parameters, ordered, metrics, outcome.out_dir)


def _csv(value: Any) -> Any:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return value


def describe(outcome: SweepOutcome) -> str:
    passed = sum(1 for r in outcome.rows if r.get("passed"))
    text = (
        f"sweep: {len(outcome.rows)}/{outcome.total} runs finished, {passed} passed, "
        f"in {outcome.wall_s:.1f} s; results: {outcome.results}"
    )
    if outcome.interrupted:
        text += "\ninterrupted: the finished rows are kept in results.csv"
    return text
