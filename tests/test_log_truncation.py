"""Damaged and foreign input for every ``fofro log`` subcommand, and crash safety.

- A log cut at 30 byte offsets (inside the header, at and inside chunks, before the summary
  and the footer) never crashes a subcommand: exit 0, 1 or 2, and ``info`` says "TRUNCATED".
- Not an MCAP file, an empty file, another program's MCAP, a missing file or a missing channel
  get one line on stderr naming the problem and exit 2, never a traceback.
- ``kill -9`` of a running FC loses at most 0.5 s of log: its logger process finishes the file.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.records import ChunkIndex, Footer
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from fofro_fc.cli import main
from fofro_fc.sitl import free_udp_port
from ground.client import GroundClient
from ground.errors import GroundError
from logs.mcap_log import McapLogWriter, read_log
from logs.records import STEP_FIELDS, STEP_RECORD, Kind, encode_json

SHORT_LOG_S = 1.0  # vehicle seconds of the log the truncation test cuts
SMALL_CHUNK_BYTES = 16 * 1024  # many chunks in a small file


def fofro(*args: str) -> list[str]:
    return [sys.executable, "-m", "fofro_fc.cli", *args]


@pytest.fixture(scope="module")
def small_log(short_flight_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first second of the real flight, written again by the FC's writer in small chunks."""
    log = read_log(short_flight_log)
    path = tmp_path_factory.mktemp("truncation") / "small.mcap"
    writer = McapLogWriter(path, chunk_bytes=SMALL_CHUNK_BYTES)
    writer.write(Kind.META, 0, 0, encode_json(log.metadata))
    for rec in log.records:
        if rec.time_us <= SHORT_LOG_S * 1e6:
            writer.write(rec.kind, rec.step, rec.time_us, rec.payload)
    writer.close()
    assert read_log(path).truncated is None
    return path


