"""`run(scenario, out_dir)`: fly a scenario in the mode it names (or the one asked), judge it, write it up.

The runner is the only place that ties the pieces together: the backend (direct.py or sitl_run.py)
produces a Recording and a Timeline; criteria.py judges them; report.py and plots.py write the
files. The returned Result carries the time series as arrays, the verdicts and the paths.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scenarios import criteria as judge
from scenarios import report
from scenarios.recording import Recording
from scenarios.spec import MODES, Scenario
from scenarios.timeline import StepRecord

log = logging.getLogger("scenarios.runner")


class _Verdicts:
    """What a single run and a fleet's run answer alike: the exit code and a criterion by name."""

    passed: bool
    verdicts: list[judge.Verdict]

    @property
    def exit_code(self) -> int:
        return 0 if self.passed else 1

    def verdict(self, name: str) -> judge.Verdict:
        for v in self.verdicts:
            if v.name == name:
                return v
        raise KeyError(f"no criterion named {name!r}; criteria: {[v.name for v in self.verdicts]}")


@dataclass
class Result(_Verdicts):
    """What a run gives back: pass/fail, each criterion, the metrics, the time series and the files."""

    scenario: Scenario
    mode: str
    passed: bool
    verdicts: list[judge.Verdict]
    metrics: dict[str, float]
    recording: Recording
    steps: list[StepRecord]
    failure: str  # the timeline's failure, if any
    error: str  # the run stopped early: divergence, time limit, a process that died
    out_dir: Path
    paths: dict[str, Path] = field(default_factory=dict)
    summary: dict = field(default_factory=dict)

    @property
    def series(self) -> dict[str, np.ndarray]:
        """Every numeric column of timeseries.csv as an array (`theta_1`, `tension`, ...)."""
        return {name: self.recording[name] for name in self.recording.names}

    @property
    def time(self) -> np.ndarray:
        return self.recording.time



class StderrProgress:
    """A one-line progress indicator on stderr, refreshed at most every half second of wall time.

    `at_least`: the total is a lower bound (steps that wait for the vehicle add time no file states),
    shown as `/ 30+ s`, and left out once the flight has passed it, rather than `t = 45 / 30 s`.
    """

    def __init__(
        self, label: str, total_s: float | None, enabled: bool = True, at_least: bool = False
    ) -> None:
        self.label, self.total, self.enabled = label, total_s, enabled and sys.stderr is not None
        self.at_least = at_least
        self.last = 0.0
        self.start = time.monotonic()

    def __call__(self, sim_time: float) -> None:
        now = time.monotonic()
        if not self.enabled or now - self.last < 0.5:
            return
        self.last = now
        shown = self.total and (not self.at_least or sim_time <= self.total)
        total = f" / {self.total:.0f}{'+' if self.at_least else ''}" if shown else ""
        rate = sim_time / max(now - self.start, 1e-9)
        print(
            f"\r{self.label}: t = {sim_time:6.1f}{total} s of simulation ({rate:.1f}x real time)",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.enabled and self.last:
            print(file=sys.stderr, flush=True)


def expected_length(scenario: Scenario) -> float | None:
    """A guess of the simulated duration, for the progress line: the duration, or the sum of waits
    (a lower bound: a take-off or a wait for a condition takes what the flight takes)."""
    if scenario.duration is not None:
        return scenario.duration
    total = 0.0
    for step in scenario.steps:
        if step.at is not None:
            total = max(total, step.at)
        total += float(step.args.get("duration", 0.0) or 0.0)
    return total or None


def run(
    scenario: Scenario,
    out_dir: str | Path,
    mode: str | None = None,
    speed: float | None = None,
    progress: bool | Callable[[float], None] = True,
    plots: bool | None = None,
    mcap: bool | None = None,
) -> Result:
    """Fly `scenario` and write timeseries.csv, summary.json, the PNGs, report.md and flight.mcap into
    `out_dir`.

    `mode` overrides the scenario's ("direct" or "sitl"); `speed` is the sitl pacing (None: lockstep as
    fast as it goes); `plots` and `mcap` override the scenario's [output] plots and mcap.
    """
    mode = mode or scenario.mode
    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}, got {mode!r}")
    if mode != scenario.mode:  # checked again: some scenarios are valid in one mode only
        scenario = dataclasses.replace(scenario, mode=mode, data={**scenario.data, "mode": mode})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ticker: Callable[[float], None] | None
    indicator = None
    if callable(progress):
        ticker = progress
    elif progress:
        indicator = StderrProgress(
            f"{scenario.name} ({mode})", expected_length(scenario), at_least=scenario.duration is None
        )
        ticker = indicator
    else:
        ticker = None
    started = time.monotonic()
    if scenario.vehicles:
        try:
            return _run_fleet(scenario, out, speed, ticker, Files(plots, mcap), started)
        finally:
            if indicator is not None:
                indicator.close()
    extra: dict = {}
    paths: dict[str, Path] = {}
    try:
        if mode == "direct":
            from scenarios.direct import run_direct

            outcome = run_direct(scenario, ticker)
        else:
            from scenarios.sitl_run import run_sitl

            outcome = run_sitl(scenario, out, speed=speed, progress=ticker)
            extra = outcome.extra
            paths.update(outcome.paths)
    finally:
        if indicator is not None:
            indicator.close()
    return _write_up(scenario, mode, outcome, out, Files(plots, mcap), time.monotonic() - started, extra,
                     paths)


