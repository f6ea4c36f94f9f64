"""The sitl stack of one scenario run: the physics server and the autopilot as child processes.

Everything `tethersim up` starts, configured from the scenario and on free loopback ports, so
runs (and the test suite) never collide on 4560/14550/7447. The autopilot connects to the server as
it would to `tethersim up`'s; the runner holds the server's frames where its timeline acts
(sitl/frame_hold.py). Configuration files and logs go to OUT/sitl/. `stop()` ends both, politely then
firmly.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from autopilot_bridge.params import ParamTable
from scenarios.ports import free_port
from scenarios.processes import die_with_parent
from sitl import config as sim_config

log = logging.getLogger("scenarios.stack")
TETHERSIM = [sys.executable, "-m", "scenarios.cli"]
STOP_TIMEOUT_S = 5.0
READY_LINE = "listening for the autopilot"  # sitl/server.py logs it once everything is up


@dataclass
class Ports:
    sim: int = field(default_factory=free_port)  # TCP, the physics server listens
    hold: int = field(default_factory=free_port)  # TCP, the server's frame hold: the runner connects
    zenoh: int = field(default_factory=free_port)  # TCP, the physics server's Zenoh listener
    gcs: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))  # UDP, the runner's GCS socket
    autopilot_gcs: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))  # UDP, autopilot side
    api_remote: int = field(default_factory=lambda: free_port(socket.SOCK_DGRAM))  # UDP, nobody listens

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh}"


SCENARIO_UTC_START = "2026-01-01T00:00:00Z"  # within the World Magnetic Model 2025's life (to 2030)


def server_config(
    config: sim_config.SimConfig, ports: Ports, run_dir: Path, speed: float | None, sample_hz: float = 0.0,
    zenoh_connect: tuple[str, ...] = (),
) -> sim_config.SimConfig:
    """The scenario's physics configuration with the runner's link, Zenoh and logging settings.

    Lockstep is forced on, and the server holds frames for the runner (`hold_port`), which gets every
    truth sample over that connection: the time series and the timeline's decisions are built from
    them. Zenoh carries truth at the configuration's rate for anyone else watching.
    """
    link = dataclasses.replace(
        config.link,
        host="127.0.0.1",
        port=ports.sim,
        lockstep="on",
        speed=0.0 if speed is None else float(speed),
        lockstep_timeout_s=30.0,
        hold_port=ports.hold,
    )
    zenoh = dataclasses.replace(
        config.zenoh,
        enabled=True,
        mode="peer",
        listen=(ports.zenoh_endpoint,),
        connect=zenoh_connect,  # a fleet's other servers: one Zenoh network for the run
        multicast_scouting=False,
        config_file="",
    )
    truth_hz = sample_hz if sample_hz > 0 else max(config.rates.truth_hz, 100.0)
    rates = dataclasses.replace(config.rates, truth_hz=truth_hz)
    logs = dataclasses.replace(config.log, run_dir=str(run_dir), divergence_log="")
    # A fixed UTC epoch unless the scenario gives one: the magnetic field and the autopilot's
    # declination follow the date, and a run must not depend on when it was started.
    gps = config.sensors.gps
    if not gps.utc_start:
        gps = dataclasses.replace(gps, utc_start=SCENARIO_UTC_START)
    sensors = dataclasses.replace(config.sensors, gps=gps)
    # The ground hardware (winch, moving base) talks to the runner's ground station (its WINCH_STATUS in
    # flight.tlog) and to the autopilot's GCS link, as the flight controller hears it.
    ground = dataclasses.replace(config.ground_link, host="127.0.0.1", port=0,
                                 gcs_address=f"127.0.0.1:{ports.gcs}",
                                 autopilot_address=f"127.0.0.1:{ports.autopilot_gcs}")
    return dataclasses.replace(config, link=link, zenoh=zenoh, rates=rates, log=logs, sensors=sensors,
                               ground_link=ground)


def params_toml(params: ParamTable) -> str:
    """A [params] table of every value that differs from the autopilot's default."""
    changed = {}
    for i, spec in enumerate(params.specs):
        value = params.value_at(i)
        if value != spec.default:
            changed[spec.name] = int(value) if spec.kind == "INT32" else float(value)
    return tomli_w.dumps({"params": changed})


