"""UdpLink frames its streamed telemetry with mavlink_wire: the datagrams are pymavlink's bytes exactly."""

from __future__ import annotations

import random
import socket
import sys
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.socket_link import HOT_STREAMS
from autopilot_bridge.udp_link import UdpLink
from mavlink_wire import record_class

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sitl"))
from test_mavlink_wire import random_fields


def _pair() -> tuple[UdpLink, socket.socket]:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(2.0)
    link = UdpLink("test", ("127.0.0.1", 0), sink.getsockname(), system_id=3, component_id=1)
    return link, sink


def test_every_hot_stream_goes_out_as_pymavlink_packs_it() -> None:
    """As a pymavlink message object or as its record (how the autopilot builds its streams)."""
    link, sink = _pair()
    reference = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    rng = random.Random(4)
    try:
        for name in HOT_STREAMS:
            cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
            for trial in range(50):
                fields = random_fields(cls, rng, zeros=trial == 0)
                msg = cls(*fields)
                reference.seq = link.mav.seq
                expected = msg.pack(reference)
                link.send(msg)
                assert sink.recv(512) == expected, (name, trial)
                reference.seq = link.mav.seq
                expected = cls(*fields).pack(reference)
                link.send(record_class(cls)(*fields))
                assert sink.recv(512) == expected, (name, trial, "record")
        # and a message that is not hot still goes through pymavlink
        text = mavlink.MAVLink_statustext_message(6, b"hello")
        reference.seq = link.mav.seq
        expected = text.pack(reference)
        link.send(text)
        assert sink.recv(512) == expected
    finally:
        link.close()
        sink.close()


def test_signed_links_fall_back_to_pymavlink() -> None:
    link, sink = _pair()
    key = bytes(range(32))
    link.mav.signing.secret_key = key
    link.mav.signing.sign_outgoing = True
    link.mav.signing.link_id = 1
    try:
        msg = mavlink.MAVLink_attitude_message(1000, 0.1, -0.2, 0.3, 0.0, 0.0, 0.01)
        link.send(msg)
        data = sink.recv(512)
        assert data[2] & mavlink.MAVLINK_IFLAG_SIGNED  # pymavlink signed it
        parser = mavlink.MAVLink(None)
        parser.signing.secret_key = key
        (decoded,) = parser.parse_buffer(data)
        assert decoded.get_type() == "ATTITUDE" and decoded.time_boot_ms == 1000
        link.send(record_class(mavlink.MAVLink_attitude_message)(2000, 0.1, -0.2, 0.3, 0.0, 0.0, 0.01))
        data = sink.recv(512)
        assert data[2] & mavlink.MAVLINK_IFLAG_SIGNED  # a record too
        (decoded,) = parser.parse_buffer(data)
        assert decoded.get_type() == "ATTITUDE" and decoded.time_boot_ms == 2000
    finally:
        link.close()
        sink.close()
