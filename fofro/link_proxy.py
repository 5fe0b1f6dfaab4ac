"""``fofro link-proxy``: a UDP relay that impairs a link on purpose (loss, duplication,
reordering, delay), for testing how the stack degrades.

Clients send to the proxy's ``listen`` address; each client gets its own upstream socket
towards ``target`` (like a NAT), so the target sees one peer per client and answers it there,
and the proxy relays the answer back to that client. Each direction is impaired on its own,
with one seeded random stream, so a run is reproducible for a given order of arrivals:

- loss: the datagram is dropped with probability ``loss``;
- duplication: it is sent twice with probability ``dup``;
- reordering: with probability ``reorder`` it is held back and sent right after the next
  datagram of the same direction (or after ``REORDER_HOLD_S`` if none comes);
- delay: every datagram leaves ``delay_s`` after it arrived.

The relay is single-threaded (one ``select`` loop with a timer queue) and never blocks on a
send: a datagram that cannot be sent is counted and dropped, as a network would. Without a
delay a datagram leaves as soon as it is read, without the queue: in a lockstep bench the
relay shares a core with the sim and the FC, so what it spends per datagram is taken from
them (and a real network's loss costs no CPU at all).
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from fofro_core.udp_link import Address

MAX_CLIENTS = 64  # upstream sockets kept; the least recently active one is closed beyond this
CLIENT_IDLE_S = 30.0  # a client silent this long (wall time) loses its upstream socket
EXPIRY_PERIOD_S = 1.0  # how often idle clients are looked for
REORDER_HOLD_S = 0.05  # a held datagram leaves after this if no other overtakes it
RECV_BYTES = 65535


@dataclass
class DirectionCounters:
    """What happened to the datagrams of one direction."""

    received: int = 0
    sent: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    send_errors: int = 0


@dataclass
class ProxyCounters:
    """Counters of both directions: ``up`` is client → target, ``down`` target → client."""

    up: DirectionCounters = field(default_factory=DirectionCounters)
    down: DirectionCounters = field(default_factory=DirectionCounters)
    clients: int = 0

    def summary(self) -> str:
        def one(name: str, c: DirectionCounters) -> str:
            return (
                f"{name}: received {c.received}, sent {c.sent}, dropped {c.dropped}, "
                f"duplicated {c.duplicated}, reordered {c.reordered}, send errors {c.send_errors}"
            )

        return f"{one('client→target', self.up)}; {one('target→client', self.down)}; clients {self.clients}"


@dataclass(frozen=True)
class Impairment:
    """Probabilities in [0, 1] and a fixed delay in seconds; validated on construction."""

    loss: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "dup", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} probability {value!r} is outside [0, 1]")
        if not 0.0 <= self.delay_s <= 10.0:
            raise ValueError(f"delay {self.delay_s!r} s is outside [0, 10] s")


class _Upstream:
    """One client's socket towards the target."""

    def __init__(self, client: Address, sock: socket.socket, now: float) -> None:
        self.client = client
        self.sock = sock
        self.last_active = now


