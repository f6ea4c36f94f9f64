"""Acceptance criteria and run metrics, computed from a recorded time series. Pure.

Definitions (docs/scenarios.md):
- settling time, band b: the earliest time T in the window such that from T to the window's end
  every link's polar angle stays within +-b deg of its value at the window's end; reported
  relative to the window's start.
- range of a link angle over a window: max - min of theta_i over the samples in the window.
- position error: the distance from the vehicle to the commanded target over the axes that have one.
- tilt: the angle between the body down axis and the vertical, acos(cos(roll) cos(pitch)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from scenarios.recording import Recording
from scenarios.spec import Criterion

SETTLE_BANDS_DEG = (2.0, 5.0, 10.0)


@dataclass(frozen=True)
class Verdict:
    """One criterion's outcome: the measured value against its threshold."""

    name: str
    kind: str
    passed: bool
    measured: float | bool | None
    threshold: float | str | None
    unit: str
    window: tuple[float, float]
    detail: str = ""

    def as_dict(self) -> dict:
        measured = self.measured
        if isinstance(measured, float) and not math.isfinite(measured):
            measured = None
        return {
            "name": self.name,
            "kind": self.kind,
            "passed": self.passed,
            "measured": measured,
            "threshold": self.threshold,
            "unit": self.unit,
            "window": list(self.window),
            "detail": self.detail,
        }


def resolve_window(
    criterion: Criterion, end: float, windows: dict[str, tuple[float, float]]
) -> tuple[float, float]:
    """[start, end] (s) of a criterion: explicit, the last seconds, a named step, or the whole run."""
    if criterion.window is not None:
        return criterion.window
    if criterion.last is not None:
        return max(0.0, end - criterion.last), end
    if criterion.during is not None:
        # The step's own time, without the instant it ended (the next step may change the target then).
        start, finish = windows.get(criterion.during, (math.nan, math.nan))
        return start, finish - 1e-6 if math.isfinite(finish) else end
    return 0.0, end


def _mask(time: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    return (time >= window[0] - 1e-9) & (time <= window[1] + 1e-9)


def settling_time(time: np.ndarray, theta: np.ndarray, band: float) -> float:
    """Time (from time[0]) after which every link stays within +-band of its final value; NaN if none."""
    if len(time) == 0 or theta.shape[1] == 0:
        return math.nan
    final = theta[-1]
    usable = ~np.isnan(final)
    if not np.any(usable):
        return math.nan
    deviation = np.nanmax(np.abs(theta[:, usable] - final[usable]), axis=1)
    outside = np.nonzero(~(deviation <= band))[0]
    if len(outside) == 0:
        return 0.0
    if outside[-1] + 1 >= len(time):
        return math.nan
    return float(time[outside[-1] + 1] - time[0])


def link_ranges(theta: np.ndarray) -> np.ndarray:
    """max - min of each link's angle (deg); NaN for a link absent throughout."""
    if len(theta) == 0:
        return np.full(theta.shape[1], math.nan)
    with np.errstate(all="ignore"):
        out = np.full(theta.shape[1], math.nan)
        for i in range(theta.shape[1]):
            column = theta[:, i][~np.isnan(theta[:, i])]
            if len(column):
                out[i] = float(np.max(column) - np.min(column))
    return out


def tilt_deg(rec: Recording) -> np.ndarray:
    roll, pitch = np.radians(rec["roll_deg"]), np.radians(rec["pitch_deg"])
    return np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))


# The tether-length criteria (issue 12): kind -> (column, bound, unit, what it measures).
WINCH_CRITERIA = {
    "min_tension": ("tension", "min", "N", "smallest tether force on the vehicle: never slack"),
    "max_slack": ("tether_slack", "max", "m", "tether out beyond the straight line anchor-vehicle"),
    "min_tether_length": ("tether_length", "min", "m", "shortest tether out"),
}


def _finite(values: np.ndarray) -> np.ndarray:
    return values[np.isfinite(values)]


