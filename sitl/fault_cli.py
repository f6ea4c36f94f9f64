"""Inject a fault into a running physics server over Zenoh: `tethersim sim inject ...` or
`python -m sitl.fault_cli ...`.

The command goes out as a Zenoh query on `tethersim/<vehicle>/command/fault`; the server checks it,
queues it for its next frame and replies whether it was accepted. Exit 0 accepted, 1 rejected,
2 no server answered.

    tethersim sim inject motor 1 --factor 0          motor 1 (PX4 numbering) fails
    tethersim sim inject gps-loss --duration 10
    tethersim sim inject gps-restore
    tethersim sim inject wind 3 0 0                  constant wind to the north, m/s
    tethersim sim inject gust 4 0 0 --duration 2
    tethersim sim inject snag --node 12
    tethersim sim inject break
"""

from __future__ import annotations

import argparse
import json
import sys

from sitl import faults


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tethersim sim inject",
        description="Inject a fault or a wind change into a running physics server.",
    )
    parser.add_argument(
        "--connect",
        default="tcp/127.0.0.1:7447",
        help="Zenoh endpoint of the server (default tcp/127.0.0.1:7447)",
    )
    parser.add_argument("--zenoh-config", help="Zenoh JSON5 configuration file instead of --connect")
    parser.add_argument("--vehicle", default="drone1", help="vehicle name (default drone1)")
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the answer")
    sub = parser.add_subparsers(dest="kind", required=True)
    motor = sub.add_parser("motor", help="scale one motor's thrust (0 = failed, 1 = healthy)")
    motor.add_argument("motor", type=int, help="motor number, 1..k (PX4 numbering)")
    motor.add_argument("--factor", type=float, default=0.0, help="thrust multiplier (default 0)")
    loss = sub.add_parser("gps-loss", help="the GPS loses its fix")
    loss.add_argument(
        "--duration", type=float, help="seconds of simulation time (default: until gps-restore)"
    )
    sub.add_parser("gps-restore", help="end a GPS loss")
    wind = sub.add_parser("wind", help="set the constant wind (NED m/s, where the air moves to)")
    wind.add_argument("mean", type=float, nargs=3, metavar=("NORTH", "EAST", "DOWN"))
    gust = sub.add_parser("gust", help="a 1-cosine gust starting now")
    gust.add_argument("amplitude", type=float, nargs=3, metavar=("NORTH", "EAST", "DOWN"))
    gust.add_argument("--duration", type=float, default=2.0, help="seconds (default 2)")
    snag = sub.add_parser("snag", help="the tether catches: a node is anchored where it is")
    snag.add_argument("--node", type=int, help="node 1..n (default: the far end)")
    sub.add_parser("break", help="the tether breaks at the vehicle")
    return parser


def command_from_args(args: argparse.Namespace) -> faults.Command:
    kind = args.kind
    if kind == "motor":
        data = {"fault": "motor", "motor": args.motor, "factor": args.factor}
    elif kind == "gps-loss":
        data = (
            {"fault": "gps_loss"}
            if args.duration is None
            else {"fault": "gps_loss", "duration_s": args.duration}
        )
    elif kind == "gps-restore":
        data = {"fault": "gps_restore"}
    elif kind == "wind":
        data = {"fault": "wind", "mean": list(args.mean)}
    elif kind == "gust":
        data = {"fault": "gust", "amplitude": list(args.amplitude), "duration_s": args.duration}
    elif kind == "snag":
        data = {"fault": "tether_snag"} if args.node is None else {"fault": "tether_snag", "node": args.node}
    else:
        data = {"fault": "tether_break"}
    return faults.parse(json.dumps(data))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        command = command_from_args(args)
    except ValueError as exc:
        print(f"tethersim sim inject: {exc}", file=sys.stderr)
        return 2

    import zenoh

    from sitl import zenoh_link

    try:
        config = zenoh_link.session_config(
            "peer", connect=[args.connect], config_file=args.zenoh_config or ""
        )
        session = zenoh.open(config)
    except Exception as exc:
        print(f"tethersim sim inject: cannot open a Zenoh session to {args.connect}: {exc}", file=sys.stderr)
        return 2
    key = zenoh_link.command_key(args.vehicle, "fault")
    try:
        answer = zenoh_link.ask_once(session, key, faults.to_json(command), args.timeout)
    finally:
        session.close()
    if answer is not None:
        print(json.dumps(answer))
        return 0 if answer.get("accepted") else 1
    print(f"tethersim sim inject: no physics server answered on {key} via {args.connect}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
