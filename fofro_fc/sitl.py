"""``fofro sitl``: the simulator and the flight controller as two processes, optionally a
mission, and a clean shutdown of everything it started.

Like PX4's SITL launcher it wires the ports: the sim serves the plant on ``--sim-port``, the
FC is its client and sends telemetry to the usual ground-station ports (QGroundControl and
MAVProxy listen on 14550, MAVSDK-style APIs on 14540) and, for a mission, to a private port
the mission's client listens on.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from fofro_fc.cliutil import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, CliError

STOP_GRACE_S = 3.0


def free_udp_port() -> int:
    """A UDP port on loopback that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fofro(*args: str) -> list[str]:
    return [sys.executable, "-m", "fofro_fc.cli", *args]


class Stack:
    """``fofro sim`` and ``fofro fc`` as child processes, stopped by PID on exit.

    Args:
        speed: "max" for lockstep as fast as possible, or a real-time factor.
        scenario: passed to ``fofro sim --scenario`` (e.g. "paper"), or None.
        gcs_outputs: ground-station addresses for the FC to send to.
        log_dir: passed to the FC, when given.
        extra_sim_args, extra_fc_args: anything else for either process.
        fc_sim_address: where the FC sends to instead of the sim (a relay between them).
    """

    def __init__(
        self,
        speed: str = "1",
        scenario: str | None = None,
        sim_port: int | None = None,
        gcs_bind_port: int | None = None,
        gcs_outputs: Sequence[str] = ("127.0.0.1:14550", "127.0.0.1:14540"),
        log_dir: str | None = None,
        extra_sim_args: Sequence[str] = (),
        extra_fc_args: Sequence[str] = (),
        quiet: bool = True,
        fc_sim_address: str | None = None,
    ) -> None:
        self.sim_port = sim_port or free_udp_port()
        self.gcs_bind_port = gcs_bind_port if gcs_bind_port is not None else free_udp_port()
        sim_cmd = _fofro("sim", "--port", str(self.sim_port), "--speed", speed, *extra_sim_args)
        if scenario:
            sim_cmd += ["--scenario", scenario]
        fc_cmd = _fofro(
            "fc",
            "--sim",
            fc_sim_address or f"127.0.0.1:{self.sim_port}",
            "--gcs-bind",
            f"127.0.0.1:{self.gcs_bind_port}",
            *extra_fc_args,
        )
        for out in gcs_outputs:
            fc_cmd += ["--gcs-out", out]
        if log_dir:
            fc_cmd += ["--log-dir", log_dir]
        if quiet:
            sim_cmd.append("--quiet")
            fc_cmd.append("--quiet")
        self.commands = {"sim": sim_cmd, "fc": fc_cmd}
        # Linux only (sched_getaffinity); elsewhere the processes float, only slower.
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        self.lockstep_cpu = cpus[-1] if speed == "max" and len(cpus) > 1 else None
        self.processes: dict[str, subprocess.Popen[bytes]] = {}

    def start(self) -> Stack:
        for name, cmd in self.commands.items():
            # A new session: a Ctrl-C in the terminal reaches sitl, which stops the children
            # in order, rather than all of them at once.
            self.processes[name] = subprocess.Popen(cmd, start_new_session=True)
        if self.lockstep_cpu is not None:
            # In lockstep the sim and the FC never run at the same time: each waits for the
            # other. On one core a hand-over is a context switch; across cores it is a wake-up
            # of an idle CPU, which on this kind of VM costs more than the step itself
            # (measured: 5.4× → 7.5× real time).
            for proc in self.processes.values():
                os.sched_setaffinity(proc.pid, {self.lockstep_cpu})
        return self

    def failed(self) -> list[str]:
        """Parts that exited on their own."""
        return [f"{n} exited with {p.returncode}" for n, p in self.processes.items() if p.poll() is not None]

    def stop(self) -> dict[str, int]:
        """SIGTERM each child by PID, SIGKILL after a grace period; returns exit codes."""
        for proc in self.processes.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        codes = {}
        deadline = time.monotonic() + STOP_GRACE_S
        for name, proc in self.processes.items():
            try:
                codes[name] = proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                codes[name] = proc.wait()
        return codes

    def __enter__(self) -> Stack:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def cmd_sitl(args: argparse.Namespace) -> int:
    speed = args.speed
    if speed != "max":
        try:
            if not float(speed) > 0:
                raise ValueError
        except ValueError:
            raise CliError(f"--speed must be 'max' or a positive factor, got {speed!r}") from None
    mission_port = free_udp_port() if args.mission else None
    outputs = list(args.gcs_out or ["127.0.0.1:14550", "127.0.0.1:14540"])
    if mission_port is not None:
        outputs.append(f"127.0.0.1:{mission_port}")
    log_dir = None if args.no_log else args.log_dir
    stack = Stack(
        speed=speed,
        scenario="paper" if args.mission == "paper" else args.scenario,
        sim_port=args.sim_port,
        gcs_bind_port=args.gcs_bind_port,
        gcs_outputs=outputs,
        log_dir=log_dir,
        quiet=not args.verbose,
    )
    interrupted = []
    signal.signal(signal.SIGTERM, lambda *_: interrupted.append(True))
    print(
        f"fofro sitl: sim on 127.0.0.1:{stack.sim_port}, FC GCS link 127.0.0.1:{stack.gcs_bind_port}, "
        f"telemetry to {', '.join(outputs)}; speed {speed}",
        file=sys.stderr,
        flush=True,
    )
    stack.start()
    status = EXIT_OK
    try:
        if args.mission:
            status = _run_mission(args, mission_port)  # type: ignore[arg-type]
        else:
            print("fofro sitl: running; Ctrl-C stops it", file=sys.stderr, flush=True)
            while not interrupted and not stack.failed():
                time.sleep(0.2)
    except KeyboardInterrupt:
        status = EXIT_INTERRUPTED
    finally:
        problems = stack.failed()
        codes = stack.stop()
    if log_dir is not None:
        logs = sorted(Path(log_dir).glob("fofro-*.mcap"))
        if logs:
            print(f"fofro sitl: flight log {logs[-1]}", file=sys.stderr)
    bad = {n: c for n, c in codes.items() if c not in (0, -signal.SIGTERM)}
    if problems or bad:
        print(f"fofro sitl: part failed: {'; '.join(problems) or bad}", file=sys.stderr)
        return EXIT_FAILED
    return status if not interrupted else EXIT_INTERRUPTED