def evaluate(
    criterion: Criterion, rec: Recording, windows: dict[str, tuple[float, float]], name: str
) -> Verdict:
    """The verdict of one criterion on a recording."""
    time = rec.time
    end = float(time[-1]) if len(time) else 0.0
    window = resolve_window(criterion, end, windows)
    a, kind = criterion.args, criterion.kind
    if not (math.isfinite(window[0]) and math.isfinite(window[1])):
        return Verdict(name, kind, False, None, None, "", window, f"step {criterion.during!r} never ran")
    inside = _mask(time, window)
    if not np.any(inside):
        return Verdict(name, kind, False, None, None, "", window, "no samples in the window")
    if kind in ("position_error", "altitude_error"):
        if kind == "position_error":
            values = rec["position_error"][inside]
        else:
            values = np.abs(rec["down"][inside] - rec["target_down"][inside])
        values = _finite(values)
        if len(values) == 0:
            return Verdict(
                name, kind, False, None, a["max"], "m", window, "no commanded target in the window"
            )
        measured = float(np.max(values)) if a["statistic"] == "max" else float(np.sqrt(np.mean(values**2)))
        return Verdict(
            name,
            kind,
            measured <= a["max"],
            measured,
            a["max"],
            "m",
            window,
            f"{a['statistic']} over the window",
        )
    if kind == "links_settled":
        measured = settling_time(time[inside], rec.theta[inside], a["band_deg"])
        passed = math.isfinite(measured) and measured <= a["within"]
        return Verdict(
            name,
            kind,
            passed,
            measured,
            a["within"],
            "s",
            window,
            f"every link within +-{a['band_deg']:g} deg of its final value from then on",
        )
    if kind in ("links_not_settled",):
        ranges = link_ranges(rec.theta[inside])
        if np.all(np.isnan(ranges)):
            return Verdict(name, kind, False, None, a["min_range_deg"], "deg", window, "no tether links")
        measured = float(np.nanmin(ranges) if a["links"] == "all" else np.nanmax(ranges))
        return Verdict(
            name,
            kind,
            measured >= a["min_range_deg"],
            measured,
            a["min_range_deg"],
            "deg",
            window,
            f"range of theta ({a['links']} links) over the window, per link: "
            f"{[round(float(r), 1) for r in ranges]}",
        )
    if kind == "links_steady":
        ranges = link_ranges(rec.theta[inside])
        if np.all(np.isnan(ranges)):
            return Verdict(name, kind, False, None, a["max_range_deg"], "deg", window, "no tether links")
        measured = float(np.nanmax(ranges))
        return Verdict(
            name,
            kind,
            measured <= a["max_range_deg"],
            measured,
            a["max_range_deg"],
            "deg",
            window,
            f"largest range of theta over the window, per link: {[round(float(r), 2) for r in ranges]}",
        )
    if kind == "peak_tension":
        measured = float(np.max(_finite(rec["tension"][inside]), initial=0.0))
        return Verdict(
            name, kind, measured <= a["max"], measured, a["max"], "N", window, "tether force on the vehicle"
        )
    if kind == "landed_disarmed":
        landed, armed = bool(rec["landed"][-1]), bool(rec["armed"][-1])
        passed = landed and not armed
        return Verdict(
            name,
            kind,
            passed,
            passed,
            "landed and disarmed",
            "",
            (end, end),
            f"at the end: {'landed' if landed else 'not landed'}, {'armed' if armed else 'disarmed'}",
        )
    if kind == "min_altitude":
        measured = float(np.min(rec["altitude"][inside]))
        return Verdict(name, kind, measured >= a["min"], measured, a["min"], "m", window, "lowest altitude")
    if kind == "max_tilt":
        measured = float(np.max(tilt_deg(rec)[inside]))
        return Verdict(
            name, kind, measured <= a["max_deg"], measured, a["max_deg"], "deg", window, "largest tilt"
        )
    if kind in ("min_base_travel", "min_base_heave"):  # the base did what the scenario says it does
        anchor = rec.anchor_points(inside)
        if len(anchor) == 0:
            return Verdict(name, kind, False, None, a["min"], "m", window, "no anchor in the window")
        if kind == "min_base_travel":
            measured = float(np.hypot(*(anchor[-1, :2] - anchor[0, :2])))
            detail = "horizontal distance the anchor moved from the window's start to its end"
        else:
            measured = float(np.ptp(anchor[:, 2]))
            detail = "range of the anchor's height over the window (its heave)"
        return Verdict(name, kind, measured >= a["min"], measured, a["min"], "m", window, detail)
    if kind in WINCH_CRITERIA:
        column, compare, unit, detail = WINCH_CRITERIA[kind]
        values = _finite(rec[column][inside])
        if len(values) == 0:
            return Verdict(name, kind, False, None, None, unit, window, f"no {column} in the window")
        if compare == "min":
            measured, bound = float(np.min(values)), a["min"]
            passed = measured >= bound
        else:
            measured, bound = float(np.max(values)), a["max"]
            passed = measured <= bound
        return Verdict(name, kind, passed, measured, bound, unit, window, detail)
    raise ValueError(f"unknown criterion kind {kind!r}")  # pragma: no cover - spec.CRITERIA guards this


def criterion_names(criteria: tuple[Criterion, ...]) -> list[str]:
    """Each criterion's name: its own, or its kind, made unique with a suffix."""
    names: list[str] = []
    for c in criteria:
        base = c.name or c.kind
        name, k = base, 2
        while name in names:
            name, k = f"{base}_{k}", k + 1
        names.append(name)
    return names


def metrics(rec: Recording) -> dict[str, float]:
    """Numbers every run reports, whatever its criteria (the columns of a sweep's results.csv)."""
    time = rec.time
    out: dict[str, float] = {"duration_s": float(time[-1]) if len(time) else 0.0, "samples": float(len(time))}
    if not len(time):
        return out
    error = _finite(rec["position_error"])
    out["position_error_max_m"] = float(np.max(error)) if len(error) else math.nan
    out["position_error_rms_m"] = float(np.sqrt(np.mean(error**2))) if len(error) else math.nan
    out["altitude_max_m"] = float(np.max(rec["altitude"]))
    out["tilt_max_deg"] = float(np.max(tilt_deg(rec)))
    out["tension_max_n"] = float(np.max(_finite(rec["tension"]), initial=0.0))
    theta = rec.theta
    if theta.shape[1]:
        last4 = time >= time[-1] - 4.0
        ranges = link_ranges(theta[last4])
        out["theta_range_last4s_min_deg"] = (
            float(np.nanmin(ranges)) if not np.all(np.isnan(ranges)) else math.nan
        )
        out["theta_range_last4s_max_deg"] = (
            float(np.nanmax(ranges)) if not np.all(np.isnan(ranges)) else math.nan
        )
        for band in SETTLE_BANDS_DEG:
            out[f"settle_time_{band:g}deg_s"] = settling_time(time, theta, band)
    out["final_landed"] = float(rec["landed"][-1])
    out["final_armed"] = float(rec["armed"][-1])
    return out
