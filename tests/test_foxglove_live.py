"""The live Foxglove view (issue 12), through an independent WebSocket client (the
``websockets`` package) speaking the Foxglove WebSocket protocol, subprotocol
``foxglove.sdk.v1``: serverInfo and advertise as JSON, subscribe, then binary MessageData
frames (opcode 1, subscription id u32, log time u64 ns, payload).

- ``fofro sitl --no-log --foxglove PORT`` serves it and writes no file; poses arrive at
  50 Hz of vehicle time without a gap, also while a second client subscribes to everything
  and never reads (the server drops for that client rather than slow the loop).
- With a log as well, every live message is byte for byte a message of the MCAP log.
- ``fofro log play --foxglove`` streams exactly the log's Foxglove messages, in order.
- A taken port is one line and exit 2, before anything starts.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import signal
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest
from mcap.reader import make_reader
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from fofro.stack import Stack, free_port, free_udp_port
from ground.client import GroundClient
from logs.foxglove_view import CHANNELS, PERIOD_STEPS

SUBPROTOCOL = "foxglove.sdk.v1"
_MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)
POSE_PERIOD_NS = PERIOD_STEPS * 1_000_000  # one pose per 20 control steps of 1 ms


class FoxgloveClient:
    """A minimal Foxglove WebSocket protocol client."""

    def __init__(self, port: int, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        self._exit = contextlib.ExitStack()
        while True:  # the server starts with the logger process, a moment after the FC
            try:
                self.ws: ClientConnection = self._exit.enter_context(
                    connect(
                        f"ws://127.0.0.1:{port}",
                        subprotocols=[SUBPROTOCOL],
                        open_timeout=5,
                        # A client that has stopped reading has a full queue, so it cannot see
                        # the server's close frame: give up on the closing handshake after 1 s
                        # (websockets' default, 10 s, cost 20 s per test).
                        close_timeout=1,
                    )
                )
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        assert self.ws.subprotocol == SUBPROTOCOL
        self.server_info = self._json("serverInfo")
        self.channels = {c["topic"]: c for c in self._json("advertise")["channels"]}
        self._topics: dict[int, str] = {}

    def _json(self, op: str) -> dict:
        """The next JSON message, which must be ``op``. Binary messages before it are skipped:
        the server broadcasts the vehicle's time (binary) from the publishing thread, so under
        load one can come between serverInfo and advertise (it did, and json.loads got bytes)."""
        deadline = time.monotonic() + 10.0
        while isinstance(frame := self.ws.recv(timeout=max(0.0, deadline - time.monotonic())), bytes):
            pass
        message = json.loads(frame)
        assert message["op"] == op, message
        return message

    def subscribe(self, topics: Sequence[str]) -> None:
        subscriptions = []
        for sub_id, topic in enumerate(topics, start=len(self._topics)):
            self._topics[sub_id] = topic
            subscriptions.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def messages(self, timeout_s: float) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time ns, payload) of each MessageData until ``timeout_s`` of silence."""
        while True:
            try:
                frame = self.ws.recv(timeout=timeout_s)
            except (TimeoutError, ConnectionClosed):
                return
            if isinstance(frame, bytes) and frame[0] == _MESSAGE_DATA:
                _, sub_id, log_time = _HEADER.unpack_from(frame)
                yield self._topics[sub_id], log_time, frame[_HEADER.size :]

    def collect_in_background(self) -> tuple[list[tuple[str, int, bytes]], Callable[[], None]]:
        """Read messages into a list in a thread, so that none is dropped for lack of reading;
        returns the list and a function that stops the reading (and waits for it)."""
        received: list[tuple[str, int, bytes]] = []
        stop = threading.Event()

        def run() -> None:
            while not stop.is_set():
                received.extend(self.messages(timeout_s=0.1))

        thread = threading.Thread(target=run, daemon=True)
        thread.start()

        def finish() -> None:
            stop.set()
            thread.join(10.0)

        return received, finish

    def close(self) -> None:
        self._exit.close()


def _assert_contiguous(times_ns: list[int]) -> None:
    """One pose per PERIOD_STEPS steps of vehicle time, none missing, none twice."""
    assert times_ns, "no pose received"
    assert all(t % POSE_PERIOD_NS == 0 for t in times_ns), times_ns[:5]
    gaps = [b - a for a, b in itertools.pairwise(times_ns) if b - a != POSE_PERIOD_NS]
    assert not gaps, f"poses not at 50 Hz of vehicle time: gaps {gaps[:5]} ns"


