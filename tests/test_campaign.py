"""fofro campaign: agreement with the scalar engine, sampling, sharding, Dask, outputs, CLI."""

from __future__ import annotations

import csv
import json
import math
import shlex

import pytest

from fofro.campaign.engine import METRICS, Vehicle, fly_paper_batch
from fofro.campaign.report import fly_scalar, scalar_metrics
from fofro.campaign.runner import fly_shard, run_local, shards
from fofro.campaign.spec import (
    CampaignSpec,
    CampaignSpecError,
    Distribution,
    MemberInvalid,
    Variation,
    parse_variations,
    vehicle_with,
)
from fofro.cli import main
from fofro.inprocess import run_paper_scenario

# Long enough for the attitude command (2.5 s) and the position jump (5 s) of (73)-(74).
AGREE_S = 5.5


def same_rows(a: list[dict], b: list[dict]) -> bool:
    """Row lists equal, NaN counting as equal to NaN."""

    def key(rows: list[dict]) -> list[list[object]]:
        return [[("nan" if isinstance(v, float) and math.isnan(v) else v) for v in r.values()] for r in rows]

    return [list(r) for r in a] == [list(r) for r in b] and key(a) == key(b)


def assert_metrics_close(got: dict[str, float], expect: dict[str, float], rel: float = 1e-9) -> None:
    for name in METRICS:
        assert got[name] == pytest.approx(expect[name], rel=rel, abs=0.0), name


def test_unvaried_members_equal_fofro_paper():
    expect = scalar_metrics(run_paper_scenario(duration_s=AGREE_S))
    got = fly_paper_batch([Vehicle()] * 3, AGREE_S)
    for i in range(3):
        assert_metrics_close({m: float(got[m][i]) for m in METRICS}, expect)
    assert all(math.isnan(v) for v in got["diverged_at_s"])


@pytest.mark.parametrize("vary_controller", [False, True])
def test_varied_members_equal_scalar_runs(vary_controller):
    spec = CampaignSpec(
        members=4,
        seed=5,
        variations=parse_variations(
            [
                "mass=±15%",
                "Jxx=uniform(2.2,2.8)",
                "Jzz=normal(1.7,0.1)",
                "CT=±10%",
                "L1=±10%",
                "DF=uniform(0,3)",
                "CDZ=±50%",
                # A limit below the nominal peak (36) saturates some members' rotors (motors.py).
                "omega_max=uniform(30,45)",
                "omega_min=uniform(0,1)",
            ]
        ),
        vary_controller=vary_controller,
        duration_s=AGREE_S,
    )
    rows = fly_shard(spec, range(spec.members))
    assert any(r["omega_peak"] > r["omega_max"] for r in rows)  # the limit was in play
    for row in rows:
        vehicle = spec.vehicle({k: float(row[k]) for k in spec.keys})
        assert (vehicle.controller == vehicle.plant) is vary_controller
        assert_metrics_close(
            {m: float(row[m]) for m in METRICS}, scalar_metrics(fly_scalar(vehicle, AGREE_S))
        )


def test_distributions_parse_and_sample_within_bounds():
    import numpy as np

    rng = np.random.default_rng(0)
    pct = Distribution.parse("±10%")
    draws = [pct.sample(rng, 5.0) for _ in range(2000)]
    assert 4.5 <= min(draws) < 4.55 and 5.45 < max(draws) <= 5.5
    assert Distribution.parse("+-10%") == pct
    uni = Distribution.parse("uniform(1, 2)")
    assert all(1.0 <= uni.sample(rng, 0.0) <= 2.0 for _ in range(100))
    normal = [Distribution.parse("normal(3,0.5)").sample(rng, 0.0) for _ in range(4000)]
    assert np.mean(normal) == pytest.approx(3.0, abs=0.05) and np.std(normal) == pytest.approx(0.5, abs=0.05)
    assert Distribution.parse("5.25").sample(rng, 1.0) == 5.25
    for bad in ("±0%", "±100%", "normal(1,-1)", "uniform(2,1)", "gauss(1,2)", "10%", ""):
        with pytest.raises(CampaignSpecError):
            Distribution.parse(bad)


