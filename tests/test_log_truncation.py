"""Damaged and foreign input for every ``fofro log`` subcommand, and crash safety.

- A log cut at 30 byte offsets (inside the header, at and inside chunks, before the summary
  and the footer) never crashes a subcommand: exit 0, 1 or 2, and ``info`` says "TRUNCATED".
- Not an MCAP file, an empty file, another program's MCAP, a missing file or a missing channel
  get one line on stderr naming the problem and exit 2, never a traceback.
- ``kill -9`` of a running FC leaves a finished log of the steps it flew (its logger process
  finishes the file), and loses nothing once the FC has been idle for a flush period.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest
from mcap.records import Chunk, ChunkIndex, Footer, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from fofro.cli import main
from fofro.stack import free_udp_port
from fofro_fc.recording import HEADER, STEP_FIELDS, STEP_RECORD, Kind, encode_json
from ground.client import GroundClient
from ground.errors import GroundError
from logs.mcap_log import LogRecord, McapLogWriter, read_log
from logs.recorder import FLUSH_PERIOD_S, BufferedRecorder

SHORT_LOG_S = 1.0  # vehicle seconds of the log the truncation test cuts
SMALL_CHUNK_BYTES = 16 * 1024  # many chunks in a small file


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


def test_truncated_log_subprocess_has_no_traceback(small_log: Path, tmp_path: Path, fofro) -> None:
    data = small_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    info = fofro("log", "info", str(cut))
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


def test_bad_input_gets_one_line_and_exit_2(tmp_path: Path, fofro) -> None:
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

    def start(path: Path, args: list[str]) -> subprocess.Popen:
        """``fofro log SUBCOMMAND PATH ARGS...``, all of them at once."""
        return fofro.popen(
            "log", args[0], str(path), *args[1:], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )

    jobs = {}
    for problem, path in files.items():
        for name, args in subcommands.items():
            jobs[(problem, name)] = start(path, args)
    no_mavlink = _log_without_mavlink(tmp_path / "no_mavlink.mcap")
    missing_channel = {
        ("no /mavlink/gcs/out channel", "play"): ["play", "--to", "udpout:127.0.0.1:9"],
        ("no /mavlink/* channel", "tlog"): ["export", "--format", "tlog", "--out", str(tmp_path / "y.tlog")],
    }
    for key, args in missing_channel.items():
        jobs[key] = start(no_mavlink, args)
    failures = []
    try:
        for (problem, name), proc in jobs.items():
            _, err = proc.communicate(timeout=fofro.timeout_s)
            if proc.returncode != 2 or err.count("\n") != 1 or problem not in err or "Traceback" in err:
                failures.append(f"{name} / {problem}: exit {proc.returncode}, stderr {err!r}")
    finally:
        for proc in jobs.values():
            fofro.stop(proc)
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


class KilledFlight:
    """``fofro sim`` in lockstep (``--stats``) and ``fofro fc --log-dir`` on free ports, each in
    its own session; :meth:`kill_fc` is the ``kill -9``, :meth:`sim_steps` what the sim stepped.

    Lockstep makes the check exact at any load: the sim integrates a step only when the FC's
    answer to it arrives, so once the FC is dead the sim's step count is the number of steps
    the FC completed, and the FC logs a step right after sending its answer."""

    def __init__(self, fofro, tmp_path: Path, *sim_args: str) -> None:
        self.log_dir = tmp_path / "crash-logs"
        self.stats = tmp_path / "sim-stats.json"
        sim_port, bind_port, self.gcs_port = free_udp_port(), free_udp_port(), free_udp_port()
        self.fofro = fofro
        self.sim = fofro.popen(
            "sim", "--port", str(sim_port), "--stats", str(self.stats), "--quiet", *sim_args
        )
        self.fc = fofro.popen(
            "fc", "--sim", f"127.0.0.1:{sim_port}", "--gcs-bind", f"127.0.0.1:{bind_port}",
            "--gcs-out", f"127.0.0.1:{self.gcs_port}", "--log-dir", str(self.log_dir), "--quiet",
        )  # fmt: skip

    def wait_for_logging(self) -> None:
        """Until the logger has opened its file: one still starting when its FC dies just exits
        (DESIGN.md, "Logging"), and at lockstep speed 1.5 s of flight can take less wall time
        than a loaded logger's start."""
        deadline = time.monotonic() + 60.0
        while not any(self.log_dir.glob("fofro-*.mcap")):
            if time.monotonic() > deadline:
                pytest.fail("the logger never opened its file")
            time.sleep(0.05)

    def kill_fc(self) -> None:
        os.kill(self.fc.pid, signal.SIGKILL)
        self.fc.wait(10)

    def finished_log(self):
        """The FC's log once its logger process has finished the file (it outlives the FC)."""
        deadline = time.monotonic() + 60.0  # a loaded machine; the logger needs well under 1 s
        log = None
        while time.monotonic() < deadline:
            paths = sorted(self.log_dir.glob("fofro-*.mcap"))
            if paths:
                with contextlib.suppress(ValueError):
                    log = read_log(paths[-1])
                    if log.truncated is None:
                        return log
            time.sleep(0.1)
        pytest.fail(f"the logger did not finish the file: {log.truncated if log else 'no log'}")

    def sim_steps(self) -> int:
        if self.fofro.stop(self.sim) not in (0, -signal.SIGTERM):
            pytest.fail(f"fofro sim exited with {self.sim.returncode}")
        return int(json.loads(self.stats.read_text())["steps"])

    def close(self) -> None:
        for proc in (self.fc, self.sim):
            self.fofro.stop(proc)
        for pid in _pids_with_argument(str(self.log_dir)):  # a logger process that outlived the FC
            if pid != os.getpid():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


