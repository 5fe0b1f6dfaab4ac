"""``fofro log info`` and ``fofro log export``: the summary, CSV per topic, and the .tlog that
pymavlink's tools (mavutil, mavlogdump.py) and MAVProxy's mavplayback.py read."""

from __future__ import annotations

import csv
import json
import shutil
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from fofro.cli import main
from fofro_core.udp_link import split_frames
from fofro_fc.recording import (
    DEFAULT_LOG_PROFILE,
    LOG_PROFILES,
    STEP_FIELDS,
    STEP_RECORD,
    Kind,
    encode_json,
    unpack_address,
)
from logs.export import export_csv, export_tlog, start_epoch_us
from logs.info import format_info
from logs.mcap_log import FlightLog, McapLogWriter, read_log

# -- helpers --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def flight(short_flight_log: Path) -> FlightLog:
    return read_log(short_flight_log)


def logged_messages(log: FlightLog) -> list[tuple[int, bytes]]:
    """Every MAVLink message of the log's /mavlink/* records, decoded independently of
    logs.export with pymavlink's stream parser: (time_us, frame bytes)."""
    out = []
    parser = mavlink.MAVLink(None)
    for rec in log.records:
        if not rec.topic.startswith("/mavlink/"):
            continue
        data = unpack_address(rec.payload)[1] if rec.kind in (Kind.GCS_IN, Kind.GCS_OUT) else rec.payload
        for msg in parser.parse_buffer(data) or []:
            out.append((rec.time_us, bytes(msg.get_msgbuf())))
    return out


def write_log(path: Path, events: list[tuple[int, dict[str, object]]], steps: int = 100) -> Path:
    """A small FOFRO log written by the real writer: metadata, ``steps`` control steps at 1 kHz,
    and the given events at (step, event)."""
    writer = McapLogWriter(path)
    meta = {
        "package": "fofro",
        "version": "9.9",
        "git_revision": "abc123",
        "airframe": {"name": "test-frame", "mass_kg": 1.5},
        "parameters": {"ATT_C": 7.0, "COM_DL_LOSS_T": 1.0},
        "started_utc": "2026-01-01T00:00:00+00:00",
    }
    writer.write(Kind.META, 0, 0, encode_json(meta))
    pending = sorted(events, key=lambda e: e[0])
    for step in range(steps):
        values = [0.0] * len(STEP_FIELDS)
        values[STEP_FIELDS.index("q0")] = values[STEP_FIELDS.index("q_d_0")] = 1.0
        values[STEP_FIELDS.index("Z")] = step * 1e-3
        writer.write(Kind.STEP, step, step * 1000, STEP_RECORD.pack(*values))
        while pending and pending[0][0] == step:
            writer.write(Kind.EVENT, step, step * 1000, encode_json(pending.pop(0)[1]))
    writer.close()
    return path


# -- info -------------------------------------------------------------------------------------


