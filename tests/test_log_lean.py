"""Lean, bounded logs (issue 11): the columnar record batch is lossless, a lean log reads back
as the same records as a full one, a size limit finishes the file cleanly, a real flight's lean
log stays under 10 MiB per vehicle-minute, and a full-profile flight still logs every step."""

from __future__ import annotations

import random
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fofro.stack import free_udp_port
from fofro_core.modes import FlightMode
from fofro_fc.recording import STEP_FIELDS, STEP_INDEX, STEP_RECORD, Kind, encode_json, pack_address
from logs.mcap_log import BATCH_TOPIC, McapLogWriter, read_log
from logs.record_batch import BatchFormatError, decode_batch, encode_batch

MIB = 2**20
OFFBOARD = float(FlightMode.OFFBOARD.custom_mode)

records = st.lists(
    st.tuples(
        st.sampled_from([int(k) for k in Kind]),
        st.integers(0, 2**32 - 1),
        st.integers(0, 2**62),
        st.binary(max_size=64) | st.sampled_from([b"", b"\x00" * 244]),
    ),
    max_size=60,
)


@given(records)
def test_a_batch_decodes_to_exactly_its_records(batch: list[tuple[int, int, int, bytes]]) -> None:
    assert decode_batch(encode_batch(batch)) == batch


@given(records.filter(bool), st.data())
@settings(max_examples=50)
def test_a_damaged_batch_is_refused_with_a_reason(
    batch: list[tuple[int, int, int, bytes]], data: st.DataObject
) -> None:
    encoded = encode_batch(batch)
    cut = data.draw(st.integers(0, len(encoded) - 1))
    with pytest.raises(BatchFormatError):
        decode_batch(encoded[:cut])
    with pytest.raises(BatchFormatError, match="after the last payload"):
        decode_batch(encoded + b"\x00")
    with pytest.raises(BatchFormatError, match="magic"):
        decode_batch(b"XXXX" + encoded[4:])


def _stream(steps: int) -> list[tuple[int, int, int, bytes]]:
    """A record stream shaped like the FC's: per step a wall reading, a state in, an actuator
    frame out, telemetry every 20 steps, a STEP record every 20 steps, an event now and then."""
    meta = encode_json({"package": "fofro", "parameters": {"MPC_XY_VEL_MAX": 2.0}})
    out = [(int(Kind.META), 0, 0, meta)]
    gcs = pack_address(("127.0.0.1", 14550))
    noise = random.Random(11).randbytes  # the float mantissas of real frames
    for k in range(steps):
        t = 1000 * (k + 1)
        out.append((int(Kind.WALL), k, t - 1000, struct.pack("<d", 5000.0 + 0.0001 * k)))
        out.append((int(Kind.SIM_IN), k, t - 1000, bytes([0xFD, 233]) + noise(40) + bytes(200)))
        out.append((int(Kind.SIM_OUT), k, t, bytes([0xFD, 81]) + noise(40) + bytes(50)))
        if k % 20 == 0:
            out.append((int(Kind.GCS_OUT), k, t, pack_address(("0.0.0.0", 0)) + b"\xfd\x1c" + bytes(30)))
            out.append((int(Kind.GCS_IN), k, t, gcs + b"\xfd\x35" + bytes(60)))
            values = [k + i / 7 for i in range(len(STEP_FIELDS))]
            values[STEP_INDEX["mode"]], values[STEP_INDEX["armed"]] = OFFBOARD, 1.0
            values[STEP_INDEX["saturated"]] = float(k % 40 == 0)  # a flag: JSON keeps only 0 or 1
            out.append((int(Kind.STEP), k, t, STEP_RECORD.pack(*values)))
        if k % 500 == 0:
            out.append((int(Kind.EVENT), k, t, encode_json({"type": "mode", "mode": "HOLD", "armed": True})))
    return out


def _write(path: Path, stream: list[tuple[int, int, int, bytes]], **options: object) -> McapLogWriter:
    writer = McapLogWriter(path, **options)  # type: ignore[arg-type]  # each test passes the writer's own keywords
    for i, record in enumerate(stream):
        writer.write(*record)
        if i % 3000 == 0:
            writer.flush()
    writer.close()
    return writer


def test_a_lean_log_reads_back_as_the_full_log_of_the_same_records(tmp_path: Path) -> None:
    stream = _stream(3000)
    _write(tmp_path / "full.mcap", stream)
    _write(tmp_path / "lean.mcap", stream, batched=True)
    full, lean = read_log(tmp_path / "full.mcap"), read_log(tmp_path / "lean.mcap")
    assert lean.truncated is None and lean.stopped is None
    assert lean.metadata == full.metadata
    as_tuples = [(r.kind, r.step, r.time_us, r.payload, r.topic) for r in lean.records]
    assert as_tuples == [(r.kind, r.step, r.time_us, r.payload, r.topic) for r in full.records]
    assert [(int(r.kind), r.step, r.time_us, r.payload) for r in lean.records] == stream[1:]  # META: metadata
    assert BATCH_TOPIC not in lean.topics
    assert lean.topics == full.topics