def test_help_lists_every_vary_key():
    from fofro.campaign.spec import QUANTITIES
    from fofro.commands.campaign import VARY_HELP

    listed = VARY_HELP.split("DIST")[0].replace(",", " ").split()
    assert set(QUANTITIES) <= set(listed)


def test_vary_errors_name_the_offender():
    with pytest.raises(CampaignSpecError, match="unknown key 'weight'"):
        Variation.parse("weight=±10%")
    with pytest.raises(CampaignSpecError, match="'mass=normal\\(1\\)'"):
        Variation.parse("mass=normal(1)")
    with pytest.raises(CampaignSpecError, match="more than once"):
        CampaignSpec(members=2, variations=parse_variations(["mass=1", "mass=2"]))


def test_members_sample_the_same_whatever_the_sharding():
    spec = CampaignSpec(
        members=7, seed=42, variations=parse_variations(["mass=±10%", "Jyy=normal(2.5,0.1)"]), duration_s=0.2
    )
    whole = fly_shard(spec, range(7))
    pieces = [row for part in shards(7, 3) for row in fly_shard(spec, part)]
    assert [len(p) for p in shards(7, 3)] == [2, 3, 2]
    assert same_rows(whole, pieces)
    assert len({row["mass"] for row in whole}) == 7  # each member its own draw
    assert CampaignSpec(members=7, seed=43, variations=spec.variations).member_values(
        0
    ) != spec.member_values(0)


def test_invalid_members_are_reported_not_flown():
    with pytest.raises(MemberInvalid, match="mass_kg"):
        vehicle_with({"mass": -1.0}, vary_controller=False)
    spec = CampaignSpec(members=6, variations=parse_variations(["mass=normal(0.3,1)"]), duration_s=0.2)
    rows = run_local(spec).rows
    invalid = [r for r in rows if str(r["failure"]).startswith("invalid")]
    assert invalid and all(not r["ok"] and math.isnan(r["pos_err_max_m"]) for r in invalid)
    valid = [r for r in rows if r not in invalid]
    assert valid and all(r["mass"] <= 0 for r in invalid) and all(r["mass"] > 0 for r in valid)


def test_a_member_that_cannot_lift_fails_the_criteria():
    # A plant with a fifth of the thrust the controller believes in falls away from the reference.
    spec = CampaignSpec(members=1, variations=parse_variations(["CT=0.1"]), duration_s=1.0)
    (row,) = run_local(spec).rows
    assert not row["ok"] and row["failure"].startswith("pos_err_max_m") and row["score"] > 1.0


def test_a_diverging_member_is_flagged_and_the_others_fly_on(tmp_path):
    # A plant of 10 mg driven by a controller that believes in 5.3 kg blows up at once.
    tiny, heavy = vehicle_with({"mass": 1e-5}, False), vehicle_with({"mass": 5.8}, False)
    got = fly_paper_batch([Vehicle(), tiny, heavy], 0.3)
    assert got["diverged_at_s"][1] <= 0.1 and all(math.isnan(got["diverged_at_s"][i]) for i in (0, 2))
    # Its neighbours in the batch are untouched by its NaNs.
    for i, vehicle in ((0, Vehicle()), (2, heavy)):
        expect = scalar_metrics(fly_scalar(vehicle, 0.3))
        assert_metrics_close({m: float(got[m][i]) for m in METRICS}, expect)
    spec = CampaignSpec(members=2, variations=parse_variations(["mass=1e-5"]), duration_s=0.3)
    rows = run_local(spec).rows
    assert all(not r["ok"] and r["failure"].startswith("diverged at t = ") for r in rows)
    from fofro.campaign.report import write_outputs

    summary = write_outputs(spec, run_local(spec), tmp_path, ["fofro"])
    assert summary["diverged"] == 2 and "worst_member" not in summary  # nothing finite to draw
    assert (tmp_path / "histograms.png").exists()