class Stack:
    """`start_server()`, `start_autopilot()` (in either order: the autopilot retries until the server
    listens); `check_alive()` raises if a child died; `stop()` ends them."""

    def __init__(
        self,
        config: sim_config.SimConfig,
        params: ParamTable,
        out_dir: Path,
        speed: float | None,
        sample_hz: float = 0.0,
        zenoh_connect: tuple[str, ...] = (),
        personality: str = "px4",
    ) -> None:
        self.ports = Ports()
        self.personality = personality
        self.dir = out_dir / "sitl"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.config = server_config(config, self.ports, self.dir, speed, sample_hz, zenoh_connect)
        self.sim_file = self.dir / "sim.toml"
        self.params_file = self.dir / "params.toml"
        self.sim_file.write_text(sim_config.to_toml(self.config), encoding="utf-8")
        self.params_file.write_text(params_toml(params), encoding="utf-8")
        self.processes: list[tuple[str, subprocess.Popen]] = []
        self._logs: list = []

    def _spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        handle = open(self.dir / f"{name}.log", "ab")
        self._logs.append(handle)
        proc = subprocess.Popen(
            argv, stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
            preexec_fn=die_with_parent,
        )  # a Ctrl-C reaches the runner, which stops them; a killed runner takes them along
        self.processes.append((name, proc))
        log.info("started %s (pid %d): %s", name, proc.pid, " ".join(argv))
        return proc

    def start_server(self) -> None:
        self._spawn(
            "sim",
            [
                *TETHERSIM,
                "sim",
                "--config",
                str(self.sim_file),
                "--summary",
                str(self.dir / "sim_summary.json"),
                "--log-level",
                "INFO",
            ],
        )

    def wait_for_server(self, timeout: float = 300.0) -> None:
        """Until the server logs that it listens for the autopilot (its last start-up line: Zenoh is up too).

        Not a probe connection: the server would take it for an autopilot and send it a frame,
        which would advance the simulation before the run starts. The wait is long because the
        first run after an install or a physics change compiles the kernels before it listens (numba,
        cached afterwards), a minute or more on a loaded machine; a server that dies ends it at once.
        """
        deadline = time.monotonic() + timeout
        log_file = self.dir / "sim.log"
        while time.monotonic() < deadline:
            self.check_alive()
            try:
                if READY_LINE in log_file.read_text(encoding="utf-8", errors="replace"):
                    return
            except OSError:
                pass
            time.sleep(0.05)
        raise RuntimeError(
            f"the physics server did not listen on TCP {self.ports.sim} within {timeout:g} s "
            f"(see {self.dir / 'sim.log'})"
        )

    def start_autopilot(self) -> None:
        p = self.ports
        self._spawn(
            "autopilot",
            [
                *TETHERSIM,
                "autopilot",
                "--sim",
                f"127.0.0.1:{p.sim}",
                "--gcs-port",
                str(p.autopilot_gcs),
                "--gcs-remote",
                f"127.0.0.1:{p.gcs}",
                "--api-port",
                "0",
                "--api-remote",
                f"127.0.0.1:{p.api_remote}",
                "--params",
                str(self.params_file),
                "--log-dir",
                str(self.dir / "logs"),
                "--log-level",
                "INFO",
                "--personality",
                self.personality,
                "--tcp-port",
                "0",  # the ArduCopter face's TCP port: any free one, never SITL's 5760
            ],
        )

    def check_alive(self) -> None:
        for name, proc in self.processes:
            code = proc.poll()
            if code is not None:
                raise RuntimeError(f"the {name} exited with code {code} (see {self.dir / (name + '.log')})")

    def stop(self) -> dict[str, int | None]:
        """SIGTERM to each child (autopilot first), SIGKILL after a grace period; their exit codes."""
        for _, proc in reversed(self.processes):
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + STOP_TIMEOUT_S
        codes: dict[str, int | None] = {}
        for name, proc in reversed(self.processes):
            try:
                codes[name] = proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killing it", name, STOP_TIMEOUT_S)
                proc.kill()
                codes[name] = proc.wait()
        for handle in self._logs:
            handle.close()
        self._logs.clear()
        return codes


def wall_limit(sim_seconds: float) -> float:
    """Wall seconds a sitl run may take before it is stopped as hung (lockstep is at least this fast)."""
    return 120.0 + 20.0 * sim_seconds if math.isfinite(sim_seconds) else 3600.0
