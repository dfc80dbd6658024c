"""Lockstep runner: real pipeline + fusion + virtual Cartographer on a short run; CLI output."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import numpy as np
import pytest
from typer.testing import CliRunner

from tools.sim.lockstep import CycleTruth, make_world, run_episode, split_policy
from tools.sim.metrics import read_tum
from tools.sim.scenario import load_scenario

SHORT = 30.0  # s: enough local-SLAM travel for one optimization at cadence 90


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
    assert all(max(map(abs, r.map_to_odom)) < 1e-6 for r in base.records)
    assert any(max(map(abs, r.map_to_odom)) > 0.01 for r in uwb.records)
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


def test_boost_policy_tuple_form_refuses() -> None:
    def policy(ctx: CycleTruth) -> tuple[float | None, bool | None]:
        return (None if ctx.t <= 5.0 else 1.5), (10.0 < ctx.t <= 20.0)

    ep = run_episode(_short(), "ai", boost_policy=policy, with_smoother=False)
    for r in ep.records:
        t = r.truth.t
        assert r.refuse_override is (10.0 < t <= 20.0)
        assert r.boost_override == (None if t <= 5.0 else 1.5)
        if 10.0 < t <= 20.0:  # no list; the reason is ai_refused unless the range was unusable
            assert r.landmarks == () and r.status.reason is not None
    window = [r for r in ep.records if r.refuse_override]
    assert sum(r.status.reason == "ai_refused" for r in window) > 0.8 * len(window)
    sent = [r for r in ep.records if r.landmarks]
    assert sent and all(not r.refuse_override for r in sent)
    assert all(r.status.reason != "ai_refused" for r in ep.records if not r.refuse_override)
    assert any(r.status.ai_source == "override" for r in sent)


def test_split_policy() -> None:
    assert split_policy(None) == (None, None)
    assert split_policy(1.2) == (1.2, None)
    assert split_policy((1.2, True)) == (1.2, True)
    assert split_policy((None, False)) == (None, False)
    for bad in ((1.0, 0.7), (1.0,), True, "1.0"):
        with pytest.raises(TypeError, match="boost policy returned"):
            split_policy(bad)  # type: ignore[arg-type]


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


def _first(name: str, seconds: float):  # type: ignore[no-untyped-def]
    base = load_scenario(name)
    sc = msgspec.structs.replace(base.scenario, duration_s=seconds)
    return msgspec.structs.replace(base, scenario=sc)


def test_rotated_offset_dock_runs_in_the_map_frame(tmp_path: Path) -> None:
    import math

    loaded = _first("dock-start", 20.0)
    assert loaded.site.frame.dock is not None and loaded.site.frame.dock.yaw_deg == 120.0
    world = make_world(loaded)
    o = world.odometry
    # Odometry and local SLAM start at identity: Cartographer's map frame is the dock.
    assert (o.local_x[0], o.local_y[0], o.local_yaw[0]) == (0.0, 0.0, 0.0)
    assert (o.x[0], o.y[0]) == (0.0, 0.0)
    assert o.site_from_map == pytest.approx((2.0, 0.82, math.radians(120.0)))
    ep = run_episode(loaded, "uwb", world=world, with_smoother=False)
    r0 = ep.records[0].truth
    assert (r0.est_map_x, r0.est_map_y) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert (r0.est_x, r0.est_y) == pytest.approx((2.0, 0.82))
    # Driving +x in the site frame is driving at -120 degrees in the map frame.
    last = ep.records[-1].truth
    assert math.cos(last.est_map_yaw - math.radians(-120.0)) > 0.99
    assert ep.summary().error.mean < 0.5  # true error in the site frame
    assert ep.summary().landmarks_sent > 100
    assert ep.records[-1].status.frame_check == "ok"
    ep.write(tmp_path)
    tm = read_tum(tmp_path / "truth_map.tum")
    em = read_tum(tmp_path / "estimate_map.tum")
    assert np.allclose(tm[0, 1:3], 0.0, atol=1e-9) and np.allclose(em[0, 1:3], 0.0, atol=1e-9)
    ts = read_tum(tmp_path / "truth.tum")
    assert ts[0, 1:3] == pytest.approx([2.0, 0.82])


def test_a_wrong_dock_is_flagged_within_seconds(caplog: pytest.LogCaptureFixture) -> None:
    ep = run_episode(_first("dock-start-no-dock", 6.0), "uwb", with_smoother=False)
    t_flag = next(r.truth.t for r in ep.records if r.status.frame_check == "mismatch")
    assert t_flag < 3.0
    assert "start pose inconsistent with the ranges" in caplog.text


def test_a_site_without_device_ids_says_so_in_the_summary() -> None:
    """The tag prints short addresses the site file never mapped (no device_id)."""
    base = _first("paper-corridor", 8.0)
    ids = {"B": "1A2B", "A": "2B3C", "C": "3C4D", "D": "4D5E"}
    sc = msgspec.structs.replace(
        base.scenario, radio=msgspec.structs.replace(base.scenario.radio, device_ids=ids))
    site = msgspec.structs.replace(base.site, anchors=[
        msgspec.structs.replace(a, device_id=None) for a in base.site.anchors])
    ep = run_episode(msgspec.structs.replace(base, scenario=sc, site=site), "uwb",
                     with_smoother=False)
    s = ep.summary()
    assert s.landmarks_sent == 0
    assert s.warnings[0].startswith("mode uwb published no landmark")
    assert any("match no anchor" in w and "set device_id" in w for w in s.warnings)
    base_ep = run_episode(_first("paper-corridor", 8.0), "uwb", with_smoother=False)
    assert base_ep.summary().warnings == []


def test_tag_lever_arm_is_simulated_and_used() -> None:
    """A tag 0.3 m ahead, 0.15 m left, 0.1 m above the tracking frame: drift stays ~0."""
    from companion.core.frames import landmark_z

    base = _first("paper-corridor", 15.0)
    robot = msgspec.structs.replace(base.site.robot, tag_offset_m=(0.3, 0.15, 0.1))
    loaded = msgspec.structs.replace(base, site=msgspec.structs.replace(base.site, robot=robot))
    ep = run_episode(loaded, "uwb", with_smoother=False)
    a = ep.arrays()
    # Before any drift (the first 5 s), the fusion's drift is range noise only.
    early = a["drift"][(a["t"] < 5.0) & np.isfinite(a["drift"])]
    assert early.size > 50 and float(np.median(early)) < 0.1
    lms = [lm for r in ep.records for lm in r.landmarks]
    anchor = loaded.site.anchor(lms[0].id)
    assert anchor is not None and lms[0].z == pytest.approx(landmark_z(anchor, robot))
    assert ep.records[-1].status.frame_check == "ok"
