"""Writing a run's files: timeseries.csv, summary.json and report.md (the figures are in plots.py).

Numbers are written with Python's shortest round-trip representation, so two identical runs give
byte-identical CSV files (what the determinism tests compare). NaN is written as an empty field.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.criteria import Verdict
from scenarios.recording import Recording
from scenarios.spec import Scenario
from scenarios.timeline import StepRecord


def write_timeseries(rec: Recording, path: Path) -> Path:
    """Every value as `repr` writes it (it reads back to the same double), NaN as an empty cell.

    The rows go through `tolist()` (Python floats made in C, not a numpy scalar per cell): the same
    text as formatting each numpy value, in a fraction of the time (a sitl hover: 1.4 million cells)."""
    rows = np.asarray(rec.array, dtype=float).tolist()
    with open(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(",".join([*rec.names, "mode"]) + "\n")
        for row, mode in zip(rows, rec.modes, strict=True):
            cells = [repr(v) if v == v else "" for v in row]  # v != v only for NaN
            cells.append(f"{mode}")
            handle.write(",".join(cells) + "\n")
    return path


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def summary(
    scenario: Scenario,
    mode: str,
    passed: bool,
    verdicts: list[Verdict],
    metrics: dict[str, float],
    records: list[StepRecord],
    failure: str,
    error: str,
    events: list[tuple[float, str]],
    files: dict[str, str],
    wall_s: float,
    sample_hz: float,
    extra: dict[str, Any],
) -> dict[str, Any]:
    """The summary.json document."""
    return _plain(
        {
            "scenario": scenario.name,
            "description": scenario.description,
            "source": scenario.source,
            "mode": mode,
            "seed": scenario.seed,
            "passed": passed,
            "criteria": [v.as_dict() for v in verdicts],
            "timeline": {
                "completed": not failure and all(r.outcome == "done" for r in records),
                "failure": failure,
                "steps": [
                    {
                        "index": r.index,
                        "name": r.name,
                        "action": r.action,
                        "started": r.started,
                        "finished": r.finished,
                        "outcome": r.outcome,
                    }
                    for r in records
                ],
            },
            "error": error,
            "metrics": metrics,
            "events": [{"time": t, "text": text} for t, text in events],
            "sample_hz": sample_hz,
            "wall_time_s": wall_s,
            "files": files,
            **extra,
        }
    )


def fleet_summary(scenario: Scenario, passed: bool, results: dict[str, Any], wall_s: float) -> dict[str, Any]:
    """The fleet's summary.json: its verdict and, per vehicle, where it stood and how it did."""
    placements = {v.name: v for v in scenario.vehicles}
    return _plain({
        "scenario": scenario.name,
        "description": scenario.description,
        "source": scenario.source,
        "mode": "sitl",
        "seed": scenario.seed,
        "passed": passed,
        "wall_time_s": wall_s,
        "vehicles": {
            name: {
                "passed": result.passed,
                "system_id": int(placements[name].scenario.autopilot_params().get_int("MAV_SYS_ID")),
                "home_offset_m": list(placements[name].offset),
                "criteria": [v.as_dict() for v in result.verdicts],
                "error": result.error,
                "failure": result.failure,
                "summary": f"{name}/summary.json",
                "report": f"{name}/report.md",
            }
            for name, result in results.items()
        },
    })


def fleet_markdown(scenario: Scenario, document: dict[str, Any]) -> str:
    """The fleet's report.md: one line per vehicle, each pointing to its own report."""
    lines = [f"# {scenario.name}: {'PASS' if document['passed'] else 'FAIL'}", ""]
    if scenario.description:
        lines += [scenario.description.strip(), ""]
    lines += [
        f"- {len(document['vehicles'])} vehicles in mode `sitl`, seed {scenario.seed}, scenario file "
        f"`{scenario.source}`, {_fmt(document['wall_time_s'])} s of wall time",
        "",
        "| vehicle | system id | home (north, east m) | result | failed criteria | report |",
        "|---|---|---|---|---|---|",
    ]
    for name, v in document["vehicles"].items():
        failed = ", ".join(c["name"] for c in v["criteria"] if not c["passed"]) or "-"
        offset = ", ".join(_fmt(x) for x in v["home_offset_m"])
        lines.append(f"| {name} | {v['system_id']} | {offset} | {'pass' if v['passed'] else '**FAIL**'} "
                     f"| {failed} | [{v['report']}]({v['report']}) |")
    return "\n".join(lines) + "\n"


