"""``fofro log play``: send a log's ground-station-bound frames to a ground station, at the
logged pace, so QGroundControl or MAVProxy can watch a past flight as if it were live.

What is sent: every frame of the ``/mavlink/gcs/out*`` topics (telemetry to all ground
stations, and the replies that went to one), each once, in log order, to the one address the
user gives. Pace: a frame logged at vehicle time t (s since FC start) leaves
``(t - t_first) / speed`` s of wall time after the first one.
"""

from __future__ import annotations

import socket
import sys
import time

from fofro_fc.cliutil import EXIT_INTERRUPTED, EXIT_OK, CliError, progress_printer
from fofro_fc.udp_link import Address, parse_address
from logs.export import datagram
from logs.mcap_log import FlightLog
from logs.records import Kind

PROGRESS_PERIOD_S = 0.25  # wall time between progress updates
MAX_SLEEP_S = 0.1  # sleep in slices so a Ctrl-C is handled promptly


def parse_target(text: str) -> Address:
    """``udpout:HOST:PORT`` → (IPv4 address, port); raises CliError naming the problem."""
    scheme, sep, rest = text.partition(":")
    if not sep or scheme != "udpout":
        raise CliError(f"--to {text!r}: expected udpout:HOST:PORT")
    try:
        host, port = parse_address(rest)
    except ValueError as exc:
        raise CliError(f"--to {text!r}: {exc}") from None
    if port == 0:
        raise CliError(f"--to {text!r}: port 0 is not a destination")
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise CliError(f"--to {text!r}: cannot resolve host {host!r}: {exc}") from None
    return infos[0][4][0], port


def play(log: FlightLog, to: str, speed: float = 1.0) -> int:
    """Send the log's GCS-bound frames to ``to`` (``udpout:HOST:PORT``) at ``speed`` × the
    logged pace. Returns 0 when every frame was sent, 130 after a Ctrl-C. Progress (vehicle
    seconds played) goes to stderr when it is a terminal; a one-line summary to stdout."""
    if not (speed > 0.0 and speed < float("inf")):
        raise CliError(f"--speed must be a positive finite number, got {speed}")
    target = parse_target(to)
    frames = [(rec.time_us, datagram(rec)) for rec in log.of(Kind.GCS_OUT)]
    if not frames:
        raise CliError(f"{log.path}: no /mavlink/gcs/out channel: nothing to play")
    t0_us = frames[0][0]
    span_s = (frames[-1][0] - t0_us) * 1e-6
    progress = progress_printer(span_s, unit="s of vehicle time")
    sent = errors = 0
    start = time.monotonic()
    last_report = -PROGRESS_PERIOD_S
    status = EXIT_OK
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            for time_us, frame in frames:
                due = start + (time_us - t0_us) * 1e-6 / speed
                while (wait := due - time.monotonic()) > 0:
                    time.sleep(min(wait, MAX_SLEEP_S))
                try:
                    sock.sendto(frame, target)
                    sent += 1
                except OSError:  # e.g. no route; a ground station may come and go
                    errors += 1
                now = time.monotonic()
                if progress is not None and now - last_report >= PROGRESS_PERIOD_S:
                    progress((time_us - t0_us) * 1e-6)
                    last_report = now
        except KeyboardInterrupt:
            status = EXIT_INTERRUPTED
    if progress is not None:
        if status == EXIT_OK:
            progress(span_s)
        print(file=sys.stderr)
    wall = time.monotonic() - start
    what = "interrupted after" if status else "sent"
    failed = f", {errors} failed" if errors else ""
    print(f"{what} {sent} of {len(frames)} frames ({span_s:.3f} s of vehicle time) to "
          f"{target[0]}:{target[1]} in {wall:.3f} s{failed}")  # fmt: skip
    return status