@dataclass(frozen=True)
class Files:
    """The caller's overrides of the scenario's [output] plots and mcap (None: as the scenario says)."""

    plots: bool | None = None
    mcap: bool | None = None


def _write_up(scenario: Scenario, mode: str, outcome, out: Path, files: Files, wall: float,
              extra: dict, paths: dict[str, Path]) -> Result:
    """Judge one vehicle's flight and write its files (timeseries.csv, figures, summary.json, report.md)."""
    rec, timeline = outcome.recording, outcome.timeline
    names = judge.criterion_names(scenario.criteria)
    windows = timeline.windows()
    verdicts: list[judge.Verdict] = []
    if len(rec):
        verdicts = [judge.evaluate(c, rec, windows, n) for c, n in zip(scenario.criteria, names, strict=True)]
    end = float(rec.time[-1]) if len(rec) else 0.0
    completed = timeline.completed and not outcome.error
    verdicts.append(
        judge.Verdict(
            "timeline",
            "timeline",
            completed,
            completed,
            "every step done",
            "",
            (0.0, end),
            outcome.error or timeline.failure or "every step done in order",
        )
    )
    metrics = judge.metrics(rec) if len(rec) else {}
    passed = all(v.passed for v in verdicts) and len(rec) > 0
    paths["timeseries"] = report.write_timeseries(rec, out / "timeseries.csv")
    if len(rec) and (scenario.output.mcap if files.mcap is None else files.mcap):
        flight = _write_flight_mcap(scenario, rec, out / "flight.mcap", getattr(outcome, "mavlink", []))
        if flight is not None:
            paths["mcap"] = flight
    figures: dict[str, Path] = {}
    if (scenario.output.plots if files.plots is None else files.plots) and len(rec) > 1:
        from scenarios import plots as figures_module

        figures = figures_module.all_figures(rec, out, scenario.name, scenario.output.snapshots)
        paths.update({f"plot_{k}": v for k, v in figures.items()})
    paths["summary"] = out / "summary.json"
    paths["report"] = out / "report.md"
    files = {k: v.name for k, v in paths.items()}
    document = report.summary(
        scenario,
        mode,
        passed,
        verdicts,
        metrics,
        timeline.records,
        timeline.failure,
        outcome.error,
        outcome.events,
        files,
        wall,
        outcome.sample_hz,
        extra,
    )
    report.write_json(document, paths["summary"])
    paths["report"].write_text(
        report.report_markdown(scenario, document, {k: v.name for k, v in figures.items()}), encoding="utf-8"
    )
    log.info("%s (%s): %s in %.1f s", scenario.name, mode, "PASS" if passed else "FAIL", wall)
    return Result(
        scenario,
        mode,
        passed,
        verdicts,
        metrics,
        rec,
        list(timeline.records),
        timeline.failure,
        outcome.error,
        out,
        paths,
        document,
    )


def _write_flight_mcap(scenario: Scenario, rec: Recording, path: Path, mavlink: list) -> Path | None:
    """flight.mcap for Foxglove (scenarios/flight_mcap.py); a file that cannot be written is a warning."""
    from scenarios.flight_mcap import flight_messages
    from sitl.geodesy import Geodetic, LocalFrame
    from sitl.telemetry.foxglove_sink import write_mcap

    config = scenario.sim_config()
    home = config.home
    frame = LocalFrame(Geodetic(home.latitude_deg, home.longitude_deg, home.altitude_m))
    try:
        write_mcap(path, flight_messages(rec, frame, config.vehicle_name, mavlink))
    except (OSError, RuntimeError) as exc:
        log.warning("could not write %s: %s", path, exc)
        return None
    return path



