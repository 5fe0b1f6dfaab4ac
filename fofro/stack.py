"""A SITL stack: ``fofro sim`` and ``fofro fc`` as child processes, stopped by PID.

Like PX4's SITL launcher it wires the ports: the sim serves the plant on ``--sim-port``, the
FC is its client and sends telemetry to the usual ground-station ports (QGroundControl and
MAVProxy listen on 14550, MAVSDK-style APIs on 14540) and, for a mission, to a private port
the mission's client listens on. With an impaired link, ``fofro link-proxy`` runs between
them: the FC talks to the proxy as its simulator, and the proxy relays to the sim, dropping
(duplicating, reordering, delaying) datagrams each way.

The children die with the stack: each is told the PID of the process that started it
(:data:`PARENT_PID_ENV`) and, first thing, asks Linux to kill it when that parent dies
(:func:`exit_with_parent`), so even a ``kill -9`` of ``fofro sitl`` leaves no sim or FC
behind. SIGKILL, because a second is all they get: the FC's end is then that of a killed FC,
whose logger finishes the log without it (:mod:`logs.sink`). Linux sends it when the *thread*
that started the child ends: start stacks from a thread that lives as long as they should.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence

from fofro_core.constants import GCS_OUTPUTS, LOCALHOST
from fofro_core.process import signal_on_parent_death
from fofro_core.udp_link import format_host_port

STOP_GRACE_S = 3.0
DEFAULT_GCS_OUTPUTS = tuple(format_host_port(a) for a in GCS_OUTPUTS)
PARENT_PID_ENV = "FOFRO_EXIT_WITH_PARENT"


def exit_with_parent() -> None:
    """In a stack's child, before anything else: be killed when the process named in
    :data:`PARENT_PID_ENV` dies. The variable is consumed, so the child's own children (the
    FC's logger, which follows the FC through :mod:`logs.sink`) do not inherit it."""
    value = os.environ.pop(PARENT_PID_ENV, None)
    if value is not None and value.isdigit():
        signal_on_parent_death(signal.SIGKILL, int(value))


# Ports for children to bind come from below Linux's default ephemeral range (32768-60999):
# the kernel gives every socket bound to port 0, and every client socket, a port from that
# range, so none of them can take a port between our check and the child's bind, as one did
# under load when these came from port 0 themselves. And one process never hands out a port
# twice. The start is random, so that processes handing out ports at once rarely meet.
_CHILD_PORTS = range(20000, 32768)
_handed_out: set[int] = set()
_rng = random.Random()


def free_port(kind: socket.SocketKind = socket.SOCK_DGRAM) -> int:
    """A port on loopback, free a moment ago, for a child process to bind: UDP by default,
    TCP with ``socket.SOCK_STREAM``."""
    start = _rng.randrange(len(_CHILD_PORTS))
    for i in range(len(_CHILD_PORTS)):
        port = _CHILD_PORTS[(start + i) % len(_CHILD_PORTS)]
        if port in _handed_out:
            continue
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind((LOCALHOST, port))
            except OSError:
                continue
        _handed_out.add(port)
        return port
    raise RuntimeError(f"no free port left in {_CHILD_PORTS.start}-{_CHILD_PORTS.stop - 1} on {LOCALHOST}")


def free_udp_port() -> int:
    """A UDP port on loopback for a child process to bind (see :func:`free_port`)."""
    return free_port(socket.SOCK_DGRAM)


def _fofro(*args: str) -> list[str]:
    return [sys.executable, "-m", "fofro", *args]


class Stack:
    """``fofro sim`` and ``fofro fc`` as child processes, stopped by PID on exit.

    Args:
        speed: "max" for lockstep as fast as possible, or a real-time factor.
        scenario: passed to ``fofro sim --scenario`` (e.g. "paper"), or None.
        gcs_outputs: ground-station addresses for the FC to send to.
        log_dir: passed to the FC, when given.
        extra_sim_args, extra_fc_args: anything else for either process.
        fc_sim_address: where the FC sends to instead of the sim (a relay between them).
        link_impairment: None for a direct simulator link, else ``fofro link-proxy`` options
            (``--loss PCT``, ``--dup PCT``, ``--seed N``...) for a proxy between FC and sim.
    """

    def __init__(
        self,
        speed: str = "1",
        scenario: str | None = None,
        sim_port: int | None = None,
        gcs_bind_port: int | None = None,
        gcs_outputs: Sequence[str] = DEFAULT_GCS_OUTPUTS,
        log_dir: str | None = None,
        extra_sim_args: Sequence[str] = (),
        extra_fc_args: Sequence[str] = (),
        quiet: bool = True,
        fc_sim_address: str | None = None,
        link_impairment: Sequence[str] | None = None,
    ) -> None:
        self.sim_port = sim_port or free_udp_port()
        self.gcs_bind_port = gcs_bind_port if gcs_bind_port is not None else free_udp_port()
        sim_cmd = _fofro("sim", "--port", str(self.sim_port), "--speed", speed, *extra_sim_args)
        if scenario:
            sim_cmd += ["--scenario", scenario]
        self.commands = {"sim": sim_cmd}
        self.proxy_port: int | None = None
        if link_impairment is not None:
            if fc_sim_address is not None:
                raise ValueError(
                    "an impaired link needs the FC's simulator link, which goes to a relay already"
                )
            self.proxy_port = free_udp_port()
            fc_sim_address = f"{LOCALHOST}:{self.proxy_port}"
            self.commands["link-proxy"] = _fofro(
                "link-proxy",
                "--listen",
                fc_sim_address,
                "--to",
                f"{LOCALHOST}:{self.sim_port}",
                *link_impairment,
            )
        fc_cmd = _fofro(
            "fc",
            "--sim",
            fc_sim_address or f"{LOCALHOST}:{self.sim_port}",
            "--gcs-bind",
            f"{LOCALHOST}:{self.gcs_bind_port}",
            *extra_fc_args,
        )
        for out in gcs_outputs:
            fc_cmd += ["--gcs-out", out]
        if log_dir:
            fc_cmd += ["--log-dir", log_dir]
        if quiet:
            for cmd in (*self.commands.values(), fc_cmd):
                cmd.append("--quiet")
        self.commands["fc"] = fc_cmd
        # Linux only (sched_getaffinity); elsewhere the processes float, only slower.
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        self.lockstep_cpu = cpus[-1] if speed == "max" and len(cpus) > 1 else None
        self.processes: dict[str, subprocess.Popen[bytes]] = {}

    def start(self) -> Stack:
        env = {**os.environ, PARENT_PID_ENV: str(os.getpid())}
        for name, cmd in self.commands.items():
            # A new session: a Ctrl-C in the terminal reaches sitl, which stops the children
            # in order, rather than all of them at once.
            self.processes[name] = subprocess.Popen(cmd, start_new_session=True, env=env)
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
