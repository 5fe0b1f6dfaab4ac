"""``fofro log play``: send a log's ground-station-bound frames to a ground station, at the
logged pace, so QGroundControl or MAVProxy can watch a past flight as if it were live; and/or
stream the log's Foxglove view on a live Foxglove server (``--foxglove``), so Foxglove shows
it as it would a live flight.

What is sent: every frame of the ``/mavlink/gcs/out*`` topics (telemetry to all ground
stations, and the replies that went to one), each once, in log order, to the one address the
user gives. Pace: a frame logged at vehicle time t (s since FC start) leaves
``(t - t_first) / speed`` s of wall time after the first one.
"""

from __future__ import annotations

import socket
import sys
import time

from fofro_core.cliutil import EXIT_INTERRUPTED, EXIT_OK, CliError, progress_printer
from fofro_core.udp_link import Address, parse_host_port
from fofro_fc.recording import Kind, encode_json
from logs.export import datagram
from logs.foxglove_live import FoxgloveLive
from logs.foxglove_view import LIVE_HOST, FoxgloveView
from logs.mcap_log import FlightLog, LogRecord

PROGRESS_PERIOD_S = 0.25  # wall time between progress updates
MAX_SLEEP_S = 0.1  # sleep in slices so a Ctrl-C is handled promptly
LINGER_S = 1.0  # the Foxglove server outlives the last message by this, so that clients get it


def parse_target(text: str) -> Address:
    """``udpout:HOST:PORT`` → (IPv4 address, port); raises CliError naming the problem."""
    scheme, sep, rest = text.partition(":")
    if not sep or scheme != "udpout":
        raise CliError(f"--to {text!r}: expected udpout:HOST:PORT")
    try:
        host, port = parse_host_port(rest)
    except ValueError as exc:
        raise CliError(f"--to {text!r}: {exc}") from None
    if port == 0:
        raise CliError(f"--to {text!r}: port 0 is not a destination")
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise CliError(f"--to {text!r}: cannot resolve host {host!r}: {exc}") from None
    return str(infos[0][4][0]), port  # AF_INET: (IPv4 address, port)


def play(log: FlightLog, to: str | None, speed: float = 1.0, foxglove_port: int | None = None) -> int:
    """Send the log's GCS-bound frames to ``to`` (``udpout:HOST:PORT``), and/or stream its
    Foxglove view (:mod:`logs.foxglove_view`) on a live server on ``foxglove_port``, at
    ``speed`` × the logged pace. With Foxglove the clock starts once a client has subscribed
    (and added no channel for half a second), so that it sees the flight from the start.
    Returns 0 when everything was played, 130 after a Ctrl-C. Progress (vehicle seconds
    played) goes to stderr when it is a terminal; a one-line summary per destination to
    stdout."""
    if not (speed > 0.0 and speed < float("inf")):
        raise CliError(f"--speed must be a positive finite number, got {speed}")
    if to is None and foxglove_port is None:
        raise CliError("nothing to play to: give --to udpout:HOST:PORT, --foxglove [PORT], or both")
    target = parse_target(to) if to is not None else None
    to_gcs, to_foxglove = target is not None, foxglove_port is not None
    records = [
        r
        for r in log.records
        if (to_gcs and r.kind == Kind.GCS_OUT) or (to_foxglove and FoxgloveView.wants(r.kind, r.step))
    ]
    frames = sum(1 for r in records if r.kind == Kind.GCS_OUT)
    if to_gcs and not frames:
        raise CliError(f"{log.path}: no /mavlink/gcs/out channel: nothing to play")
    if to_foxglove and not any(r.kind == Kind.STEP for r in records):
        raise CliError(f"{log.path}: no /fc/step channel: nothing to show in Foxglove")
    live = _live_server(foxglove_port, log) if foxglove_port is not None else None
    try:
        if live is not None and not _wait_for_subscriber(live):
            return EXIT_INTERRUPTED
        return _paced(records, target, live, speed)
    finally:
        if live is not None:
            live.close(linger_s=LINGER_S)


def _live_server(port: int, log: FlightLog) -> FoxgloveLive:
    try:
        live = FoxgloveLive(port)
    except RuntimeError as exc:
        raise CliError(f"--foxglove {port}: cannot serve on {LIVE_HOST}:{port}: {exc}") from None
    live.write(Kind.META, 0, 0, encode_json(log.metadata))  # the airframe, for the 3D model
    return live


def _wait_for_subscriber(live: FoxgloveLive) -> bool:
    """Wait for a Foxglove client; False after a Ctrl-C."""
    print(
        f"fofro log play: live Foxglove view on {live.url}; waiting for a client "
        "(Foxglove: Open connection → Foxglove WebSocket)",
        file=sys.stderr,
        flush=True,
    )
    try:
        while not live.wait_for_subscriber(MAX_SLEEP_S):
            pass
    except KeyboardInterrupt:
        return False
    return True


def _paced(records: list[LogRecord], target: Address | None, live: FoxgloveLive | None, speed: float) -> int:
    t0_us = records[0].time_us
    span_s = (records[-1].time_us - t0_us) * 1e-6
    progress = progress_printer(span_s, unit="s of vehicle time")
    sent = errors = 0
    frames = sum(1 for r in records if r.kind == Kind.GCS_OUT)
    start = time.monotonic()
    last_report = -PROGRESS_PERIOD_S
    status = EXIT_OK
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            for rec in records:
                due = start + (rec.time_us - t0_us) * 1e-6 / speed
                while (wait := due - time.monotonic()) > 0:
                    time.sleep(min(wait, MAX_SLEEP_S))
                if rec.kind != Kind.GCS_OUT:
                    if live is not None:  # always, by the selection in play()
                        live.write(rec.kind, rec.step, rec.time_us, rec.payload)
                elif target is not None:
                    try:
                        sock.sendto(datagram(rec), target)
                        sent += 1
                    except OSError:  # e.g. no route; a ground station may come and go
                        errors += 1
                now = time.monotonic()
                if progress is not None and now - last_report >= PROGRESS_PERIOD_S:
                    progress((rec.time_us - t0_us) * 1e-6)
                    last_report = now
        except KeyboardInterrupt:
            status = EXIT_INTERRUPTED
    if progress is not None:
        if status == EXIT_OK:
            progress(span_s)
        print(file=sys.stderr)
    wall = time.monotonic() - start
    what = "interrupted after" if status else "sent"
    if target is not None:
        failed = f", {errors} failed" if errors else ""
        print(f"{what} {sent} of {frames} frames ({span_s:.3f} s of vehicle time) to "
              f"{target[0]}:{target[1]} in {wall:.3f} s{failed}")  # fmt: skip
    if live is not None:
        print(f"{what} {live.published} Foxglove messages ({span_s:.3f} s of vehicle time) on "
              f"{live.url} in {wall:.3f} s")  # fmt: skip
    return status
