"""The ``fofro`` pytest plugin: scripted mission tests in your own repository.

Installed with the package and registered through the ``pytest11`` entry point, so any
``pytest`` run in an environment with FOFRO installed has these fixtures:

- ``fofro_stack``: ``fofro sim`` and ``fofro fc`` as processes on free loopback ports, in
  lockstep as fast as possible unless ``--fofro-speed N`` paces them, with the FC's flight
  log in the test's temporary directory;
- ``fofro_vehicle``: a :class:`~ground.client.GroundClient` connected to that stack, with the
  first vehicle state received.

Options (command line, or per test with ``@pytest.mark.fofro(speed=..., airframe=...,
scenario=..., params=...)``): ``--fofro-speed``, ``--fofro-airframe FILE.toml``,
``--fofro-scenario paper``, ``--fofro-params FILE``, ``--fofro-log-dir DIR``.

When a test that uses the stack fails, the plugin prints the flight log's path and writes
the ``fofro log plot`` figures into a directory beside it.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from fofro.stack import Stack, free_udp_port
from ground.client import GroundClient

STARTUP_TIMEOUT_S = 20.0  # wall seconds for the processes to start and the first heartbeat
_REPORTS = pytest.StashKey[dict[str, pytest.TestReport]]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("fofro", "FOFRO flight-stack fixtures (fofro_stack, fofro_vehicle)")
    group.addoption(
        "--fofro-speed",
        default="max",
        help="'max' for lockstep as fast as possible (default), or a real-time factor N",
    )
    group.addoption(
        "--fofro-airframe", metavar="FILE.toml", help="airframe for sim and FC (default: the paper's)"
    )
    group.addoption(
        "--fofro-scenario", choices=("paper",), help="simulator scenario (`fofro sim --scenario`)"
    )
    group.addoption("--fofro-params", metavar="FILE", help="parameter file the FC loads at start")
    group.addoption(
        "--fofro-log-dir", metavar="DIR", help="directory for flight logs (default: each test's tmp_path)"
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "fofro(speed=, airframe=, scenario=, params=): options of the fofro_stack fixture for this test",
    )


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    report = yield
    item.stash.setdefault(_REPORTS, {})[report.when] = report
    return report


def _option(request: pytest.FixtureRequest, name: str) -> Any:
    marker = request.node.get_closest_marker("fofro")
    if marker is not None and name in marker.kwargs:
        return marker.kwargs[name]
    return request.config.getoption(f"fofro_{name}")


class FofroStack(Stack):
    """A running :class:`~fofro.stack.Stack` with the port its telemetry goes to and its log.
    A test may :meth:`stop` it early (to read the finished log); the fixture stops it once."""

    telemetry_port: int
    log_dir: Path
    _codes: dict[str, int] | None = None

    def stop(self) -> dict[str, int]:
        if self._codes is None:
            self._codes = super().stop()
        return self._codes

    @property
    def stopped(self) -> bool:
        return self._codes is not None

    def flight_log(self) -> Path | None:
        logs = sorted(self.log_dir.glob("fofro-*.mcap"))
        return logs[-1] if logs else None


@pytest.fixture
def fofro_stack(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[FofroStack]:
    """A sim and an FC running on free ports (lockstep unless ``--fofro-speed``)."""
    speed = str(_option(request, "speed"))
    airframe, params = _option(request, "airframe"), _option(request, "params")
    log_root = _option(request, "log_dir")
    log_dir = Path(log_root) / request.node.name if log_root else tmp_path / "flight-log"
    log_dir.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    stack = FofroStack(
        speed=speed,
        scenario=_option(request, "scenario"),
        gcs_outputs=(f"127.0.0.1:{port}",),
        log_dir=str(log_dir),
        extra_sim_args=("--airframe", str(airframe)) if airframe else (),
        extra_fc_args=(
            *(("--airframe", str(airframe)) if airframe else ()),
            *(("--params", str(params)) if params else ()),
        ),
    )
    stack.telemetry_port, stack.log_dir = port, log_dir
    stack.start()
    try:
        yield stack
    finally:
        problems = [] if stack.stopped else stack.failed()
        codes = stack.stop()
        reports = request.node.stash.get(_REPORTS, {})
        if any(r.failed for r in reports.values()) or problems:
            _report_failure(request, stack, problems)
    bad = {name: code for name, code in codes.items() if code not in (0, -signal.SIGTERM)}
    if problems or bad:
        pytest.fail(f"the FOFRO stack did not run cleanly: {'; '.join(problems) or bad}")


def _report_failure(request: pytest.FixtureRequest, stack: FofroStack, problems: list[str]) -> None:
    log = stack.flight_log()
    lines = [f"fofro: {p}" for p in problems]
    if log is None:
        lines.append(f"fofro: no flight log in {stack.log_dir}")
    else:
        lines.append(f"fofro: flight log {log}")
        try:
            from logs.mcap_log import read_log
            from logs.plot import plot_log

            out = log.with_suffix("")
            out.mkdir(exist_ok=True)
            figures = plot_log(read_log(log), out)
            lines.append(f"fofro: {len(figures)} figures of `fofro log plot` in {out}")
        except Exception as exc:  # the figures are a help; the test's own failure is the news
            lines.append(f"fofro: could not plot the log: {type(exc).__name__}: {exc}")
    reporter = request.config.pluginmanager.get_plugin("terminalreporter")
    for line in lines:
        if reporter is not None:
            reporter.write_line(line)
        request.node.user_properties.append(("fofro", line))


@pytest.fixture
def fofro_vehicle(fofro_stack: FofroStack) -> Iterator[GroundClient]:
    """A ground client connected to ``fofro_stack``'s vehicle, with its first state in."""
    client = GroundClient.connect(
        f"udpin:127.0.0.1:{fofro_stack.telemetry_port}", heartbeat_timeout_s=STARTUP_TIMEOUT_S
    )
    try:
        client.wait_until(
            lambda t: t.position_ned_m is not None, 5.0, wall_timeout_s=STARTUP_TIMEOUT_S, what="first state"
        )
        yield client
    finally:
        client.close()
