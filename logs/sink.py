"""``python -m logs.sink FILE.mcap``: the logger process. Reads the FC's record stream on
stdin and writes the MCAP file; on end of input (the FC exited or was killed) it finishes the
file properly. Chunks are closed at least every ``CHUNK_PERIOD_S`` of wall time, so even a
``kill -9`` of this process loses little."""

from __future__ import annotations

import signal
import sys
import time

from logs.mcap_log import McapLogWriter
from logs.records import HEADER

CHUNK_PERIOD_S = 0.25


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m logs.sink FILE.mcap", file=sys.stderr)
        return 2
    # The FC stops us by closing the pipe; a terminal Ctrl-C must not cut the file short.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    writer = McapLogWriter(argv[0])
    stream = sys.stdin.buffer
    pending = bytearray()
    last_chunk = time.monotonic()
    size = HEADER.size
    try:
        while True:
            data = stream.read1(1 << 20)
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
    sys.exit(main(sys.argv[1:]))
