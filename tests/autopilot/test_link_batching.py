"""What the autopilot sends in one sensor step (status texts, events, due streams) leaves in one datagram
per address (one write on TCP): the bytes are those of the messages sent one by one, a real pymavlink
client reads every message, and anything sent outside a step still goes at once."""

from __future__ import annotations

import itertools
import os
import random
import socket
import sys
from collections import Counter
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.mavlink_gcs import ONBOARD_RATES, MavlinkGcs
from autopilot_bridge.tcp_link import TcpLink
from autopilot_bridge.udp_link import MAX_DATAGRAM, UdpLink

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sitl"))
from closed_loop import ClosedLoop
from test_mavlink_wire import random_fields

os.environ.setdefault("MAVLINK20", "1")  # before mavutil loads
from pymavlink import mavutil

HOT = (mavlink.MAVLink_attitude_message, mavlink.MAVLink_global_position_int_message)  # mavlink_wire's


def _sink() -> socket.socket:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    return sink


def _datagrams(sink: socket.socket) -> list[bytes]:
    """Every datagram waiting (the sender is this process: all of them are there already)."""
    sink.setblocking(False)
    out = []
    while True:
        try:
            out.append(sink.recv(65536))
        except BlockingIOError:
            return out


def _messages(count: int, seed: int) -> list:
    """Hot streams (framed by mavlink_wire) and others (by pymavlink), mixed."""
    rng = random.Random(seed)
    out = []
    for _ in range(count):
        kind = rng.randrange(4)
        if kind < 2:
            out.append(HOT[kind](*random_fields(HOT[kind], rng)))
        elif kind == 2:
            out.append(mavlink.MAVLink_named_value_float_message(
                rng.randrange(2**32), b"TET_TENS", rng.uniform(-100.0, 100.0)))
        else:
            out.append(mavlink.MAVLink_statustext_message(6, b"text %d" % rng.randrange(10**6)))
    return out


def _packed(messages: list, system: int, first_seq: int) -> list[bytes]:
    """Each message's bytes as pymavlink packs it alone, with the sequence numbers the link gives."""
    reference = mavlink.MAVLink(None, srcSystem=system, srcComponent=1)
    out = []
    for i, msg in enumerate(messages):
        reference.seq = (first_seq + i) % 256
        out.append(msg.pack(reference))
    return out


def _send_held(link: UdpLink | TcpLink, messages: list) -> list[bytes]:
    """Hold the link and send `messages` (not released); their frames as pymavlink packs each alone."""
    frames = _packed(messages, link.mav.srcSystem, link.mav.seq)
    link.hold()
    for msg in messages:
        link.send(msg)
    return frames


def test_held_messages_go_to_each_address_in_datagrams_of_whole_frames() -> None:
    remote, peer = _sink(), _sink()
    link = UdpLink("test", ("127.0.0.1", 0), remote.getsockname(), system_id=3)
    try:
        link.peers[peer.getsockname()] = float("inf")  # a ground station that wrote to the link
        messages = _messages(121, seed=7)
        frames = _packed(messages, 3, link.mav.seq)
        link.send(messages[0])  # not held: at once, alone
        assert _datagrams(remote) == [frames[0]] and _datagrams(peer) == [frames[0]]
        link.hold()
        for msg in messages[1:]:
            link.send(msg)
        early = {sink: _datagrams(sink) for sink in (remote, peer)}  # only datagrams already full
        assert 0 < len(early[remote]) == len(early[peer]) < 15
        link.release()
        for sink in (remote, peer):
            grams = early[sink] + _datagrams(sink)
            assert b"".join(grams) == b"".join(frames[1:])  # the same bytes, in order
            assert all(len(g) <= MAX_DATAGRAM for g in grams)
            parsed = [mavlink.MAVLink(None).parse_buffer(g) for g in grams]  # each one whole frames
            assert sum(len(p) for p in parsed) == 120 and all(p for p in parsed)
            for gram, following in itertools.pairwise(grams):  # a datagram ends only when full
                assert len(gram) + following[1] + 12 > MAX_DATAGRAM
            assert 1 < len(grams) < 20
        assert link.sent == 2 * 121
        link.send(messages[0])  # released: at once again
        assert len(_datagrams(remote)) == 1
        _send_held(link, messages[:3])
        assert _datagrams(remote) == []  # held until the release
        link.release()
        assert len(_datagrams(remote)) == 1
    finally:
        link.close()
        remote.close()
        peer.close()


def test_a_pymavlink_ground_station_reads_every_message_of_a_held_datagram() -> None:
    sink = _sink()
    port = sink.getsockname()[1]
    sink.close()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    link = UdpLink("test", ("127.0.0.1", 0), ("127.0.0.1", port), system_id=3)
    try:
        messages = _messages(60, seed=11)
        frames = _send_held(link, messages)
        link.release()
        assert link.datagrams < 10
        received = []
        while len(received) < len(messages):
            msg = gcs.recv_match(blocking=True, timeout=2.0)
            assert msg is not None, f"{len(received)} of {len(messages)} received"
            received.append(msg)
        assert [bytes(m.get_msgbuf()) for m in received] == frames
    finally:
        link.close()
        gcs.close()


def test_a_held_tcp_link_writes_once_at_the_release() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    accepted, address = server.accept()
    link = TcpLink(accepted, address, system_id=3)
    try:
        frames = _send_held(link, _messages(50, seed=3))
        client.setblocking(False)
        with pytest.raises(BlockingIOError):
            client.recv(65536)
        link.release()
        client.settimeout(2.0)
        data = b""
        while len(data) < len(b"".join(frames)):
            data += client.recv(65536)
        assert data == b"".join(frames)
    finally:
        link.close()
        client.close()
        server.close()


def test_a_hovering_autopilots_streams_go_out_a_datagram_a_step_at_their_rates() -> None:
    """The real MavlinkGcs on a closed loop: 1 s of simulated time, the API link at PX4's onboard
    rates, each step's due streams in one datagram, and every message a pymavlink parser reads."""
    gcs_sink, api_sink = _sink(), _sink()
    gcs_link = UdpLink("gcs", ("127.0.0.1", 0), gcs_sink.getsockname())
    api_link = UdpLink("api", ("127.0.0.1", 0), api_sink.getsockname())
    loop = ClosedLoop()
    gcs = MavlinkGcs(loop.stack, gcs_link, api_link)
    try:
        loop.run(4.0)  # past start-up: the estimate has an origin, so the position streams flow
        _datagrams(api_sink)
        steps_sending = 0
        for _ in range(250):
            loop.step()
            before = api_link.sent
            gcs.tick(loop.stack.last_time_usec)
            steps_sending += api_link.sent > before
        grams = _datagrams(api_sink)
        parser = mavlink.MAVLink(None)
        per_gram = [parser.parse_buffer(g) or [] for g in grams]
        counts = Counter(m.get_type() for messages in per_gram for m in messages)
        for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
            assert abs(counts[name] - ONBOARD_RATES[name]) <= 1, (name, counts)
        assert sum(counts.values()) == api_link.sent
        assert len(grams) == steps_sending < sum(counts.values())  # one datagram for a step's streams
        assert all(len(g) <= MAX_DATAGRAM for g in grams)
        assert _datagrams(gcs_sink)  # the GCS link's normal-rate streams too
    finally:
        gcs_link.close()
        api_link.close()
        gcs_sink.close()
        api_sink.close()
