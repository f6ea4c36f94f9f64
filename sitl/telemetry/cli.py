"""`tethersim telemetry list|echo|get|hz|record|replay|mirror`: the Zenoh key space from a terminal.

Every tool is a Zenoh peer that connects to the well-known endpoint (`--connect`, the physics
server's tcp/127.0.0.1:7447 by default) or follows a Zenoh configuration file (`--config`, e.g. a
client of a router on another machine). Samples arrive on Zenoh threads and are handed to the main
thread through a queue, so Ctrl-C always works and output is never interleaved.
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

import zenoh

from sitl.config import ZenohConfig
from sitl.rates import RateMeter, RateTable
from sitl.telemetry.record import RecordError, decode_payload, parse_line, record_line, rename_vehicle
from sitl.zenoh_link import session_config

log = logging.getLogger("sitl.telemetry")

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
# Tools listen on an ephemeral loopback port so that other peers (told of it by gossip) can reach
# what they publish; the physics server does not route between peers.
DEFAULT_LISTEN = "tcp/127.0.0.1:0"
ALL_KEYS = "tethersim/**"
KNOWN_QUERYABLES = ("tethersim/*/status", "tethersim/*/truth/config")
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


# ---------------------------------------------------------------------------- sessions
def key_expression(text: str) -> str:
    """argparse type: a valid Zenoh key expression, else the reason Zenoh gives (without its source path)."""
    try:
        zenoh.KeyExpr(text)
    except zenoh.ZError as exc:
        reason = str(exc).split(" at /")[0]
        raise argparse.ArgumentTypeError(f"invalid key expression {text!r}: {reason}") from None
    return text


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every Zenoh tool shares (also used by `tethersim dashboard`)."""
    group = parser.add_argument_group("Zenoh")
    group.add_argument("--connect", "--zenoh", dest="connect", action="append", metavar="ENDPOINT",
                       help=f"endpoint to connect to (repeatable; default {DEFAULT_CONNECT})")
    group.add_argument("--listen", action="append", metavar="ENDPOINT",
                       help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN}; 'none' for none)")
    group.add_argument("--config", metavar="FILE",
                       help="a Zenoh JSON5 configuration file (e.g. docs/zenoh-router-client.json5); "
                            "replaces --connect and --listen")


def zenoh_settings(args: argparse.Namespace) -> ZenohConfig:
    """The session the options describe; SystemExit with a clear message for a missing config file."""
    config_file = args.config or ""
    if config_file and not Path(config_file).is_file():
        raise SystemExit(f"error: Zenoh configuration file not found: {config_file}")
    listen = args.listen or [DEFAULT_LISTEN]
    listen = [] if listen == ["none"] else listen
    return ZenohConfig(mode="peer", listen=tuple(listen), connect=tuple(args.connect or [DEFAULT_CONNECT]),
                       multicast_scouting=False, config_file=config_file)


def open_from_args(args: argparse.Namespace) -> zenoh.Session:
    """A peer session; without a config file it retries a lost endpoint every second at most, so that
    tools and dashboards pick a restarted stack up quickly (Zenoh's default backoff grows to 4 s)."""
    settings = zenoh_settings(args)
    try:
        config = session_config(settings.mode, settings.listen, settings.connect, settings.multicast_scouting,
                                settings.config_file)
        if not settings.config_file:
            config.insert_json5("connect/retry", json.dumps(RECONNECT))
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = settings.config_file or ", ".join(settings.connect)
        raise SystemExit(f"error: cannot open a Zenoh session ({where}): {exc}") from None


@contextmanager
def zenoh_session(args: argparse.Namespace) -> Iterator[zenoh.Session]:
    """A session closed on the way out: an unclosed Zenoh session keeps the interpreter from exiting."""
    session = open_from_args(args)
    try:
        yield session
    finally:
        session.close()


@contextmanager
def sample_queue(session: zenoh.Session, key_expr: str) -> Iterator[queue.Queue]:
    """(receive time, key, payload bytes) of every sample on `key_expr`, in arrival order."""
    samples: queue.Queue = queue.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        samples.put((time.time(), str(sample.key_expr), sample.payload.to_bytes()))

    subscriber = session.declare_subscriber(key_expr, on_sample)
    try:
        yield samples
    finally:
        subscriber.undeclare()


def _next(samples: queue.Queue, until: float | None) -> tuple[float, str, bytes] | None:
    """The next sample, or None once `until` (monotonic) has passed."""
    while True:
        wait = 0.2 if until is None else min(0.2, until - time.monotonic())
        if wait <= 0:
            return None
        try:
            return samples.get(timeout=wait)
        except queue.Empty:
            continue


