"""The real Cartographer in the lockstep loop (skips without `make cartographer`)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import msgspec
import numpy as np

from tests.conftest import SHORT_SCENARIO as SHORT
from tests.conftest import needs_real_cartographer as needs_real

REPO = Path(__file__).resolve().parents[3]


def test_real_when_not_built_is_exit_2_naming_make_cartographer(tmp_path: Path) -> None:
    # An empty cache: the library and the driver cannot be found there.
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "empty-cache")}
    for args in (["sim", "run", "--cartographer", "real", "--out", str(tmp_path / "o")],
                 ["evaluate", "--cartographer", "real", "--seeds", "1", "--out",
                  str(tmp_path / "e")]):
        p = subprocess.run([sys.executable, "-m", "tools.cli", *args], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        assert "make cartographer" in p.stderr
        assert not (tmp_path / "o" / "summary.json").exists()


def _short() -> object:
    from tools.sim.scenario import parse_scenario

    return parse_scenario(SHORT, "short.toml")


@needs_real
def test_frozen_anchor_landmarks_lower_the_real_error_below_baseline() -> None:
    # At the recommended real setting (the site's corridor profile); at Cartographer's
    # default pose-graph weights (profile "defaults") the landmarks change next to nothing,
    # which the second half checks.
    from tools.sim.library_backend import PAPER_WEIGHTS, RealBackend, recommended
    from tools.sim.lockstep import make_world, run_episode
    from tools.sim.scenario import with_overrides, with_profile

    plain = with_overrides(with_profile(_short(), "defaults"), seed=2,  # type: ignore[arg-type]
                           frozen=True, optimize_every=10)
    tuned, overrides = recommended(plain)
    world = make_world(plain)
    base = run_episode(tuned, "baseline", world=world, with_smoother=False, cartographer="real",
                       overrides=overrides)
    uwb = run_episode(tuned, "uwb", world=world, with_smoother=False, cartographer="real",
                      overrides=overrides)
    sb, su = base.summary(), uwb.summary()
    assert sb.cartographer == su.cartographer == "real"
    assert su.upstream_commit and len(su.upstream_commit) == 40
    assert su.landmarks_sent > 100 and su.landmark_factors > 0
    assert sb.landmark_factors == 0
    assert sb.error.mean > 0.3, "the biased odometry must make pure Cartographer drift"
    assert su.error.mean < 0.7 * sb.error.mean, (su.error.mean, sb.error.mean)
    # The node-anchored pose: one per cycle, the published pose until the first
    # optimization, then through the newest node (not the same as the published pose).
    assert isinstance(uwb.backend, RealBackend)
    na = np.asarray(uwb.backend.node_anchored)
    a = uwb.arrays()
    assert na.shape == (world.truth.t.size, 4)
    np.testing.assert_allclose(na[:, 0], world.truth.t)
    assert np.abs(na[:20, 1:3] - a["est_map_xy"][:20]).max() < 1e-9
    assert np.abs(na[-200:, 1:3] - a["est_map_xy"][-200:]).max() > 1e-3
    assert uwb.backend.final_node_poses.shape[0] == su.nodes
    # Cartographer's defaults with the paper's weights: the landmarks leave the published
    # pose where it was.
    fu = plain.site.fusion
    fu = msgspec.structs.replace(fu, weight=msgspec.structs.replace(fu.weight, **PAPER_WEIGHTS))
    paper = msgspec.structs.replace(plain, site=msgspec.structs.replace(plain.site, fusion=fu))
    b0 = run_episode(paper, "baseline", world=world, with_smoother=False, cartographer="real")
    u0 = run_episode(paper, "uwb", world=world, with_smoother=False, cartographer="real")
    assert abs(u0.summary().error.mean - b0.summary().error.mean) < 0.1 * b0.summary().error.mean


@needs_real
def test_the_odometry_relay_scales_what_the_real_cartographer_gets() -> None:
    # fusion.odometry_scale = "estimate": the companion's relay rescales the odometry the
    # real library receives; the published pose is composed with the relayed odometry.
    from tools.sim.library_backend import RealBackend, recommended
    from tools.sim.lockstep import make_world, run_episode
    from tools.sim.scenario import with_fusion, with_overrides

    plain = with_overrides(_short(), seed=2, frozen=True, optimize_every=10)  # type: ignore[arg-type]
    tuned, overrides = recommended(plain)
    world = make_world(plain)
    kw = {"world": world, "with_smoother": False, "cartographer": "real", "overrides": overrides}
    off = with_fusion(tuned, (("odometry_scale", "off"),))
    uwb = run_episode(off, "uwb", **kw)  # type: ignore[arg-type]
    sc = run_episode(with_fusion(tuned, (("odometry_scale", "estimate"),)), "uwb", **kw)  # type: ignore[arg-type]
    assert isinstance(sc.backend, RealBackend) and isinstance(uwb.backend, RealBackend)
    # Same raw odometry in, a different odometry into Cartographer once the estimate is
    # ready (the first cycles are identical: the relay passes them through).
    assert sc.backend.odom_to_base != uwb.backend.odom_to_base
    su, ss = uwb.summary(), sc.summary()
    assert ss.error.mean < su.error.mean, (ss.error.mean, su.error.mean)


@needs_real
def test_the_same_seed_twice_gives_the_same_real_figures() -> None:
    # Tolerance 1 mm: the pose graph waits for its background work at every step, so the
    # sequence of computations is fixed; only thread scheduling inside Ceres could differ.
    from tools.sim.lockstep import run_episode
    from tools.sim.scenario import with_overrides

    loaded = with_overrides(_short(), seed=4, frozen=True, optimize_every=10)  # type: ignore[arg-type]
    a = run_episode(loaded, "uwb", with_smoother=False, cartographer="real").arrays()
    b = run_episode(loaded, "uwb", with_smoother=False, cartographer="real").arrays()
    np.testing.assert_allclose(a["est_xy"], b["est_xy"], atol=1e-3, rtol=0)
    assert abs(float(a["error"].mean()) - float(b["error"].mean())) < 1e-3


@needs_real
def test_sim_run_real_writes_the_files_with_the_upstream_commit(tmp_path: Path) -> None:
    out = tmp_path / "run"
    scn = tmp_path / "short.toml"
    scn.write_text(SHORT)
    p = subprocess.run([sys.executable, "-m", "tools.cli", "sim", "run", "--cartographer",
                        "real", "--scenario", str(scn), "--mode", "baseline", "--no-smoother",
                        "--map", "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cartographer"] == "real" and len(summary["upstream_commit"]) == 40
    assert summary["overrides"]["TRAJECTORY_BUILDER_2D.use_imu_data"] is False
    for name in ("truth.tum", "estimate.tum", "status.jsonl", "map.png", "map.json"):
        assert (out / name).stat().st_size > 0
    q = json.loads((out / "map.json").read_text())
    assert q["occupied_cells"] > 1000


@needs_real
def test_the_example_site_as_shipped_is_not_inert_on_the_real_library() -> None:
    # Out of the box: the example site, its default profile and weights, nothing the
    # evaluation adds (no recommended(), no overrides). Landmarks must clearly help.
    from companion.cartographer import CORRIDOR, profile_of
    from tools.sim.lockstep import make_world, run_episode

    loaded = _short()
    assert profile_of(loaded.site) is CORRIDOR  # type: ignore[attr-defined]
    world = make_world(loaded)  # type: ignore[arg-type]
    kw = {"world": world, "with_smoother": False, "cartographer": "real"}
    base = run_episode(loaded, "baseline", **kw).summary()  # type: ignore[arg-type]
    uwb = run_episode(loaded, "uwb", **kw).summary()  # type: ignore[arg-type]
    assert base.error.mean > 0.3, "the biased odometry must make pure Cartographer drift"
    assert uwb.error.mean < 0.5 * base.error.mean, (uwb.error.mean, base.error.mean)