def cut_offsets(path: Path, count: int = 30) -> list[int]:
    """Interesting and random byte offsets to cut ``path`` at."""
    size = path.stat().st_size
    chunks, summary_start = [], size
    with path.open("rb") as fh:
        for record in StreamReader(fh).records:
            if isinstance(record, ChunkIndex):
                chunks.append((record.chunk_start_offset, record.chunk_length))
            elif isinstance(record, Footer):
                summary_start = record.summary_start
    assert len(chunks) >= 3
    footer_start = size - 8 - 29  # footer record (opcode, length, 2 × u64, crc), then magic
    start, length = chunks[len(chunks) // 2]
    fixed = [
        3,
        8,
        30,
        start,
        start + 1,
        start + length // 2,
        summary_start - 1,
        summary_start,
        footer_start,
        size - 1,
    ]
    rng = random.Random(20261212)
    fixed += rng.sample(range(40, 2000), 4)  # in the header and metadata
    while len(fixed) < count:
        fixed.append(rng.randrange(1, size))
    return sorted(set(fixed))


def test_cut_logs_never_crash_a_subcommand(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = small_log.read_bytes()
    offsets = cut_offsets(small_log)
    assert len(offsets) >= 28
    plot = (Path(__file__).parent.parent / "logs" / "plot.py").exists()
    outcomes: dict[str, set[int]] = {}
    for n, offset in enumerate(offsets):
        cut = tmp_path / f"cut{offset}.mcap"
        cut.write_bytes(data[:offset])
        runs = {
            "info": ["log", "info", str(cut)],
            "csv": ["log", "export", str(cut), "--format", "csv", "--out", str(tmp_path / f"csv{offset}")],
            "tlog": [
                "log",
                "export",
                str(cut),
                "--format",
                "tlog",
                "--out",
                str(tmp_path / f"{offset}.tlog"),
            ],
            "replay": ["log", "replay", str(cut)],
        }
        if plot and n % 10 == 0:  # plotting is the slow one (about 2 s)
            runs["plot"] = ["log", "plot", str(cut), "--out", str(tmp_path / f"plot{offset}")]
        for name, argv in runs.items():
            code = main(argv)  # an exception here is a crash: the test fails with it
            out, err = capsys.readouterr()
            where = f"{name} on a log cut at {offset} of {len(data)} bytes"
            assert code in (0, 1, 2), f"{where}: exit {code}\n{err}"
            outcomes.setdefault(name, set()).add(code)
            if code == 2:
                assert err.count("\n") == 1 and "error" in err, f"{where}: {err!r}"
            if name == "info":
                if code == 0:
                    assert "TRUNCATED" in out, where
                else:
                    assert "not an MCAP" in err or "reading stopped early" in err, f"{where}: {err!r}"
    assert 0 in outcomes["info"] and 0 in outcomes["tlog"]  # most cuts leave a readable log


def test_truncated_log_subprocess_has_no_traceback(small_log: Path, tmp_path: Path) -> None:
    data = small_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    info = subprocess.run(
        fofro("log", "info", str(cut)), capture_output=True, text=True, timeout=60, check=False
    )
    assert info.returncode == 0 and "Traceback" not in info.stderr
    assert "truncated or damaged" in info.stderr and "recovered" in info.stderr
    assert "TRUNCATED" in info.stdout and "recovered:" in info.stdout


# -- bad input --------------------------------------------------------------------------------


def _foreign_mcap(path: Path) -> Path:
    with path.open("wb") as fh:
        writer = Writer(fh)
        writer.start(profile="", library="someone else")
        schema = writer.register_schema("Temperature", "jsonschema", b'{"type": "object"}')
        channel = writer.register_channel("/weather/temperature", "json", schema)
        for i in range(10):
            writer.add_message(channel, i * 1000, json.dumps({"celsius": 20 + i}).encode(), i * 1000)
        writer.finish()
    return path


def _log_without_mavlink(path: Path) -> Path:
    writer = McapLogWriter(path)
    writer.write(Kind.META, 0, 0, encode_json({"package": "fofro", "version": "0", "parameters": {}}))
    for step in range(50):
        values = [0.0] * len(STEP_FIELDS)
        values[STEP_FIELDS.index("q0")] = values[STEP_FIELDS.index("q_d_0")] = 1.0
        writer.write(Kind.STEP, step, step * 1000, STEP_RECORD.pack(*values))
    writer.close()
    return path


def test_bad_input_gets_one_line_and_exit_2(tmp_path: Path) -> None:
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("these are not the logs you are looking for\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    files = {
        "not an MCAP file": not_mcap,
        "empty file": empty,
        "not a FOFRO flight log": _foreign_mcap(tmp_path / "foreign.mcap"),
        "cannot open": tmp_path / "missing.mcap",
    }
    subcommands = {
        "info": ["info"],
        "plot": ["plot", "--out", str(tmp_path / "plots")],
        "csv": ["export", "--format", "csv", "--out", str(tmp_path / "csv")],
        "tlog": ["export", "--format", "tlog", "--out", str(tmp_path / "x.tlog")],
        "replay": ["replay"],
        "play": ["play", "--to", "udpout:127.0.0.1:9"],
    }
    jobs = {}
    for problem, path in files.items():
        for name, args in subcommands.items():
            argv = fofro("log", args[0], str(path), *args[1:])
            jobs[(problem, name)] = subprocess.Popen(
                argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
    no_mavlink = _log_without_mavlink(tmp_path / "no_mavlink.mcap")
    missing_channel = {
        ("no /mavlink/gcs/out channel", "play"): ["play", "--to", "udpout:127.0.0.1:9"],
        ("no /mavlink/* channel", "tlog"): ["export", "--format", "tlog", "--out", str(tmp_path / "y.tlog")],
    }
    for key, args in missing_channel.items():
        jobs[key] = subprocess.Popen(
            fofro("log", args[0], str(no_mavlink), *args[1:]),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    failures = []
    try:
        for (problem, name), proc in jobs.items():
            _, err = proc.communicate(timeout=60)
            if proc.returncode != 2 or err.count("\n") != 1 or problem not in err or "Traceback" in err:
                failures.append(f"{name} / {problem}: exit {proc.returncode}, stderr {err!r}")
    finally:
        for proc in jobs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert not failures, "\n".join(failures)
    assert not (tmp_path / "x.tlog").exists() and not (tmp_path / "y.tlog").exists()


# -- kill -9 ---------------------------------------------------------------------------------


def _pids_with_argument(text: str) -> list[int]:
    """PIDs of processes whose command line contains ``text`` (our unique log directory)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                if text.encode() in (entry / "cmdline").read_bytes():
                    pids.append(int(entry.name))
    return pids


def test_kill_9_of_the_fc_loses_at_most_half_a_second(tmp_path: Path) -> None:
    log_dir = tmp_path / "crash-logs"
    sim_port, bind_port, gcs_port = free_udp_port(), free_udp_port(), free_udp_port()
    sim = subprocess.Popen(
        fofro("sim", "--port", str(sim_port), "--speed", "1", "--quiet"), start_new_session=True
    )
    fc = subprocess.Popen(
        fofro(
            "fc",
            "--sim",
            f"127.0.0.1:{sim_port}",
            "--gcs-bind",
            f"127.0.0.1:{bind_port}",
            "--gcs-out",
            f"127.0.0.1:{gcs_port}",
            "--log-dir",
            str(log_dir),
            "--quiet",
        ),
        start_new_session=True,
    )
    client = None
    try:
        client = GroundClient.connect(f"udpin:127.0.0.1:{gcs_port}", heartbeat_timeout_s=20.0)
        client.wait_until(lambda t: t.position_ned_m is not None, 5.0, what="first state")
        with contextlib.suppress(GroundError):
            client.arm()  # armed on the ground in HOLD: the controller runs, rotors turn
        start = client.vehicle_time_s or 0.0
        client.wait_until(lambda t: (t.vehicle_time_s or 0.0) >= start + 1.5, 5.0, what="1.5 s of flight")
        reached = client.vehicle_time_s
        os.kill(fc.pid, signal.SIGKILL)
        fc.wait(5)
        assert reached is not None and reached > 1.0
        deadline = time.monotonic() + 15.0
        log = None
        while time.monotonic() < deadline:
            paths = sorted(log_dir.glob("fofro-*.mcap"))
            if paths:
                with contextlib.suppress(ValueError):
                    log = read_log(paths[-1])
                    if log.truncated is None:
                        break
            time.sleep(0.1)
        assert log is not None, "no readable log after the FC was killed"
        assert log.truncated is None, f"the logger did not finish the file: {log.truncated}"
        last_s = max(r.time_us for r in log.records) * 1e-6
        print(f"kill -9: FC reached {reached:.3f} s (telemetry), log ends at {last_s:.3f} s")
        assert reached - 0.5 <= last_s <= reached + 0.5, (
            f"log ends at {last_s:.3f} s, FC reached {reached:.3f} s"
        )
        assert any(r.kind == Kind.STEP for r in log.records)
    finally:
        if client is not None:
            client.close()
        for proc in (fc, sim):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        for pid in _pids_with_argument(str(log_dir)):  # a logger process that outlived the FC
            if pid != os.getpid():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
