"""The fofro pytest plugin used as a user would: a fresh directory outside the repository, a
plan file and a test file, and a real ``pytest`` subprocess that finds the fixtures through
the ``pytest11`` entry point."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_readme import readme_block

pytestmark = pytest.mark.timeout(240)

REPO = Path(__file__).resolve().parents[1]
FAILING_TEST = """

import pytest


@pytest.mark.fofro(speed="max")
def test_that_fails(fofro_vehicle):
    fofro_vehicle.arm()
    fofro_vehicle.wait_vehicle_time(1.0)
    assert fofro_vehicle.telemetry().mode is None, "this test fails on purpose"
"""
# The README's example, and a test that fails on purpose.
USER_TESTS = readme_block("def test_square(fofro_vehicle)").code + FAILING_TEST


def test_plugin_from_a_directory_outside_the_repository(tmp_path):
    work = tmp_path / "my-drone-tests"
    work.mkdir()
    assert REPO not in work.parents
    shutil.copy(REPO / "examples" / "missions" / "square.plan", work / "square.plan")
    (work / "test_my_mission.py").write_text(USER_TESTS)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTEST_ADDOPTS")}
    env.pop("PYTEST_DISABLE_PLUGIN_AUTOLOAD", None)
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--basetemp={tmp_path / 'base'}"],
        cwd=work, env=env, capture_output=True, text=True, timeout=220,
    )  # fmt: skip
    out = done.stdout + done.stderr
    assert done.returncode == 1, out  # one test fails on purpose
    assert re.search(r"1 failed, 1 passed", out), out
    # The failure names the flight log and the figures written beside it.
    log = re.search(r"fofro: flight log (\S+\.mcap)", out)
    assert log is not None, out
    log_path = Path(log.group(1))
    assert log_path.is_file() and log_path.stat().st_size > 0
    figures = re.search(r"fofro: (\d+) figures of `fofro log plot` in (\S+)", out)
    assert figures is not None, out
    pngs = sorted(Path(figures.group(2)).glob("*.png"))
    assert len(pngs) == int(figures.group(1)) > 0 and Path(figures.group(2)).parent == log_path.parent
    # Only the failing test reports its log.
    assert out.count("fofro: flight log") == 1