def test_step_times_skip_the_answers_to_resent_states() -> None:
    """A state the simulator resent is answered again with the same frame, recorded under the
    step that comes next; it is no step of its own (a flight that ended on one listed a step
    at the last state's time twice)."""
    from pymavlink.dialects.v20 import common as mavlink

    from fofro_core.wire import HIL_ACTUATOR_CONTROLS
    from logs.mcap_log import FlightLog, LogRecord

    mav = mavlink.MAVLink(None, 1, 1)
    frames = [HIL_ACTUATOR_CONTROLS.pack(mav, t, 1, *([0.5] * 16), 128) for t in (0, 1000, 2000)]
    out = [
        (0, 0, frames[0]),
        (1, 0, frames[0]),
        (1, 1000, frames[1]),
        (2, 2000, frames[2]),
        (3, 2000, frames[2]),
    ]
    records = [LogRecord(Kind.SIM_OUT, step, t, frame, "/mavlink/sim/out") for step, t, frame in out]
    assert FlightLog("x.mcap", {}, records).step_times() == {0: 0, 1: 1000, 2: 2000}


def test_the_size_limit_finishes_the_file_and_says_why(tmp_path: Path) -> None:
    stream = _stream(30_000)
    limit = 1 * MIB
    path = tmp_path / "limited.mcap"
    writer = _write(path, stream, batched=True, max_bytes=limit)
    assert writer.stopped is not None and "size limit of 1 MiB" in writer.stopped
    log = read_log(path)
    assert log.truncated is None  # finished properly, with its summary
    assert log.stopped == writer.stopped
    assert 0 < len(log.records) < len(stream) - 1
    got = [(int(r.kind), r.step, r.time_us, r.payload) for r in log.records]
    assert got == stream[1 : 1 + len(got)]  # a prefix of the stream: replay compares it as a cut log
    # The limit is checked at each chunk's end: it is passed by at most one (compressed) chunk.
    assert limit <= path.stat().st_size < limit + 256 * 1024


@pytest.mark.parametrize("batched", [True, False])
def test_the_size_limit_holds_between_flushes(tmp_path: Path, batched: bool) -> None:
    """A fast flight writes many chunks between the logger's periodic flushes: the limit is
    checked at each chunk's end all the same (it was checked at flushes only, and a flight at
    --speed max passed a 0.15-MiB limit by 300 KiB)."""
    path = tmp_path / "limited.mcap"
    writer = McapLogWriter(path, batched=batched, max_bytes=MIB)
    for record in _stream(30_000):
        writer.write(*record)  # never flushed
    assert writer.stopped is not None
    writer.close()
    assert read_log(path).stopped == writer.stopped
    assert MIB <= path.stat().st_size < MIB + 256 * 1024


def test_a_real_lean_flight_log_stays_under_10_mib_per_vehicle_minute(short_flight_log: Path) -> None:
    log = read_log(short_flight_log)
    vehicle_minutes = log.records[-1].time_us * 1e-6 / 60.0
    assert vehicle_minutes > 5.9 / 60.0
    assert short_flight_log.stat().st_size / MIB / vehicle_minutes < 10.0


def _fly_mission(log_dir: Path, duration_s: float, *log_options: str) -> Path:
    """``fofro sitl --mission paper --speed max`` on free ports; the flight log's path."""
    cmd = [
        sys.executable, "-m", "fofro", "sitl", "--mission", "paper", "--speed", "max",
        "--duration", f"{duration_s:g}", "--log-dir", str(log_dir), *log_options,
        "--sim-port", str(free_udp_port()), "--gcs-bind-port", str(free_udp_port()),
        "--gcs-out", f"127.0.0.1:{free_udp_port()}",
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False)
    assert done.returncode == 0, done.stderr[-2000:]  # the mission flew to its end
    (path,) = log_dir.glob("fofro-*.mcap")
    return path


def _fofro(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("fofro")
    assert exe is not None, "the `fofro` console script is not on PATH"
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=90, check=False)


def test_the_full_profile_logs_every_step_and_replays_bit_exact(tmp_path: Path) -> None:
    path = _fly_mission(tmp_path, 2.0, "--log-profile", "full")
    log = read_log(path)
    assert BATCH_TOPIC not in log.topics and log.metadata["config"]["step_record_every"] == 1
    steps = [r.step for r in log.of(Kind.STEP)]
    assert steps == list(range(len(steps))) and len(steps) > 1900
    assert log.topics["/fc/step"] == len(steps)  # one JSON message per step, as Foxglove plots it
    replay = _fofro("log", "replay", str(path))
    assert replay.returncode == 0 and "bit for bit" in replay.stdout, replay.stdout + replay.stderr


def test_log_options_are_checked(tmp_path: Path) -> None:
    for bad in (["--log-max-mb", "0"], ["--log-max-mb", "x"], ["--log-profile", "tiny"]):
        done = subprocess.run(
            [sys.executable, "-m", "fofro", "fc", "--log-dir", str(tmp_path), *bad],
            capture_output=True, text=True, timeout=30, check=False,
        )  # fmt: skip
        assert done.returncode == 2, (bad, done.stderr)
        assert bad[0] in done.stderr and "Traceback" not in done.stderr


def test_a_flight_past_its_log_limit_flies_on_and_its_log_replays_as_a_cut_log(tmp_path: Path) -> None:
    path = _fly_mission(tmp_path, 4.0, "--log-max-mb", "0.15")
    log = read_log(path)
    assert log.truncated is None and log.stopped is not None and "0.15 MiB" in log.stopped
    assert 0.15 * MIB <= path.stat().st_size < 0.15 * MIB + 256 * 1024
    assert log.records[-1].time_us < 3.5e6  # it stopped well before the 4-s mission ended
    info = _fofro("log", "info", str(path))
    assert info.returncode == 0 and "before the flight ended" in info.stdout
    replay = _fofro("log", "replay", str(path))
    assert replay.returncode == 0, replay.stdout + replay.stderr