class LinkProxy:
    """The relay (see the module docstring).

    Args:
        listen: address to bind for clients (port 0 picks one; see :attr:`address`).
        target: where client datagrams go.
        impairment: what to do to the datagrams, both directions alike.
        seed: seed of the random stream.
        clock: wall clock (s), for the delay queue and client expiry.
    """

    def __init__(
        self,
        listen: Address,
        target: Address,
        impairment: Impairment,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.target = target
        self.impairment = impairment
        self.counters = ProxyCounters()
        self._rng = random.Random(seed)
        self._clock = clock
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._listener.bind(listen)
        self._listener.setblocking(False)
        self.address: Address = self._listener.getsockname()
        self._by_client: dict[Address, _Upstream] = {}
        self._by_socket: dict[socket.socket, _Upstream] = {}
        self._readable: list[socket.socket] = [self._listener]  # what select() waits on
        self._next_expiry = clock() + EXPIRY_PERIOD_S
        # (due time, sequence, socket, payload, destination, counters): the timer queue of
        # datagrams to send; the sequence keeps equal due times in arrival order.
        self._queue: list[tuple[float, int, socket.socket, bytes, Address, DirectionCounters]] = []
        self._sequence = 0
        self._held: dict[int, tuple[socket.socket, bytes, Address, DirectionCounters, float]] = {}
        self._stop = False

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from a signal handler)."""
        self._stop = True

    def close(self) -> None:
        self._listener.close()
        for up in self._by_client.values():
            up.sock.close()
        self._by_client.clear()
        self._by_socket.clear()

    def run(self, duration_s: float | None = None) -> ProxyCounters:
        """Relay until :meth:`stop` (or for ``duration_s`` of wall time)."""
        end = None if duration_s is None else self._clock() + duration_s
        while not self._stop and (end is None or self._clock() < end):
            self.poll(0.1)
        return self.counters

    def poll(self, timeout_s: float) -> None:
        """Wait at most ``timeout_s`` for traffic, relay it, and send what is due."""
        now = self._clock()
        wait = timeout_s
        if self._queue:
            wait = max(0.0, min(wait, self._queue[0][0] - now))
        if self._held:
            wait = max(0.0, min(wait, min(h[4] for h in self._held.values()) - now))
        readable, _, _ = select.select(self._readable, [], [], wait)
        now = self._clock()
        for sock in readable:
            if sock is self._listener:
                self._drain(sock, now, upstream=None)
            else:
                self._drain(sock, now, upstream=self._by_socket.get(sock))
        if self._held:
            self._release_held(now)
        if self._queue:
            self._send_due(now)
        if now >= self._next_expiry:
            self._next_expiry = now + EXPIRY_PERIOD_S
            self._expire(now)

    # -- relaying ---------------------------------------------------------------------------

    def _drain(self, sock: socket.socket, now: float, upstream: _Upstream | None) -> None:
        for _ in range(64):
            try:
                data, sender = sock.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # ICMP "refused" from an earlier send; not a datagram
            if upstream is None:
                up = self._upstream_for(sender, now)
                up.last_active = now
                self._impair(up.sock, data, self.target, self.counters.up, now, direction=0)
            else:
                upstream.last_active = now
                self._impair(self._listener, data, upstream.client, self.counters.down, now, direction=1)

    def _upstream_for(self, client: Address, now: float) -> _Upstream:
        up = self._by_client.get(client)
        if up is None:
            if len(self._by_client) >= MAX_CLIENTS:
                oldest = min(self._by_client.values(), key=lambda u: u.last_active)
                self._drop_client(oldest)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((self.address[0], 0))
            sock.setblocking(False)
            up = _Upstream(client, sock, now)
            self._by_client[client] = up
            self._by_socket[sock] = up
            self._readable.append(sock)
            self.counters.clients += 1
        return up

    def _drop_client(self, up: _Upstream) -> None:
        del self._by_client[up.client]
        del self._by_socket[up.sock]
        self._readable.remove(up.sock)
        up.sock.close()

    def _expire(self, now: float) -> None:
        for up in [u for u in self._by_client.values() if now - u.last_active > CLIENT_IDLE_S]:
            self._drop_client(up)

    def _impair(
        self,
        sock: socket.socket,
        data: bytes,
        dest: Address,
        counters: DirectionCounters,
        now: float,
        direction: int,
    ) -> None:
        counters.received += 1
        imp, rng = self.impairment, self._rng
        if imp.loss and rng.random() < imp.loss:
            counters.dropped += 1
            return
        copies = 2 if imp.dup and rng.random() < imp.dup else 1
        if copies == 2:
            counters.duplicated += 1
        if imp.reorder and direction not in self._held and rng.random() < imp.reorder:
            counters.reordered += 1
            self._held[direction] = (sock, data, dest, counters, now + REORDER_HOLD_S)
            copies -= 1
        due = now + imp.delay_s
        for _ in range(copies):
            self._schedule(due, sock, data, dest, counters)
        held = self._held.get(direction)
        if held is not None and copies > 0:
            # The held datagram has been overtaken: it leaves right behind this one.
            del self._held[direction]
            self._schedule(due, held[0], held[1], held[2], held[3])

    def _release_held(self, now: float) -> None:
        for direction, (sock, data, dest, counters, until) in list(self._held.items()):
            if now >= until:
                del self._held[direction]
                self._schedule(now + self.impairment.delay_s, sock, data, dest, counters)

    def _schedule(
        self, due: float, sock: socket.socket, data: bytes, dest: Address, counters: DirectionCounters
    ) -> None:
        if not self.impairment.delay_s:
            _send(sock, data, dest, counters)  # nothing waits in the queue without a delay
            return
        self._sequence += 1
        heapq.heappush(self._queue, (due, self._sequence, sock, data, dest, counters))

    def _send_due(self, now: float) -> None:
        queue = self._queue
        while queue and queue[0][0] <= now:
            _, _, sock, data, dest, counters = heapq.heappop(queue)
            _send(sock, data, dest, counters)


def _send(sock: socket.socket, data: bytes, dest: Address, counters: DirectionCounters) -> None:
    try:
        sock.sendto(data, dest)
        counters.sent += 1
    except OSError:
        counters.send_errors += 1
