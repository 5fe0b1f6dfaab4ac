"""`fofro log replay` on a real paper-mission log: bit-exact replay, the first divergence of
a perturbed parameter, the open-loop what-if log and plot, and the closed loop against the sim."""

from __future__ import annotations

import math
import re
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import paper_model
import pytest
from pymavlink.dialects.v20 import common as mavlink

from fofro.closed_loop import sim_start
from fofro_core import airframe
from fofro_core.frames import quat_ned_frd_from_euler_deg, quat_ned_frd_to_enu_flu
from fofro_core.modes import FlightMode
from fofro_core.wire import HIL_ACTUATOR_CONTROLS
from fofro_fc.recording import DEFAULT_LOG_PROFILE, LOG_PROFILES, Kind
from logs.mcap_log import FlightLog, LogRecord, read_log
from logs.plot import step_table
from logs.replay import Output, replay
from logs.whatif import due_datagrams
from logs.whatif_plot import CLOSED_LOOP_PNG, WHATIF_PNG

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def flight(short_flight_log: Path) -> FlightLog:
    return read_log(short_flight_log)


@pytest.fixture
def log_copy(short_flight_log: Path, tmp_path: Path) -> Path:
    """The shared log copied, so that default output directories land in tmp_path."""
    return Path(shutil.copy(short_flight_log, tmp_path / short_flight_log.name))


def test_replay_of_a_real_flight_is_bit_exact(short_flight_log: Path, fofro) -> None:
    proc = fofro("log", "replay", str(short_flight_log))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "matches the log bit for bit" in proc.stdout


def test_a_perturbed_parameter_reports_the_first_divergence(flight: FlightLog) -> None:
    result = replay(flight, {"POS_K1_Z": 25.0})  # logged: 25.49
    d = result.divergence
    assert d is not None and not result.identical

    # Independently: the first control step whose rotor commands differ (the lean log records
    # the wrench at 50 Hz only, the actuator frame of every step).
    def controls(records: Iterable[Output | LogRecord]) -> dict[int, tuple[int, tuple[float, ...]]]:
        mav = mavlink.MAVLink(None)
        return {
            r.step: (r.time_us, tuple(mav.decode(bytearray(r.payload)).controls))
            for r in records
            if r.kind == Kind.SIM_OUT and HIL_ACTUATOR_CONTROLS.matches(r.payload)
        }

    original, replayed = controls(flight.records), controls(result.replayed)
    assert original.keys() == replayed.keys()  # open loop: the same steps
    first = min(step for step in original if original[step] != replayed[step])
    assert d.step == first
    assert d.time_s == pytest.approx(original[first][0] * 1e-6)
    # Named: the actuator frame to the sim (sent before the step record) or the STEP field.
    assert re.search(r"HIL_ACTUATOR_CONTROLS\.controls|STEP field (F|Omega)_", d.what), d.what
    assert "log" in d.what and "replay" in d.what  # both values are shown


def test_what_if_writes_a_new_log_and_a_comparison_plot(log_copy: Path, fofro) -> None:
    proc = fofro("log", "replay", str(log_copy), "--param", "POS_K1_Z=25")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = log_copy.with_name(f"{log_copy.stem}-whatif")  # the default: next to the log
    new_path = out / f"{log_copy.stem}-whatif.mcap"
    assert f"what-if log: {new_path}" in proc.stdout
    assert (out / WHATIF_PNG).read_bytes()[:8] == PNG_MAGIC
    assert (out / WHATIF_PNG).stat().st_size > 50_000
    m = re.search(r"first divergence: step (\d+) \(t = ([\d.]+) s\): (.+)", proc.stdout)
    assert m, proc.stdout
    force = re.search(r"max \|ΔF_a\| = ([\d.e+-]+) N", proc.stdout)
    assert force and float(force.group(1)) > 0.0
    assert re.search(r"max \|ΔM_a\| = [\d.e+-]+ N·m", proc.stdout)

    new = read_log(new_path)
    assert new.truncated is None
    assert new.metadata["overrides"] == {"POS_K1_Z": 25.0}
    assert new.metadata["parameters"]["POS_K1_Z"] == 25.0  # type: ignore[index]  # metadata is JSON
    assert new.metadata["replay_of"] == str(log_copy)
    original = read_log(log_copy)
    assert new.metadata["airframe"] == original.metadata["airframe"]
    # The what-if log is itself a complete log: its inputs and parameters reproduce it.
    again = replay(new)
    assert again.identical, again.divergence
    # ...and its outputs differ from the original's, from the reported step on.
    a, b = step_table(original.records), step_table(new.records)
    assert np.array_equal(a.step, b.step)
    assert np.array_equal(a.values[a.step < int(m.group(1))], b.values[b.step < int(m.group(1))])
    assert not np.array_equal(a.force(), b.force())
    assert np.array_equal(a.position(), b.position())  # open loop: the logged states


