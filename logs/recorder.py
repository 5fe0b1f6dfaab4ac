"""The FC side of the onboard logger: records go into a buffer that is handed to a separate
logger process (``python -m logs.sink``) through a pipe, the way PX4's logger runs beside the
controller. Packing a record costs the 1 kHz loop well under a microsecond; formatting JSON
and MCAP costs tens, and happens in the other process, on the other core.

Crash safety: the buffer goes down the pipe at least every ``FLUSH_PERIOD_S`` of wall time.
If the FC is killed, the logger process reads what reached the pipe, then finishes the MCAP
file properly; so a ``kill -9`` of the FC loses at most that period. The logger follows the FC:
the pipe ends when the FC dies, and Linux tells the logger too (see :mod:`logs.sink`).

If the logger dies instead, the next write finds the pipe broken: the recorder then drops and
counts every record from there on, and says so in :attr:`BufferedRecorder.failure`, which the FC
reports; the flight goes on.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from fofro_fc.recording import DEFAULT_LOG_PROFILE, HEADER, Kind, encode_json

FLUSH_PERIOD_S = 0.1
FLUSH_BYTES = 256 * 1024
_F_SETPIPE_SZ = 1031  # Linux: grow the pipe so a busy logger rarely back-pressures the loop


def log_path(log_dir: str | Path, now: dt.datetime | None = None) -> Path:
    """``LOG_DIR/fofro-YYYYmmddTHHMMSS.ffffffZ.mcap``: names sort by start time (UTC)."""
    now = now or dt.datetime.now(dt.UTC)
    return Path(log_dir) / f"fofro-{now.strftime('%Y%m%dT%H%M%S.%fZ')}.mcap"


class BufferedRecorder:
    """Buffered record writer to any binary sink with ``write`` and ``flush``.

    Attributes:
        failure: None while the sink takes what it is given; after a write failed, what
            happened (the records since the last good write are lost, and later ones dropped).
        dropped: records lost or dropped since the failure.
    """

    def __init__(self, sink, clock=time.monotonic) -> None:
        self._sink = sink
        self._clock = clock
        self._buffer = bytearray()
        self._buffered = 0
        self._last_flush = clock()
        self._pack = HEADER.pack
        self.step = 0
        self.time_us = 0
        self.failure: str | None = None
        self.dropped = 0

    def record(self, kind: Kind, payload: bytes) -> None:
        buf = self._buffer
        buf += self._pack(kind, self.step, self.time_us, len(payload))
        buf += payload
        self._buffered += 1
        if len(buf) >= FLUSH_BYTES:
            self.flush()

    def _drop(self, kind: Kind, payload: bytes) -> None:
        self.dropped += 1

    def event(self, value: dict[str, object]) -> None:
        self.record(Kind.EVENT, encode_json(value))

    def maybe_flush(self) -> None:
        """Called once per loop pass: flush when the period has passed."""
        if self._buffer and self._clock() - self._last_flush >= FLUSH_PERIOD_S:
            self.flush()

    def flush(self) -> None:
        self._last_flush = self._clock()
        if self._buffer and self.failure is None:
            try:
                self._sink.write(self._buffer)
                self._sink.flush()
            except OSError as exc:  # BrokenPipeError: the logger process is gone
                self._fail(exc)
            self._buffer = bytearray()
            self._buffered = 0

    def _fail(self, exc: OSError) -> None:
        self.failure = self.describe_failure(exc)
        self.dropped += self._buffered
        # From here on a record costs a counter increment: the instance attribute shadows
        # the method, so the loop's fast path never tests a flag.
        self.record = self._drop  # type: ignore[method-assign]

    def describe_failure(self, exc: OSError) -> str:
        """What :attr:`failure` says when writing failed with ``exc``."""
        return f"log writer failed: {exc.strerror or exc}"

    def close(self) -> None:
        self.flush()
        if self.failure is None:
            self._sink.close()
        else:
            with contextlib.suppress(OSError):  # what the sink still buffers cannot go anywhere
                self._sink.close()


class LoggerProcess:
    """Starts ``python -m logs.sink [PATH] [--foxglove PORT]`` and gives a
    :class:`BufferedRecorder` writing to it: the MCAP log at ``path``, the live Foxglove view
    on ``foxglove_port``, or both.

    Args:
        profile: the log's :data:`~fofro_fc.recording.LOG_PROFILES` name (the FC's own part
            of it, the STEP decimation, is its configuration's ``step_record_every``).
        max_mb: the logger finishes the file once it holds this many MiB (None: no limit).
    """

    def __init__(
        self,
        path: Path | None,
        foxglove_port: int | None = None,
        profile: str = DEFAULT_LOG_PROFILE,
        max_mb: float | None = None,
    ) -> None:
        self.path = path
        args = []
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            args += [str(path), "--profile", profile] + (
                [] if max_mb is None else ["--max-mb", f"{max_mb:g}"]
            )
        if foxglove_port is not None:
            args += ["--foxglove", str(foxglove_port)]
        # A session of its own: a Ctrl-C meant for the FC must not kill the logger first.
        self.process = subprocess.Popen(
            [sys.executable, "-m", "logs.sink", *args, "--parent", str(os.getpid())],
            stdin=subprocess.PIPE,
            start_new_session=True,
        )
        assert self.process.stdin is not None
        # The FC may be pinned to one core (fofro sitl in lockstep); the logger's work is
        # parallel to the loop, so it may run anywhere.
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setaffinity(self.process.pid, set(range(os.cpu_count() or 1)))
        # Without it the default 64 KiB pipe works too, with more back-pressure.
        with contextlib.suppress(OSError):
            fcntl.fcntl(self.process.stdin.fileno(), _F_SETPIPE_SZ, 1 << 20)
        self.recorder = _PipeRecorder(self)

    def close(self, timeout_s: float = 10.0) -> int:
        """Flush, close the pipe and wait for the logger to finish the file; its exit code."""
        self.recorder.close()
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()

    @property
    def output(self) -> str:
        """What the logger writes, in words: its log file, or the live view alone."""
        return f"log {self.path}" if self.path is not None else "the live Foxglove view"

    def outcome(self) -> str | None:
        """After :meth:`close`: what went wrong with the log, or None if it is complete."""
        code = self.process.returncode
        if self.recorder.failure is None and code == 0:
            return None
        how = f"was killed by {signal.Signals(-code).name}" if code < 0 else f"exited with {code}"
        return f"logger process {self.process.pid} {how}: {self.output} " + (
            f"ends early, {self.recorder.dropped} records dropped"
            if self.recorder.failure
            else "may be incomplete"
        )


class _PipeRecorder(BufferedRecorder):
    """The recorder of a :class:`LoggerProcess`: its failure names the process and the log."""

    def __init__(self, logger: LoggerProcess) -> None:
        super().__init__(logger.process.stdin)
        self._logger = logger

    def describe_failure(self, exc: OSError) -> str:
        # The process has closed the pipe, but whether it has exited yet, and how, is not
        # asked here: that would wait inside the control loop. outcome() tells, at the end.
        logger = self._logger
        return f"logger process {logger.process.pid} died: {logger.output} ends here"