@dataclass
class FleetResult(_Verdicts):
    """A fleet's run: one Result per vehicle (files in OUT/<vehicle>/), and the fleet's verdict."""

    scenario: Scenario
    mode: str
    passed: bool
    vehicles: dict[str, Result]
    out_dir: Path
    paths: dict[str, Path] = field(default_factory=dict)
    summary: dict = field(default_factory=dict)

    @property
    def verdicts(self) -> list[judge.Verdict]:
        """Every vehicle's criteria, named `<vehicle>.<criterion>`."""
        return [dataclasses.replace(v, name=f"{name}.{v.name}")
                for name, result in self.vehicles.items() for v in result.verdicts]

    @property
    def metrics(self) -> dict[str, float]:
        return {f"{name}.{k}": v for name, result in self.vehicles.items() for k, v in result.metrics.items()}

    @property
    def error(self) -> str:
        return "; ".join(f"{name}: {r.error}" for name, r in self.vehicles.items() if r.error)

    @property
    def failure(self) -> str:
        return "; ".join(f"{name}: {r.failure}" for name, r in self.vehicles.items() if r.failure)



def _run_fleet(scenario: Scenario, out: Path, speed: float | None, ticker: Callable[[float], None] | None,
               files: Files, started: float) -> FleetResult:
    """Every vehicle at once on the sitl stack; each judged on its own criteria, into OUT/<vehicle>/."""
    if scenario.mode != "sitl":
        raise ValueError("several vehicles ([[vehicles]]) fly in mode 'sitl' only")
    from scenarios.sitl_run import run_fleet

    dirs = [out / v.name for v in scenario.vehicles]
    for d in dirs:
        d.mkdir(parents=True, exist_ok=True)
    pairs = [(v.scenario, d) for v, d in zip(scenario.vehicles, dirs, strict=True)]
    outcomes = run_fleet(pairs, speed, ticker)
    wall = time.monotonic() - started
    results = {
        v.name: _write_up(v.scenario, "sitl", outcome, d, files, wall, outcome.extra, dict(outcome.paths))
        for v, outcome, d in zip(scenario.vehicles, outcomes, dirs, strict=True)
    }
    passed = all(r.passed for r in results.values())
    paths = {"summary": out / "summary.json", "report": out / "report.md"}
    document = report.fleet_summary(scenario, passed, results, wall)
    report.write_json(document, paths["summary"])
    paths["report"].write_text(report.fleet_markdown(scenario, document), encoding="utf-8")
    verdict = "PASS" if passed else "FAIL"
    log.info("%s (fleet of %d): %s in %.1f s", scenario.name, len(results), verdict, wall)
    return FleetResult(scenario, "sitl", passed, results, out, paths, document)


def describe(result: Result | FleetResult) -> str:
    """A few lines for the terminal: the verdict and each criterion."""
    if isinstance(result, FleetResult):
        lines = [f"{result.scenario.name} (sitl, {len(result.vehicles)} vehicles): "
                 f"{'PASS' if result.passed else 'FAIL'}"]
        for name, vehicle in result.vehicles.items():
            own = describe(vehicle).splitlines()  # its verdict, its criteria, its report
            lines.append(f"  {name}: {'PASS' if vehicle.passed else 'FAIL'}")
            lines += ["  " + line for line in own[1:-1]]
        lines.append(f"  report: {result.paths.get('report')}")
        return "\n".join(lines)
    lines = [f"{result.scenario.name} ({result.mode}): {'PASS' if result.passed else 'FAIL'}"]
    for v in result.verdicts:
        measured = v.measured
        text = f"{measured:.4g}" if isinstance(measured, float) and math.isfinite(measured) else str(measured)
        lines.append(
            f"  [{'pass' if v.passed else 'FAIL'}] {v.name}: {text} {v.unit} "
            f"(threshold {v.threshold}) {v.detail}".rstrip()
        )
    if result.error:
        lines.append(f"  stopped early: {result.error}")
    lines.append(f"  report: {result.paths.get('report')}")
    return "\n".join(lines)