def test_sitl_without_a_log_serves_foxglove_and_writes_no_file(tmp_path: Path, fofro) -> None:
    port = free_port(socket.SOCK_STREAM)
    proc = fofro.popen(
        "sitl", "--speed", "max", "--no-log", "--foxglove", str(port),
        "--sim-port", str(free_udp_port()), "--gcs-bind-port", str(free_udp_port()),
        "--gcs-out", f"127.0.0.1:{free_udp_port()}",
        cwd=tmp_path, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    stalled = reader = None
    try:
        stalled = FoxgloveClient(port)
        assert set(stalled.channels) == set(CHANNELS)
        for topic, channel in stalled.channels.items():
            assert channel["schemaName"] == CHANNELS[topic]
            assert (channel["encoding"], channel["schemaEncoding"]) == ("json", "jsonschema")
        assert "time" in stalled.server_info["capabilities"]
        stalled.subscribe(sorted(CHANNELS))  # and never reads again
        reader = FoxgloveClient(port)
        reader.subscribe(["/vehicle/pose", "/vehicle/model", "/vehicle/mode"])
        poses: list[int] = []
        seen: dict[str, bytes] = {}
        for topic, log_time, payload in reader.messages(timeout_s=20.0):
            seen[topic] = payload
            if topic == "/vehicle/pose":
                assert json.loads(payload)["frame_id"] == "world"
                poses.append(log_time)
                if poses[-1] - poses[0] >= 10_000_000_000:  # 10 s of vehicle time
                    break
        assert poses and poses[-1] - poses[0] >= 10_000_000_000, "the vehicle's clock stopped"
        _assert_contiguous(poses)
        model = json.loads(seen["/vehicle/model"])["entities"][0]
        assert model["frame_id"] == "fofro" and len(model["texts"]) == 12
        assert json.loads(seen["/vehicle/mode"])["mode"] == "HOLD"
    finally:
        for client in (stalled, reader):
            if client is not None:
                client.close()
        proc.send_signal(signal.SIGINT)
        _, err = fofro.finish(proc, timeout_s=30)
    assert proc.returncode == 130, err
    assert f"live Foxglove view on ws://127.0.0.1:{port}" in err
    assert list(tmp_path.rglob("*")) == [], "--no-log wrote files"


def _mcap_messages(path: Path, topics: Sequence[str]) -> list[tuple[str, int, bytes]]:
    """(topic, log time ns, data) of the log's messages on ``topics``, in file order."""
    with path.open("rb") as fh:
        reader = make_reader(fh)
        return [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in reader.iter_messages(topics=list(topics), log_time_order=False)
        ]


def test_live_messages_are_the_logs_messages(tmp_path: Path) -> None:
    port = free_port(socket.SOCK_STREAM)
    gcs_port = free_udp_port()
    stack = Stack(
        speed="max",
        gcs_outputs=(f"127.0.0.1:{gcs_port}",),
        log_dir=str(tmp_path),
        extra_fc_args=("--foxglove", str(port)),
    )
    with stack:
        client = FoxgloveClient(port)
        client.subscribe(sorted(CHANNELS))
        received, finish = client.collect_in_background()
        try:
            # The server takes a subscription on its own threads, and what it publishes before
            # then is not this client's: a STATUSTEXT at arming once came too early (loaded run
            # I). The first pose shows the subscriptions, sent in one message, are all in place.
            deadline = time.monotonic() + 20.0
            while not any(topic == "/vehicle/pose" for topic, _, _ in list(received)):
                assert time.monotonic() < deadline, "no pose within 20 s of subscribing"
                time.sleep(0.01)
            with GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0) as gcs:
                gcs.wait_until(lambda t: t.position_ned_m is not None, 10.0, what="first state")
                gcs.arm()
                gcs.goto_enu(1.0, 0.0, 2.0, tolerance_m=0.3, timeout_s=20.0)
        finally:
            finish()
            client.close()
    (log,) = tmp_path.glob("fofro-*.mcap")
    logged = set(_mcap_messages(log, sorted(CHANNELS)))
    assert {topic for topic, _, _ in received} == set(CHANNELS)
    for topic, log_time, payload in received:
        assert (topic, log_time, payload) in logged, f"{topic} at {log_time} ns is not the log's"
    _assert_contiguous([t for topic, t, _ in received if topic == "/vehicle/pose"])
    modes = [json.loads(p)["mode"] for topic, _, p in received if topic == "/vehicle/mode"]
    assert "OFFBOARD" in modes


def test_log_play_streams_the_logs_foxglove_messages(short_flight_log: Path, fofro) -> None:
    port = free_port(socket.SOCK_STREAM)
    topics = ["/vehicle/pose", "/vehicle/model", "/log"]
    proc = fofro.popen(
        "log", "play", str(short_flight_log), "--foxglove", str(port), "--speed", "20",
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        client = FoxgloveClient(port)
        client.subscribe(topics)
        received = list(client.messages(timeout_s=5.0))
        client.close()
        out, err = proc.communicate(timeout=30)
    finally:
        fofro.stop(proc)
    assert proc.returncode == 0, err
    assert f"live Foxglove view on ws://127.0.0.1:{port}; waiting for a client" in err
    # Playback waits for the subscription: every message of the log, in the log's order.
    assert received == _mcap_messages(short_flight_log, topics)
    published = len(_mcap_messages(short_flight_log, sorted(CHANNELS)))
    assert out.startswith(f"sent {published} Foxglove messages")


def test_a_taken_port_is_one_line_and_exit_2(tmp_path: Path, fofro) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = fofro("fc", "--foxglove", str(port), "--gcs-bind", "127.0.0.1:0", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"fofro fc: error: --foxglove {port}: cannot serve on 127.0.0.1:{port}: Address already in use"
    ]


@pytest.mark.parametrize(
    ("value", "problem"),
    [("0", "port must be in 1..65535, got 0"), ("65536", "port must be in 1..65535, got 65536"),
     ("port", "not a port number: 'port'")],
)  # fmt: skip
def test_a_bad_port_is_a_usage_error(value: str, problem: str, capsys: pytest.CaptureFixture[str]) -> None:
    from fofro.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["sitl", "--foxglove", value])
    assert exit_info.value.code == 2
    assert f"fofro sitl: error: argument --foxglove: {problem}" in capsys.readouterr().err


def test_the_server_speaks_foxglove_sdk_v1_only() -> None:
    """What docs/foxglove.md tells client authors: the old subprotocol name is refused."""
    from websockets.exceptions import InvalidStatus

    from logs.foxglove_live import FoxgloveLive

    live = FoxgloveLive(free_port(socket.SOCK_STREAM))
    try:
        with pytest.raises(InvalidStatus), connect(live.url, subprotocols=["foxglove.websocket.v1"]):
            pass
        with connect(live.url, subprotocols=[SUBPROTOCOL]) as ws:
            assert ws.subprotocol == SUBPROTOCOL
    finally:
        live.close()
