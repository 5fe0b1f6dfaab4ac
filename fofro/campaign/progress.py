"""A progress bar on stderr: redrawn in place on a terminal, a line per tenth otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO

REDRAW_S = 0.2


class ProgressBar:
    """Call with the fraction done (0-1); :meth:`close` ends the line."""

    def __init__(self, label: str, stream: TextIO | None = None, width: int = 30) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = self.stream.isatty()
        self._start = time.monotonic()
        self._drawn = -1.0
        self._tenth = -1

    def __call__(self, fraction: float) -> None:
        fraction = min(max(fraction, 0.0), 1.0)
        now = time.monotonic()
        elapsed = now - self._start
        if self.tty:
            if now - self._drawn < REDRAW_S and fraction < 1.0:
                return
            self._drawn = now
            filled = round(fraction * self.width)
            eta = elapsed / fraction - elapsed if fraction > 0 else float("nan")
            bar = "#" * filled + "." * (self.width - filled)
            text = f"\r{self.label} [{bar}] {100 * fraction:5.1f} %  {elapsed:6.1f} s  eta {eta:6.1f} s"
            print(text, end="", file=self.stream, flush=True)
        elif int(fraction * 10) > self._tenth:
            self._tenth = int(fraction * 10)
            print(
                f"{self.label}: {100 * fraction:5.1f} % after {elapsed:.1f} s", file=self.stream, flush=True
            )

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)