def test_closed_loop_with_unchanged_parameters_flies_the_same_trajectory(
    short_flight_log: Path, tmp_path: Path, fofro
) -> None:
    out = tmp_path / "closed"
    proc = fofro("log", "replay", str(short_flight_log), "--closed-loop", "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "--scenario paper" in proc.stdout  # the paper mission starts at rest at the origin
    pos = re.search(r"position difference: RMS ([\d.e+-]+) m, max ([\d.e+-]+) m", proc.stdout)
    att = re.search(r"attitude difference: RMS ([\d.e+-]+) rad, max ([\d.e+-]+) rad", proc.stdout)
    assert pos and att, proc.stdout
    # Step-exact command delivery makes the flight repeat bit for bit (below); the attitude
    # figure is the angle of Q⁻¹⊗Q for equal Q, zero up to the round-off of that product.
    assert float(pos.group(2)) == 0.0
    assert float(att.group(2)) <= 1e-15
    assert (out / CLOSED_LOOP_PNG).read_bytes()[:8] == PNG_MAGIC
    n_datagrams = len(due_datagrams(read_log(short_flight_log)))
    assert f"{n_datagrams} of {n_datagrams} sent" in proc.stdout
    assert "(as in the log)" in proc.stdout  # the same mode sequence

    new = read_log(out / f"{short_flight_log.stem}-closedloop.mcap")
    original = step_table(read_log(short_flight_log).records)
    table = step_table(new.records)
    assert table.t_s[-1] >= original.t_s[-1]
    n = len(original)
    assert np.array_equal(table.step[:n], original.step)
    assert np.array_equal(table.values[:n], original.values)  # every logged quantity of every step
    assert new.metadata["parameters"] == read_log(short_flight_log).metadata["parameters"]


def test_datagrams_are_due_at_the_state_of_their_step(flight: FlightLog) -> None:
    steps = {r.step: r.time_us for r in flight.of(Kind.STEP)}
    due = due_datagrams(flight)
    gcs = list(flight.of(Kind.GCS_IN))
    assert len(due) == len(gcs) > 100
    for (t_us, _), rec in zip(due, gcs):
        assert t_us == steps.get(rec.step, t_us)
    assert [t for t, _ in due] == sorted(t for t, _ in due)


@pytest.mark.parametrize("euler", [(0.0, 0.0, 90.0), (10.0, -20.0, 30.0), (0.0, 89.0, 45.0)])
def test_sim_start_rule(euler: tuple[float, float, float]) -> None:
    af = airframe.paper()
    q = quat_ned_frd_to_enu_flu(quat_ned_frd_from_euler_deg(*euler))
    at_origin = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0)
    if euler == (0.0, 0.0, 90.0):  # level, nose east: the paper's initial condition
        assert sim_start(at_origin, af).scenario == "paper"
    flying = (3.0, 4.0, 12.0, 0.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0)
    start = sim_start(flying, af)
    assert start.scenario is None and "--no-ground" in start.args
    args = dict(zip(start.args[::2], start.args[1::2]))
    assert [float(v) for v in args["--init-ned"].split(",")] == [4.0, 3.0, -12.0]  # NED = (Y, X, -Z)
    back = quat_ned_frd_to_enu_flu(
        quat_ned_frd_from_euler_deg(*(float(v) for v in args["--init-euler"].split(",")))
    )
    assert min(np.abs(np.subtract(back, q)).max(), np.abs(np.add(back, q)).max()) < 1e-9
    moving = (3.0, 4.0, 12.0, 1.0, 0.0, 0.0, *q, 0.0, 0.0, 0.0)
    assert "not reproduced" in sim_start(moving, af).reason


def test_sim_start_on_the_ground() -> None:
    from sim_bridge.contact import ContactModel

    af = airframe.paper()
    z = ContactModel.for_airframe(af).resting_height_m()
    resting = (1.0, 2.0, z + 0.005, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    start = sim_start(resting, af)
    assert start.scenario is None and "--no-ground" not in start.args
    ned = [float(v) for v in dict(zip(start.args[::2], start.args[1::2]))["--init-ned"].split(",")]
    assert ned == [2.0, 1.0, -z] and math.isfinite(ned[2])  # exactly at the resting height


def test_closed_loop_needs_a_gcs_command_stream(flight: FlightLog, tmp_path: Path) -> None:
    from fofro.closed_loop import closed_loop
    from fofro_core.cliutil import CliError

    silent = FlightLog(flight.path, flight.metadata, [r for r in flight.records if r.kind != Kind.GCS_IN])
    with pytest.raises(CliError, match="no GCS command stream"):
        closed_loop(silent, {}, tmp_path)


def test_closed_loop_flies_with_the_changed_parameter(short_flight_log: Path, tmp_path: Path, fofro) -> None:
    out = tmp_path / "k1z"
    proc = fofro("log", "replay", str(short_flight_log), "--closed-loop", "--param", "POS_K1_Z=25",
                 "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "POS_K1_Z 25.0\n" in (out / "params.txt").read_text()
    new = read_log(out / f"{short_flight_log.stem}-closedloop.mcap")
    assert new.metadata["parameters"]["POS_K1_Z"] == 25.0  # type: ignore[index]  # metadata is JSON
    pos = re.search(r"position difference: RMS ([\d.e+-]+) m, max ([\d.e+-]+) m", proc.stdout)
    assert pos, proc.stdout
    # A 2 % change of one gain: a different flight, yet one on track, its position error the
    # first-order filter of its own S' (56)/(62) through the OFFBOARD part of the mission.
    original, changed = step_table(read_log(short_flight_log).records), step_table(new.records)
    n = len(original)
    assert np.array_equal(changed.col("mode")[:n], original.col("mode"))
    apart = np.linalg.norm(changed.position()[:n] - original.position(), axis=1)
    assert apart.max() > 0.0
    offboard = changed.col("mode")[:n] == FlightMode.OFFBOARD.custom_mode
    assert offboard.sum() >= 5000 // LOG_PROFILES[DEFAULT_LOG_PROFILE].step_record_every
    t = changed.t_s[:n][offboard]
    p_e = (changed.position() - changed.position_ref())[:n][offboard]
    s_prime = changed.sliding()[:n][offboard][:, 3:]
    assert np.all(np.abs(p_e) <= paper_model.first_order_bound(p_e, s_prime, paper_model.C, t, t[0]) + 1e-9)
