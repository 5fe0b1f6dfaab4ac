"""A small synchronous MAVLink client for the FOFRO vehicle (DESIGN.md, issue 3).

:class:`GroundClient` owns one UDP socket and three daemon threads:

- the receiver keeps the latest message of each type from the vehicle (system 1, component 1
  by default) and the vehicle time read from telemetry ``time_boot_ms`` / ``time_usec``;
- the heartbeat thread sends our GCS HEARTBEAT at 1 Hz in wall time, which the vehicle's
  GCS-link-loss failsafe watches;
- the streamer sends the current offboard targets each time vehicle time has advanced by one
  period, so a stream keeps its rate in vehicle time whether the vehicle runs at 1× or 10×.

Given a ``signing_key`` the client signs everything it sends (MAVLink 2 signing, see
:mod:`fofro_core.signing`) and takes from the vehicle only frames signed with that key, except
HEARTBEAT and RADIO_STATUS, as the vehicle itself does.

Every call that asks the vehicle something waits for its answer (COMMAND_ACK, PARAM_VALUE) with a
wall-clock timeout and retries, and raises a :class:`~ground.errors.GroundError` naming the
MAV_RESULT and the vehicle's STATUSTEXT reason. Frames: positions and velocities are NED (m,
m/s), attitudes are quaternions body FRD → NED (scalar first), except where a name says
``enu`` (the paper's ENU / FLU, converted through :mod:`fofro_core.frames`).

The module is long because :class:`GroundClient` is the library's whole public API in one
class, as a script author expects (``gcs.arm()``, ``gcs.goto_enu(...)``, ``gcs.param_set(...)``):
every method is a few lines over the one request/retry/reason machinery and the one link
state (socket, signing, clock, latest messages) they all share. What has protocol logic of its
own is elsewhere: missions in :mod:`ground.mission_client`, plan files in
:mod:`ground.mission_plan`, parameter encoding in :mod:`ground.params`.
"""

from __future__ import annotations

import math
import queue
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import common as mavlink

from fofro_core.constants import (
    FORCE_DISARM_MAGIC,
    LOCALHOST,
    QGC_PORT,
    STATUSTEXT_CHUNK_BYTES,
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
)
from fofro_core.modes import FlightMode
from fofro_core.quaternion import Quat, Vec3, angle_between
from fofro_core.signing import (
    KEY_BYTES,
    SignatureCheck,
    SigningCounters,
    Verdict,
    advance_to_now,
    is_signed,
    sign_outgoing,
    timestamp_now,
)
from fofro_core.udp_link import parse_host_port
from fofro_fc.mission_items import MissionType
from ground import params
from ground.errors import CommandRefused, GroundError, LinkLost, ParamError, TargetRefused, VehicleTimeout
from ground.mission_client import MissionClient, PlanSource, Reached, wire_items
from ground.mission_plan import PlanItem
from ground.targets import AttitudeTarget, PositionTarget, Target

DEFAULT_CONNECT = f"udpin:{LOCALHOST}:{QGC_PORT}"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER
VEHICLE_TYPE = mavlink.MAV_TYPE_DODECAROTOR

# pymavlink is untyped (pyproject.toml [tool.mypy]): a message's fields are checked at run time.
MESSAGE: TypeAlias = mavlink.MAVLink_message
TargetSource = Callable[[float], Sequence[Target]]

# time_usec is "since boot or since the UNIX epoch"; anything past ~30 years is the epoch.
_EPOCH_GUARD_US = 10**15
# Vehicle time going back by more than this means the vehicle restarted: follow it.
_CLOCK_RESET_US = 1_000_000
_RECV_POLL_S = 0.1  # how often blocked threads look at the closing flag
# Asked of the kernel for the socket (Linux caps it at net.core.rmem_max and doubles it). The
# default, 208 KiB, holds only 256 datagrams: 0.2 s of a lockstep vehicle's telemetry, so a
# receive thread held off that long by a busy machine lost one-off messages such as
# MISSION_ITEM_REACHED. 4 MiB holds about 10 000.
RECEIVE_BUFFER_BYTES = 4 << 20
_REASON_GRACE_S = 0.2  # how long a refusal waits for the STATUSTEXT saying why
_STATUSTEXT_LOG = 200
# How the vehicle words the refusal of a target (fofro_fc: "<what> refused: <reason>").
_TARGET_REFUSALS = ("position target refused: ", "attitude target refused: ")


@dataclass(frozen=True)
class StatusText:
    """One (reassembled) STATUSTEXT; ``vehicle_time_s`` is None if it came before any telemetry."""

    vehicle_time_s: float | None
    severity: int
    text: str


@dataclass(frozen=True)
class Telemetry:
    """A snapshot of the latest message of each type from the vehicle, and vehicle time (s)."""

    messages: Mapping[str, MESSAGE]
    vehicle_time_s: float | None

    def get(self, msg_type: str) -> Any:
        """The latest message of ``msg_type`` (e.g. ``"LOCAL_POSITION_NED"``), or None."""
        return self.messages.get(msg_type)

    @property
    def mode(self) -> FlightMode | None:
        """The mode the HEARTBEAT reports; None before one, or for a mode this client does not know."""
        hb = self.messages.get("HEARTBEAT")
        if hb is None:
            return None
        try:
            return FlightMode.from_custom_mode(hb.custom_mode)
        except ValueError:
            return None

    @property
    def armed(self) -> bool | None:
        hb = self.messages.get("HEARTBEAT")
        return None if hb is None else bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def position_ned_m(self) -> Vec3 | None:
        m = self.messages.get("LOCAL_POSITION_NED")
        return None if m is None else (m.x, m.y, m.z)

    @property
    def velocity_ned_mps(self) -> Vec3 | None:
        m = self.messages.get("LOCAL_POSITION_NED")
        return None if m is None else (m.vx, m.vy, m.vz)

    @property
    def q_ned_frd(self) -> Quat | None:
        m = self.messages.get("ATTITUDE_QUATERNION")
        return None if m is None else (m.q1, m.q2, m.q3, m.q4)

    @property
    def position_target_ned_m(self) -> Vec3 | None:
        """The position the vehicle tracks (POSITION_TARGET_LOCAL_NED), NED, m."""
        m = self.messages.get("POSITION_TARGET_LOCAL_NED")
        return None if m is None else (m.x, m.y, m.z)

    @property
    def q_target_ned_frd(self) -> Quat | None:
        """The attitude the vehicle tracks (ATTITUDE_TARGET), body FRD → NED."""
        m = self.messages.get("ATTITUDE_TARGET")
        return None if m is None else tuple(m.q)

    @property
    def rotor_speeds(self) -> tuple[float, ...] | None:
        """The 12 rotor speeds of ACTUATOR_OUTPUT_STATUS, in the airframe's units."""
        m = self.messages.get("ACTUATOR_OUTPUT_STATUS")
        return None if m is None else tuple(m.actuator[:12])


