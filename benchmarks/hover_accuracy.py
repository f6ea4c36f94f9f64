"""Hover accuracy at 5 m with the default tether, on the full stack, and its real-time factor.

Each variant starts a fresh `tethersim sim` (lockstep, --speed 0, Zenoh truth on a free port) and
`tethersim autopilot` (with the variant's parameters), takes off to 5 m from a pymavlink ground
station, lets the hover settle, then records the simulator's ground truth (Zenoh truth/state) for a
span of simulated time. The error is truth minus the target (the landed position, 5 m up). Also
reported: the real-time factor of the whole stack over the recording, and how well the autopilot's
sensorless tether-tension estimate (NAMED_VALUE_FLOAT TET_TENS) matches the true tension.

    .venv/bin/python benchmarks/hover_accuracy.py [--hold 30] [--settle 15] [--noise-free] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "autopilot"))
from stack_procs import Gcs, Stack, TruthSubscriber  # noqa: E402

VARIANTS = {
    "PD only (no weight estimate)": {"MPC_USE_HTE": 0},
    "PD + hover-thrust estimate (default)": {},
    "PD + HTE + integral": {"MPC_XY_VEL_I_ACC": 0.4, "MPC_Z_VEL_I_ACC": 1.0},
    "PD + tension feed-forward": {"TET_FF_EN": 1},
}
ALTITUDE = 5.0
RTF_FLOOR = 5.0


def run_variant(name: str, params: dict, hold_s: float, settle_s: float, noise_free: bool, tmp: Path) -> dict:
    overrides = tuple(arg for key, value in params.items() for arg in ("--param", f"{key}={value}"))
    stack = Stack(tmp, sim_args=("--noise-free",) if noise_free else (), autopilot_args=overrides, zenoh=True)
    gcs = Gcs(stack.gcs_remote)
    truth = None
    try:
        gcs.connect(timeout=120.0)
        truth = TruthSubscriber(stack.zenoh, recording=False)
        deadline = time.monotonic() + 30
        while truth.latest is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert truth.latest is not None, "no truth on Zenoh"
        landed = np.array(truth.latest["position"])
        gcs.set_param("MIS_TAKEOFF_ALT", ALTITUDE)
        gcs.take_off()
        target = landed + np.array([0.0, 0.0, -ALTITUDE])
        start_sim = truth.latest["time"]
        while truth.latest["time"] - start_sim < settle_s:
            gcs.recv(timeout=0.2)
        tensions_est = []
        with truth.lock:
            truth.recording = True
        wall0, sim0 = time.monotonic(), truth.latest["time"]
        while truth.latest["time"] - sim0 < hold_s:
            msg = gcs.recv(("NAMED_VALUE_FLOAT",), timeout=0.5)
            if msg is not None and msg.name == "TET_TENS" and math.isfinite(msg.value):
                tensions_est.append(msg.value)
        wall1, sim1 = time.monotonic(), truth.latest["time"]
        with truth.lock:
            truth.recording = False
            samples = list(truth.samples)
    finally:
        gcs.close()
        if truth is not None:
            truth.close()
        stack.stop()
    positions = np.array([s["position"] for s in samples])
    error = positions - target
    horizontal = np.hypot(error[:, 0], error[:, 1])
    tension_true = np.array([np.linalg.norm(s["tether"]["tension_at_vehicle"]) for s in samples])
    return {
        "variant": name,
        "params": params,
        "noise_free": noise_free,
        "samples": len(samples),
        "rms_horizontal_m": float(np.sqrt(np.mean(horizontal**2))),
        "max_horizontal_m": float(horizontal.max()),
        "rms_vertical_m": float(np.sqrt(np.mean(error[:, 2] ** 2))),
        "max_vertical_m": float(np.abs(error[:, 2]).max()),
        "mean_vertical_m": float(-error[:, 2].mean()),  # + above the target
        "rms_3d_m": float(np.sqrt(np.mean(np.sum(error**2, axis=1)))),
        "tension_true_mean_n": float(tension_true.mean()),
        "tension_estimate_mean_n": float(np.mean(tensions_est)) if tensions_est else math.nan,
        "real_time_factor": (sim1 - sim0) / (wall1 - wall0),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hold", type=float, default=30.0, help="seconds of simulated time recorded")
    ap.add_argument(
        "--settle", type=float, default=15.0, help="seconds of simulated time after takeoff first"
    )
    ap.add_argument("--noise-free", action="store_true", help="exact sensors (controller error alone)")
    ap.add_argument("--variant", action="append", choices=list(VARIANTS), help="run only these (repeatable)")
    ap.add_argument("--out", type=Path, help="write the results as JSON here")
    args = ap.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.variant or list(VARIANTS):
            print(f"running: {name} ...", flush=True)
            results.append(
                run_variant(name, VARIANTS[name], args.hold, args.settle, args.noise_free, Path(tmp))
            )
    sensors = "noise-free sensors" if args.noise_free else "default sensor noise (seed 1)"
    print(f"\nHover at {ALTITUDE:g} m, default tether, {args.hold:g} s of simulated time, {sensors}")
    print(
        "| variant | horiz. RMS / max (m) | vert. RMS / max (m) | mean alt. error (m) "
        "| tension true / est. (N) | RTF |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for r in results:
        print(
            f"| {r['variant']} | {r['rms_horizontal_m']:.3f} / {r['max_horizontal_m']:.3f} | "
            f"{r['rms_vertical_m']:.3f} / {r['max_vertical_m']:.3f} | {r['mean_vertical_m']:+.3f} | "
            f"{r['tension_true_mean_n']:.2f} / {r['tension_estimate_mean_n']:.2f} | "
            f"{r['real_time_factor']:.1f}x |"
        )
    if args.out:
        args.out.write_text(json.dumps(results, indent=2))
    slowest = min(r["real_time_factor"] for r in results)
    print(
        f"\nslowest full-stack real-time factor: {slowest:.1f}x (floor {RTF_FLOOR:g}x): "
        f"{'ok' if slowest >= RTF_FLOOR else 'BELOW THE FLOOR'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
