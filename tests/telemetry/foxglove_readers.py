"""Independent readers of what tethersim writes for Foxglove, for the tests.

- MCAP: the `mcap` reader from PyPI; protobuf payloads decoded by `mcap-protobuf-support` from the
  FileDescriptorSet stored in the file, JSON payloads parsed and each validated against the JSON
  Schema stored in the file (by `jsonschema-rs`: the Python `jsonschema` took 7 of the 9 s a sitl
  hover's 58 000 messages took to read). Nothing here imports tethersim's writer.
- Live: a client of the Foxglove WebSocket protocol written from its specification
  (foxglove/ws-protocol, docs/spec.md: subprotocol `foxglove.websocket.v1`, which the Foxglove SDK
  serves as `foxglove.sdk.v1`; serverInfo and advertise
  as JSON text; subscribe; Message Data as binary: opcode 0x01, uint32 subscription id, uint64
  receive time in ns, little-endian, then the payload), decoding protobuf with the schema the
  server advertised.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema_rs
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from websockets.sync.client import connect


class JsonDecoderFactory(McapDecoderFactory):
    """JSON messages, each validated against its channel's JSON Schema as stored in the file."""

    def decoder_for(self, message_encoding: str, schema: Any):
        if message_encoding != "json":
            return None
        validator = None
        if schema is not None and schema.encoding == "jsonschema" and schema.data:
            validator = jsonschema_rs.Draft202012Validator(json.loads(schema.data))

        def decode(data: bytes) -> Any:
            value = json.loads(data)
            if validator is not None:
                validator.validate(value)
            return value

        return decode


@dataclass
class McapContents:
    profile: str
    schemas: dict[str, tuple[str, str]]  # topic -> (schema name, schema encoding)
    encodings: dict[str, str]  # topic -> message encoding
    counts: dict[str, int]  # topic -> messages, from the file's statistics
    messages: dict[str, list[tuple[int, Any]]] = field(
        default_factory=dict
    )  # topic -> (log time ns, decoded)


def read_mcap(path: Path) -> McapContents:
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, f"{path}: no summary section"
        schemas, encodings, counts = {}, {}, {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            schemas[channel.topic] = (schema.name, schema.encoding) if schema else ("", "")
            encodings[channel.topic] = channel.message_encoding
            counts[channel.topic] = summary.statistics.channel_message_counts.get(channel.id, 0)
        messages: dict[str, list[tuple[int, Any]]] = defaultdict(list)
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages[channel.topic].append((message.log_time, decoded))
    return McapContents(header.profile, schemas, encodings, counts, dict(messages))


def protobuf_class(schema_name: str, schema_base64: str) -> type:
    """The message class of `schema_name` built from a base64 FileDescriptorSet (as advertised)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_base64))
    pool = descriptor_pool.DescriptorPool()
    pending = list(files.file)
    while pending:  # dependencies first, whatever order the set lists them in
        progress = False
        for proto in list(pending):
            try:
                pool.Add(proto)
            except TypeError:
                continue
            pending.remove(proto)
            progress = True
        assert progress, f"unresolvable descriptors: {[p.name for p in pending]}"
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


class FoxgloveClient:
    """A Foxglove WebSocket client: serverInfo, advertise, subscribe, binary Message Data."""

    # Offered as the Foxglove app offers them: the SDK's servers select `foxglove.sdk.v1`, the same
    # messages as `foxglove.websocket.v1` under the name the SDK has used since it replaced ws-protocol.
    SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                # Entered by hand (websockets wants connect() as a context manager): closed in close().
                self._connection = connect(
                    url, subprotocols=list(self.SUBPROTOCOLS), open_timeout=5.0, max_size=None
                )
                self.ws = self._connection.__enter__()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}  # id -> advertised channel
        self.received: dict[int, list[tuple[int, bytes]]] = defaultdict(list)  # subscription id -> data
        self._next_subscription = 1

    @property
    def subprotocol(self) -> str | None:
        return self.ws.subprotocol

    def _pump(self, timeout: float) -> None:
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return
        if isinstance(frame, str):
            message = json.loads(frame)
            if message["op"] == "serverInfo":
                self.server_info = message
            elif message["op"] == "advertise":
                for channel in message["channels"]:
                    self.channels[channel["id"]] = channel
            elif message["op"] == "unadvertise":
                for channel_id in message["channelIds"]:
                    self.channels.pop(channel_id, None)
            return
        if frame[0] == 0x01:  # Message Data
            subscription, stamp = struct.unpack_from("<IQ", frame, 1)
            self.received[subscription].append((stamp, bytes(frame[13:])))

    def wait(self, predicate, timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            self._pump(0.2)
        return predicate()

    def channel(self, topic: str, timeout: float) -> dict | None:
        return self.wait(
            lambda: next((c for c in self.channels.values() if c["topic"] == topic), None), timeout
        )

    def subscribe(self, channel_id: int) -> int:
        subscription = self._next_subscription
        self._next_subscription += 1
        self.ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": subscription, "channelId": channel_id}]})
        )
        return subscription

    def messages(self, subscription: int, count: int, timeout: float) -> list[tuple[int, bytes]]:
        self.wait(lambda: len(self.received[subscription]) >= count, timeout)
        return list(self.received[subscription])

    def close(self) -> None:
        self._connection.__exit__(None, None, None)