def parse_connection(address: str) -> tuple[str, str, int]:
    """A mavutil-style connection string, ``"udpin:HOST:PORT"`` (listen) or
    ``"udpout:HOST:PORT"`` (send to), → ``(kind, host, port)``; ValueError if not."""
    kind, _, rest = address.partition(":")
    if kind not in ("udpin", "udpout"):
        raise ValueError(f"connection must be udpin:HOST:PORT or udpout:HOST:PORT, got {address!r}")
    try:
        host, port = parse_host_port(rest)
    except ValueError as exc:
        raise ValueError(f"connection must be udpin:HOST:PORT or udpout:HOST:PORT: {exc}") from None
    if port == 0 and kind == "udpout":
        raise ValueError(f"port 0 is not a destination in {address!r}")
    return kind, host, port


class _StatusTextAssembler:
    """Joins MAVLink 2 chunked STATUSTEXTs (``id`` ≠ 0); a chunk shorter than 50 ends the text."""

    def __init__(self) -> None:
        self._parts: dict[int, list[str]] = {}

    def add(self, msg: MESSAGE) -> str | None:
        text_id = getattr(msg, "id", 0)
        if text_id == 0:
            return msg.text
        parts = self._parts.setdefault(text_id, [])
        parts.append(msg.text)
        if len(msg.text) < STATUSTEXT_CHUNK_BYTES:  # a shorter text ends a chunked one
            return "".join(self._parts.pop(text_id))
        return None


class _KeyChange:
    """A SETUP_SIGNING under way: the key it gives, and whether the vehicle has shown it took it."""

    def __init__(self, key: bytes | None) -> None:
        self.key = key
        self._check = None if key is None else SignatureCheck(key)
        self.done = threading.Event()

    def confirmed_by(self, frame: bytes) -> bool:
        if self._check is None:
            return not is_signed(frame)
        return self._check.verdict(frame) is Verdict.ACCEPTED


class _Writer:
    """The file-like object pymavlink's packer writes to: one datagram per message."""

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None) -> None:
        self.sock = sock
        self.peer = peer

    def write(self, data: bytes) -> None:
        if self.peer is None:
            raise GroundError("no vehicle heard yet: nowhere to send")
        self.sock.sendto(data, self.peer)