@contextmanager
def _sigterm_as_ctrl_c() -> Iterator[None]:
    """SIGTERM ends a tool as Ctrl-C does, so launchers can stop it cleanly (session closed, file flushed)."""
    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _deadline(duration: float | None) -> float | None:
    return None if duration is None else time.monotonic() + duration


# ---------------------------------------------------------------------------- list
def cmd_list(args: argparse.Namespace, out: TextIO) -> int:
    table = RateTable(window_s=max(args.duration, 0.1))
    sizes: dict[str, int] = {}
    with zenoh_session(args) as session, sample_queue(session, args.key_expr) as samples:
        start = time.monotonic()
        until = start + args.duration
        while (item := _next(samples, until)) is not None:
            _, key, payload = item
            table.add(key, time.monotonic())
            sizes[key] = sizes.get(key, 0) + len(payload)
        queryables = _answering_queryables(session, args.key_expr) if args.queryables else []
    if not table.meters:
        print(f"no samples on {args.key_expr} in {args.duration:g} s", file=out)
    else:
        width = max(len(k) for k in table.meters)
        print(f"{'KEY':<{width}}  {'RATE_HZ':>8}  {'SAMPLES':>7}  {'BYTES':>6}", file=out)
        for key, meter in sorted(table.meters.items()):
            # Over the sampling period, so a 1 Hz message seen twice in 3 s reads about 1 Hz, not 0.
            rate = meter.total / args.duration
            print(f"{key:<{width}}  {rate:8.1f}  {meter.total:7d}  {sizes[key] // meter.total:6d}", file=out)
    for key in queryables:
        print(f"queryable: {key}", file=out)
    return 0


def _answering_queryables(session: zenoh.Session, key_expr: str) -> list[str]:
    """The documented queryables that answer (Zenoh has no listing of queryables, so ask the known ones)."""
    keys: set[str] = set()
    for selector in KNOWN_QUERYABLES:
        if not zenoh.KeyExpr(selector).intersects(zenoh.KeyExpr(key_expr)):
            continue
        for reply in session.get(selector, timeout=1.0):
            if reply.ok is not None:
                keys.add(str(reply.ok.key_expr))
    return sorted(keys)


# ---------------------------------------------------------------------------- echo
def _echo_value(t: float, key: str, payload: bytes, with_key: bool) -> str:
    if with_key:
        return record_line(t, key, payload)
    _, value = decode_payload(payload)
    return json.dumps(value, separators=(",", ":"))


