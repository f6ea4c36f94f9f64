"""The whole stack's speed: `tethersim up --speed 0` hovering at 5 m, the autopilot's clock against the wall.

Starts `tethersim up` (physics server, autopilot, MAVLink-to-Zenoh mirror; no dashboard or Foxglove
server) on free ports, arms and takes off to 5 m from a pymavlink ground station, then for
`--seconds` of wall time reads the autopilot's own clock (ATTITUDE.time_boot_ms, the simulated time
it has stepped through) in 1 s windows. The figure is the median window's ratio of simulated to
wall time, with the machine's load average printed beside it (the machine is shared), and the
physics server's frame timed alone just before and after (`frame_alone_us`): the host's speed in
that minute, which moves the figure as much as any change to the code.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/full_stack.py [--seconds 20] [--speed 0]
        [--config FILE] [--links N] [--viewers] [--py-spy DIR] [--json FILE] [--strict]

`--py-spy DIR` samples every child process with py-spy (`--format raw`, collapsed stacks) for the
measured span and prints, per process, the functions with the most samples (self and total); the
raw files stay in DIR. py-spy counts a thread blocked in a system call or waiting for a core as
busy; `--gil` samples only the thread holding the GIL, which is closer to where Python spends CPU.
`--viewers` adds the dashboard and the Foxglove server (on free ports), as a plain `tethersim up`
starts them. `--speed 1 --config examples/winch.toml --links 200` measures a 100 m tether
at real time. `--strict` exits 1 when the floor fails: 10x for --speed 0, 0.98 of --speed otherwise.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "autopilot"))
import host_cpu  # noqa: E402  (beside this script)
from stack_procs import Gcs, free_port_block  # noqa: E402

LOCKSTEP_FLOOR = 10.0
REALTIME_FLOOR = 0.98
FRAME_HZ = 250  # the server's sensor frames (HIL_SENSOR) per simulated second


def up_command(args: argparse.Namespace, config: Path | None) -> tuple[list[str], int]:
    """`tethersim up` on free ports; returns the argv and the port the GCS link sends to."""
    qgc = free_port_block(1, socket.SOCK_DGRAM)
    viewers = (["--dashboard-port", str(free_port_block(1, socket.SOCK_STREAM)),
                "--foxglove-port", str(free_port_block(1, socket.SOCK_STREAM))] if args.viewers
               else ["--no-dashboard", "--no-foxglove"])
    argv = [sys.executable, "-m", "scenarios.cli", "up", "--speed", repr(args.speed), "--seed", "1",
            *viewers,
            "--sim-port", str(free_port_block(1, socket.SOCK_STREAM)),
            "--gcs-port", str(free_port_block(1)), "--qgc-port", str(qgc),
            "--api-port", str(free_port_block(1)), "--mavsdk-port", str(free_port_block(1)),
            "--zenoh", f"tcp/127.0.0.1:{free_port_block(1, socket.SOCK_STREAM)}",
            "--log-dir", str(args.tmp / "logs"), "--status-interval", "5"]
    if config is not None:
        argv += ["--config", str(config)]
    return argv, qgc


def with_links(source: Path | None, links: int, tmp: Path) -> Path:
    """A copy of the configuration `source` (or the defaults) with `links` links of tether."""
    text = source.read_text() if source is not None else ""
    if "[tether]" in text:
        raise SystemExit("--links: the configuration has its own [tether] table; edit it instead")
    out = tmp / "config.toml"
    out.write_text(text + f"\n[tether]\nlinks = {links}\n")
    return out


def frame_alone_us() -> float:
    """The physics server's frame alone (lockstep.py's frame cost: best of its repeats, no socket), in a
    child process: how fast the host is in this minute. Its figure moves with the host (77.6 us at n =
    20 in a fast minute of the tenth session, 150 - 170 us in slow ones), and the stack's with it."""
    code = ("import sys; sys.path.insert(0, 'benchmarks'); import lockstep; "
            "print(lockstep.server_frame_cost('field', frames=250, repeats=6))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    try:
        return float(out.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return math.nan


def children(pid: int) -> list[int]:
    """Direct child processes of `pid` (from /proc), in start order."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            found += [int(p) for p in (task / "children").read_text().split()]
        except OSError:
            pass
    return sorted(found)


def command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return "?"


def process_name(pid: int) -> str:
    argv = command_line(pid).split()
    for word in ("sim", "autopilot", "mirror", "dashboard", "foxglove"):
        if word in argv:
            return word
    return str(pid)


def cpu_times(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of a process, all its threads (from /proc; 0 once it is gone).

    Kept apart because the system share is what the round trip's system calls cost."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return 0.0, 0.0
    tick = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tick, int(fields[12]) / tick


def thread_ticks(pid: int) -> dict[str, int]:
    """CPU clock ticks (user + system) per thread name of a process, threads of one name added up."""
    out: collections.Counter[str] = collections.Counter()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            text = (task / "stat").read_text()
        except OSError:
            continue
        fields = text.rpartition(")")[2].split()
        out[text[text.index("(") + 1:text.rindex(")")]] += int(fields[11]) + int(fields[12])
    return dict(out)


def summarise_raw(path: Path, top: int) -> list[str]:
    """The functions with the most samples in a py-spy raw (collapsed) file: self and total shares."""
    own: collections.Counter[str] = collections.Counter()
    total: collections.Counter[str] = collections.Counter()
    samples = 0
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        n = int(count)
        samples += n
        frames = stack.split(";")
        own[frames[-1]] += n
        for frame in set(frames):
            total[frame] += n
    if not samples:
        return ["  (no samples)"]
    lines = [f"  {samples} samples; self:"]
    lines += [f"    {100 * n / samples:5.1f} %  {f}" for f, n in own.most_common(top)]
    lines.append("  total (inclusive):")
    lines += [f"    {100 * n / samples:5.1f} %  {f}" for f, n in total.most_common(top)]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="wall seconds measured (1 s windows)")
    ap.add_argument("--speed", type=float, default=0.0, help="tethersim up --speed (0: lockstep, flat out)")
    ap.add_argument("--config", type=Path, help="physics server configuration (TOML)")
    ap.add_argument("--links", type=int, help="override tether.links in the configuration")
    ap.add_argument("--settle", type=float, default=3.0, help="wall seconds after take-off before measuring")
    ap.add_argument("--py-spy", type=Path, dest="py_spy", help="profile every child into this directory")
    ap.add_argument("--gil", action="store_true",
                    help="with --py-spy, sample only the thread holding the GIL (Python's CPU, not waits)")
    ap.add_argument("--top", type=int, default=25, help="functions listed per process with --py-spy")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--strict", action="store_true", help="exit 1 unless the floor holds")
    ap.add_argument("--keep", action="store_true", help="keep the run directory (logs of up, children)")
    ap.add_argument("--viewers", action="store_true",
                    help="also the dashboard and the Foxglove server, as a plain `tethersim up` has them "
                         "(each draws every truth sample; the floor is measured without them)")
    args = ap.parse_args(argv)
    args.tmp = Path(tempfile.mkdtemp(prefix="tethersim-full-stack-"))
    config = args.config.resolve() if args.config else None
    if args.links is not None:
        config = with_links(config, args.links, args.tmp)
    cmd, qgc = up_command(args, config)
    reference_before = frame_alone_us()
    load_before = os.getloadavg()
    up = subprocess.Popen(cmd, cwd=ROOT, stdout=open(args.tmp / "up.out", "w"),
                          stderr=open(args.tmp / "up.log", "w"), start_new_session=True)
    gcs = Gcs(qgc)
    spies: list[tuple[str, subprocess.Popen, Path]] = []
    try:
        gcs.connect(timeout=180.0)
        gcs.set_param("MIS_TAKEOFF_ALT", 5.0)
        gcs.take_off(timeout=120.0)
        settle_end = time.monotonic() + args.settle
        while time.monotonic() < settle_end:
            gcs.recv(("ATTITUDE",), timeout=0.5)
        if args.py_spy:
            args.py_spy.mkdir(parents=True, exist_ok=True)
            spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
            for pid in children(up.pid):
                name = process_name(pid)
                out = args.py_spy / f"{name}.raw"
                spies.append((name, subprocess.Popen(
                    [spy, "record", "--pid", str(pid), "--format", "raw", "--rate", "250", "--nonblocking",
                     "--duration", str(math.ceil(args.seconds)), "--output", str(out)]
                    + (["--gil"] if args.gil else []),
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), out))
        windows: list[float] = []
        pids = {process_name(pid): pid for pid in children(up.pid)}
        cpu_start = {name: cpu_times(pid) for name, pid in pids.items()}
        threads_start = {name: thread_ticks(pid) for name, pid in pids.items()}
        gcs_cpu_start = cpu_times(os.getpid())
        machine_start = host_cpu.snapshot()
        first = gcs.recv(("ATTITUDE",), timeout=10.0)
        assert first is not None, "no ATTITUDE from the autopilot"
        mark_wall, mark_sim = time.monotonic(), first.time_boot_ms * 1e-3
        start_wall, start_sim = mark_wall, mark_sim
        end = mark_wall + args.seconds
        while time.monotonic() < end:
            msg = gcs.recv(("ATTITUDE",), timeout=1.0)
            if msg is None:
                continue
            now, sim = time.monotonic(), msg.time_boot_ms * 1e-3
            if now - mark_wall >= 1.0:
                windows.append((sim - mark_sim) / (now - mark_wall))
                mark_wall, mark_sim = now, sim
        overall = (mark_sim - start_sim) / (mark_wall - start_wall)
        frames = (mark_sim - start_sim) * FRAME_HZ
        cpu_end = {name: cpu_times(pid) for name, pid in pids.items()}
        gcs_cpu_end = cpu_times(os.getpid())
        machine = host_cpu.shares(machine_start, host_cpu.snapshot())
        tick_us = 1e6 / os.sysconf("SC_CLK_TCK")
        threads_per_frame_us = {
            name: {thread: (ticks - threads_start[name].get(thread, 0)) * tick_us / frames
                   for thread, ticks in thread_ticks(pid).items()} for name, pid in pids.items()}
        system_per_frame_us = {name: 1e6 * (cpu_end[name][1] - cpu_start[name][1]) / frames for name in pids}
        cpu_per_frame_us = {name: 1e6 * (sum(cpu_end[name]) - sum(cpu_start[name])) / frames for name in pids}
        gcs_cpu_per_frame_us = 1e6 * (sum(gcs_cpu_end) - sum(gcs_cpu_start)) / frames
        altitude = gcs.position().relative_alt * 1e-3
    finally:
        gcs.close()
        for _, spy_proc, _ in spies:
            try:
                spy_proc.wait(timeout=args.seconds + 60)
            except subprocess.TimeoutExpired:
                spy_proc.kill()
        up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
    load_after = os.getloadavg()
    reference_after = frame_alone_us()
    median = statistics.median(windows) if windows else math.nan
    floor = LOCKSTEP_FLOOR if args.speed == 0 else REALTIME_FLOOR * args.speed
    passed = median >= floor
    what = f"{args.links or 'default'} links" + (f", {args.config}" if args.config else "")
    print(f"tethersim up --speed {args.speed:g} ({what}), hovering at {altitude:.2f} m above home; "
          f"{os.cpu_count()} CPUs, load average {load_before[0]:.2f} before, {load_after[0]:.2f} after")
    print(f"  autopilot clock / wall: median of {len(windows)} 1 s windows {median:.2f}x "
          f"(min {min(windows, default=math.nan):.2f}, max {max(windows, default=math.nan):.2f}), "
          f"over the run {overall:.2f}x")
    print(f"  the host in this minute: the server's frame alone (n = 20, no socket) "
          f"{reference_before:.1f} us before, {reference_after:.1f} us after; at 10x a round trip has 400 us")
    if steal := host_cpu.describe(machine):
        print(f"  {steal}")
    print("  CPU per sensor frame (user + system, all threads): " + ", ".join(
        f"{name} {us:.0f} us" for name, us in cpu_per_frame_us.items())
        + f"; together {sum(cpu_per_frame_us.values()):.0f} us, which alone would allow "
        f"{1e6 / FRAME_HZ / max(1e-9, sum(cpu_per_frame_us.values())) * (os.cpu_count() or 1):.1f}x on "
        f"{os.cpu_count()} CPUs (serial round trip: "
        f"{1e6 / FRAME_HZ / max(1e-9, sum(cpu_per_frame_us.values())):.1f}x)")
    print(f"  the ground station (this script's pymavlink reader, on the same CPUs): "
          f"{gcs_cpu_per_frame_us:.0f} us a frame")
    print("  of which system (kernel: system calls, loopback): " + ", ".join(
        f"{name} {us:.0f} us" for name, us in system_per_frame_us.items()))
    for name, per_thread in threads_per_frame_us.items():
        busiest = sorted(per_thread.items(), key=lambda item: -item[1])[:4]
        print(f"  {name} by thread: " + ", ".join(f"{thread} {us:.0f} us" for thread, us in busiest))
    print(f"  floor {floor:g}x: {'PASS' if passed else 'FAIL'}")
    for name, _, out in spies:
        print(f"py-spy, {name} ({out}):")
        print("\n".join(summarise_raw(out, args.top) if out.exists() else ["  (no output)"]))
    if args.json:
        args.json.write_text(json.dumps({
            "speed": args.speed, "links": args.links, "config": str(args.config) if args.config else None,
            "windows": windows, "median": median, "cpu_per_frame_us": cpu_per_frame_us,
            "system_per_frame_us": system_per_frame_us, "ground_station_per_frame_us": gcs_cpu_per_frame_us,
            "overall": overall, "floor": floor, "passed": passed,
            "load_before": load_before, "load_after": load_after,
            "frame_alone_us": [reference_before, reference_after], "machine_cpu_percent": machine}, indent=2))
    if not args.keep:
        shutil.rmtree(args.tmp, ignore_errors=True)
    else:
        print(f"  kept {args.tmp}")
    return 1 if args.strict and not passed else 0


if __name__ == "__main__":
    sys.exit(main())
