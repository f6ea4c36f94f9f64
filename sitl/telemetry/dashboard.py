"""`tethersim dashboard`: a live web page fed only by Zenoh (http://127.0.0.1:8050 by default).

A small aiohttp server: one Zenoh session subscribes to `tethersim/*/truth/state` and the MAVLink
messages the page reads (`tethersim/*/mavlink/<NAME>`, USED_MESSAGES), a ticker turns the latest
samples into one frame per vehicle at `--rate` Hz (sitl.telemetry.dashboard_frame), and a websocket
pushes the frames to a hand-written page that draws them with plotly.js (served from the `plotly`
Python package: nothing is fetched from the internet).

The Zenoh session outlives the stack it listens to: when the physics server or the mirror restart,
Zenoh reconnects by itself and the frames resume; the page reconnects its websocket if the
dashboard itself restarts. The last 60 s of frames are kept so a freshly opened page is full at once.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import zenoh

from sitl import json_text
from sitl.telemetry.cli import add_zenoh_arguments, open_from_args
from sitl.telemetry.dashboard_frame import FrameBuilder

try:
    from aiohttp import WSMsgType, web
except ModuleNotFoundError as exc:  # the optional extra is missing
    raise SystemExit("tethersim dashboard needs the 'dashboard' extra: pip install 'tethersim[dashboard]' "
                     f"({exc})") from None

log = logging.getLogger("sitl.telemetry.dashboard")
SEND_TIMEOUT_S = 1.0  # a page that takes no frame for this long is closed (it reconnects)
# aiohttp pings every HEARTBEAT_S without traffic from the page and closes it when no pong comes within
# half of that. 10 s (5 s for the pong) is the likely cause of a live page closed on a loaded 2-core host.
HEARTBEAT_S = 20.0

STATIC_DIR = Path(__file__).with_name("dashboard_static")
WINDOW_S = 60.0
# Only these MAVLink messages feed the page; the rest are not subscribed to.
USED_MESSAGES = ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED")


def plotly_js_path() -> Path:
    """plotly.min.js as the `plotly` Python package ships it."""
    try:
        path = Path(str(resources.files("plotly") / "package_data" / "plotly.min.js"))
    except ModuleNotFoundError:
        raise SystemExit("tethersim dashboard needs plotly: pip install 'tethersim[dashboard]'") from None
    if not path.is_file():
        raise SystemExit(f"plotly.min.js not found in the plotly package (looked at {path})")
    return path


@dataclass
class _Latest:
    """The newest raw payloads of one vehicle, written by Zenoh threads, read by the ticker."""

    truth: bytes | None = None
    truth_received: float | None = None
    mavlink: dict[str, bytes] = field(default_factory=dict)
    mavlink_received: dict[str, float] = field(default_factory=dict)


class TelemetryStore:
    """Thread-safe latest samples per vehicle; parsing waits for the ticker (10 Hz, not 125 Hz)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._vehicles: dict[str, _Latest] = {}

    def on_sample(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) < 4 or parts[0] != "tethersim":
            return
        vehicle, kind, leaf = parts[1], parts[2], parts[3]
        now = time.time()
        payload = sample.payload.to_bytes()
        with self._lock:
            latest = self._vehicles.setdefault(vehicle, _Latest())
            if kind == "truth" and leaf == "state":
                latest.truth, latest.truth_received = payload, now
            elif kind == "mavlink":
                latest.mavlink[leaf] = payload
                latest.mavlink_received[leaf] = now

    def vehicles(self) -> list[str]:
        with self._lock:
            return sorted(self._vehicles)

    def snapshot(self, vehicle: str) -> tuple[dict | None, float | None, dict[str, dict], dict[str, float]]:
        with self._lock:
            latest = self._vehicles.get(vehicle)
            if latest is None:
                return None, None, {}, {}
            truth_raw, truth_received = latest.truth, latest.truth_received
            mavlink_raw, mavlink_received = dict(latest.mavlink), dict(latest.mavlink_received)
        truth = _parse(truth_raw)
        mavlink = {name: parsed for name, raw in mavlink_raw.items() if (parsed := _parse(raw)) is not None}
        return truth, truth_received, mavlink, mavlink_received


def _parse(raw: bytes | None) -> dict | None:
    if raw is None:
        return None
    try:
        value = json_text.decode(raw)
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


