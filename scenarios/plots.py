"""The report's figures, as PNG files (matplotlib, Agg backend: no display needed).

The link-angle figure follows the paper's Figures 3 and 4: theta_i in degrees against time in
seconds, one line per link, legend theta_1 .. theta_n.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from scenarios.recording import Recording

DPI = 110


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    # tight_layout leaves a placeholder layout engine behind, and savefig draws the whole figure once
    # more before it renders when any engine is set: a third of a figure's cost, for the same pixels.
    fig.set_layout_engine(None)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def position(rec: Recording, path: Path, title: str) -> Path:
    t = rec.time
    fig, axes = plt.subplots(4, 1, figsize=(8, 8.5), sharex=True)
    for ax, (name, label) in zip(
        axes[:3], (("north", "north (m)"), ("east", "east (m)"), ("down", "altitude (m)")), strict=True
    ):
        sign = -1.0 if name == "down" else 1.0
        ax.plot(t, sign * rec[name], label="vehicle")
        target = rec[f"target_{name}"]
        if np.any(np.isfinite(target)):
            ax.plot(t, sign * target, "--", label="target")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"{title}: position (NED frame, altitude = -down)")
    axes[3].plot(t, rec["position_error"], color="tab:red")
    axes[3].set_ylabel("position error (m)")
    axes[3].set_xlabel("Time (s)")
    axes[3].grid(True, alpha=0.3)
    return _save(fig, path)


def attitude(rec: Recording, path: Path, title: str) -> Path:
    t = rec.time
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name in ("roll_deg", "pitch_deg", "yaw_deg"):
        axes[0].plot(t, rec[name], label=name.replace("_deg", ""))
    axes[0].set_ylabel("angle (deg)")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"{title}: attitude")
    for name in ("rate_roll", "rate_pitch", "rate_yaw"):
        axes[1].plot(t, np.degrees(rec[name]), label=name.replace("rate_", "") + " rate")
    axes[1].set_ylabel("body rate (deg/s)")
    axes[1].set_xlabel("Time (s)")
    axes[1].legend(loc="best", fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def link_angles(rec: Recording, path: Path, title: str) -> Path:
    """The paper's style: theta_i (deg) against time (s), one line per link."""
    t = rec.time
    fig, ax = plt.subplots(figsize=(8, 4.5))
    theta = rec.theta
    for i in range(theta.shape[1]):
        ax.plot(t, theta[:, i], label=f"$\\vartheta_{{{i + 1}}}$", linewidth=1.2)
    ax.set_xlabel("Time (s)")
    ax.set_ylabel("$\\vartheta_i$ (deg)")
    ax.set_title(f"{title}: angular displacement of the tether links")
    ax.grid(True, alpha=0.3)
    if theta.shape[1] <= 10:
        ax.legend(loc="best", fontsize=8, ncol=2 if theta.shape[1] > 5 else 1)
    return _save(fig, path)


def tension(rec: Recording, path: Path, title: str) -> Path:
    t = rec.time
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    axes[0].plot(t, rec["tension"], color="k", label="|F|")
    for name in ("tension_north", "tension_east", "tension_down"):
        axes[0].plot(t, rec[name], linewidth=0.8, label=name.replace("tension_", ""))
    axes[0].set_ylabel("tether force on vehicle (N)")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"{title}: tether tension and motors")
    for i in range(rec.motors):
        axes[1].plot(t, rec[f"motor_{i + 1}"], linewidth=0.8, label=f"motor {i + 1}")
    axes[1].set_ylabel("motor command (0..1)")
    axes[1].set_xlabel("Time (s)")
    axes[1].legend(loc="best", fontsize=8, ncol=4)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def winch(rec: Recording, path: Path, title: str) -> Path:
    """The ground winch: length out against altitude, line speed, tension at the drum and at the vehicle."""
    t = rec.time
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    axes[0].plot(t, rec["tether_length"], color="k", label="tether out")
    axes[0].plot(t, rec["altitude"], linewidth=0.8, label="altitude")
    axes[0].plot(t, rec["tether_slack"], linewidth=0.8, label="slack (out - straight line)")
    axes[0].set_ylabel("m")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"{title}: the winch")
    axes[1].plot(t, rec["winch_speed"], color="tab:blue")
    axes[1].set_ylabel("line speed (m/s, + pays out)")
    axes[2].plot(t, rec["winch_tension"], label="at the drum")
    axes[2].plot(t, rec["tension"], label="at the vehicle")
    axes[2].set_ylabel("tension (N)")
    axes[2].set_xlabel("Time (s)")
    axes[2].legend(loc="best", fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def base(rec: Recording, path: Path, title: str) -> Path:
    """The moving base: the anchor's track against the vehicle's, per axis, and their difference."""
    t = rec.time
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for ax, (name, sign, label) in zip(axes, (("north", 1.0, "north (m)"), ("east", 1.0, "east (m)"),
                                              ("down", -1.0, "up (m)")), strict=True):
        ax.plot(t, sign * rec[f"anchor_{name}"], label="anchor (on the base)")
        ax.plot(t, sign * rec[name], linewidth=0.8, label="vehicle")
        if rec.has(f"target_{name}"):
            ax.plot(t, sign * rec[f"target_{name}"], "--", linewidth=0.8, label="target")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"{title}: the moving base")
    axes[2].set_xlabel("Time (s)")
    return _save(fig, path)