def _logged_steps(log) -> list[tuple[int, int]]:
    """(step, vehicle time) of every step, from the actuator frame it sent (the default lean
    log keeps the STEP record at 50 Hz)."""
    return list(log.step_times().items())


def test_kill_9_of_a_flying_fc_leaves_a_finished_log_of_the_steps_it_flew(fofro, tmp_path: Path) -> None:
    """kill -9 in the middle of a flight: the logger finishes the file, and the log holds the
    FC's steps from the first on, each once, in order, none that the FC did not fly."""
    flight = KilledFlight(fofro, tmp_path)
    client = None
    try:
        client = GroundClient.connect(f"udpin:127.0.0.1:{flight.gcs_port}", heartbeat_timeout_s=60.0)
        client.wait_until(lambda t: t.position_ned_m is not None, 60.0, what="first state")
        with contextlib.suppress(GroundError):
            client.arm()  # armed on the ground in HOLD: the controller runs, rotors turn
        client.wait_until(lambda t: (t.vehicle_time_s or 0.0) >= 1.5, 60.0, what="1.5 s of flight")
        flight.wait_for_logging()
        flight.kill_fc()
        log = flight.finished_log()
        flown = flight.sim_steps()
    finally:
        if client is not None:
            client.close()
        flight.close()
    steps = _logged_steps(log)
    assert steps == [(k, 1000 * k) for k in range(len(steps))]
    # What the FC flew after its last flush is lost: at most FLUSH_PERIOD_S of its wall time,
    # however many steps that is at the lockstep's speed (see the idle twin below).
    assert 0 < len(steps) <= flown


def test_kill_9_of_an_idle_fc_loses_nothing(fofro, tmp_path: Path) -> None:
    """The lockstep twin of the crash-safety promise (DESIGN.md, "Logging"): the FC hands its
    records to the logger at least every FLUSH_PERIOD_S of wall time, so once it has been idle
    for longer than that (plus one 50-ms loop pass), a kill -9 loses no step at all. The sim
    stops by itself after 2000 steps; the FC then idles, and is killed 2 s later."""
    flight = KilledFlight(fofro, tmp_path, "--duration", "2")
    try:
        assert flight.sim.wait(120) == 0  # 2 s of lockstep flight
        time.sleep(max(2.0, 10 * FLUSH_PERIOD_S))
        flight.kill_fc()
        log = flight.finished_log()
        flown = flight.sim_steps()
    finally:
        flight.close()
    assert flown == 2000
    assert _logged_steps(log) == [(k, 1000 * k) for k in range(flown)]


def test_recorder_hands_records_over_within_the_flush_period() -> None:
    """What bounds the loss of a crash: BufferedRecorder passes its buffer to the logger's
    pipe at the first loop pass after FLUSH_PERIOD_S of wall time, whatever the load."""
    now = [100.0]
    sink = io.BytesIO()
    recorder = BufferedRecorder(sink, clock=lambda: now[0])
    recorder.record(Kind.STEP, b"x" * 8)
    now[0] += FLUSH_PERIOD_S * 0.99
    recorder.maybe_flush()
    assert sink.getvalue() == b""
    now[0] += FLUSH_PERIOD_S * 0.02
    recorder.maybe_flush()
    assert sink.getvalue() == HEADER.pack(Kind.STEP, 0, 0, 8) + b"x" * 8


# -- a damaged chunk, a log cut inside a step ---------------------------------------------------


