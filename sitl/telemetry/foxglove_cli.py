"""`tethersim telemetry record FILE.mcap` and `tethersim telemetry foxglove`: Zenoh telemetry for Foxglove.

Both subscribe like the other tools (`sitl/telemetry/cli.py`) and hand each sample to the same
`FoxgloveChannels`: one attached to an MCAP writer, the other to the Foxglove SDK's WebSocket server.
The SDK is imported only when one of them runs, so the other tools start as fast as before.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TextIO

from sitl.telemetry import cli

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def record_mcap(args: argparse.Namespace, out: TextIO) -> int:
    """Like the JSON Lines recording, in MCAP with Foxglove schemas (sitl/telemetry/foxglove_messages.py)."""
    from sitl.telemetry.foxglove_sink import open_mcap_file, unix_ns

    path = Path(args.file)
    if args.append:
        raise SystemExit(
            f"error: {path}: MCAP files cannot be appended to; record to a new file or use --force"
        )
    if path.exists() and not args.force:
        raise SystemExit(f"error: {path} exists; use --force to replace it")
    if not path.parent.is_dir():
        raise SystemExit(f"error: directory {path.parent} does not exist")
    received = 0
    with cli.zenoh_session(args) as session, cli.sample_queue(session, args.key_expr) as samples:
        try:
            channels, writer = open_mcap_file(path, overwrite=args.force)
        except (OSError, RuntimeError) as exc:
            raise SystemExit(f"error: cannot write {path}: {exc}") from None
        print(f"recording {args.key_expr} to {path} as MCAP (Ctrl-C to stop)", file=sys.stderr)
        try:
            until = cli._deadline(args.duration)
            try:
                while args.count is None or received < args.count:
                    item = cli._next(samples, until)
                    if item is None:
                        break
                    t, key, payload = item
                    channels.log_sample(key, payload, unix_ns(t))
                    received += 1
            except KeyboardInterrupt:
                pass
            while not samples.empty() and (args.count is None or received < args.count):
                t, key, payload = samples.get_nowait()  # what had arrived before the stop
                channels.log_sample(key, payload, unix_ns(t))
                received += 1
        finally:
            finished = _close(writer, path)
    if not finished:
        return 1
    print(
        f"recorded {received} samples ({channels.messages} messages on {len(channels.topics)} channels, "
        f"{channels.skipped} not JSON) to {path}",
        file=sys.stderr,
    )
    return 0


def _close(writer, path: Path) -> bool:
    """Finish the file; a full disk is an error message, and what was written before it stays readable."""
    try:
        writer.close()
    except OSError as exc:
        print(f"error: could not finish {path}: {exc}", file=sys.stderr)
        return False
    return True


def serve(args: argparse.Namespace, out: TextIO) -> int:
    """The live Foxglove WebSocket server, fed from Zenoh until Ctrl-C / SIGTERM (or --duration)."""
    from sitl.telemetry.foxglove_sink import start_live_server, unix_ns

    if not 0 <= args.port <= 65535:
        raise SystemExit(f"error: --port must be 0..65535, got {args.port}")
    with cli.zenoh_session(args) as session, cli.sample_queue(session, args.key_expr) as samples:
        try:
            channels, server = start_live_server(args.host, args.port)
        except (OSError, RuntimeError) as exc:
            raise SystemExit(f"error: cannot serve Foxglove on {args.host}:{args.port}: {exc}") from None
        print(
            f"Foxglove: ws://{args.host}:{server.port} (Foxglove: Open connection > Foxglove WebSocket), "
            f"fed by {args.key_expr}",
            file=out,
            flush=True,
        )
        try:
            until = cli._deadline(args.duration)
            while (item := cli._next(samples, until)) is not None:
                t, key, payload = item
                channels.log_sample(key, payload, unix_ns(t))
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
    return 0


def add_foxglove_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "foxglove", help="serve the telemetry live to Foxglove (WebSocket, ws://127.0.0.1:8765)"
    )
    p.add_argument(
        "--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST}: loopback only)"
    )
    p.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help=f"WebSocket port (default {DEFAULT_PORT}; 0: any)"
    )
    p.add_argument(
        "--key-expr",
        default=cli.ALL_KEYS,
        type=cli.key_expression,
        help=f"what to serve (default {cli.ALL_KEYS})",
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(func=serve)
    return p
