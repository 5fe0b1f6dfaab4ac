"""Processes that end with their parent: Linux's ``PR_SET_PDEATHSIG``, asked for through
``prctl`` by the child itself, first thing after it starts.

The kernel sends the signal when the parent *thread* that started the child ends, so start
children from a thread that lives as long as they should. Elsewhere than on Linux this asks
nothing (the children of a killed parent then live on).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def signal_on_parent_death(sig: signal.Signals, parent_pid: int) -> None:
    """Have ``sig`` sent to this process when its parent (``parent_pid``) dies; if it died
    already, before we could ask, send ``sig`` now."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)
