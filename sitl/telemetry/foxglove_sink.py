"""Foxglove SDK channels fed with converted telemetry: the one writer behind MCAP files and the live server.

A `FoxgloveChannels` owns a Foxglove SDK `Context` and creates a channel the first time a topic
appears (Foxglove's own protobuf schemas for its types, JSON Schema for JSON). Whatever sink is
attached to the context receives the messages: `open_mcap` (a file: `tethersim telemetry record
FILE.mcap`, a scenario's flight.mcap) or `start_server` (the live WebSocket server, `tethersim
telemetry foxglove`). The conversion itself is `sitl/telemetry/foxglove_messages.py`.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import foxglove
from foxglove import channels as fox_channels

from sitl import json_text
from sitl.telemetry.foxglove_messages import SCHEMALESS, Outgoing, sample_messages
from sitl.telemetry.record import decode_payload

UNWATCHED_REFRESH_NS = 1_000_000_000


class FoxgloveChannels:
    """Channels on one Foxglove context, created on first use and kept by topic."""

    def __init__(self, context: foxglove.Context | None = None) -> None:
        self.context = context if context is not None else foxglove.Context()
        self._channels: dict[str, Any] = {}
        self.messages = 0
        self.skipped = 0  # samples that are not JSON objects: nothing to show
        self.unwatched = 0  # samples left unconverted: no sink wanted any of their channels
        self._topics_of: dict[str, list[str]] = {}  # Zenoh key -> the topics its last conversion gave
        self._converted_ns: dict[str, int] = {}  # Zenoh key -> log time of its last conversion

    def _channel(self, item: Outgoing) -> Any:
        channel = self._channels.get(item.topic)
        if channel is not None:
            return channel
        if item.schema is None:  # a Foxglove type: its typed channel carries the protobuf schema
            kind = getattr(fox_channels, f"{type(item.message).__name__}Channel")
            channel = kind(item.topic, context=self.context)
        elif item.schema is SCHEMALESS:
            channel = foxglove.Channel(item.topic, message_encoding="json", context=self.context)
        else:
            schema = foxglove.Schema(name=item.schema.name, encoding="jsonschema", data=item.schema.data)
            channel = foxglove.Channel(
                item.topic, schema=schema, message_encoding="json", context=self.context
            )
        self._channels[item.topic] = channel
        return channel

    def log(self, items: Iterable[Outgoing], log_time_ns: int) -> None:
        for item in items:
            message = item.message
            if isinstance(message, dict):  # strict JSON: a NaN that came in as the literal goes out as null
                message = json_text.encode(message)
            self._channel(item).log(message, log_time=log_time_ns)
            self.messages += 1

    def log_sample(self, key: str, payload: bytes, log_time_ns: int) -> int:
        """Convert and log one Zenoh sample; the number of messages it gave.

        A sample whose channels have no sink (a live server nobody subscribed to; a file is a sink of
        every channel) is not converted: the conversion is a few hundred microseconds of a truth
        sample, on the cores a fast lockstep run needs. Its key is still converted once every
        `UNWATCHED_REFRESH_NS`, so that a topic it starts to give (a tether attached later) is
        advertised and can be subscribed to."""
        topics = self._topics_of.get(key)
        if (topics is not None and not any(self._channels[t].has_sinks() for t in topics)
                and log_time_ns - self._converted_ns.get(key, 0) < UNWATCHED_REFRESH_NS):
            self.unwatched += 1
            return 0
        field, value = decode_payload(payload)
        items = sample_messages(key, value, log_time_ns) if field == "payload" else []
        if not items:
            self.skipped += 1
            return 0
        self.log(items, log_time_ns)
        self._topics_of[key] = [item.topic for item in items]
        self._converted_ns[key] = log_time_ns
        return len(items)

    @property
    def topics(self) -> list[str]:
        return sorted(self._channels)


def unix_ns(t: float | None = None) -> int:
    return int((time.time() if t is None else t) * 1e9)


def open_mcap_file(path: Path, overwrite: bool) -> tuple[FoxgloveChannels, foxglove.mcap.MCAPWriter]:
    """Channels writing to a new MCAP file (zstd chunks, with the summary Foxglove seeks by)."""
    channels = FoxgloveChannels()
    writer = foxglove.open_mcap(path, allow_overwrite=overwrite, context=channels.context)
    return channels, writer


def write_mcap(path: Path, batches: Iterable[tuple[int, list[Outgoing]]]) -> FoxgloveChannels:
    """A whole MCAP file from (log time ns, messages) batches; an existing file is replaced."""
    channels, writer = open_mcap_file(path, overwrite=True)
    try:
        for log_time_ns, items in batches:
            channels.log(items, log_time_ns)
    finally:
        writer.close()
    return channels


def start_live_server(host: str, port: int, name: str = "tethersim") -> tuple[FoxgloveChannels, Any]:
    """Channels served live by the Foxglove SDK's WebSocket server on host:port."""
    channels = FoxgloveChannels()
    server = foxglove.start_server(name=name, host=host, port=port, context=channels.context)
    return channels, server
