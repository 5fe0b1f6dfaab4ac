"""The FC side of the onboard logger: records go into a buffer that is handed to a separate
logger process (``python -m logs.sink``) through a pipe, the way PX4's logger runs beside the
controller. Packing a record costs the 1 kHz loop well under a microsecond; formatting JSON
and MCAP costs tens, and happens in the other process, on the other core.

Crash safety: the buffer goes down the pipe at least every ``FLUSH_PERIOD_S`` of wall time.
If the FC is killed, the logger process reads what reached the pipe, then finishes the MCAP
file properly; so a ``kill -9`` of the FC loses at most that period.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import os
import subprocess
import sys
import time
from pathlib import Path

from logs.records import HEADER, Kind, encode_json

FLUSH_PERIOD_S = 0.1
FLUSH_BYTES = 256 * 1024
_F_SETPIPE_SZ = 1031  # Linux: grow the pipe so a busy logger rarely back-pressures the loop


def log_path(log_dir: str | Path, now: dt.datetime | None = None) -> Path:
    """``LOG_DIR/fofro-YYYYmmddTHHMMSS.ffffffZ.mcap``: names sort by start time (UTC)."""
    now = now or dt.datetime.now(dt.UTC)
    return Path(log_dir) / f"fofro-{now.strftime('%Y%m%dT%H%M%S.%fZ')}.mcap"


class Recorder:
    """Buffered record writer to any binary sink with ``write`` and ``flush``."""

    def __init__(self, sink, clock=time.monotonic) -> None:
        self._sink = sink
        self._clock = clock
        self._buffer = bytearray()
        self._last_flush = clock()
        self._pack = HEADER.pack
        self.step = 0
        self.time_us = 0

    def record(self, kind: Kind, payload: bytes) -> None:
        buf = self._buffer
        buf += self._pack(kind, self.step, self.time_us, len(payload))
        buf += payload
        if len(buf) >= FLUSH_BYTES:
            self.flush()

    def event(self, value: dict[str, object]) -> None:
        self.record(Kind.EVENT, encode_json(value))

    def maybe_flush(self) -> None:
        """Called once per loop pass: flush when the period has passed."""
        if self._buffer and self._clock() - self._last_flush >= FLUSH_PERIOD_S:
            self.flush()

    def flush(self) -> None:
        self._last_flush = self._clock()
        if self._buffer:
            self._sink.write(self._buffer)
            self._sink.flush()
            self._buffer = bytearray()

    def close(self) -> None:
        self.flush()
        self._sink.close()


class LoggerProcess:
    """Starts ``python -m logs.sink PATH`` and gives a :class:`Recorder` writing to it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        # A session of its own: a Ctrl-C meant for the FC must not kill the logger first.
        self.process = subprocess.Popen(
            [sys.executable, "-m", "logs.sink", str(path)], stdin=subprocess.PIPE, start_new_session=True
        )
        assert self.process.stdin is not None
        # The FC may be pinned to one core (fofro sitl in lockstep); the logger's work is
        # parallel to the loop, so it may run anywhere.
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setaffinity(self.process.pid, set(range(os.cpu_count() or 1)))
        # Without it the default 64 KiB pipe works too, with more back-pressure.
        with contextlib.suppress(OSError):
            fcntl.fcntl(self.process.stdin.fileno(), _F_SETPIPE_SZ, 1 << 20)
        self.recorder = Recorder(self.process.stdin)

    def close(self, timeout_s: float = 10.0) -> int:
        """Flush, close the pipe and wait for the logger to finish the file."""
        with contextlib.suppress(BrokenPipeError):
            self.recorder.close()
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()


def run_metadata(airframe: dict[str, object], params: dict[str, float], argv: list[str]) -> dict[str, object]:
    """What every log says about its run: package version, git revision, airframe, parameters."""
    from fofro_fc import __version__

    return {
        "package": "fofro",
        "version": __version__,
        "git_revision": _git_revision(),
        "airframe": airframe,
        "parameters": params,
        "command_line": argv,
        "started_utc": dt.datetime.now(dt.UTC).isoformat(),
        "pid": os.getpid(),
    }


def _git_revision() -> str | None:
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None