class GroundClient:
    """A connection to one vehicle. Use :meth:`connect`, and :meth:`close` (or ``with``).

    ``address`` is ``udpin:HOST:PORT`` (listen, answer whoever the vehicle sends from; the FC
    sends to 127.0.0.1:14550) or ``udpout:HOST:PORT`` (send to a fixed address). Timeouts of
    requests are wall-clock seconds per attempt; ``link_timeout_s`` is how long silence from the
    vehicle is tolerated while waiting for a condition.

    ``signing_key`` (32 bytes) turns MAVLink 2 signing on. Each signing sender needs a stream of
    its own, (link id, system id, component id), or the vehicle takes the frames of the one whose
    clock is behind for replays: ``signing_link_id`` defaults to the low byte of the local UDP
    port, which differs between clients running at the same time on one host.
    """

    def __init__(
        self,
        address: str = DEFAULT_CONNECT,
        *,
        target_system: int = VEHICLE_SYSTEM_ID,
        target_component: int = VEHICLE_COMPONENT_ID,
        heartbeat_period_s: float = 1.0,
        request_timeout_s: float = 1.0,
        request_retries: int = 2,
        link_timeout_s: float = 3.0,
        signing_key: bytes | None = None,
        signing_link_id: int | None = None,
    ) -> None:
        kind, host, port = parse_connection(address)
        if signing_key is not None and len(signing_key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(signing_key)}")
        self.address = address
        self.target_system = target_system
        self.target_component = target_component
        self.request_timeout_s = request_timeout_s
        self.request_retries = request_retries
        self.link_timeout_s = link_timeout_s
        self._heartbeat_period_s = heartbeat_period_s

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        try:
            if kind == "udpin":
                self._sock.bind((host, port))
                peer = None
            else:
                peer = (socket.gethostbyname(host), port)
                self._sock.connect(peer)  # binds an ephemeral port and filters to the peer
        except OSError:
            self._sock.close()
            raise
        self._sock.settimeout(_RECV_POLL_S)
        self._learn_peer = kind == "udpin"
        self._peer_authentic = False
        self._writer = _Writer(self._sock, peer)
        self._peer_known = threading.Event()
        if peer is not None:
            self._peer_known.set()
        # Separate packer and parser: the threads that send never touch the parser's state.
        self._packer = mavlink.MAVLink(self._writer, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        self._parser = mavlink.MAVLink(None)  # never holds a key: frames are judged by _signature
        self._signature: SignatureCheck | None = None
        self._signing_link_id = (
            self._sock.getsockname()[1] & 0xFF if signing_link_id is None else signing_link_id
        )
        self._key_change: _KeyChange | None = None
        self._parser.robust_parsing = True  # bad input becomes BAD_DATA, never an exception
        self._send_lock = threading.Lock()
        if signing_key is not None:
            self._use_key(signing_key)
        self._request_lock = threading.Lock()  # one request at a time: replies match by id only

        self._cond = threading.Condition()
        self._latest: dict[str, MESSAGE] = {}
        self._message_count = 0
        self._time_us: int | None = None
        self._last_rx_wall = time.monotonic()
        self._subscribers: list[tuple[frozenset[str], queue.SimpleQueue[Any]]] = []
        self._statustext = _StatusTextAssembler()
        self._statustexts: deque[StatusText] = deque(maxlen=_STATUSTEXT_LOG)
        self._target_refusals = 0  # how many target refusals the vehicle has told of
        self._last_target_refusal: StatusText | None = None
        self._param_types: dict[str, int] = {}
        self._missions: MissionClient | None = None
        self._param_bytewise: bool | None = None

        # Replaced, never mutated, so the streamer can read it without a lock.
        self._targets: dict[type, Target] = {}
        self._stream_source: TargetSource = self._current_targets
        self._stream_period_us: int | None = None
        self._stream_due_us: int | None = None
        self._stream_wake = threading.Event()
        self._stream_sent = threading.Event()
        self.stream_error: Exception | None = None
        """The last error the streamer met (a bad target from the source, a send failure)."""

        self._closing = threading.Event()
        self._threads = [
            threading.Thread(target=self._receive_loop, name="ground-rx", daemon=True),
            threading.Thread(target=self._heartbeat_loop, name="ground-heartbeat", daemon=True),
            threading.Thread(target=self._stream_loop, name="ground-stream", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    # ----------------------------------------------------------------- lifetime

    @classmethod
    def connect(
        cls, address: str = DEFAULT_CONNECT, *, heartbeat_timeout_s: float = 10.0, **options: Any
    ) -> GroundClient:
        """Open the link and wait (wall seconds) for the vehicle's heartbeat; see :meth:`__init__`."""
        client = cls(address, **options)
        try:
            client.wait_heartbeat(heartbeat_timeout_s)
        except BaseException:
            client.close()
            raise
        return client

    def close(self) -> None:
        """Stop the threads and close the socket. Streaming stops; the vehicle falls back to HOLD."""
        self._closing.set()
        self._stream_wake.set()
        self._peer_known.set()
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> GroundClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def local_port(self) -> int:
        """The UDP port this client's socket is bound to."""
        return self._sock.getsockname()[1]

    # ----------------------------------------------------------------- threads

    def _receive_loop(self) -> None:
        while not self._closing.is_set():
            try:
                data, sender = self._sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                # ICMP port-unreachable from a peer that is not up yet, or the socket closing.
                if self._closing.is_set():
                    return
                continue
            try:
                messages = self._parser.parse_buffer(data) or ()
            except Exception:  # whatever a datagram holds, it must never kill the receiver
                continue
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    continue
                change = self._key_change
                if change is not None and self._from_vehicle(msg) and change.confirmed_by(msg.get_msgbuf()):
                    self._use_key(change.key)
                    change.done.set()
                verdict = (
                    Verdict.ACCEPTED if self._signature is None else self._signature.verdict(msg.get_msgbuf())
                )
                if verdict.accepted:
                    self._dispatch(msg, sender, verdict is Verdict.ACCEPTED)

    def _dispatch(self, msg: MESSAGE, sender: tuple[str, int], authentic: bool = True) -> None:
        """One message from ``sender``; ``authentic`` is False for an unsigned HEARTBEAT while
        signing is on, which anyone could have sent: it may show the vehicle, but once a signed
        frame has shown where the vehicle is, it cannot move where we answer."""
        if msg.get_srcSystem() != self.target_system or msg.get_srcComponent() != self.target_component:
            return
        if self._learn_peer and self._writer.peer != sender and (authentic or not self._peer_authentic):
            self._writer.peer = sender  # answer the vehicle where it sends from
            self._peer_authentic = authentic
            self._peer_known.set()
        msg_type = msg.get_type()
        status = None
        if msg_type == "STATUSTEXT":
            text = self._statustext.add(msg)
            if text is not None:
                status = StatusText(self.vehicle_time_s, msg.severity, text)
        stamp_us = _stamp_us(msg)
        with self._cond:
            if stamp_us is not None:
                self._advance_clock(stamp_us)
            self._latest[msg_type] = msg
            self._message_count += 1
            self._last_rx_wall = time.monotonic()
            if status is not None:
                self._statustexts.append(status)
                if status.text.startswith(_TARGET_REFUSALS):
                    self._target_refusals += 1
                    self._last_target_refusal = status
            if msg_type == "PARAM_VALUE":
                self._param_types[msg.param_id] = msg.param_type
            for types, inbox in self._subscribers:
                if msg_type != "STATUSTEXT":
                    if msg_type in types:
                        inbox.put(msg)
                elif status is not None and msg_type in types:
                    inbox.put(status)  # only whole texts: chunks of a long one wait for the rest
            self._cond.notify_all()
        due = self._stream_due_us
        if due is not None and self._time_us is not None and self._time_us >= due:
            self._stream_wake.set()

    def _advance_clock(self, stamp_us: int) -> None:
        now = self._time_us
        # Telemetry mixes ms and µs stamps, so a slightly older stamp is normal: keep the max.
        if now is None or stamp_us > now or now - stamp_us > _CLOCK_RESET_US:
            self._time_us = stamp_us

    def _heartbeat_loop(self) -> None:
        self._peer_known.wait()
        while not self._closing.is_set():
            # A peer that is not up (ICMP refused) may come up: keep beating.
            with suppress(OSError):
                self._send(
                    mavlink.MAVLink_heartbeat_message(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
                    )
                )
            self._closing.wait(self._heartbeat_period_s)

    def _stream_loop(self) -> None:
        while not self._closing.is_set():
            self._stream_wake.wait(_RECV_POLL_S)
            self._stream_wake.clear()
            period, due, now = self._stream_period_us, self._stream_due_us, self._time_us
            if period is None or now is None:
                continue
            # Not due yet, unless vehicle time jumped back (restart): then send and re-phase.
            if due is not None and due - period <= now < due:
                continue
            try:
                self.send_targets(self._stream_source(now / 1e6), now)
            except (ValueError, OSError) as exc:
                # A bad target must not kill the streamer: the vehicle falls back to HOLD when
                # the stream lapses, which is the safe outcome, and the error stays readable.
                self.stream_error = exc
            else:
                self._stream_sent.set()
            # Keep the phase while on time; after a gap restart from now instead of bursting.
            if due is not None and due <= now < due + period:
                self._stream_due_us = due + period
            else:
                self._stream_due_us = now + period

    # ----------------------------------------------------------------- sending and waiting

    def _send(self, msg: MESSAGE) -> None:
        with self._send_lock:
            if self._signature is not None:
                advance_to_now(self._packer)
            self._packer.send(msg)

    def send_message(self, msg: MESSAGE) -> None:
        """Send one message to the vehicle as it is (for protocols built on this client)."""
        self._send(msg)

    def is_for_us(self, msg: MESSAGE) -> bool:
        """Whether a message from the vehicle is addressed to this ground station (or to all)."""
        return self._addressed_to_us(msg)

    def _use_key(self, key: bytes | None) -> None:
        """Sign with ``key`` from now on, and take only frames signed with it (None: signing off)."""
        with self._send_lock:
            self._signature = None if key is None else SignatureCheck(key)  # ValueError unless 32 bytes
            sign_outgoing(self._packer, key, self._signing_link_id, timestamp_now())

    def _from_vehicle(self, msg: MESSAGE) -> bool:
        return msg.get_srcSystem() == self.target_system and msg.get_srcComponent() == self.target_component

    def setup_signing(self, key: bytes | None) -> None:
        """Give the vehicle a new signing key with SETUP_SIGNING (None turns signing off), and
        use it here from then on.

        The key travels in the clear, as MAVLink specifies: do this over a link you trust.
        While signing is on, the vehicle takes the change only signed with its current key,
        which is this client's if it has the right one. SETUP_SIGNING has no ACK: the change
        is done when a frame from the vehicle is signed with the new key (unsigned, to turn
        signing off). The vehicle's STATUSTEXT refusing it raises :class:`GroundError`;
        no answer raises :class:`VehicleTimeout`.
        """
        if key is not None and (len(key) != KEY_BYTES or not any(key)):
            raise ValueError(f"a signing key is {KEY_BYTES} bytes and not all zero")
        change = _KeyChange(key)
        secret = list(key or bytes(KEY_BYTES))
        with self._request_lock, self.subscribe("STATUSTEXT") as inbox:
            self._key_change = change
            try:
                for _attempt in range(self.request_retries + 1):
                    self._send(
                        mavlink.MAVLink_setup_signing_message(
                            self.target_system, self.target_component, secret, timestamp_now()
                        )
                    )
                    deadline = time.monotonic() + self.request_timeout_s
                    while not change.done.is_set() and (remaining := deadline - time.monotonic()) > 0:
                        try:
                            status = inbox.get(timeout=min(remaining, _RECV_POLL_S))
                        except queue.Empty:
                            continue
                        if status.text.startswith("SETUP_SIGNING refused"):
                            raise GroundError(f"setup signing: {status.text}")
                    if change.done.is_set():
                        return
            finally:
                self._key_change = None
        raise VehicleTimeout(
            f"setup signing: no frame from the vehicle {'signed with the new key' if key else 'unsigned'} "
            f"after {self.request_retries + 1} attempts of {self.request_timeout_s:g} s"
        )

    @property
    def signing_counters(self) -> SigningCounters | None:
        """Frames from the vehicle by signing verdict, or None without a signing key."""
        return None if self._signature is None else self._signature.counters

    @contextmanager
    def subscribe(self, *types: str) -> Iterator[queue.SimpleQueue[Any]]:
        """``with client.subscribe("LOCAL_POSITION_NED") as inbox:``: a queue of every message of
        ``types`` from the vehicle that arrives while the block runs (the latest-value store
        keeps only one per type). STATUSTEXTs arrive as :class:`StatusText`. Subscribing
        before sending a request means a fast reply cannot be missed.
        """
        entry: tuple[frozenset[str], queue.SimpleQueue[Any]] = (frozenset(types), queue.SimpleQueue())
        with self._cond:
            self._subscribers.append(entry)
        try:
            yield entry[1]
        finally:
            with self._cond:
                self._subscribers.remove(entry)

    def _request(
        self,
        send: Callable[[int], None],
        is_reply: Callable[[MESSAGE], bool],
        reply_type: str,
        what: str,
        inbox: queue.SimpleQueue[Any],
        texts: list[StatusText],
    ) -> MESSAGE:
        """Send (``send(attempt)``) until ``is_reply`` accepts a ``reply_type`` message.

        Waits ``request_timeout_s`` per attempt, ``request_retries`` resends, and collects the
        STATUSTEXTs seen meanwhile into ``texts``. A COMMAND_ACK IN_PROGRESS restarts the wait
        without resending, as the command protocol asks.
        """
        for attempt in range(self.request_retries + 1):
            send(attempt)
            deadline = time.monotonic() + self.request_timeout_s
            while (remaining := deadline - time.monotonic()) > 0:
                try:
                    item = inbox.get(timeout=remaining)
                except queue.Empty:
                    break
                if isinstance(item, StatusText):
                    texts.append(item)
                elif item.get_type() == reply_type and is_reply(item):
                    if reply_type == "COMMAND_ACK" and item.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        deadline = time.monotonic() + self.request_timeout_s
                        continue
                    return item
        said = f" (the vehicle said: {texts[-1].text})" if texts else ""
        raise VehicleTimeout(
            f"{what}: no {reply_type} after {self.request_retries + 1} attempts "
            f"of {self.request_timeout_s:g} s{said}"
        )

    def _reason(self, inbox: queue.SimpleQueue[Any], texts: list[StatusText]) -> str | None:
        """The vehicle's STATUSTEXT explaining a refusal; it may follow the reply, so wait a bit."""
        deadline = time.monotonic() + _REASON_GRACE_S
        while not texts and (remaining := deadline - time.monotonic()) > 0:
            try:
                item = inbox.get(timeout=remaining)
            except queue.Empty:
                break
            if isinstance(item, StatusText):
                texts.append(item)
        return texts[-1].text if texts else None

    def _addressed_to_us(self, msg: MESSAGE) -> bool:
        return getattr(msg, "target_system", 0) in (0, GCS_SYSTEM_ID) and getattr(
            msg, "target_component", 0
        ) in (0, GCS_COMPONENT_ID)

    # ----------------------------------------------------------------- telemetry

    @property
    def vehicle_time_s(self) -> float | None:
        """Vehicle time (s) from the latest time-stamped telemetry, None before any."""
        now = self._time_us
        return None if now is None else now / 1e6

    def telemetry(self) -> Telemetry:
        """A snapshot of the latest telemetry."""
        with self._cond:
            return Telemetry(dict(self._latest), self.vehicle_time_s)

    def latest(self, msg_type: str) -> Any:
        """The latest message of ``msg_type`` from the vehicle, or None."""
        return self._latest.get(msg_type)

    def statustexts(self) -> list[StatusText]:
        """The vehicle's recent STATUSTEXTs, oldest first."""
        with self._cond:
            return list(self._statustexts)

    def wait_heartbeat(self, timeout_s: float = 10.0) -> MESSAGE:
        """Wait (wall s) for a HEARTBEAT of the FOFRO vehicle; GroundError if another kind answers."""
        with self.subscribe("HEARTBEAT") as inbox:
            hb = self._latest.get("HEARTBEAT")
            if hb is None:
                try:
                    hb = inbox.get(timeout=timeout_s)
                except queue.Empty:
                    raise VehicleTimeout(
                        f"no heartbeat from system {self.target_system} component "
                        f"{self.target_component} on {self.address} within "
                        f"{timeout_s:g} s"
                    ) from None
        if hb.type != VEHICLE_TYPE or hb.autopilot != mavlink.MAV_AUTOPILOT_GENERIC:
            raise GroundError(
                f"system {self.target_system} is type {hb.type}, autopilot {hb.autopilot}: "
                f"not the FOFRO vehicle (type {VEHICLE_TYPE}, autopilot GENERIC)"
            )
        return hb

    def wait_until(
        self,
        predicate: Callable[[Telemetry], bool],
        timeout_s: float,
        *,
        wall_timeout_s: float | None = None,
        what: str = "condition",
    ) -> Telemetry:
        """Wait until ``predicate(telemetry)`` holds; return that snapshot.

        ``timeout_s`` is vehicle time, counted from the first time-stamped telemetry seen here.
        The wall-clock safety limit (default ``2 × timeout_s + 5`` s) and the link timeout make
        sure a stalled or dead vehicle cannot hang the caller. Raises :class:`VehicleTimeout`
        (or :class:`LinkLost`) naming ``what``.
        """
        wall_deadline = time.monotonic() + (
            2.0 * timeout_s + 5.0 if wall_timeout_s is None else wall_timeout_s
        )
        start_us: int | None = None
        seen = -1
        while True:
            with self._cond:
                if self._message_count == seen:
                    self._cond.wait(timeout=_RECV_POLL_S)
                seen = self._message_count
                snapshot = Telemetry(dict(self._latest), self.vehicle_time_s)
                last_rx = self._last_rx_wall
            if predicate(snapshot):
                return snapshot
            now_wall = time.monotonic()
            if self._closing.is_set():
                raise GroundError(f"{what}: client closed")
            if self._time_us is not None:
                start_us = self._time_us if start_us is None else start_us
                if self._time_us - start_us > timeout_s * 1e6:
                    raise VehicleTimeout(f"{what}: not reached within {timeout_s:g} s of vehicle time")
            if now_wall - last_rx > self.link_timeout_s:
                raise LinkLost(f"{what}: nothing from the vehicle for {now_wall - last_rx:.1f} s")
            if now_wall > wall_deadline:
                raise VehicleTimeout(
                    f"{what}: not reached by the wall-clock safety limit (vehicle time advanced too slowly)"
                )

    def wait_vehicle_time(self, duration_s: float) -> Telemetry:
        """Let ``duration_s`` of vehicle time pass."""
        start = (
            self.wait_until(
                lambda tel: tel.vehicle_time_s is not None, self.link_timeout_s, what="vehicle time"
            ).vehicle_time_s
            or 0.0
        )
        return self.wait_until(
            lambda tel: (tel.vehicle_time_s or 0.0) >= start + duration_s,
            duration_s + 1.0,
            what=f"{duration_s:g} s of vehicle time",
        )

    # ----------------------------------------------------------------- commands

    def command(self, command: int, *params: float, what: str | None = None) -> MESSAGE:
        """COMMAND_LONG ``command`` with up to 7 params; return the accepting COMMAND_ACK.

        Resends with an incremented ``confirmation``; raises :class:`CommandRefused` (with the
        STATUSTEXT reason) or :class:`VehicleTimeout`.
        """
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG has 7 params, got {len(params)}")
        padded = [*params, *(0.0,) * (7 - len(params))]
        entry = mavlink.enums["MAV_CMD"].get(command)
        what = what or (entry.name if entry is not None else f"command {command}")

        def send(attempt: int) -> None:
            self._send(
                mavlink.MAVLink_command_long_message(
                    self.target_system, self.target_component, command, attempt, *padded
                )
            )

        texts: list[StatusText] = []
        with self._request_lock, self.subscribe("COMMAND_ACK", "STATUSTEXT") as inbox:
            ack = self._request(
                send,
                lambda m: m.command == command and self._addressed_to_us(m),
                "COMMAND_ACK",
                what,
                inbox,
                texts,
            )
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                raise CommandRefused(what, ack.result, self._reason(inbox, texts))
        return ack

    def arm(self) -> None:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM 1). The vehicle runs its pre-arm checks."""
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, what="arm")

    def disarm(self, force: bool = False) -> None:
        """Disarm; ``force`` (param2 = 21196) also disarms in the air, which drops the vehicle."""
        self.command(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            0.0,
            FORCE_DISARM_MAGIC if force else 0.0,
            what="force disarm" if force else "disarm",
        )

    def set_mode(self, mode: FlightMode) -> None:
        """MAV_CMD_DO_SET_MODE with PX4's main/sub mode. OFFBOARD needs an active stream."""
        main, sub = mode.value
        self.command(
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            main,
            sub,
            what=f"mode {mode.name}",
        )

    def set_message_interval(self, message_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0 in vehicle time, 0 stops the message."""
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        self.command(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            message_id,
            interval_us,
            what=f"message interval of {message_id}",
        )

    def request_message(self, message_id: int) -> MESSAGE:
        """MAV_CMD_REQUEST_MESSAGE; return the requested message once it arrives."""
        msg_type = mavlink.mavlink_map[message_id].msgname
        with self.subscribe(msg_type) as inbox:
            self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, message_id, what=f"request {msg_type}")
            try:
                return inbox.get(timeout=self.request_timeout_s)
            except queue.Empty:
                raise VehicleTimeout(
                    f"{msg_type} accepted but not sent within {self.request_timeout_s:g} s"
                ) from None

    # ----------------------------------------------------------------- targets and streaming

    def send_targets(self, targets: Sequence[Target], stamp_us: int | None = None) -> None:
        """Send targets once, stamped ``stamp_us`` (default: the current vehicle time)."""
        stamp = self._time_us if stamp_us is None else stamp_us
        stamp_ms = ((stamp or 0) // 1000) & 0xFFFFFFFF
        for target in targets:
            self._send(target.message(stamp_ms, self.target_system, self.target_component))

    def set_position_target(self, target: PositionTarget) -> None:
        """Make ``target`` the streamed position target. One with a yaw asks for a level
        attitude, so it also drops the streamed attitude target (the two would fight)."""
        kept = {} if target.yaw_rad is not None else self._targets
        self._targets = {**kept, PositionTarget: target}

    def set_attitude_target(self, target: AttitudeTarget | None) -> None:
        """Make ``target`` the streamed attitude target (None: stream none)."""
        kept = {k: v for k, v in self._targets.items() if k is not AttitudeTarget}
        self._targets = kept if target is None else {**kept, AttitudeTarget: target}

    def _current_targets(self, _vehicle_time_s: float) -> Sequence[Target]:
        return tuple(self._targets.values())

    def start_stream(
        self, rate_hz: float = 20.0, source: TargetSource | None = None, timeout_s: float | None = None
    ) -> None:
        """Stream targets at ``rate_hz`` in vehicle time; return once the first batch is sent.

        ``source(vehicle_time_s)`` gives the targets to send; without one, the targets set by
        :meth:`set_position_target` / :meth:`set_attitude_target` are streamed. The achieved
        rate is at most the rate of time-stamped telemetry (50 Hz by default), because that is
        how this client sees vehicle time advance; raise a telemetry rate with
        :meth:`set_message_interval` to stream faster.
        """
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"stream rate must be a positive number, got {rate_hz}")
        self._stream_source = self._current_targets if source is None else source
        self._stream_sent.clear()
        self._stream_due_us = None
        self._stream_period_us = max(1, round(1e6 / rate_hz))
        self._stream_wake.set()
        if not self._stream_sent.wait(self.link_timeout_s if timeout_s is None else timeout_s):
            self.stop_stream()
            raise VehicleTimeout(
                f"cannot stream: {self.stream_error}"
                if self.stream_error
                else "cannot stream: no time-stamped telemetry from the vehicle"
            )

    def stop_stream(self) -> None:
        """Stop streaming; in OFFBOARD the vehicle falls back to HOLD 0.5 s later."""
        self._stream_period_us = None
        self._stream_due_us = None

    @property
    def streaming(self) -> bool:
        return self._stream_period_us is not None

    def engage_offboard(self, rate_hz: float = 20.0) -> None:
        """Start streaming the current targets if not yet, then switch to OFFBOARD if not in it.

        If the vehicle refused a streamed target meanwhile, raises :class:`TargetRefused` with
        its reason, rather than the OFFBOARD refusal that follows from it."""
        self._engage(rate_hz, self._target_refusals)

    def _engage(self, rate_hz: float, refusals_before: int) -> None:
        if not self.streaming:
            self.start_stream(rate_hz)
        if self.telemetry().mode is not FlightMode.OFFBOARD:
            try:
                self.set_mode(FlightMode.OFFBOARD)
            except CommandRefused:
                self._raise_if_target_refused(refusals_before)
                raise

    def _raise_if_target_refused(self, refusals_before: int) -> bool:
        """TargetRefused if the vehicle has refused a target since it had refused
        ``refusals_before``; else False (a predicate for :meth:`wait_until`)."""
        with self._cond:
            refusal = self._last_target_refusal if self._target_refusals > refusals_before else None
        if refusal is not None:
            raise TargetRefused(refusal.text)
        return False

    def _fly(
        self,
        previous: dict[type, Target],
        refusals_before: int,
        reached: Callable[[Telemetry], bool],
        timeout_s: float,
        rate_hz: float,
        what: str,
    ) -> Telemetry:
        """Engage OFFBOARD on the targets just set and wait until ``reached``; a refused target
        fails at once with the vehicle's reason, and the stream goes back to ``previous``."""
        try:
            self._engage(rate_hz, refusals_before)
            return self.wait_until(
                lambda tel: self._raise_if_target_refused(refusals_before) or reached(tel),
                timeout_s,
                what=what,
            )
        except TargetRefused:
            self._targets = previous
            if not previous:
                self.stop_stream()
            raise

    def _require_position_target(self) -> None:
        """Without a position target, hold the current position (the vehicle needs one)."""
        if PositionTarget not in self._targets:
            here = self.wait_until(
                lambda tel: tel.position_ned_m is not None, self.link_timeout_s, what="LOCAL_POSITION_NED"
            ).position_ned_m
            self._targets = {**self._targets, PositionTarget: PositionTarget(position_m=here)}

    def goto_ned(
        self,
        north_m: float,
        east_m: float,
        down_m: float,
        yaw_rad: float | None = None,
        *,
        tolerance_m: float = 0.2,
        timeout_s: float = 60.0,
        rate_hz: float = 20.0,
    ) -> Telemetry:
        """Fly to a NED position (m), optionally with a level attitude at heading ``yaw_rad``
        (from north, clockwise). Streams the target, engages OFFBOARD, and returns the telemetry
        once within ``tolerance_m``; the stream keeps running (see :meth:`stop_stream`).
        ``timeout_s`` is vehicle time. The vehicle must be armed.
        """
        return self._goto(
            PositionTarget(position_m=(north_m, east_m, down_m), yaw_rad=yaw_rad),
            tolerance_m,
            timeout_s,
            rate_hz,
        )

    def goto_enu(
        self, east_m: float, north_m: float, up_m: float, yaw_enu_rad: float | None = None, **options: Any
    ) -> Telemetry:
        """:meth:`goto_ned` taking an ENU position (m) and heading (from east, counter-clockwise)."""
        return self._goto(PositionTarget.from_enu((east_m, north_m, up_m), yaw_enu_rad), **options)

    def _goto(
        self, target: PositionTarget, tolerance_m: float = 0.2, timeout_s: float = 60.0, rate_hz: float = 20.0
    ) -> Telemetry:
        goal = target.position_m
        assert goal is not None
        previous, refusals = self._targets, self._target_refusals
        self.set_position_target(target)
        return self._fly(
            previous,
            refusals,
            lambda tel: tel.position_ned_m is not None and math.dist(tel.position_ned_m, goal) <= tolerance_m,
            timeout_s,
            rate_hz,
            f"goto NED {goal}",
        )

    def attitude_ned_frd(
        self,
        q_ned_frd: Quat,
        body_rates_frd_radps: Vec3 | None = None,
        *,
        tolerance_rad: float = 0.05,
        timeout_s: float = 30.0,
        rate_hz: float = 20.0,
    ) -> Telemetry:
        """Hold the attitude ``q_ned_frd`` (body FRD → NED, scalar first) at the current position
        target (or here, if none). Streams, engages OFFBOARD, and returns once the attitude is
        within ``tolerance_rad``; ``timeout_s`` is vehicle time. The vehicle must be armed.
        """
        return self._attitude(
            AttitudeTarget(q_ned_frd, body_rates_frd_radps), tolerance_rad, timeout_s, rate_hz
        )

    def attitude_euler123_enu(
        self, phi_rad: float, theta_rad: float, psi_rad: float, **options: Any
    ) -> Telemetry:
        """:meth:`attitude_ned_frd` from the paper's Euler 1-2-3 angles of FLU in ENU (rad)."""
        return self._attitude(AttitudeTarget.from_euler123_enu(phi_rad, theta_rad, psi_rad), **options)

    def _attitude(
        self,
        target: AttitudeTarget,
        tolerance_rad: float = 0.05,
        timeout_s: float = 30.0,
        rate_hz: float = 20.0,
    ) -> Telemetry:
        self._require_position_target()
        previous, refusals = self._targets, self._target_refusals
        self.set_attitude_target(target)
        return self._fly(
            previous,
            refusals,
            lambda tel: (
                tel.q_ned_frd is not None and angle_between(tel.q_ned_frd, target.q_ned_frd) <= tolerance_rad
            ),
            timeout_s,
            rate_hz,
            f"attitude {target.q_ned_frd}",
        )

    # ----------------------------------------------------------------- parameters

    def _param_request(
        self,
        name: str,
        message: Callable[[], MESSAGE],
        what: str,
        refused: Callable[[MESSAGE], str | None] | None = None,
    ) -> MESSAGE:
        """Send until a PARAM_VALUE for ``name`` comes back; ``refused(reply)`` returns an error
        text if the reply shows a refusal, raised as :class:`ParamError` with the reason."""
        texts: list[StatusText] = []
        with self._request_lock, self.subscribe("PARAM_VALUE", "STATUSTEXT") as inbox:
            reply = self._request(
                lambda _attempt: self._send(message()),
                lambda m: m.param_id == name,
                "PARAM_VALUE",
                what,
                inbox,
                texts,
            )
            error = refused(reply) if refused is not None else None
            if error is not None:
                reason = self._reason(inbox, texts)
                raise ParamError(f"{error}: {reason}" if reason else error)
        return reply

    def _bytewise(self) -> bool:
        """Whether the vehicle packs integer parameters bytewise (from AUTOPILOT_VERSION).

        Vehicles that do not say, or do not answer, get C-cast: the deprecated PARAM_FLOAT bit
        this vehicle advertises means C-cast, and MAVProxy casts too.
        """
        if self._param_bytewise is None:
            try:
                version = self.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                self._param_bytewise = bool(
                    version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                )
            except GroundError:
                self._param_bytewise = False
        return self._param_bytewise

    def _decode(self, msg: MESSAGE) -> params.ParamValue:
        bytewise = params.is_integer_type(msg.param_type) and self._bytewise()
        return params.decode_value(msg.param_value, msg.param_type, bytewise)

    def param_get(self, name: str) -> params.ParamValue:
        """A parameter's value (PARAM_REQUEST_READ); int for integer types, float otherwise."""
        _check_param_name(name)
        reply = self._param_request(
            name,
            lambda: mavlink.MAVLink_param_request_read_message(
                self.target_system, self.target_component, name.encode(), -1
            ),
            f"param get {name}",
        )
        return self._decode(reply)

    def param_set(self, name: str, value: params.ParamValue) -> params.ParamValue:
        """Set a parameter (PARAM_SET in the type the vehicle reports) and return the value the
        vehicle confirms. A refusal comes back as the unchanged value: :class:`ParamError`.
        ValueError if ``value`` does not fit the parameter's type."""
        _check_param_name(name)
        if name not in self._param_types:
            self.param_get(name)
        param_type = self._param_types[name]
        bytewise = params.is_integer_type(param_type) and self._bytewise()
        try:
            wire = params.encode_value(value, param_type, bytewise)
        except ValueError as exc:
            raise ValueError(f"param {name} = {value}: {exc}") from None
        expected = params.decode_value(wire, param_type, bytewise)

        def refused(reply: MESSAGE) -> str | None:
            got = params.decode_value(reply.param_value, reply.param_type, bytewise)
            return None if got == expected else f"param set {name} = {value} refused: the vehicle kept {got}"

        reply = self._param_request(
            name,
            lambda: mavlink.MAVLink_param_set_message(
                self.target_system, self.target_component, name.encode(), wire, param_type
            ),
            f"param set {name}",
            refused,
        )
        return self._decode(reply)

    def param_list(self) -> dict[str, params.ParamValue]:
        """All parameters (PARAM_REQUEST_LIST), in index order; missing indices are re-requested
        one by one. Raises :class:`ParamError` if some never arrive."""
        received: dict[int, MESSAGE] = {}
        count: int | None = None
        with self._request_lock, self.subscribe("PARAM_VALUE") as inbox:
            self._send(mavlink.MAVLink_param_request_list_message(self.target_system, self.target_component))
            for _round in range(self.request_retries + 2):
                # Collect until complete, or until the vehicle has gone quiet for one timeout.
                while count is None or len(received) < count:
                    try:
                        msg = inbox.get(timeout=self.request_timeout_s)
                    except queue.Empty:
                        break
                    count = msg.param_count
                    if 0 <= msg.param_index < count:
                        received[msg.param_index] = msg
                if count is None:
                    raise VehicleTimeout(f"param list: no PARAM_VALUE within {self.request_timeout_s:g} s")
                missing = [i for i in range(count) if i not in received]
                if not missing:
                    break
                for index in missing:
                    self._send(
                        mavlink.MAVLink_param_request_read_message(
                            self.target_system, self.target_component, b"", index
                        )
                    )
        missing = [] if count is None else [i for i in range(count) if i not in received]
        if missing:
            raise ParamError(
                f"param list incomplete: {len(missing)} of {count} missing "
                f"(indices {missing[:10]}{'…' if len(missing) > 10 else ''})"
            )
        return {received[i].param_id: self._decode(received[i]) for i in range(len(received))}

    # ----------------------------------------------------------------- missions and fences

    @property
    def missions(self) -> MissionClient:
        """The mission protocol client (:mod:`ground.mission_client`) behind the calls below."""
        if self._missions is None:
            self._missions = MissionClient(self)
        return self._missions

    def upload_mission(self, source: PlanSource) -> None:
        """Upload a mission: a ``.plan`` or ``.waypoints`` path, or a list of items
        (:class:`~ground.mission_plan.PlanItem`). All or nothing: the vehicle keeps its old
        mission if it refuses (:class:`~ground.mission_client.MissionRefused`)."""
        self.missions.upload(wire_items(source, MissionType.MISSION), MissionType.MISSION)

    def download_mission(self) -> list[PlanItem]:
        """The vehicle's mission, as items in planner units."""
        return [PlanItem.from_wire(i) for i in self.missions.download(MissionType.MISSION)]

    def clear_mission(self) -> None:
        self.missions.clear(MissionType.MISSION)

    def start_mission(self) -> None:
        """Arm if needed and switch to AUTO.MISSION; progress is recorded from now."""
        self.missions.start()

    def wait_mission_finished(self, timeout_s: float = 300.0) -> list[Reached]:
        """Wait (vehicle seconds) for the mission to complete; the items reached, in order."""
        return self.missions.wait_finished(timeout_s)

    def upload_fence(self, source: PlanSource) -> None:
        """Upload the geofence of a ``.plan`` (or fence items); all or nothing."""
        self.missions.upload(wire_items(source, MissionType.FENCE), MissionType.FENCE)

    def download_fence(self) -> list[PlanItem]:
        return [PlanItem.from_wire(i) for i in self.missions.download(MissionType.FENCE)]

    def clear_fence(self) -> None:
        self.missions.clear(MissionType.FENCE)


def _check_param_name(name: str) -> None:
    if not name or len(name.encode()) > 16:
        raise ValueError(f"parameter name must be 1 to 16 bytes, got {name!r}")


def _stamp_us(msg: MESSAGE) -> int | None:
    """Vehicle time (µs) a telemetry message carries, or None."""
    ms = getattr(msg, "time_boot_ms", None)
    if ms is not None:
        return int(ms) * 1000
    usec = getattr(msg, "time_usec", None)
    if usec is not None and 0 < usec < _EPOCH_GUARD_US:
        return int(usec)
    return None