def test_info_of_a_real_flight(short_flight_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "info", str(short_flight_log)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert "complete" in out and "TRUNCATED" not in out
    duration = float(out.split("Duration:")[1].split()[0])
    assert 5.9 <= duration <= 6.5
    step_line = next(line for line in out.splitlines() if line.strip().startswith("/fc/step "))
    count, rate = step_line.split()[1:3]
    # The default (lean) profile records every 20th control step of the 1 kHz loop.
    every = LOG_PROFILES[DEFAULT_LOG_PROFILE].step_record_every
    assert int(count) > 5900 // every and float(rate) == pytest.approx(1000.0 / every, rel=0.01)
    for raw in ("/mavlink/sim/in", "/mavlink/sim/out"):  # every state in, every actuator frame out
        line = next(line for line in out.splitlines() if line.strip().startswith(raw + " "))
        assert float(line.split()[2]) == pytest.approx(1000.0, rel=0.02), line
    assert "fofro-paper" in out and "git revision" in out
    timeline = out.split("Mode timeline:")[1].split("Failsafes:")[0]
    assert "OFFBOARD" in timeline and "HOLD" in timeline


def test_info_lists_failsafes_and_parameter_changes(tmp_path: Path) -> None:
    log = read_log(
        write_log(
            tmp_path / "f.mcap",
            [
                (1, {"type": "mode", "mode": "HOLD", "armed": True, "failsafe": None}),
                (10, {"type": "param", "name": "ATT_C", "value": 8.5}),
                (20, {"type": "param", "name": "ATT_C", "value": 8.5}),  # no change: not listed
                (
                    30,
                    {
                        "type": "statustext",
                        "severity": 4,
                        "text": "failsafe: GCS heartbeat lost for 1 s, HOLD",
                    },
                ),
                (40, {"type": "mode", "mode": "HOLD", "armed": True, "failsafe": "simulator link lost"}),
                (50, {"type": "param", "name": "NEW_P", "value": 2.0}),
            ],
        )
    )
    text = format_info(log)
    changes = text.split("Parameters changed:")[1]
    assert "ATT_C" in changes and "7" in changes and "8.5" in changes
    assert changes.count("ATT_C") == 1
    assert "NEW_P" in changes and "unset" in changes
    failsafes = text.split("Failsafes:")[1].split("Parameters changed:")[0]
    assert "GCS heartbeat lost" in failsafes and "simulator link lost" in failsafes
    assert "test-frame" in text and "9.9" in text and "abc123" in text
    assert "0.099 s vehicle time" in text


# -- CSV -------------------------------------------------------------------------------------


def test_csv_export_has_step_columns_and_rows(flight: FlightLog, tmp_path: Path) -> None:
    paths = export_csv(flight, tmp_path / "csv")
    names = {p.name for p in paths}
    assert {"fc_step.csv", "fc_events.csv", "mavlink_sim_in.csv", "mavlink_gcs_out.csv"} <= names
    with (tmp_path / "csv" / "fc_step.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][: 2 + len(STEP_FIELDS)] == ["step", "time_s", *STEP_FIELDS]
    steps = list(flight.of(Kind.STEP))
    assert len(rows) - 1 == len(steps)
    for rec, row in zip(steps[::997], rows[1::997], strict=True):  # floats read back exactly
        assert int(row[0]) == rec.step
        assert tuple(float(x) for x in row[2 : 2 + len(STEP_FIELDS)]) == STEP_RECORD.unpack(rec.payload)
    with (tmp_path / "csv" / "mavlink_sim_in.csv").open() as fh:
        frames = list(csv.DictReader(fh))
    # One row per frame: the states, and the simulator's counters reports (several per datagram).
    assert len(frames) == sum(len(split_frames(r.payload) or ()) for r in flight.of(Kind.SIM_IN))
    assert {f["type"] for f in frames} <= {"ODOMETRY", "NAMED_VALUE_INT"}
    assert sum(f["type"] == "ODOMETRY" for f in frames) >= len(steps)
    assert "ODOMETRY.q[3]" in frames[0]


# -- tlog ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tlog(flight: FlightLog, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return export_tlog(flight, tmp_path_factory.mktemp("tlog") / "flight.tlog")


def test_tlog_round_trips_through_pymavlink(flight: FlightLog, tlog: Path) -> None:
    expected = logged_messages(flight)
    conn = mavutil.mavlink_connection(str(tlog))
    got = []
    while (msg := conn.recv_msg()) is not None:
        got.append((msg._timestamp, bytes(msg.get_msgbuf()), msg.get_type()))
    conn.close()
    assert len(got) == len(expected) > 10000
    assert [g[1] for g in got] == [e[1] for e in expected]
    assert "BAD_DATA" not in {g[2] for g in got}
    epoch = start_epoch_us(flight)
    assert epoch > 1.7e15  # a real wall-clock start, µs since the Unix epoch
    for (stamp, _, _), (time_us, _) in zip(got[::500], expected[::500], strict=True):
        assert stamp == pytest.approx((epoch + time_us) * 1e-6, abs=1e-6)
    # the standard framing: 8-byte big-endian µs stamp, then exactly one frame
    head = tlog.read_bytes()[: 8 + len(expected[0][1])]
    assert struct.unpack(">Q", head[:8])[0] == epoch + expected[0][0]
    assert head[8:] == expected[0][1]


def _mavlogdump() -> list[str]:
    script = Path(sys.executable).parent / "mavlogdump.py"
    if script.exists():
        return [sys.executable, str(script)]
    return [sys.executable, "-m", "pymavlink.tools.mavlogdump"]


def test_mavlogdump_reads_the_tlog(flight: FlightLog, tlog: Path) -> None:
    types = sorted({mavlink.MAVLink(None).parse_buffer(f)[0].get_type() for _, f in logged_messages(flight)})
    assert {"HEARTBEAT", "ODOMETRY", "HIL_ACTUATOR_CONTROLS"} <= set(types)
    shown = subprocess.run(
        [*_mavlogdump(), "--show-types", str(tlog)], capture_output=True, text=True, timeout=60, check=False
    )
    assert shown.returncode == 0, shown.stderr
    assert sorted(shown.stdout.split()) == types
    dumped = subprocess.run(
        [*_mavlogdump(), "--types", "HEARTBEAT,STATUSTEXT", str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert dumped.returncode == 0, dumped.stderr
    assert "HEARTBEAT {type : 29" in dumped.stdout  # the FOFRO vehicle's heartbeat
    assert "mode OFFBOARD" in dumped.stdout


# MAVProxy's mavplayback.py is a Tk GUI; this runs the real script headless with a stand-in
# Tk whose after() callbacks run back to back, and captures what it would send on --out.
_PLAYBACK_DRIVER = textwrap.dedent("""
    import json, runpy, sys, types
    from collections import deque

    tlog, script = sys.argv[1], sys.argv[2]
    queue, sent = deque(), []

    class Widget:
        def __init__(self, *a, **k): self.value = "1"
        def pack(self, *a, **k): pass
        def configure(self, *a, **k): pass
        def quit(self): queue.clear()
        def set(self, v): self.value = v
        def get(self): return self.value
        def delete(self, *a): pass
        def insert(self, i, v): self.value = str(v)

    class Tk(Widget):
        def after(self, ms, fn): queue.append(fn)
        def mainloop(self):
            idle = 0
            while queue and idle < 50:  # paused at the end of the file: stop
                before = len(sent)
                queue.popleft()()
                idle = idle + 1 if len(sent) == before else 0

    tk = types.ModuleType("tkinter")
    tk.Tk = Tk
    for name in ("Frame", "Scale", "Label", "Spinbox", "Button", "PhotoImage"):
        setattr(tk, name, Widget)
    tk.TOP = tk.LEFT = tk.RIGHT = tk.BOTTOM = tk.HORIZONTAL = "x"
    sys.modules["tkinter"] = tk

    from pymavlink import mavutil

    class Capture:
        def write(self, buf): sent.append(bytes(buf).hex())

    real = mavutil.mavlink_connection
    def connection(dev, *a, **k):
        return Capture() if k.get("input", True) is False else real(dev, *a, **k)

    mavutil.mavlink_connection = connection
    mavutil.mavudp = lambda *a, **k: Capture()
    sys.argv = ["mavplayback.py", tlog]
    runpy.run_path(script, run_name="__main__")
    print("SENT " + json.dumps(sent))
""")


def test_mavproxy_mavplayback_plays_the_tlog(flight: FlightLog, tlog: Path, tmp_path: Path) -> None:
    script = Path(sys.executable).parent / "mavplayback.py"
    if not script.exists():
        pytest.skip("MAVProxy's mavplayback.py is not installed")
    driver = tmp_path / "drive_mavplayback.py"
    driver.write_text(_PLAYBACK_DRIVER)
    done = subprocess.run(
        [sys.executable, str(driver), str(tlog), str(script)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    sent = json.loads(done.stdout.split("SENT ", 1)[1])
    expected = [f.hex() for _, f in logged_messages(flight)]
    # mavplayback.py stops before sending the file's last message (upstream behaviour)
    assert sent == expected[:-1]
    assert "AP: mode OFFBOARD" in done.stdout  # its STATUSTEXT display


def test_export_cli_defaults_next_to_the_log(
    short_flight_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / short_flight_log.name
    shutil.copy(short_flight_log, copy)
    assert main(["log", "export", str(copy), "--format", "tlog"]) == 0
    out, err = capsys.readouterr()
    assert out.strip() == str(copy.with_suffix(".tlog")) and err == ""
    assert copy.with_suffix(".tlog").stat().st_size > 0