def moving_anchor(rec: Recording) -> bool:
    """True when the anchor moved during the run (a truck or ship base)."""
    anchor = rec.anchor_points()
    return len(anchor) > 1 and float(np.max(np.ptp(anchor, axis=0))) > 1e-6


def tether_shape(rec: Recording, path: Path, title: str, count: int) -> Path:
    """Snapshots of the tether: side view (north, altitude) and top view (east, north)."""
    nodes = rec.nodes
    t = rec.time
    fig, (side, top) = plt.subplots(1, 2, figsize=(10, 4.8))
    picks = np.unique(np.linspace(0, len(t) - 1, max(count, 1)).round().astype(int)) if len(t) else []
    colours = plt.cm.viridis(np.linspace(0.0, 1.0, max(len(picks), 1)))
    for colour, k in zip(colours, picks, strict=False):
        shape = nodes[k]
        ok = ~np.isnan(shape[:, 0])
        side.plot(shape[ok, 0], -shape[ok, 2], "-o", color=colour, markersize=2.5, label=f"t = {t[k]:.1f} s")
        top.plot(shape[ok, 1], shape[ok, 0], "-o", color=colour, markersize=2.5)
    side.axhline(0.0, color="saddlebrown", linewidth=1.0)
    side.set_xlabel("north (m)")
    side.set_ylabel("altitude (m)")
    side.set_title(f"{title}: tether, side view")
    side.legend(loc="best", fontsize=7)
    side.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.set_title("top view")
    top.set_aspect("equal", adjustable="datalim")
    for ax in (side, top):
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def all_figures(rec: Recording, out_dir: Path, title: str, snapshots: int) -> dict[str, Path]:
    """Every figure of the report: name -> file."""
    figures = {
        "position": position(rec, out_dir / "position.png", title),
        "attitude": attitude(rec, out_dir / "attitude.png", title),
    }
    if rec.links:
        figures["link_angles"] = link_angles(rec, out_dir / "link_angles.png", title)
    figures["tension"] = tension(rec, out_dir / "tension.png", title)
    if rec.has("winch_speed") and np.any(np.isfinite(rec["winch_speed"])):
        figures["winch"] = winch(rec, out_dir / "winch.png", title)
    if moving_anchor(rec):
        figures["base"] = base(rec, out_dir / "base.png", title)
    if rec.links and snapshots:
        figures["tether_shape"] = tether_shape(rec, out_dir / "tether_shape.png", title, snapshots)
    return figures


def sweep_figures(
    parameters: list[str], rows: list[dict], metric_names: list[str], out_dir: Path
) -> list[Path]:
    """One figure per metric: a line over one swept parameter, a heat map over two, scatters beyond."""
    paths = []
    for metric in metric_names:
        values = np.array([_number(r.get(metric)) for r in rows])
        if not np.any(np.isfinite(values)):
            continue
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        if len(parameters) == 2:
            xs = sorted({_number(r[parameters[0]]) for r in rows})
            ys = sorted({_number(r[parameters[1]]) for r in rows})
            grid = np.full((len(ys), len(xs)), math.nan)
            for r, v in zip(rows, values, strict=True):
                grid[ys.index(_number(r[parameters[1]])), xs.index(_number(r[parameters[0]]))] = v
            image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
            ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
            ax.set_xlabel(parameters[0])
            ax.set_ylabel(parameters[1])
            for (i, j), v in np.ndenumerate(grid):
                if math.isfinite(v):
                    ax.text(j, i, f"{v:.3g}", ha="center", va="center", color="w", fontsize=8)
            fig.colorbar(image, ax=ax, label=metric)
        else:
            x = np.array([_number(r[parameters[0]]) for r in rows])
            order = np.argsort(x)
            if len(parameters) == 1:
                ax.plot(x[order], values[order], "-o")
            else:
                ax.scatter(x, values, c=np.array([_number(r[parameters[1]]) for r in rows]), cmap="viridis")
            ax.set_xlabel(parameters[0])
            ax.set_ylabel(metric)
            ax.grid(True, alpha=0.3)
        ax.set_title(metric)
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in metric)
        paths.append(_save(fig, out_dir / f"sweep_{safe}.png"))
    return paths


def _number(value: object) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan
