"""Zenoh sessions and the server's keys: open a session from the configuration, publish truth, answer
the config query, take commands. Everything Zenoh-specific in the server goes through here, and the
telemetry tools reuse `open_session` and the key helpers.

Keys (see docs/telemetry.md):
    tethersim/<vehicle>/truth/state     JSON, the physics ground truth, >= 100 Hz of simulation time
    tethersim/<vehicle>/truth/status    JSON, the server's run state, about 5 Hz of wall time
    tethersim/<vehicle>/truth/config    queryable: the running configuration as JSON
    tethersim/<vehicle>/command/fault   put or query with a JSON command (sitl.faults)
    tethersim/<vehicle>/command/wind    the same, "fault" defaults to "wind"
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from sitl import json_text
from sitl.config import ZenohConfig
from sitl.rates import RateMeter
from sitl.truth_status import StatusSchedule

log = logging.getLogger("sitl.zenoh_link")


def truth_key(vehicle: str, leaf: str) -> str:
    return f"tethersim/{vehicle}/truth/{leaf}"


def command_key(vehicle: str, leaf: str) -> str:
    return f"tethersim/{vehicle}/command/{leaf}"


def session_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool = False,
    config_file: str = "",
) -> zenoh.Config:
    """A Zenoh configuration: from `config_file` when given, else from the four explicit settings."""
    if config_file:
        return zenoh.Config.from_file(str(Path(config_file)))
    settings = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": bool(multicast_scouting)}},
    }
    return zenoh.Config.from_json5(json.dumps(settings))


def open_session(config: ZenohConfig) -> zenoh.Session:
    """Open the session the configuration describes; ZError (with the endpoint) if it cannot."""
    return zenoh.open(
        session_config(
            config.mode, config.listen, config.connect, config.multicast_scouting, config.config_file
        )
    )


class TruthChannel:
    """The publishers of truth/state and truth/status (sitl/truth_status.py) and the queryable of
    truth/config."""

    def __init__(self, session: zenoh.Session, vehicle: str, config_json: Callable[[], str]) -> None:
        self._publisher = session.declare_publisher(
            truth_key(vehicle, "state"),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self._status_publisher = session.declare_publisher(
            truth_key(vehicle, "status"),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self._offered = RateMeter(2.0)  # truth/state samples due, for truth/status's rate
        self._schedule = StatusSchedule()
        # Whether any subscriber (here or across the network) matches truth/state: a sample nobody
        # receives is not built. The listener first, then the present state, so no change is missed.
        self._matching = self._publisher.declare_matching_listener(self._on_matching)
        self.wanted = bool(self._publisher.matching_status.matching)
        self._config_json = config_json
        self._config_key = truth_key(vehicle, "config")
        self._queryable = session.declare_queryable(self._config_key, self._answer_config)

    def publish(self, payload: bytes | str | Callable[[], bytes], state: object = None,
                status: Callable[[float], dict] | None = None) -> None:
        """A truth/state sample (`payload()` builds it, only while a subscriber matches); beside it,
        when due, the truth/status `status(truth_rate_hz)` builds (due by `truth_status.StatusSchedule`:
        a few times a second, and whenever `state` changed), whether or not anyone takes the truth."""
        if self.wanted:
            self._publisher.put(payload() if callable(payload) else payload)
        now = time.monotonic()
        self._offered.add(now)
        if status is not None and self._schedule.due(now, state):
            self._status_publisher.put(json_text.encode(status(self._offered.rate(now))))

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:  # on a Zenoh thread: one assignment
        self.wanted = bool(status.matching)

    def _answer_config(self, query: zenoh.Query) -> None:
        try:
            # Reply on our own key, not the query's: a query on tethersim/*/truth/config must learn
            # which vehicle answered.
            query.reply(self._config_key, self._config_json(), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:  # a consumer that went away must not disturb the server
            log.warning("could not answer a config query: %s", exc)

    def close(self) -> None:
        for entity in (self._queryable, self._matching, self._publisher, self._status_publisher):
            try:
                entity.undeclare()
            except Exception:  # pragma: no cover - already closed with the session
                pass


class CommandChannel:
    """Commands arrive as puts (subscriber) or queries (queryable, which replies with the verdict).

    `handle(leaf, payload)` runs on a Zenoh thread and returns (accepted, text); it must only check
    and enqueue, never touch the simulation.
    """

    def __init__(
        self, session: zenoh.Session, vehicle: str, handle: Callable[[str, bytes], tuple[bool, str]]
    ) -> None:
        self._prefix = f"tethersim/{vehicle}/command/"
        self._handle = handle
        self._subscriber = session.declare_subscriber(f"{self._prefix}**", self._on_put)
        self._queryable = session.declare_queryable(f"{self._prefix}**", self._on_query)

    def _leaf(self, key: object) -> str:
        return str(key)[len(self._prefix) :]

    def _on_put(self, sample: zenoh.Sample) -> None:
        accepted, text = self._handle(self._leaf(sample.key_expr), sample.payload.to_bytes())
        if not accepted:
            log.warning("rejected command on %s: %s", sample.key_expr, text)

    def _on_query(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        accepted, text = self._handle(self._leaf(query.key_expr), payload)
        try:
            query.reply(
                query.key_expr,
                json.dumps({"accepted": accepted, "message": text}),
                encoding=zenoh.Encoding.APPLICATION_JSON,
            )
        except Exception as exc:  # pragma: no cover - the asker went away
            log.warning("could not answer a command query: %s", exc)

    def close(self) -> None:
        for entity in (self._queryable, self._subscriber):
            try:
                entity.undeclare()
            except Exception:  # pragma: no cover
                pass


def wait_for_peer(session: zenoh.Session, timeout: float) -> bool:
    """Wait until the session is connected to a peer or router (a fresh session needs a moment)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        info = session.info
        if list(info.peers_zid()) or list(info.routers_zid()):
            return True
        time.sleep(0.02)
    return False


def ask_once(session: zenoh.Session, key: str, payload: str, timeout: float) -> dict | None:
    """Send one query and return the first JSON answer, or None if nobody answered within `timeout`.

    The query goes out once (a command must not be applied twice), after the session has met a peer:
    a query sent before the connection is up reaches nobody.
    """
    deadline = time.monotonic() + timeout
    wait_for_peer(session, timeout)
    # Declarations travel after the connection: give the server's queryable a moment to be known here.
    time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    remaining = max(0.1, deadline - time.monotonic())
    for reply in session.get(key, payload=payload, timeout=remaining):
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return {"accepted": False, "message": "unreadable answer"}
    return None
