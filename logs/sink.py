"""``python -m logs.sink [FILE.mcap] [--profile lean|full] [--max-mb N] [--foxglove PORT]
[--parent FC_PID]``: the logger process. Reads the FC's record stream on stdin and writes the
MCAP file; on end of input (the FC exited or was killed) it finishes the file properly. Chunks
are closed at least every ``CHUNK_PERIOD_S`` of wall time, so even a ``kill -9`` of this
process loses little.

``--profile`` chooses the container (:data:`fofro_fc.recording.LOG_PROFILES`: batches for
lean, one message per record for full); past ``--max-mb`` MiB the writer finishes the file and
this process reads on to the end of its input, dropping what comes, so the FC never blocks.

With ``--foxglove PORT`` it also serves the live Foxglove view (:mod:`logs.foxglove_live`) from
the same records, off the FC's loop; without a FILE it serves only that and writes nothing.

Given the FC's PID, the logger follows the FC: when the FC dies (killed, or with the stack that
started it), Linux sends the logger SIGTERM, and it takes at most ``DRAIN_AFTER_FC_DEATH_S``
more of what the pipe still holds before it finishes the file and exits, so it never outlives
the FC by much, however far behind it was (before its file is open it just exits). An FC that
stops normally waits for its logger, which then writes everything.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from typing import Protocol

from fofro_core.process import signal_on_parent_death

CHUNK_PERIOD_S = 0.25
DRAIN_AFTER_FC_DEATH_S = 0.3


class RecordConsumer(Protocol):
    """What the records go to: the MCAP writer, the live Foxglove server."""

    def write(self, kind: int, step: int, time_us: int, payload: bytes) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


class _Fanout:
    """Every record to every consumer."""

    def __init__(self, consumers: list[RecordConsumer]) -> None:
        self.consumers = consumers

    def write(self, kind: int, step: int, time_us: int, payload: bytes) -> None:
        for consumer in self.consumers:
            consumer.write(kind, step, time_us, payload)

    def flush(self) -> None:
        for consumer in self.consumers:
            consumer.flush()

    def close(self) -> None:
        for consumer in self.consumers:
            consumer.close()


def _parser() -> argparse.ArgumentParser:
    """The arguments (argparse: the record format's module is not imported to parse them)."""
    p = argparse.ArgumentParser(prog="python -m logs.sink", description="the FC's logger process")
    p.add_argument("path", nargs="?", metavar="FILE.mcap")
    p.add_argument("--profile", help="the log profile, lean (default) or full")
    p.add_argument("--max-mb", type=float, help="finish the file once it holds this many MiB")
    p.add_argument("--foxglove", type=int, metavar="PORT", help="serve the live Foxglove view")
    p.add_argument("--parent", type=int, metavar="FC_PID", help="the FC: follow it when it dies")
    return p


def _consumers(args: argparse.Namespace, batched: bool) -> list[RecordConsumer]:
    """The MCAP writer for ``args.path`` and the live Foxglove server on ``args.foxglove``, as
    asked."""
    from logs.mcap_log import McapLogWriter

    path, port = args.path, args.foxglove
    consumers: list[RecordConsumer] = []
    if path is not None:
        max_bytes = None if args.max_mb is None else round(args.max_mb * 2**20)
        consumers.append(McapLogWriter(path, batched=batched, max_bytes=max_bytes))
    if port is not None:
        from logs.foxglove_live import FoxgloveLive
        from logs.foxglove_view import LIVE_HOST

        try:
            consumers.append(FoxgloveLive(port))
        except RuntimeError as exc:  # the port is taken: the log, if any, goes on without it
            where = f"{LIVE_HOST}:{port}"
            print(f"logs.sink: no live Foxglove view: cannot serve {where}: {exc}", file=sys.stderr)
    return consumers


def main(argv: list[str]) -> int:
    parser = _parser()
    args = parser.parse_args(argv)  # exits 2 for bad arguments
    if args.path is None and args.foxglove is None:
        parser.error("nothing to do: give FILE.mcap, --foxglove PORT or both")
    # The FC stops us by closing the pipe; a terminal Ctrl-C must not cut the file short.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    deadline = [math.inf]  # when to stop reading: set once the FC has died
    writing = [False]

    def fc_died(*_: object) -> None:
        if not writing[0]:
            os._exit(0)  # still starting: no file to finish, and the imports could take seconds
        deadline[0] = min(deadline[0], time.monotonic() + DRAIN_AFTER_FC_DEATH_S)

    signal.signal(signal.SIGTERM, fc_died)
    if args.parent is not None:
        signal_on_parent_death(signal.SIGTERM, args.parent)
    # Imported only now, with the signals set: they take seconds on a loaded machine (the
    # record format's module brings scipy along), and an FC that dies meanwhile must be seen.
    from fofro_fc.recording import DEFAULT_LOG_PROFILE, HEADER, LOG_PROFILES

    profile = LOG_PROFILES.get(args.profile or DEFAULT_LOG_PROFILE)
    if profile is None:
        parser.error(f"--profile must be one of {', '.join(sorted(LOG_PROFILES))}, got {args.profile!r}")
    consumers = _consumers(args, profile.batched)
    writer: RecordConsumer = consumers[0] if len(consumers) == 1 else _Fanout(consumers)
    writing[0] = True
    stdin = sys.stdin.fileno()
    pending = bytearray()
    last_chunk = time.monotonic()
    size = HEADER.size
    try:
        while time.monotonic() < deadline[0]:
            # What the pipe holds, in pieces small enough that the deadline is seen soon.
            data = os.read(stdin, 1 << 16)  # b"" at its end
            if not data:
                break
            pending += data
            offset = 0
            while len(pending) - offset >= size:
                kind, step, time_us, length = HEADER.unpack_from(pending, offset)
                end = offset + size + length
                if end > len(pending):
                    break
                writer.write(kind, step, time_us, bytes(pending[offset + size : end]))
                offset = end
            del pending[:offset]
            if time.monotonic() - last_chunk >= CHUNK_PERIOD_S:
                writer.flush()
                last_chunk = time.monotonic()
    finally:
        writer.close()
    return 0


if __name__ == "__main__":
    status = main(sys.argv[1:])
    # The file is finished and closed: skip the interpreter's teardown, so that a logger that
    # follows its dead FC is gone as soon as its file is.
    sys.stderr.flush()
    os._exit(status)