def write_json(document: dict[str, Any], path: Path) -> Path:
    path.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return path


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else "-"
    return str(value)


def report_markdown(scenario: Scenario, document: dict[str, Any], figures: dict[str, str]) -> str:
    """A short report.md: verdict, the claim beside our figure, criteria, metrics, timeline, figures."""
    passed = document["passed"]
    lines = [f"# {scenario.name}: {'PASS' if passed else 'FAIL'}", ""]
    if scenario.description:
        lines += [scenario.description.strip(), ""]
    lines += [
        f"- mode: `{document['mode']}`, seed {scenario.seed}, scenario file `{scenario.source}`",
        f"- simulated {_fmt(document['metrics'].get('duration_s'))} s in "
        f"{_fmt(document['wall_time_s'])} s of wall time, {_fmt(document['sample_hz'])} samples per "
        "second in `timeseries.csv`",
        "",
    ]
    if document["error"]:
        lines += [f"**The run stopped early:** {document['error']}", ""]
    if document["timeline"]["failure"]:
        lines += [f"**The timeline failed:** {document['timeline']['failure']}", ""]
    if scenario.claim is not None:
        lines += ["## The claim and our result", "", f"{scenario.claim.source}:", ""]
        lines += [f"> {line}" for line in scenario.claim.text.strip().splitlines()]
        lines += [""]
        if "link_angles" in figures:
            lines += [
                "Our figure, in the paper's style (theta_i in degrees against time, one line per link):",
                "",
                f"![link angles]({figures['link_angles']})",
                "",
            ]
        lines += ["How each part of the claim is checked here:", ""]
    lines += [
        "| criterion | kind | window (s) | measured | threshold | result |",
        "|---|---|---|---|---|---|",
    ]
    for c in document["criteria"]:
        window = "-" if c["window"] is None else f"{_fmt(c['window'][0])} .. {_fmt(c['window'][1])}"
        unit = (
            f" {c['unit']}"
            if c["unit"] and c["measured"] is not None and not isinstance(c["measured"], bool)
            else ""
        )
        lines.append(
            f"| {c['name']} | {c['kind']} | {window} | {_fmt(c['measured'])}{unit} | {_fmt(c['threshold'])} "
            f"| {'pass' if c['passed'] else '**FAIL**'} |"
        )
    lines += [
        "",
        "Definitions: docs/scenarios.md (settling time, link angle range, position error, tilt).",
        "",
    ]
    lines += ["## Metrics", "", "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {_fmt(v)} |" for k, v in document["metrics"].items()]
    lines += [
        "",
        "## Timeline",
        "",
        "| # | step | started (s) | finished (s) | outcome |",
        "|---|---|---|---|---|",
    ]
    for step in document["timeline"]["steps"]:
        label = step["action"] + (f" `{step['name']}`" if step["name"] else "")
        lines.append(
            f"| {step['index']} | {label} | {_fmt(step['started'])} | {_fmt(step['finished'])} "
            f"| {step['outcome']} |"
        )
    if document["events"]:
        lines += ["", "Events:", ""]
        lines += [f"- t = {_fmt(e['time'])} s: {e['text']}" for e in document["events"][:60]]
    lines += ["", "## Figures", ""]
    captions = {
        "position": "Position against the commanded target, and the position error",
        "attitude": "Attitude and body rates",
        "link_angles": "Link angles theta_i (the paper's Figures 3/4)",
        "tension": "Tether force on the vehicle, and motor commands",
        "tether_shape": "Snapshots of the tether's shape",
    }
    for name, file in figures.items():
        if name == "link_angles" and scenario.claim is not None:
            continue
        lines += [f"{captions.get(name, name)}:", "", f"![{name}]({file})", ""]
    lines += ["## Files", ""]
    lines += [f"- `{name}`: {file}" for name, file in document["files"].items()]
    return "\n".join(lines) + "\n"
