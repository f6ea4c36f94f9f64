"""Ports for child processes come from below the kernel's ephemeral range, free, and never one held."""

from __future__ import annotations

import socket

import pytest

from scenarios import ports


@pytest.mark.parametrize("kind", [socket.SOCK_STREAM, socket.SOCK_DGRAM])
def test_a_free_port_is_below_the_ephemeral_range_and_bindable(kind):
    start = ports._ephemeral_start()
    assert start - ports.LOWEST >= 1000, "this machine's ephemeral range leaves room below it"
    for _ in range(20):
        port = ports.free_port(kind)
        assert ports.LOWEST <= port < start
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", port))


def test_a_block_is_consecutive_and_skips_a_held_port(monkeypatch):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        taken = held.getsockname()[1]
        base = ports.free_port_block(3, socket.SOCK_DGRAM)
        assert base < ports._ephemeral_start() - 3
        for i in range(3):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", base + i))
        # the first candidate's block holds the taken port: the next candidate is chosen
        choices = iter([taken - 1, *range(23456, 23656, 2)])
        monkeypatch.setattr(ports, "_ephemeral_start", lambda: 65000)
        monkeypatch.setattr(ports.random, "randrange", lambda low, high: next(choices))
        assert 23456 <= ports.free_port_block(2, socket.SOCK_DGRAM) < 23656


def test_without_room_below_the_range_the_kernel_chooses(monkeypatch, tmp_path):
    real_start = ports._ephemeral_start()
    narrow = tmp_path / "ip_local_port_range"
    narrow.write_text("10000\t65000\n")
    monkeypatch.setattr(ports, "EPHEMERAL_RANGE", narrow)
    assert ports._ephemeral_start() == 10000
    port = ports.free_port(socket.SOCK_STREAM)
    assert port >= real_start  # bound to 0: the kernel's own range
    missing = tmp_path / "none"
    monkeypatch.setattr(ports, "EPHEMERAL_RANGE", missing)
    assert ports._ephemeral_start() == ports.IANA_EPHEMERAL_START
