"""Lockstep runner: real pipeline + fusion + virtual Cartographer on a short run; CLI output."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import numpy as np
import pytest
from typer.testing import CliRunner

from tools.sim.lockstep import CycleTruth, make_world, run_episode
from tools.sim.metrics import read_tum
from tools.sim.scenario import load_scenario

SHORT = 25.0


def _short():  # type: ignore[no-untyped-def]
    base = load_scenario("paper-corridor")
    sc = msgspec.structs.replace(base.scenario, duration_s=SHORT)
    return msgspec.structs.replace(base, scenario=sc)


def test_modes_share_a_world_and_differ_only_in_fusion() -> None:
    loaded = _short()
    world = make_world(loaded)
    base = run_episode(loaded, "baseline", world=world, with_smoother=False)
    uwb = run_episode(loaded, "uwb", world=world, with_smoother=False)
    n = round(SHORT * 20) + 1
    assert len(base.records) == len(uwb.records) == n
    a, b = base.arrays(), uwb.arrays()
    assert np.array_equal(a["true_xy"], b["true_xy"])
    assert not a["landmark"].any() and b["landmark"].mean() > 0.8
    # Baseline: map→odom never moves (no landmarks, no loop closures).
    assert all(r.map_to_odom == (0.0, 0.0, 0.0) for r in base.records)
    assert any(r.map_to_odom != (0.0, 0.0, 0.0) for r in uwb.records)
    # The fusion ran on the pipeline's ranges: drift (eq. 2) is computed in both modes.
    assert np.isfinite(a["drift"]).mean() > 0.9
    # Range truth for training: filtered errors are small most of the time.
    fe = b["filtered_error"][:, 0]
    assert np.nanmedian(np.abs(fe)) < 0.2
    s = uwb.summary()
    assert s.landmarks_sent == int(b["landmark"].sum())
    assert s.optimizations == len(uwb.optimizations) >= 1


def test_boost_policy_reaches_the_fusion() -> None:
    seen: list[CycleTruth] = []

    def policy(ctx: CycleTruth) -> float:
        seen.append(ctx)
        return 2.0 if ctx.t > 5.0 else 0.3

    ep = run_episode(_short(), "ai", boost_policy=policy, with_smoother=False)
    assert len(seen) == len(ep.records)
    boosts = ep.arrays()["boost"]
    t = ep.arrays()["t"]
    assert np.nanmax(boosts[t > 5.0]) == 2.0 and np.nanmin(boosts[t <= 5.0]) == 0.3
    assert all(r.boost_override is not None for r in ep.records)
    with pytest.raises(ValueError):
        run_episode(_short(), "uwb", boost_policy=policy)


def test_write_files(tmp_path: Path) -> None:
    ep = run_episode(_short(), "uwb", seed=4)
    s = ep.write(tmp_path)
    est, tru = read_tum(tmp_path / "estimate.tum"), read_tum(tmp_path / "truth.tum")
    assert est.shape == tru.shape == (len(ep.records), 8)
    assert np.allclose(np.linalg.norm(est[:, 4:8], axis=1), 1.0)
    err = np.hypot(est[:, 1] - tru[:, 1], est[:, 2] - tru[:, 2])
    assert float(np.sqrt(np.mean(err**2))) == pytest.approx(s.error.rmse, abs=2e-6)
    lines = (tmp_path / "status.jsonl").read_text().splitlines()
    assert len(lines) == len(ep.records)
    first = json.loads(lines[0])
    assert first["status"]["mode"] == "uwb" and "true_range_m" in first["truth"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("drift", "error", "smoother", "wall_time_s", "realtime_factor"):
        assert key in summary
    assert summary["smoother"]["mean"] < summary["error"]["mean"] + 0.5
    assert summary["seed"] == 4


def test_cli_run(tmp_path: Path) -> None:
    from tools.cli import app

    scen = tmp_path / "short.toml"
    repo = Path(__file__).resolve().parents[3]
    text = (repo / "tools/sim/scenarios/paper-corridor.toml").read_text()
    site = (repo / "deploy/site.example.toml").as_posix()
    text = text.replace('site_file = "../../../deploy/site.example.toml"', f'site_file = "{site}"')
    text = text.replace("pose_rate_hz = 20.0", "pose_rate_hz = 20.0\nduration_s = 10.0")
    scen.write_text(text)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["sim", "run", "--scenario", str(scen), "--mode", "baseline",
                                   "--seed", "2", "--out", str(out), "--no-smoother",
                                   "--optimize-every", "30", "--frozen"])
    assert res.exit_code == 0, res.output
    assert "drift (eq. 2)" in res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "baseline" and s["optimize_every_n_nodes"] == 30 and s["frozen_landmarks"]
    assert s["smoother"] is None


def test_device_ids_go_through_the_pipeline_mapping() -> None:
    from tools.sim.scenario import SCENARIO_DIR, parse_scenario

    p = SCENARIO_DIR / "paper-corridor.toml"
    text = p.read_text().replace(
        "[radio]\n", '[radio]\ndevice_ids = { B = "022E", A = "9280", C = "DCAE", D = "5431" }\n'
    ).replace("pose_rate_hz = 20.0", "pose_rate_hz = 20.0\nduration_s = 10.0")
    loaded = parse_scenario(text, str(p), p.parent)
    ep = run_episode(loaded, "uwb", with_smoother=False)
    assert b",022E," in next(ln for ln in ep.world.radio.lines if ln)
    s = ep.summary()
    assert s.landmarks_sent > 0.9 * s.cycles
    assert {lm.id for r in ep.records for lm in r.landmarks} == {"B"}
