"""Issue 10's bad input, refused alike by `fofro sitl`, `fofro paper` and `fofro fc` (exit 2, one
line naming the value), before any process starts or any file is written."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from fofro.cli import CommandParser
from fofro.commands.plant_options import add_plant_options, sim_arguments

pytestmark = pytest.mark.timeout(120)

PLANT_CASES = [
    (["--fail-rotor", "13@5"], "rotor 13"), (["--fail-rotor", "0@5"], "rotor 0"),
    (["--fail-rotor", "11@-1"], "-1"), (["--fail-rotor", "11@nan"], "nan"),
    (["--mismatch", "wingspan=+3%"], "'wingspan'"), (["--mismatch", "mass=-100%"], "mass=-100%"),
    (["--mismatch", "Jxx=-90%"], "Jxx=-90%"), (["--state-delay-ms", "2.5"], "2.5"),
    (["--state-noise", "pos=-1"], "'pos=-1'"), (["--wind", "1,2"], "'1,2'"),
]  # fmt: skip
AIRFRAME_CASES = [
    ("omega_max = 2.0\nomega_min = 2.5\n", "'omega_max' 2.0 must be above 'omega_min' 2.5"),
    ("omega_max = 25.0\nmotor_time_constant_s = -0.01\n", "'motor_time_constant_s' must be ≥ 0"),
]


def assert_refused(res: subprocess.CompletedProcess[str], names: str) -> None:
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert "error" in lines[-1] and names in lines[-1], res.stderr


def airframe_file(tmp_path: Path, extra: str) -> Path:
    paper = (Path(__file__).parent.parent / "fofro_core" / "airframes" / "paper.toml").read_text()
    path = tmp_path / "bad.toml"
    path.write_text(paper + extra)
    return path


@pytest.mark.parametrize("args, names", PLANT_CASES)
def test_sitl_refuses_what_the_sim_would(args, names, tmp_path, fofro):
    # --log-dir in tmp_path: a refusal must come before the log directory is even created.
    res = fofro("sitl", *args, "--log-dir", str(tmp_path / "logs"))
    assert_refused(res, names)
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize("args, names", [c for c in PLANT_CASES if c[0][0] == "--mismatch"])
def test_paper_refuses_a_bad_mismatch(args, names, tmp_path, fofro):
    res = fofro("paper", *args, "--out", str(tmp_path / "out"))
    assert_refused(res, names)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extra, names", AIRFRAME_CASES)
@pytest.mark.parametrize("command", ["sitl", "paper", "fc"])
def test_every_command_refuses_a_bad_airframe(command, extra, names, tmp_path, fofro):
    res = fofro(command, "--airframe", str(airframe_file(tmp_path, extra)))
    assert_refused(res, names)


def test_sitl_hands_the_plant_options_on_as_given():
    """What sitl passes to the sim parses there to the same values as given to the sim itself."""
    given = ["--fail-rotor", "11@5", "--fail-rotor", "3@7.5", "--wind", "-1,2,0", "--turbulence", "light",
             "--seed", "4", "--mismatch", "mass=+10%", "--state-noise", "pos=0.01,att=0.2",
             "--state-delay-ms", "3"]  # fmt: skip
    sitl, sim = CommandParser(), CommandParser()
    add_plant_options(sitl, as_text=True)
    add_plant_options(sim)
    # "-1,2,0" starts with a dash: given as --wind=..., as sitl hands it on.
    given[given.index("-1,2,0") - 1 : given.index("-1,2,0") + 1] = ["--wind=-1,2,0"]
    handed = sim_arguments(sitl.parse_args(given))
    assert vars(sim.parse_args(handed)) == vars(sim.parse_args(given))
    assert sim_arguments(sitl.parse_args([])) == []  # nothing given, nothing handed on