def test_dask_local_cluster_of_two_workers_equals_local_run():
    pytest.importorskip("dask.distributed")
    from fofro.campaign.distributed import run_dask

    spec = CampaignSpec(
        members=6, seed=9, variations=parse_variations(["mass=±10%", "DM=uniform(0,2)"]), duration_s=0.5
    )
    local = run_local(spec, batch=4)
    remote = run_dask(spec, "local:2", batch=4)
    assert "2 workers" in remote.engine
    assert same_rows(remote.rows, local.rows)


def test_cli_outputs_and_replay_of_a_member(tmp_path, capsys):
    out = tmp_path / "c"
    args = ["campaign", "--members", "3", "--duration", "0.5", "--seed", "4", "--vary", "mass=±10%",
            "--vary", "CDX=uniform(0,1)", "--out", str(out), "--quiet"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["campaign"]["vary"] == ["mass=±10%", "CDX=uniform(0,1)"]
    assert summary["ok"] == 3 and summary["throughput_rtf"] > 0 and summary["wall_s"] > 0
    assert summary["worst_member"]["scalar_check_max_rel_diff"] <= 1e-9
    for png in ("histograms.png", "worst_member.png"):
        assert (out / png).stat().st_size > 10_000
    with (out / "members.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["member", "mass", "CDX", *METRICS, "ok", "score", "diverged_at_s", "failure"]
    capsys.readouterr()
    assert main(["campaign", "--replay-member", str(out), "2"]) == 0
    command = capsys.readouterr().out.strip()
    assert "--vary mass=" + rows[2]["mass"] in command
    argv = shlex.split(command)
    assert argv[:2] == ["fofro", "campaign"]
    assert main([*argv[1:], "--quiet", "--no-plots"]) == 0
    with (out / "member-2" / "members.csv").open() as fh:
        (again,) = list(csv.DictReader(fh))
    assert [again[m] for m in METRICS] == [rows[2][m] for m in METRICS]


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--vary", "Jqq=±5%"], "Jqq"),
        (["--vary", "mass=lognormal(1,2)"], "lognormal(1,2)"),
        (["--vary", "mass"], "'mass'"),
        (["--dask", "local:0"], "local:0"),
        (["--sitl", "--mission", "survey.plan"], "survey.plan"),
        (["--sitl", "--vary", "DF=±10%"], "DF"),
        (["--out", "README.md"], "README.md"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, monkeypatch, args, named):
    (tmp_path / "README.md").write_text("a file, not a directory")
    monkeypatch.chdir(tmp_path)
    assert main(["campaign", "--members", "1", "--out", str(tmp_path / "x"), "--quiet", *args]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0] and not captured.out
    assert not (tmp_path / "x").exists()


def test_sitl_members_fly_the_paper_mission_and_keep_logs(tmp_path, capsys):
    out = tmp_path / "sitl"
    # A bound no flight meets, so both members are listed as failures with their logs.
    args = ["campaign", "--sitl", "--mission", "paper", "--members", "2", "--duration", "2",
            "--vary", "mass=±5%", "--ok-pos-err", "1e-12", "--out", str(out), "--quiet"]  # fmt: skip
    assert main(args) == 1
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission"] == "paper" and summary["not_ok"] == 2
    with (out / "members.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for k, row in enumerate(rows):
        assert row["failure"].startswith("pos_err_max_m"), row["failure"]
        assert (out / f"member-{k}" / "plant_airframe.toml").exists()
        log = out / f"member-{k}"
        assert row["log"].startswith(str(log)) and row["log"].endswith(".mcap")
        assert f"log {row['log']}" in printed
        # The vehicle flew the mission: small but real tracking errors, rotors spinning.
        assert 0.0 < float(row["pos_err_max_m"]) < 0.5 and 0.0 < float(row["att_err_max_rad"]) < 0.1
        assert 5.0 < float(row["omega_peak"]) < 50.0
    assert [f["log"] for f in summary["failures"]] == [r["log"] for r in rows]
