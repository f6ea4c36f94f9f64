"""The default ports' lock (tests/default_ports.py) waits for a stale server and names a port that stays
taken; on the real defaults it would wait for another test's stack, so these use stand-in ports."""

from __future__ import annotations

import socket
import threading
import time

import default_ports
import pytest
from default_ports import DefaultPorts

from scenarios.ports import free_port


def test_waits_until_a_stale_tcp_server_is_gone(monkeypatch):
    port = free_port(socket.SOCK_STREAM)
    server = socket.create_server(("127.0.0.1", port))
    monkeypatch.setattr(default_ports, "DEFAULT_TCP_PORTS", (port,))
    monkeypatch.setattr(default_ports, "DEFAULT_UDP_PORTS", ())
    threading.Timer(1.0, server.close).start()  # the stale server ends a second later
    started = time.monotonic()
    with DefaultPorts(timeout=20.0):
        waited = time.monotonic() - started
        assert default_ports.busy_ports() == []
    assert waited >= 0.9


@pytest.mark.parametrize("kind", ["tcp", "udp"])
def test_a_port_that_stays_taken_is_named_and_the_lock_let_go(monkeypatch, kind):
    sock_kind = socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM
    port = free_port(sock_kind)
    holder = socket.socket(socket.AF_INET, sock_kind)
    holder.bind(("127.0.0.1", port))
    if kind == "tcp":
        holder.listen()
    monkeypatch.setattr(default_ports, "DEFAULT_TCP_PORTS", (port,) if kind == "tcp" else ())
    monkeypatch.setattr(default_ports, "DEFAULT_UDP_PORTS", (port,) if kind == "udp" else ())
    try:
        with pytest.raises(RuntimeError, match=f"{kind}/{port}"), DefaultPorts(timeout=0.5):
            pass
    finally:
        holder.close()
    with DefaultPorts(timeout=5.0):  # the failed attempt released the lock
        pass
