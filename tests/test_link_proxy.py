"""``fofro link-proxy``: real UDP through the relay, each impairment checked by what arrives."""

from __future__ import annotations

import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from fofro.link_proxy import Impairment, LinkProxy
from fofro.stack import free_udp_port


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(30.0)  # a datagram that must come: only a hung relay misses this
    return s


@contextmanager
def running(proxy: LinkProxy) -> Iterator[LinkProxy]:
    thread = threading.Thread(target=proxy.run, daemon=True)
    thread.start()
    try:
        yield proxy
    finally:
        proxy.stop()
        thread.join(5.0)
        proxy.close()


def _receive_all(sock: socket.socket, quiet_s: float = 0.3) -> list[tuple[bytes, tuple[str, int]]]:
    """Everything that arrives until the socket has been quiet for ``quiet_s``."""
    got = []
    sock.settimeout(quiet_s)
    while True:
        try:
            got.append(sock.recvfrom(65535))
        except TimeoutError:
            return got


def _receive(sock: socket.socket, count: int, timeout_s: float = 30.0) -> list[tuple[bytes, tuple[str, int]]]:
    """Exactly ``count`` datagrams (a busy machine may hold the relay off for a while: only a
    hung one misses the deadline), then whatever else comes within 0.1 s, which would be
    one too many."""
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and (left := deadline - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            got.append(sock.recvfrom(65535))
        except TimeoutError:
            break
    return got + _receive_all(sock, quiet_s=0.1)


def _wait_for(condition, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_lossless_relay_both_ways_one_upstream_port_per_client() -> None:
    target, a, b = _socket(), _socket(), _socket()
    with running(LinkProxy(("127.0.0.1", 0), target.getsockname(), Impairment())) as proxy:
        a.sendto(b"from a", proxy.address)
        data, seen_a = target.recvfrom(100)
        assert data == b"from a"
        b.sendto(b"from b", proxy.address)
        data, seen_b = target.recvfrom(100)
        assert data == b"from b"
        assert seen_a != seen_b  # the target sees each client as its own peer
        target.sendto(b"to a", seen_a)
        target.sendto(b"to b", seen_b)
        assert a.recvfrom(100)[0] == b"to a"
        assert b.recvfrom(100)[0] == b"to b"
    c = proxy.counters
    assert (c.up.received, c.up.sent, c.down.received, c.down.sent, c.clients) == (2, 2, 2, 2, 2)


def test_loss_drops_a_binomial_share_and_counts_it() -> None:
    target, client = _socket(), _socket()
    n, p = 2000, 0.1
    with running(LinkProxy(("127.0.0.1", 0), target.getsockname(), Impairment(loss=p), seed=7)) as proxy:
        got = []
        for i in range(n):
            client.sendto(i.to_bytes(4, "little"), proxy.address)
            if i % 50 == 49:
                got += _receive_all(target, quiet_s=0.02)  # stay far below the socket buffers
        _wait_for(lambda: proxy.counters.up.received == n)
        got += _receive(target, proxy.counters.up.sent - len(got))
    c = proxy.counters.up
    assert c.received == n
    assert c.dropped + c.sent == n
    assert len(got) == c.sent
    sigma = (n * p * (1 - p)) ** 0.5
    assert abs(c.dropped - n * p) < 5 * sigma  # 5σ of the binomial: a broken coin fails this


def test_duplication_sends_twice() -> None:
    target, client = _socket(), _socket()
    with running(LinkProxy(("127.0.0.1", 0), target.getsockname(), Impairment(dup=1.0))) as proxy:
        for i in range(5):
            client.sendto(bytes([i]), proxy.address)
        got = [d for d, _ in _receive(target, 10)]
    assert got == [bytes([i]) for i in range(5) for _ in range(2)]
    assert proxy.counters.up.duplicated == 5


def test_reordering_swaps_a_held_datagram_with_the_next() -> None:
    """With reorder = 100 % every free slot holds a datagram, so pairs swap: 1 0 3 2 ... Sent
    back to back: a held datagram leaves on its own only after REORDER_HOLD_S (50 ms) without
    a successor, far longer than between two sends."""
    target, client = _socket(), _socket()
    with running(LinkProxy(("127.0.0.1", 0), target.getsockname(), Impairment(reorder=1.0))) as proxy:
        for i in range(6):
            client.sendto(bytes([i]), proxy.address)
        got = [d[0] for d, _ in _receive(target, 6)]
    assert got == [1, 0, 3, 2, 5, 4]
    assert proxy.counters.up.reordered == 3


def test_a_held_datagram_leaves_when_nothing_overtakes_it() -> None:
    target, client = _socket(), _socket()
    with running(LinkProxy(("127.0.0.1", 0), target.getsockname(), Impairment(reorder=1.0))) as proxy:
        client.sendto(b"alone", proxy.address)
        assert target.recvfrom(100)[0] == b"alone"


def test_delay_is_a_lower_bound_on_the_transit_time() -> None:
    target, client = _socket(), _socket()
    delay_s = 0.05
    with running(LinkProxy(("127.0.0.1", 0), target.getsockname(), Impairment(delay_s=delay_s))) as proxy:
        for _ in range(3):
            sent = time.monotonic()
            client.sendto(b"x", proxy.address)
            target.recvfrom(100)
            assert time.monotonic() - sent >= delay_s


@pytest.mark.parametrize(
    ("field", "value"), [("loss", 1.5), ("dup", -0.1), ("reorder", float("nan")), ("delay_s", -1.0)]
)
def test_impairment_refuses_values_out_of_range(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field.split("_")[0]):
        Impairment(**{field: value})


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--loss", "101"], "percentage in [0, 100], got 101"),
        (["--dup", "x"], "not a number: 'x'"),
        (["--delay-ms", "-3"], "in [0, 10000] ms, got -3"),
    ],
)
def test_cli_refuses_bad_values_naming_them(args: list[str], needle: str, fofro) -> None:
    done = fofro("link-proxy", "--listen", "127.0.0.1:0", "--to", "127.0.0.1:9", *args)
    assert done.returncode == 2
    assert needle in done.stderr
    assert "Traceback" not in done.stderr


def test_cli_relays_and_prints_its_counters_when_stopped(fofro) -> None:
    target = _socket()
    port = free_udp_port()
    proc = fofro.popen(
        "link-proxy", "--listen", f"127.0.0.1:{port}",
        "--to", f"127.0.0.1:{target.getsockname()[1]}", "--dup", "100",
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        assert "fofro link-proxy:" in proc.stderr.readline()  # bound and relaying
        client = _socket()
        client.sendto(b"ping", ("127.0.0.1", port))
        assert [d for d, _ in _receive(target, 2)] == [b"ping", b"ping"]
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = fofro.finish(proc, timeout_s=10)
    assert proc.returncode == 0
    assert "client→target: received 1, sent 2, dropped 0, duplicated 1" in err