class Dashboard:
    """The frames of every vehicle heard, their 60 s history, and the websocket clients watching them."""

    def __init__(self, store: TelemetryStore, rate_hz: float, default_vehicle: str | None) -> None:
        self.store = store
        self.rate_hz = rate_hz
        self.default_vehicle = default_vehicle
        self.builders: dict[str, FrameBuilder] = {}
        self.history: dict[str, deque[dict]] = {}
        self.latest: dict[str, dict] = {}
        self.clients: dict[web.WebSocketResponse, str | None] = {}
        self._closing: set[asyncio.Future] = set()  # closes of stalled pages under way

    def tick(self, now: float) -> None:
        for vehicle in self.store.vehicles():
            builder = self.builders.setdefault(vehicle, FrameBuilder(vehicle))
            frame = builder.build(now, *self.store.snapshot(vehicle))
            frame["vehicles"] = self.store.vehicles()
            self.latest[vehicle] = frame
            history = self.history.setdefault(vehicle, deque(maxlen=int(WINDOW_S * self.rate_hz) + 1))
            history.append({k: v for k, v in frame.items() if k not in ("nodes", "vehicles")})

    def vehicle_for(self, requested: str | None) -> str | None:
        vehicles = self.store.vehicles()
        for choice in (requested, self.default_vehicle):
            if choice:
                return choice
        return vehicles[0] if vehicles else None

    async def push(self) -> None:
        for ws, requested in list(self.clients.items()):
            vehicle = self.vehicle_for(requested)
            frame = self.latest.get(vehicle) if vehicle else None
            message = {"type": "frame", "frame": frame} if frame else \
                {"type": "waiting", "vehicles": self.store.vehicles(), "vehicle": vehicle}
            try:
                await asyncio.wait_for(ws.send_str(json.dumps(message)), timeout=SEND_TIMEOUT_S)
            except (ConnectionError, asyncio.TimeoutError, RuntimeError) as exc:
                # A page that took no frame for a second is closed, not just left out: it then
                # reconnects by itself and starts again from the history (left out, it stayed open
                # and showed "no data" for good).
                self.clients.pop(ws, None)
                if not ws.closed:
                    log.warning("page not taking frames (%s); closing it, it will reconnect",
                                type(exc).__name__)
                    self._closing.add(asyncio.ensure_future(ws.close()))
        self._closing = {task for task in self._closing if not task.done()}

    async def run_ticker(self) -> None:
        period = 1.0 / self.rate_hz
        next_tick = time.monotonic()
        while True:
            self.tick(time.time())
            await self.push()
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < -period:  # fell behind (a slow machine): skip ticks rather than burst
                next_tick = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    # ------------------------------------------------------------------ HTTP
    async def websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=HEARTBEAT_S)
        await ws.prepare(request)
        requested = request.query.get("vehicle") or None
        vehicle = self.vehicle_for(requested)
        history = list(self.history.get(vehicle, ())) if vehicle else []
        await ws.send_str(json.dumps({"type": "history", "vehicle": vehicle, "window_s": WINDOW_S,
                                      "rate_hz": self.rate_hz, "frames": history}))
        self.clients[ws] = requested
        async for message in ws:  # the page may switch vehicles: {"vehicle": "NAME"}
            if message.type == WSMsgType.TEXT:
                with contextlib.suppress(ValueError, AttributeError):
                    choice = json.loads(message.data).get("vehicle")
                    if isinstance(choice, str) and choice:
                        self.clients[ws] = choice
                        frames = list(self.history.get(choice, ()))
                        await ws.send_str(json.dumps({"type": "history", "vehicle": choice,
                                                      "window_s": WINDOW_S, "rate_hz": self.rate_hz,
                                                      "frames": frames}))
        self.clients.pop(ws, None)
        log.info("page disconnected (close code %s%s)", ws.close_code,
                 f", {ws.exception()!r}" if ws.exception() else "")
        return ws

    async def frame(self, request: web.Request) -> web.Response:
        vehicle = self.vehicle_for(request.query.get("vehicle"))
        frame = self.latest.get(vehicle) if vehicle else None
        if frame is None:
            return web.json_response({"error": "no data yet", "vehicles": self.store.vehicles()}, status=503)
        return web.json_response(frame)


def build_app(dashboard: Dashboard) -> web.Application:
    app = web.Application()
    plotly_js = plotly_js_path()

    async def index(_: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def plotly(_: web.Request) -> web.FileResponse:
        return web.FileResponse(plotly_js, headers={"Cache-Control": "max-age=86400"})

    async def no_icon(_: web.Request) -> web.Response:
        return web.Response(status=204)

    app.router.add_get("/", index)
    app.router.add_get("/favicon.ico", no_icon)
    app.router.add_get("/plotly.min.js", plotly)
    app.router.add_get("/ws", dashboard.websocket)
    app.router.add_get("/api/frame", dashboard.frame)
    app.router.add_static("/static/", STATIC_DIR)
    return app


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tethersim dashboard", description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback)")
    parser.add_argument("--port", type=int, default=8050, help="HTTP port (default 8050)")
    parser.add_argument("--vehicle", help="vehicle shown first (default: the first one heard)")
    parser.add_argument("--rate", type=float, default=10.0,
                        help="frames per second pushed to pages (default 10)")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    add_zenoh_arguments(parser)
    return parser


async def serve(args: argparse.Namespace, session: zenoh.Session) -> None:
    store = TelemetryStore()
    # Every vehicle, whatever --vehicle says: it is only the one shown first, and the page lists them all.
    # Only the messages the page reads: the mirror republishes the whole stream, and each sample taken
    # is a Python callback on Zenoh's thread (the unread ones were a quarter of this process's CPU).
    keys = ["tethersim/*/truth/state", *(f"tethersim/*/mavlink/{name}" for name in USED_MESSAGES)]
    subscribers = [session.declare_subscriber(key, store.on_sample) for key in keys]
    dashboard = Dashboard(store, args.rate, args.vehicle)
    runner = web.AppRunner(build_app(dashboard), access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, args.host, args.port)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        raise SystemExit(f"error: cannot serve on {args.host}:{args.port}: {exc.strerror or exc}") from None
    host, port = runner.addresses[0][:2] if runner.addresses else (args.host, args.port)
    print(f"tethersim dashboard on http://{host}:{port}/", flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(signum, stop.set)
    ticker = asyncio.create_task(dashboard.run_ticker())
    try:
        await stop.wait()
    finally:
        ticker.cancel()
        for ws in list(dashboard.clients):
            with contextlib.suppress(Exception):
                await ws.close()
        await runner.cleanup()
        for subscriber in subscribers:
            subscriber.undeclare()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.rate <= 0 or args.rate > 60:
        raise SystemExit("error: --rate must be in (0, 60] frames per second")
    if not 0 <= args.port < 65536:
        raise SystemExit("error: --port must be 0..65535 (0: any free port)")
    plotly_js_path()  # fail before opening anything if the extra is missing
    session = open_from_args(args)
    try:
        asyncio.run(serve(args, session))
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