def cmd_echo(args: argparse.Namespace, out: TextIO) -> int:
    printed = 0
    with zenoh_session(args) as session, sample_queue(session, args.key_expr) as samples:
        until = _deadline(args.timeout)
        while args.count is None or printed < args.count:
            item = _next(samples, until)
            if item is None:
                break
            print(_echo_value(*item, with_key=args.with_key), file=out, flush=True)
            printed += 1
    if args.count is not None and printed < args.count:
        print(f"timed out after {printed} of {args.count} samples on {args.key_expr}", file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------------- get
def cmd_get(args: argparse.Namespace, out: TextIO) -> int:
    """Ask the queryables matching a selector: one JSON line per reply (with its key if --with-key)."""
    answered = 0
    with zenoh_session(args) as session:
        time.sleep(args.wait)  # a fresh session learns where the queryables are from its peers first
        for reply in session.get(args.selector, timeout=args.timeout):
            if reply.ok is None:
                print(f"error reply: {reply.err.payload.to_string()}", file=sys.stderr)
                continue
            payload = reply.ok.payload.to_bytes()
            _, value = decode_payload(payload)
            line = {"key": str(reply.ok.key_expr), "payload": value} if args.with_key else value
            print(json.dumps(line, separators=(",", ":")), file=out, flush=True)
            answered += 1
    if not answered:
        print(f"no queryable answered {args.selector}", file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------------- hz
def cmd_hz(args: argparse.Namespace, out: TextIO) -> int:
    meters: dict[str, RateMeter] = {}
    reports = 0
    with zenoh_session(args) as session, sample_queue(session, args.key_expr) as samples:
        next_report = time.monotonic() + args.period
        until = _deadline(args.timeout)
        while args.count is None or reports < args.count:
            item = _next(samples, min(next_report, until) if until else next_report)
            now = time.monotonic()
            if item is not None:
                meters.setdefault(item[1], RateMeter(args.window)).add(now)
                continue
            if until is not None and now >= until:
                break
            next_report += args.period
            if not meters:
                print(f"no samples yet on {args.key_expr}", file=out, flush=True)
                continue
            for key, meter in sorted(meters.items()):
                s = meter.summary(now)
                print(f"{key}: average rate: {s.rate_hz:.3f} Hz  min: {s.min_interval_s:.4f} s  "
                      f"max: {s.max_interval_s:.4f} s  std dev: {s.std_interval_s:.5f} s  "
                      f"window: {s.samples}", file=out, flush=True)
            reports += 1
    return 0 if reports else 1


# ---------------------------------------------------------------------------- record / replay
def cmd_record(args: argparse.Namespace, out: TextIO) -> int:
    path = Path(args.file)
    if path.suffix.lower() == ".mcap":
        from sitl.telemetry.foxglove_cli import record_mcap  # the Foxglove SDK only for this format

        return record_mcap(args, out)
    if path.exists() and not (args.force or args.append):
        raise SystemExit(f"error: {path} exists; use --append to add to it or --force to replace it")
    if not path.parent.is_dir():
        raise SystemExit(f"error: directory {path.parent} does not exist")
    written = 0
    with zenoh_session(args) as session, sample_queue(session, args.key_expr) as samples, \
            path.open("a" if args.append else "w", encoding="utf-8") as f:
        print(f"recording {args.key_expr} to {path} (Ctrl-C to stop)", file=sys.stderr)
        until = _deadline(args.duration)
        last_flush = time.monotonic()
        try:
            while args.count is None or written < args.count:
                item = _next(samples, until)
                if item is None:
                    break
                f.write(record_line(*item) + "\n")
                written += 1
                if time.monotonic() - last_flush > 0.5:
                    f.flush()
                    last_flush = time.monotonic()
        except KeyboardInterrupt:
            pass
        while not samples.empty() and (args.count is None or written < args.count):
            f.write(record_line(*samples.get_nowait()) + "\n")  # what had arrived before the stop
            written += 1
    print(f"recorded {written} samples to {path}", file=sys.stderr)
    return 0


def _read_recording(path: Path) -> list[tuple[float, str, bytes]]:
    samples, bad = [], 0
    with path.open(encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                s = parse_line(line)
            except RecordError as exc:
                bad += 1
                if bad <= 5:
                    log.warning("%s:%d skipped: %s", path, number, exc)
                continue
            samples.append((s.t, s.key, s.payload))
    if bad:
        log.warning("%s: %d malformed lines skipped", path, bad)
    samples.sort(key=lambda s: s[0])
    return samples


def cmd_replay(args: argparse.Namespace, out: TextIO) -> int:
    path = Path(args.file)
    if not path.is_file():
        raise SystemExit(f"error: recording not found: {path}")
    if args.speed < 0:
        raise SystemExit("error: --speed must be >= 0 (0: as fast as possible)")
    samples = _read_recording(path)
    if not samples:
        raise SystemExit(f"error: no samples in {path}")
    published = 0
    renamed = [(t, rename_vehicle(key, args.vehicle), payload) for t, key, payload in samples]
    with zenoh_session(args) as session:
        # Every publisher before the clock starts: declaring one as its key first comes up would hold
        # the samples behind it and then send them in a burst, off the recording's timing.
        publishers: dict[str, Any] = {key: session.declare_publisher(key)
                                      for key in dict.fromkeys(key for _, key, _ in renamed)}
        time.sleep(args.warmup)  # let subscribers' declarations reach us, else the first samples are lost
        for _ in range(args.loop or 1):
            t0, start = renamed[0][0], time.monotonic()
            for t, key, payload in renamed:
                if args.speed > 0:
                    wait = start + (t - t0) / args.speed - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                publishers[key].put(payload)
                published += 1
        for publisher in publishers.values():
            publisher.undeclare()
    print(f"replayed {published} samples from {path}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------- mirror
def cmd_mirror(args: argparse.Namespace, out: TextIO) -> int:
    from sitl.telemetry.mirror import Mirror, MirrorOptions  # pymavlink only for this subcommand

    if args.heartbeat_hz <= 0:
        raise SystemExit("error: --heartbeat-hz must be > 0")
    options = MirrorOptions(mavlink=args.mavlink, vehicle=args.vehicle, system_id=args.system_id,
                            heartbeat_hz=args.heartbeat_hz, baud=args.baud)
    stop = threading.Event()
    with zenoh_session(args) as session:
        mirror = Mirror(session, options)
        try:
            mirror.run(stop)
        except KeyboardInterrupt:
            pass
        finally:
            mirror.close()
    return 0


# ---------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tethersim telemetry", description=__doc__.splitlines()[0])
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("list", help="the keys being published, with their rates")
    p.add_argument("key_expr", nargs="?", default=ALL_KEYS, metavar="KEY_EXPR", type=key_expression)
    p.add_argument("--duration", type=float, default=3.0, help="seconds to sample (default 3)")
    p.add_argument("--no-queryables", dest="queryables", action="store_false",
                   help="do not ask the documented queryables whether they answer")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("echo", help="print each sample as one JSON line (like `ros2 topic echo`)")
    p.add_argument("key_expr", metavar="KEY_EXPR", type=key_expression)
    p.add_argument("--count", "-n", type=int, help="stop after N samples")
    p.add_argument("--timeout", type=float, help="give up after this many seconds")
    p.add_argument("--with-key", action="store_true",
                   help='print {"t","key","payload"} lines (the record format)')
    p.set_defaults(func=cmd_echo)

    p = sub.add_parser("get", help="ask queryables, e.g. tethersim/drone1/status (one JSON a reply)")
    p.add_argument("selector", metavar="SELECTOR", type=key_expression)
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for replies (default 3)")
    p.add_argument("--wait", type=float, default=0.5, help=argparse.SUPPRESS)
    p.add_argument("--with-key", action="store_true", help='print {"key","payload"} lines')
    p.set_defaults(func=cmd_get)

    p = sub.add_parser("hz", help="the rate of a key expression (like `ros2 topic hz`)")
    p.add_argument("key_expr", metavar="KEY_EXPR", type=key_expression)
    p.add_argument("--window", type=float, default=5.0, help="seconds of arrivals averaged (default 5)")
    p.add_argument("--period", type=float, default=1.0, help="seconds between reports (default 1)")
    p.add_argument("--count", "-n", type=int, help="stop after N reports")
    p.add_argument("--timeout", type=float, help="stop after this many seconds")
    p.set_defaults(func=cmd_hz)

    p = sub.add_parser("record", help="write every sample with its key and time to a JSON Lines file "
                                      "(MCAP with Foxglove schemas when FILE ends in .mcap)")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--key-expr", default=ALL_KEYS, type=key_expression,
                   help=f"what to record (default {ALL_KEYS})")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--count", "-n", type=int, help="stop after N samples")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--force", action="store_true", help="replace FILE if it exists")
    mode.add_argument("--append", action="store_true", help="append to FILE if it exists")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="republish a recording with its original timing")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--speed", type=float, default=1.0, help="multiple of real time (0: as fast as possible)")
    p.add_argument("--vehicle", help="publish under tethersim/<VEHICLE>/... instead of the recorded name")
    p.add_argument("--loop", type=int, default=1, help="play the recording N times")
    p.add_argument("--warmup", type=float, default=1.0, help="seconds to wait for subscribers (default 1)")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("mirror", help="mirror a MAVLink vehicle onto tethersim/<vehicle>/mavlink/*")
    p.add_argument("--mavlink", required=True, metavar="CONNECTION",
                   help="pymavlink connection string: udpout:HOST:PORT (the vehicle's GCS port), "
                        "udpin:HOST:PORT, tcp:HOST:PORT or a serial device")
    p.add_argument("--vehicle", help="the <vehicle> of the keys (default: the MAVLink system id)")
    p.add_argument("--system-id", type=int, help="mirror only this MAVLink system")
    p.add_argument("--heartbeat-hz", type=float, default=1.0, help="GCS heartbeat rate (default 1)")
    p.add_argument("--baud", type=int, default=57600, help="serial links only")
    p.set_defaults(func=cmd_mirror)

    from sitl.telemetry.foxglove_cli import add_foxglove_parser

    add_foxglove_parser(sub)

    for name in ("list", "echo", "get", "hz", "record", "replay", "mirror", "foxglove"):
        add_zenoh_arguments(sub.choices[name])
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    for name in ("count", "duration", "timeout"):
        value = getattr(args, name, None)
        if value is not None and value <= 0:
            raise SystemExit(f"error: --{name} must be > 0")
    try:
        with _sigterm_as_ctrl_c():
            return args.func(args, sys.stdout)
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:  # `tethersim telemetry echo ... | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
