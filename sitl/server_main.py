"""`tethersim sim`: the physics server's command line (and `tethersim sim inject ...` for faults)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

from sitl import config as config_module
from sitl import fleet
from sitl.config import ConfigError, SimConfig

log = logging.getLogger("sitl.server_main")

PROTOCOLS = ("hil", "ardupilot-json")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tethersim sim",
        description="Physics server: steps the tethered multicopter and serves the PX4 simulator protocol "
        "(MAVLink 2 over TCP) to one autopilot, or ArduPilot's JSON SITL (--protocol ardupilot-json, "
        "UDP); truth on Zenoh. "
        "`tethersim sim inject --help` injects faults into a running server.",
    )
    parser.add_argument("--config", type=Path, help="TOML configuration file (keys over the preset)")
    parser.add_argument("--preset", choices=config_module.PRESETS, help="base configuration (default: field)")
    parser.add_argument(
        "--print-config", action="store_true", help="print the configuration as TOML and exit"
    )
    parser.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default="hil",
        help="'hil': PX4's simulator protocol on TCP (default); "
        "'ardupilot-json': ArduPilot's JSON SITL backend on UDP",
    )
    parser.add_argument("--host", help="address to listen on for the autopilot (default 127.0.0.1)")
    parser.add_argument(
        "--port", type=int, help="port for the autopilot (default TCP 4560; UDP 9002 with ardupilot-json)"
    )
    lock = parser.add_mutually_exclusive_group()
    lock.add_argument(
        "--lockstep",
        dest="lockstep",
        action="store_const",
        const="on",
        help="lockstep even if the autopilot does not ask for it",
    )
    lock.add_argument(
        "--no-lockstep",
        dest="lockstep",
        action="store_const",
        const="off",
        help="real time even if the autopilot asks for lockstep",
    )
    parser.add_argument(
        "--speed",
        type=float,
        help="pace at this multiple of real time; 0 = as fast as the lockstep autopilot answers (default 1)",
    )
    parser.add_argument("--seed", type=int, help="seed of every random source (default 0)")
    parser.add_argument(
        "--utc-start",
        metavar="ISO8601",
        help="UTC at simulation time 0, e.g. 2026-06-01T12:00:00Z (HIL_GPS time; default: the wall clock)",
    )
    parser.add_argument("--noise-free", action="store_true", help="exact sensors: no noise, bias or drift")
    parser.add_argument("--vehicle", help="vehicle name in the Zenoh keys (default drone1)")
    parser.add_argument(
        "--home-offset",
        type=float,
        nargs=2,
        metavar=("NORTH", "EAST"),
        help="m: this vehicle's home lies that far from the configured home, and samples the shared "
        "turbulence there (several vehicles; tethersim up --vehicles sets it)",
    )
    parser.add_argument(
        "--instance",
        type=int,
        default=0,
        help="fleet instance, as PX4's -i: sensor noise of its own from the same seed (default 0)",
    )
    parser.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--zenoh-connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to (repeatable)",
    )
    parser.add_argument("--zenoh-mode", choices=config_module.ZENOH_MODES, help="Zenoh session mode")
    parser.add_argument(
        "--zenoh-config", help="Zenoh JSON5 configuration file (replaces the other Zenoh options)"
    )
    parser.add_argument(
        "--autopilot-gcs",
        metavar="HOST:PORT",
        help="the autopilot's GCS-link UDP port: the ground hardware (winch, moving base) reports there "
        "too (ground_link.autopilot_address; tethersim up sets it)",
    )
    parser.add_argument("--no-zenoh", action="store_true", help="no Zenoh session (no truth, no commands)")
    parser.add_argument("--run-dir", help="directory for run files (default runs/sim)")
    parser.add_argument(
        "--divergence-log",
        type=Path,
        help="where to keep the last second of truth if the "
        "state diverges (default RUN_DIR/divergence.jsonl)",
    )
    parser.add_argument("--summary", type=Path, help="write a JSON summary (pacing, counters) here on exit")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        metavar="PRIO",
        help="run the frame loop with SCHED_FIFO priority PRIO (1..99; Linux, privileged)",
    )
    parser.add_argument("--duration", type=float, help="stop after this many seconds of simulation time")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return parser


def apply_arguments(config: SimConfig, args: argparse.Namespace) -> SimConfig:
    """The configuration with the command line's overrides (the command line wins over the file)."""
    link, zenoh, log_cfg, sensors = config.link, config.zenoh, config.log, config.sensors
    if args.host is not None:
        link = dataclasses.replace(link, host=args.host)
    if args.port is not None:
        link = dataclasses.replace(link, port=args.port)
    elif getattr(args, "protocol", "hil") == "ardupilot-json" and link.port == 4560:
        from sitl.ardupilot_json import DEFAULT_PORT

        link = dataclasses.replace(link, port=DEFAULT_PORT)
    if args.lockstep is not None:
        link = dataclasses.replace(link, lockstep=args.lockstep)
    if args.speed is not None:
        link = dataclasses.replace(link, speed=args.speed)
    if args.zenoh_listen:
        zenoh = dataclasses.replace(zenoh, listen=tuple(args.zenoh_listen))
    if args.zenoh_connect:
        zenoh = dataclasses.replace(zenoh, connect=tuple(args.zenoh_connect))
    if args.zenoh_mode:
        zenoh = dataclasses.replace(zenoh, mode=args.zenoh_mode)
    if args.zenoh_config:
        zenoh = dataclasses.replace(zenoh, config_file=args.zenoh_config)
    if args.no_zenoh:
        zenoh = dataclasses.replace(zenoh, enabled=False)
    if args.run_dir:
        log_cfg = dataclasses.replace(log_cfg, run_dir=args.run_dir)
    if args.noise_free:
        sensors = dataclasses.replace(sensors, noise_free=True)
    if args.utc_start is not None:
        sensors = dataclasses.replace(sensors, gps=dataclasses.replace(sensors.gps, utc_start=args.utc_start))
    ground = config.ground_link
    if getattr(args, "autopilot_gcs", None):
        ground = dataclasses.replace(ground, autopilot_address=args.autopilot_gcs)
    rates = config.rates
    if args.realtime_priority is not None:
        rates = dataclasses.replace(rates, realtime_priority=args.realtime_priority)
    changes = {"link": link, "zenoh": zenoh, "log": log_cfg, "sensors": sensors, "rates": rates,
               "ground_link": ground}
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.vehicle is not None:
        changes["vehicle_name"] = args.vehicle
    config = dataclasses.replace(config, **changes)
    config_module.validate(config, "command line")
    if args.home_offset is not None or args.instance:
        north, east = args.home_offset if args.home_offset is not None else (0.0, 0.0)
        config = fleet.place(config, north, east, args.instance)
    return config


