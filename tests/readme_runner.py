"""Runs one README code block the way a reader would, for tests/test_readme.py.

``python tests/readme_runner.py LANG BLOCK_FILE [--stack [--stack-speed N]] [--timeout S]
[--background S]``,
run by the test inside a network namespace of its own (``unshare --net``), so that the block
and the stack use the README's default ports (4560, 14580, 14550, 14540, 8765) without
meeting anything else on the machine. Here it brings the namespace's loopback up, starts a
stack (``fofro sim`` + ``fofro fc``, lockstep at ``--speed max`` unless ``--stack-speed`` says
otherwise, default ports) if asked, runs
the block in the current directory, stops the stack, and exits with the block's status:

- ``python``: the block as a script; a block with top-level ``await`` (MAVSDK's) runs in an
  asyncio loop, as in an asyncio REPL or notebook;
- ``sh``: ``bash -e -o pipefail`` on the block;
- ``--background S``: a command that runs until stopped (``fofro sitl``): it must still be
  running after S seconds; it then gets SIGINT (its process group, as from Ctrl-C) and must
  exit 0, or 130 or by the signal (interrupted).

Exit 0 means the block did what it should and the stack (if any) stayed up and stopped
cleanly.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

_PYTHON_WRAPPER = """\
import ast, asyncio, inspect, sys
path = sys.argv[1]
sys.argv = [path]
code = compile(open(path).read(), path, "exec", flags=ast.PyCF_ALLOW_TOP_LEVEL_AWAIT)
result = eval(code, {"__name__": "__main__", "__file__": path})
if inspect.iscoroutine(result):
    asyncio.run(result)
"""


def _command(lang: str, block: Path) -> list[str]:
    if lang == "python":
        return [sys.executable, "-c", _PYTHON_WRAPPER, str(block)]
    return ["bash", "-e", "-o", "pipefail", str(block)]


def _run(cmd: list[str], timeout_s: float, background_s: float | None) -> int:
    # A session of its own, so that a timeout stops the block's children too.
    proc = subprocess.Popen(cmd, start_new_session=True)
    if background_s is not None:
        try:
            code = proc.wait(background_s)
            print(f"readme runner: the command exited {code} within {background_s:g} s", file=sys.stderr)
            return 1
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C in a terminal: the whole group
            try:
                code = proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                print(f"readme runner: no exit within {timeout_s:g} s of SIGINT", file=sys.stderr)
                return 1
            return 0 if code in (0, 130, -signal.SIGINT) else 1
    try:
        code = proc.wait(timeout_s)
        return code if code >= 0 else 128 - code  # killed by a signal: the shell's number
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        print(f"readme runner: the block did not finish within {timeout_s:g} s", file=sys.stderr)
        return 1


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("lang", choices=("python", "sh"))
    parser.add_argument("block", type=Path)
    parser.add_argument("--stack", action="store_true")
    parser.add_argument("--stack-speed", default="max")
    parser.add_argument("--timeout", type=float, default=120.0)
    parser.add_argument("--background", type=float)
    args = parser.parse_args()
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    stack = None
    if args.stack:
        from fofro.stack import Stack

        stack = Stack(speed=args.stack_speed, sim_port=4560, gcs_bind_port=14580).start()
        time.sleep(0.5)  # both bound; the block itself waits for the first heartbeat
    try:
        code = _run(_command(args.lang, args.block), args.timeout, args.background)
    finally:
        if stack is not None:
            died = stack.failed()
            codes = stack.stop()
    if stack is not None:
        bad = {name: c for name, c in codes.items() if c not in (0, -signal.SIGTERM)}
        if died or bad:
            print(f"readme runner: the stack failed: {died or bad}", file=sys.stderr)
            return code or 1
    return code


if __name__ == "__main__":
    sys.exit(main())
