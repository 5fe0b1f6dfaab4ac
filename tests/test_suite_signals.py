"""The suite's children take SIGINT even when the suite was started with SIGINT ignored.

A shell without job control starts background commands with SIGINT ignored (POSIX), and a
process inherits that through exec. A suite started so (`python3 -m pytest &` in a script)
saw every SIGINT it sent a child ignored: `test_ctrl_c_stops_cleanly` got exit 0 instead of
130, the readme runner's Ctrl-C case hung, and a `fofro sitl` that never stopped ran on after
its test for good. Before conftest restored the handler, this test failed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).parent


def _with_sigint_ignored() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.timeout(300)
def test_a_suite_started_with_sigint_ignored_still_stops_its_children_with_it() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         f"{TESTS / 'test_log_play.py'}::test_ctrl_c_stops_cleanly"],
        cwd=TESTS.parent, preexec_fn=_with_sigint_ignored, start_new_session=True,
        capture_output=True, text=True, timeout=240, env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"},
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "1 passed" in done.stdout