def main(argv: list[str]) -> int:
    argv = list(argv)
    if argv and argv[0] == "inject":
        from sitl import fault_cli

        return fault_cli.main(argv[1:])
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        config = config_module.load(args.config, args.preset)
        config = apply_arguments(config, args)
    except ConfigError as exc:
        print(f"tethersim sim: configuration error: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        sys.stdout.write(config_module.to_toml(config))
        return 0
    if args.duration is not None and args.duration <= 0:
        print("tethersim sim: --duration must be > 0", file=sys.stderr)
        return 2

    from sitl.server import SimulationServer  # after parsing: --help and --print-config stay fast
    from vehicle_model import SimulationDiverged

    server_class = SimulationServer
    if args.protocol == "ardupilot-json":
        from sitl.ardupilot_server import ArduPilotJsonServer

        server_class = ArduPilotJsonServer
    try:
        server = server_class(config, divergence_log=args.divergence_log, summary_path=args.summary)
    except SimulationDiverged as exc:  # the world cannot even come to rest: say so, start nothing
        print(
            f"tethersim sim: the initial state diverges while settling ({exc}); check the configuration",
            file=sys.stderr,
        )
        return 2
    except ValueError as exc:  # vehicle_model (or the magnetic model's dates) rejects the configuration
        print(f"tethersim sim: configuration error: {exc}", file=sys.stderr)
        return 2
    try:
        server.open()
    except Exception as exc:  # a port in use, a bad Zenoh endpoint: say which, and stop cleanly
        print(f"tethersim sim: cannot start: {exc}", file=sys.stderr)
        server.close()
        return 2
    server.install_signal_handlers()
    return server.run(args.duration)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