def _run_mission(args: argparse.Namespace, port: int) -> int:
    from ground.client import GroundClient
    from ground.errors import GroundError
    from ground.mission import fly_paper_mission

    try:
        with GroundClient.connect(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=20.0) as client:
            summary = fly_paper_mission(client, duration_s=args.duration, rate_hz=args.rate)
    except GroundError as exc:
        print(f"fofro sitl: mission failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    text = json.dumps(summary, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sitl",
        help="run sim + FC as processes, optionally fly a mission, stop cleanly",
        description="Start `fofro sim` and `fofro fc`, optionally fly a mission over MAVLink, "
        "and stop both by PID on exit (SIGINT/SIGTERM). Exit code 1 if a part failed.",
    )
    p.add_argument(
        "--speed",
        default="1",
        help="real-time factor N, or 'max' for lockstep as fast as possible (default: 1)",
    )
    p.add_argument("--mission", choices=("paper",), help="fly a mission, print its summary, then stop")
    p.add_argument("--duration", type=float, default=30.0, help="mission duration in vehicle seconds")
    p.add_argument("--rate", type=float, default=50.0, help="mission target rate in vehicle Hz")
    p.add_argument("--out", help="write the mission summary JSON here too")
    p.add_argument("--scenario", choices=("paper",), help="simulator scenario without a mission")
    p.add_argument("--sim-port", type=int, default=4560, help="simulator port (default: 4560)")
    p.add_argument("--gcs-bind-port", type=int, default=14580, help="FC GCS-link port (default: 14580)")
    p.add_argument(
        "--gcs-out",
        action="append",
        metavar="HOST:PORT",
        help="ground-station address for the FC; repeatable (default: 127.0.0.1:14550, :14540)",
    )
    p.add_argument(
        "--log-dir",
        default="flight-logs",
        help="directory for the FC's MCAP flight log (default: %(default)s)",
    )
    p.add_argument("--no-log", action="store_true", help="run the FC without its onboard logger")
    p.add_argument("--verbose", action="store_true", help="let sim and FC print their own start/stop lines")
    p.set_defaults(func=cmd_sitl)
