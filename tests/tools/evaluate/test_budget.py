"""Error-budget ablations really remove the error source they name."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from tests.conftest import SHORT_SCENARIO
from tools.evaluate.budget import WORLD_ROWS, _cartographer, settings, true_bearing_hook
from tools.sim.lockstep import make_world
from tools.sim.pose_graph import Observation
from tools.sim.scenario import load_scenario, with_overrides


def test_world_ablations_remove_their_error_source() -> None:
    base = with_overrides(load_scenario("heavy-nlos"), seed=3)
    r = make_world(WORLD_ROWS["perfect ranges"](base)).radio
    err = r.measured - r.true_range
    # no dropouts or outages; only the radio range (60 m) removes an anchor
    assert np.isfinite(r.measured).mean() > 0.8 and not r.nlos.any() and not r.spike.any()
    assert np.nanmax(np.abs(err)) < 0.01
    w = make_world(WORLD_ROWS["perfect odometry"](base))
    sx, sy, _ = w.odometry.local_in_site()
    assert np.abs(sx - w.truth.x).max() < 1e-3 and np.abs(sy - w.truth.y).max() < 0.01
    everyone = make_world(WORLD_ROWS["every anchor in range"](base)).radio
    assert np.isfinite(everyone.measured).all()  # every anchor in every update
    assert np.isfinite(make_world(base).radio.measured).mean() < 1.0
    assert _cartographer(base, optimize_every_n_nodes=1).scenario.cartographer \
        .optimize_every_n_nodes == 1


def test_true_bearing_keeps_the_range_and_takes_the_true_direction() -> None:
    ls = with_overrides(load_scenario("paper-corridor"), seed=0)
    hook = true_bearing_hook(ls)
    a = next(x for x in ls.site.anchors if x.id == "A")
    off = ls.site.robot.tag_offset_m
    # Robot truly at x = a.x - 5 facing +x; the fusion's observation pointed 40° off.
    ctx = SimpleNamespace(x=a.x - 5.0, y=1.27, yaw=0.0, stamp_ns=1)
    r = 4.9
    wrong = (off[0] + r * math.cos(0.7), off[1] + r * math.sin(0.7), 1.0)
    (out,) = hook(ctx, [Observation(0.0, "A", wrong, 123.0)])
    assert out.weight == 123.0 and out.landmark == "A"
    dx, dy = out.point[0] - off[0], out.point[1] - off[1]
    assert abs(math.hypot(dx, dy) - r) < 1e-9
    tx, ty = a.x - ctx.x - off[0], a.y - ctx.y - off[1]
    assert abs(math.atan2(dy, dx) - math.atan2(ty, tx)) < 1e-9
    # An id the site does not know passes unchanged.
    other = Observation(0.0, "Z", wrong, 1.0)
    assert hook(ctx, [other]) == [other]


def test_recommended_real_settings_and_the_own_weights_row() -> None:
    from companion.cartographer import CORRIDOR, options_of
    from tools.sim import library_backend as rb

    ls, ov = settings("paper-corridor", 3, "real", True, {"X.y": 1})
    # The corridor profile, read from the same data the deployed Lua is rendered from.
    assert ls.site.cartographer_profile == "corridor"
    c = ls.cartographer
    corridor = CORRIDOR.as_dict()
    assert c.frozen_landmarks
    assert c.optimize_every_n_nodes == corridor["POSE_GRAPH.optimize_every_n_nodes"]
    assert c.chain_translation_weight == corridor[
        "POSE_GRAPH.optimization_problem.local_slam_pose_translation_weight"]
    plain = load_scenario("paper-corridor").site.fusion
    # No hidden weight scale: the site's landmark weights are what Cartographer gets.
    assert ls.site.fusion.weight.base == plain.weight.base
    assert ov == {"X.y": 1}
    own, oov = rb.own_weights(ls, ov)
    assert own.cartographer.chain_translation_weight == 1e5
    assert math.isclose(own.site.fusion.weight.base, rb.PAPER_WEIGHTS["base"])
    assert oov["POSE_GRAPH.matcher_translation_weight"] == 500.0
    assert oov["POSE_GRAPH.optimization_problem.huber_scale"] == 10.0
    # Everything the own-weights row does not name stays (e.g. the submap size).
    for k, v in options_of(own.site).items():
        if k not in rb.OWN_WEIGHTS:
            assert {**options_of(own.site), **oov}[k] == v
    from tools.evaluate.budget import ROWS

    assert "every anchor observed" in ROWS and "true bearing" in ROWS
    vls, vov = settings("paper-corridor", 3, "virtual", True, {})
    assert vls.cartographer.optimize_every_n_nodes == 10 and vov == {}


def test_fusion_fields_apply_to_every_row_on_top_of_the_settings() -> None:

    fusion = (("odometry_scale", "off"), ("across", "pose"))
    ls, _ = settings("paper-corridor", 3, "real", True, {}, fusion)
    f = ls.site.fusion
    assert f.odometry_scale == "off" and f.across == "pose"
    plain = load_scenario("paper-corridor").site.fusion
    assert f.weight.base == plain.weight.base  # the site's weights kept
    # Without fields: the example site's own options (on as shipped).
    bare, _ = settings("paper-corridor", 3, "real", True, {})
    assert bare.site.fusion.odometry_scale == "estimate" and bare.site.fusion.across == "walls"


def test_refusal_row_drops_exactly_the_ranges_that_are_off_by_more_than_the_limit() -> None:
    from tools.evaluate.budget import REFUSE_M, refuse_hook

    ls = with_overrides(load_scenario("paper-corridor"), seed=0)
    hook = refuse_hook(ls)
    a = next(x for x in ls.site.anchors if x.id == "A")
    off = ls.site.robot.tag_offset_m
    dz = a.z - ls.site.robot.tag_height_m
    # Robot truly 3 m before the anchor facing +x; the tag is at the lever arm.
    ctx = SimpleNamespace(x=a.x - 3.0, y=1.27, yaw=0.0, stamp_ns=1)
    true_h = math.hypot(a.x - ctx.x - off[0], a.y - ctx.y - off[1])
    true_3d = math.hypot(true_h, dz)

    def obs(range_3d: float, landmark: str = "A") -> Observation:
        h = math.sqrt(range_3d**2 - dz**2)
        return Observation(0.0, landmark, (off[0] + h, off[1], 1.0), 5.0)

    good = obs(true_3d + 0.9 * REFUSE_M)
    bad = obs(true_3d + 1.1 * REFUSE_M)
    short = obs(true_3d - 1.1 * REFUSE_M)
    unknown = obs(true_3d + 5.0, "Z")
    assert hook(ctx, [good, bad, short, unknown]) == [good, unknown]


def test_expert_gain_row_runs_the_teacher_in_the_loop(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import tools.sim.lockstep as lockstep
    from tools.evaluate.budget import _job

    seen: dict[str, object] = {}
    real = lockstep.run_episode

    def spy(ls, mode, **kw):  # type: ignore[no-untyped-def]
        seen["mode"], seen["policy"] = mode, kw.get("boost_policy")
        ep = real(ls, mode, **kw)
        seen["boosts"] = [r.boost_override for r in ep.records]
        return ep

    monkeypatch.setattr(lockstep, "run_episode", spy)
    out = _job(("paper-corridor", 0, "uwb", "virtual", True, {}, "expert gain", (), 0.3))
    assert seen["mode"] == "ai" and type(seen["policy"]).__name__ == "ExpertPolicy"
    boosts = [b for b in seen["boosts"] if b is not None]  # type: ignore[attr-defined]
    assert boosts and min(boosts) < 1.0  # the teacher suppressed some ranges
    assert math.isfinite(out["error"]) and out["row"] == "expert gain"


def test_the_rows_change_the_error_they_are_meant_to_change(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # A short virtual run (36 m out and back, the paper corridor's biased odometry) where each
    # of these terms is large: the figures must move, and in the direction the row names.
    from tools.evaluate.budget import budget

    scn = tmp_path / "short.toml"
    scn.write_text(SHORT_SCENARIO)
    rows = ["perfect odometry", "cadence 1", "pose graph's own weights"]
    rec = budget(str(scn), [2], "uwb", True, "virtual", rows=rows)["mean_true_error_m"]
    ref = rec["as is"]
    assert math.isfinite(ref) and ref > 0.1, rec
    # Odometry is this run's main error source: removing it removes most of the error.
    assert rec["perfect odometry"] < 0.6 * ref, rec
    # An optimization after every node (instead of every 10) pulls the pose onto the
    # landmarks sooner.
    assert rec["cadence 1"] < 0.9 * ref, rec
    # Cartographer's own, stiff chain weight lets the landmarks correct almost nothing.
    assert rec["pose graph's own weights"] > 3.0 * ref, rec
