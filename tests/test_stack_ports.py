"""Ports for child processes (fofro.stack.free_port): before, they came from binding port 0,
which draws from the kernel's ephemeral range, so any socket bound meanwhile (a client's, a
test's) could take the port before the child bound it; under load one did, and a test flaked."""

from __future__ import annotations

import socket
from types import SimpleNamespace

import pytest

from fofro import stack

EPHEMERAL_LOW = 32768  # Linux's default ip_local_port_range starts here


def test_ports_come_from_below_the_ephemeral_range_and_never_twice() -> None:
    ports = [stack.free_udp_port() for _ in range(200)] + [
        stack.free_port(socket.SOCK_STREAM) for _ in range(50)
    ]
    assert len(set(ports)) == len(ports)
    assert all(20000 <= p < EPHEMERAL_LOW for p in ports), sorted(ports)[-5:]
    for p in ports[:20]:  # free indeed: a child can bind it
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", p))


def test_a_port_someone_holds_is_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        for candidate in range(21000, 22000):  # a port in the range that is ours to hold
            try:
                held.bind(("127.0.0.1", candidate))
                break
            except OSError:
                continue
        port = held.getsockname()[1]
        start = port - stack._CHILD_PORTS.start
        monkeypatch.setattr(stack, "_handed_out", set())
        monkeypatch.setattr(
            stack, "_rng", SimpleNamespace(randrange=lambda n: start)
        )  # the scan starts at it
        got = stack.free_udp_port()
        assert port < got < port + 50  # the next free one after it
