"""Bad files and paths on the command line (issue 7): each gets exit 2 and one line on stderr
naming the file and what is wrong, never a traceback, and before any long work starts.

- a binary or non-UTF-8 parameter file (``fofro fc --params``) or airframe file
  (``fofro sim/fc --airframe``);
- ``--out`` naming an existing file where a directory is written (``log plot``, ``log export
  --format csv``, ``log replay --param`` / ``--closed-loop``, ``paper``), or an existing
  directory where a file is written (``sitl --out``, ``gcs mission paper --out``);
- a ``--log-dir`` that cannot be created (``fofro fc``, and ``fofro sitl``, which used to wait
  20 s for a heartbeat from an FC that had already exited).
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from fofro.cli import main
from fofro.stack import free_udp_port

# A hung sitl, not a slow one: what shows that it fails at once is its reason (no heartbeat
# wait, see the test), not a wall-clock figure a busy machine could stretch.
SITL_DEADLINE_S = 120.0


def one_line_error(capsys: pytest.CaptureFixture[str], *names: str) -> str:
    """stderr of the last call, checked to be one error line naming each of ``names``."""
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err and "Traceback" not in err, err
    for name in names:
        assert name in err, err
    return err


@pytest.fixture
def binary_file(tmp_path: Path) -> Path:
    path = tmp_path / "binary.dat"
    path.write_bytes(random.Random(7).randbytes(300).replace(b"\n", b"\xff"))
    return path


@pytest.fixture
def latin1_file(tmp_path: Path) -> Path:
    """A parameter line whose comment is Latin-1 text: valid ASCII up to the é."""
    path = tmp_path / "latin1.txt"
    path.write_bytes("POS_K1_Z 25.0  # réglé\n".encode("latin-1"))
    return path


@pytest.mark.parametrize("kind", ["binary", "latin-1"])
def test_a_parameter_file_that_is_not_utf8_text(
    kind: str, binary_file: Path, latin1_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = binary_file if kind == "binary" else latin1_file
    assert main(["fc", "--params", str(path), "--quiet"]) == 2
    one_line_error(capsys, str(path), "not UTF-8")


@pytest.mark.parametrize("command", ["sim", "fc"])
@pytest.mark.parametrize("kind", ["binary", "latin-1"])
def test_an_airframe_file_that_is_not_utf8_text(
    command: str, kind: str, binary_file: Path, latin1_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = binary_file if kind == "binary" else latin1_file
    assert main([command, "--airframe", str(path), "--quiet"]) == 2
    one_line_error(capsys, str(path), "not UTF-8")


def test_a_directory_given_as_parameter_or_airframe_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["fc", "--params", str(tmp_path), "--quiet"]) == 2
    one_line_error(capsys, str(tmp_path), "Is a directory")
    assert main(["sim", "--airframe", str(tmp_path), "--quiet"]) == 2
    one_line_error(capsys, str(tmp_path), "Is a directory")


def test_out_naming_an_existing_file_where_a_directory_goes(
    short_flight_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "taken"
    taken.write_text("precious\n")
    log = str(short_flight_log)
    runs = {
        "log plot": ["log", "plot", log, "--out", str(taken)],
        "log export csv": ["log", "export", log, "--format", "csv", "--out", str(taken)],
        "log replay --param": ["log", "replay", log, "--param", "POS_K1_Z=25", "--out", str(taken)],
        "log replay --closed-loop": ["log", "replay", log, "--closed-loop", "--out", str(taken)],
        "paper": ["paper", "--out", str(taken), "--duration", "0.1", "--quiet"],
    }
    for name, argv in runs.items():
        assert main(argv) == 2, name
        assert "not a directory" in one_line_error(capsys, str(taken)), name
    assert taken.read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]  # nothing written beside it


def test_out_naming_a_directory_where_a_file_goes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fofro
) -> None:
    """Checked before the flight: the summary used to fail to be written after it."""
    port = free_udp_port()
    argv = ["gcs", "mission", "paper", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "1"]
    assert main([*argv, "--out", str(tmp_path)]) == 2  # before waiting for a vehicle
    one_line_error(capsys, str(tmp_path), "is a directory")
    sitl = fofro(
        "sitl", "--mission", "paper", "--speed", "max", "--duration", "1",
        "--no-log", "--out", str(tmp_path / "missing" / "summary.json"),
        "--sim-port", str(free_udp_port()), "--gcs-bind-port", str(free_udp_port()),
        "--gcs-out", f"127.0.0.1:{free_udp_port()}", timeout_s=SITL_DEADLINE_S,
    )  # fmt: skip
    assert sitl.returncode == 2, sitl.stderr
    assert sitl.stderr.count("\n") == 1 and "no such directory" in sitl.stderr, sitl.stderr
    assert str(tmp_path / "missing") in sitl.stderr and "fofro sitl: mission" not in sitl.stdout


def test_fc_log_dir_that_cannot_be_created(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    log_dir = blocker / "logs"
    argv = ["fc", "--log-dir", str(log_dir), "--quiet", "--sim", f"127.0.0.1:{free_udp_port()}",
            "--gcs-bind", f"127.0.0.1:{free_udp_port()}"]  # fmt: skip
    assert main(argv) == 2
    one_line_error(capsys, str(log_dir), "cannot create the directory", "Not a directory")


def test_sitl_log_dir_that_cannot_be_created_fails_at_once(tmp_path: Path, fofro) -> None:
    """At once: before it starts the sim and the FC, and for the reason, not after waiting for
    a heartbeat that cannot come (the last assertion); no wall-clock figure, which a busy
    machine could stretch."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    log_dir = blocker / "logs"
    proc = fofro(
        "sitl", "--mission", "paper", "--speed", "max",
        "--duration", "3", "--log-dir", str(log_dir),
        "--sim-port", str(free_udp_port()), "--gcs-bind-port", str(free_udp_port()),
        "--gcs-out", f"127.0.0.1:{free_udp_port()}", timeout_s=SITL_DEADLINE_S,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert str(log_dir) in proc.stderr and "Not a directory" in proc.stderr
    assert "heartbeat" not in proc.stderr and "mission" not in proc.stderr  # the reason, not a symptom