def _chunk_extents(path: Path) -> list[tuple[int, int, int]]:
    """(start offset, length, messages) of each chunk, in file order: the summary's chunk
    indexes and the message indexes that follow each chunk in the data section."""
    with path.open("rb") as fh:
        indexes = [r for r in StreamReader(fh).records if isinstance(r, ChunkIndex)]
    counts: list[int] = []
    with path.open("rb") as fh:
        for record in StreamReader(fh, emit_chunks=True).records:
            if isinstance(record, Chunk):
                counts.append(0)
            elif isinstance(record, MessageIndex):
                counts[-1] += len(record.records)
    assert len(counts) == len(indexes)
    return [(i.chunk_start_offset, i.chunk_length, n) for i, n in zip(indexes, counts)]


@pytest.mark.parametrize("filler", ["zeros", "garbage"])
def test_a_chunk_that_cannot_be_decompressed_ends_the_log(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], filler: str
) -> None:
    """From the middle of a chunk's compressed data to the end of the file: zeros (a file
    pre-allocated and never written) or garbage. Read up to the last good chunk, reported as
    truncated, by every subcommand; used to be a ZstdError traceback."""
    data = small_log.read_bytes()
    chunks = _chunk_extents(small_log)
    damaged_chunk = len(chunks) // 2
    start, length, _ = chunks[damaged_chunk]
    cut = start + length // 2
    tail = bytes(len(data) - cut) if filler == "zeros" else random.Random(11).randbytes(len(data) - cut)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(data[:cut] + tail)

    log = read_log(damaged)
    assert log.truncated is not None and "cannot be decompressed" in log.truncated, log.truncated
    assert sum(log.topics.values()) == sum(n for _, _, n in chunks[:damaged_chunk])  # every good chunk
    intact = read_log(small_log).records
    assert 0 < len(log.records) < len(intact) and log.records == intact[: len(log.records)]

    assert main(["log", "info", str(damaged)]) == 0
    out, err = capsys.readouterr()
    assert "TRUNCATED" in out and "cannot be decompressed" in err and err.count("\n") == 1
    assert main(["log", "plot", str(damaged), "--out", str(tmp_path / "plots")]) == 0
    capsys.readouterr()
    assert main(["log", "replay", str(damaged)]) == 0  # what survived replays bit for bit
    out, err = capsys.readouterr()
    assert "matches the log bit for bit" in out, out + err


def _rewrite(log_path: Path, path: Path, records: list[LogRecord]) -> Path:
    """A log with ``log_path``'s metadata and ``records``, finished properly, as the logger
    process finishes the file when the FC is killed."""
    writer = McapLogWriter(path)
    writer.write(Kind.META, 0, 0, encode_json(read_log(log_path).metadata))
    for rec in records:
        writer.write(rec.kind, rec.step, rec.time_us, rec.payload)
    writer.close()
    return path


def _cut_inside_a_step(records: list[LogRecord]) -> tuple[int, list[LogRecord]]:
    """The records up to the actuator frame (SIM_OUT) of a step in the middle whose STEP record
    is followed by telemetry: the step's STEP record and GCS_OUT frames never reached the log."""
    middle = len(records) // 2
    for i in range(middle, len(records) - 1):
        if records[i].kind == Kind.STEP and records[i + 1].kind == Kind.GCS_OUT:
            assert records[i - 1].kind == Kind.SIM_OUT and records[i - 1].step == records[i].step
            return records[i].step, records[:i]
    raise AssertionError("no step with telemetry after the middle of the log")


def test_replay_of_a_log_cut_inside_a_step(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """kill -9 between the FC's actuator frame and its STEP record: the logger finishes the file
    (not truncated) and the replay's outputs of that step are missing from it. Used to report
    "the replay has N more outputs" (exit 1) for a flight that replays exactly."""
    step, records = _cut_inside_a_step(read_log(small_log).records)
    cut = _rewrite(small_log, tmp_path / "killed.mcap", records)
    assert read_log(cut).truncated is None
    assert main(["log", "replay", str(cut)]) == 0
    out, err = capsys.readouterr()
    assert f"ends inside step {step}" in out and "matches the log bit for bit" in out, out + err


def test_a_cut_log_still_reports_a_real_divergence(
    small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Outputs missing from the log before its last step are a divergence, not the cut."""
    _, records = _cut_inside_a_step(read_log(small_log).records)
    dropped = next(i for i, r in enumerate(records) if r.kind == Kind.GCS_OUT and r.step > 100)
    missing_step = records[dropped].step
    cut = _rewrite(small_log, tmp_path / "killed.mcap", records[:dropped] + records[dropped + 1 :])
    assert main(["log", "replay", str(cut)]) == 1
    out, _ = capsys.readouterr()
    assert f"replay diverges at step {missing_step} " in out and "ends inside" not in out, out
