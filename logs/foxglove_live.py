"""The live Foxglove view: a Foxglove WebSocket server (foxglove-sdk's ``start_server``,
protocol ``foxglove.sdk.v1``) that publishes the channels of :mod:`logs.foxglove_view` from
the FC's record stream, so Foxglove shows the vehicle in 3D while it flies.

It runs where the records already go, outside the 1 kHz loop: in the logger process
(``python -m logs.sink [FILE] --foxglove PORT``) for ``fofro fc --foxglove``, or in
``fofro log play --foxglove`` for a past flight. It never blocks its feeder: publishing hands
a message to the SDK's server threads, which keep a bounded backlog per client and drop the
oldest message when a client falls behind (``BACKLOG_MESSAGES``).

Time: every message's log time and header stamp is vehicle time (ns), and the server
advertises the ``time`` capability and broadcasts the vehicle time with each step's
messages, so Foxglove's clock is the vehicle's, also in lockstep faster than real time.
"""

from __future__ import annotations

import math
import threading
import time

import foxglove
from foxglove.websocket import Capability, ChannelView, Client, ServerListener

from fofro_fc.recording import Kind, encode_json
from logs.foxglove_view import CHANNELS, LIVE_HOST, FoxgloveView, channel_schema

BACKLOG_MESSAGES = 1024  # per client: about 3 s of every channel (300 messages/s) at 1× real time


SUBSCRIPTIONS_SETTLE_S = 0.5  # wall time without a new subscription: the client has chosen


class _Subscriptions(ServerListener):
    """Server listener: remembers when a client last subscribed to something (the other
    callbacks are the protocol's no-op defaults).

    A client subscribes to several channels in one message, but the server calls back once
    per channel, and each callback waits for the GIL: a playback that started at the first
    callback would miss the first messages of the channels subscribed a moment later.
    """

    def __init__(self) -> None:
        self.first = threading.Event()
        self.last_wall_s = -math.inf

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.last_wall_s = time.monotonic()
        self.first.set()

    def settled(self, timeout_s: float) -> bool:
        """Block until a client has subscribed and then added nothing for
        :data:`SUBSCRIPTIONS_SETTLE_S`, at most about ``timeout_s``."""
        if not self.first.wait(timeout_s):
            return False
        quiet = time.monotonic() - self.last_wall_s
        if quiet < SUBSCRIPTIONS_SETTLE_S:
            time.sleep(min(SUBSCRIPTIONS_SETTLE_S - quiet, timeout_s))
            return time.monotonic() - self.last_wall_s >= SUBSCRIPTIONS_SETTLE_S
        return True


class FoxgloveLive:
    """A Foxglove WebSocket server on ``LIVE_HOST:port`` fed with records (:meth:`write`).

    Raises RuntimeError (foxglove-sdk's) when the port cannot be served, e.g. in use.
    """

    def __init__(self, port: int, name: str = "fofro") -> None:
        self._context = foxglove.Context()
        self._channels = {}
        for topic, schema_name in CHANNELS.items():
            schema = foxglove.Schema(
                name=schema_name, encoding="jsonschema", data=encode_json(channel_schema(schema_name))
            )
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding="json", context=self._context
            )
        self._subscriptions = _Subscriptions()
        self.server = foxglove.start_server(
            name=name,
            host=LIVE_HOST,
            port=port,
            capabilities=[Capability.Time],
            server_listener=self._subscriptions,
            context=self._context,
            message_backlog_size=BACKLOG_MESSAGES,
        )
        self._view = FoxgloveView()
        self.published = 0

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{LIVE_HOST}:{self.port}"

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Block until a client has subscribed and its subscriptions have settled, at most
        about ``timeout_s``."""
        return self._subscriptions.settled(timeout_s)

    def write(self, kind: int, step: int, time_us: int, payload: bytes) -> None:
        """One record of the FC's stream; publishes what the view makes of it."""
        messages = self._view.messages(kind, step, time_us, payload)
        if not messages:
            return
        time_ns = time_us * 1000
        for topic, data in messages:
            self._channels[topic].log(data, log_time=time_ns)
        self.published += len(messages)
        if kind == Kind.STEP:
            self.server.broadcast_time(time_ns)

    def flush(self) -> None:
        """Nothing is buffered here (the record consumer interface of :mod:`logs.sink`)."""

    def close(self, linger_s: float = 0.0) -> None:
        """Stop the server, after ``linger_s`` of wall time in which the clients' backlogs
        drain (stopping drops what they have not received yet)."""
        if linger_s > 0.0:
            time.sleep(linger_s)
        self.server.stop()
