"""The [world] table: each perturbation changes what its sensor sees, and nothing else."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from shared.config import DockConfig
from shared.errors import ConfigError
from tools.sim.family import generate, load_any
from tools.sim.library_backend import LIDAR_STREAM
from tools.sim.lidar import LidarTrace, corridor_segments, simulate_lidar
from tools.sim.lockstep import World, make_world
from tools.sim.scenario import (
    REALISTIC,
    LoadedScenario,
    WorldTable,
    load_scenario,
    parse_scenario,
    resolve_world,
    true_world,
    with_overrides,
    with_world,
    world_is_site,
)

SEED = 3


def _short(name: str = "paper-corridor") -> LoadedScenario:
    # A short run: the first leg's first 30 s (past the bend's earliest knee at 24 m is not
    # needed for most fields; the bend test puts its knee at 10 m).
    ls = with_overrides(load_scenario(name), seed=SEED)
    return msgspec.structs.replace(ls, scenario=msgspec.structs.replace(
        ls.scenario, duration_s=30.0))


def _run(ls: LoadedScenario) -> tuple[World, LidarTrace]:
    w = make_world(ls)
    scans = simulate_lidar(ls, w.truth, np.random.default_rng([ls.scenario.seed, LIDAR_STREAM]))
    return w, scans


@pytest.fixture(scope="module")
def base() -> tuple[LoadedScenario, World, LidarTrace]:
    ls = _short()
    return (ls, *_run(ls))


def _dock(ls: LoadedScenario) -> DockConfig:
    dock = ls.site.frame.dock
    assert dock is not None
    return dock


def _same_truth(a: World, b: World) -> bool:
    return all(np.array_equal(getattr(a.truth, k), getattr(b.truth, k))
               for k in ("t", "x", "y", "yaw"))


def _same_odometry(a: World, b: World) -> bool:
    return all(np.array_equal(getattr(a.odometry, k), getattr(b.odometry, k))
               for k in ("dx", "dy", "dyaw"))


def _same_radio(a: World, b: World) -> bool:
    return (np.array_equal(a.radio.true_range, b.radio.true_range)
            and np.array_equal(a.radio.measured, b.radio.measured, equal_nan=True)
            and a.radio.lines == b.radio.lines)


def _same_lidar(a: LidarTrace, b: LidarTrace) -> bool:
    return (np.array_equal(a.start, b.start) and np.array_equal(a.points, b.points)
            and a.origin == b.origin)


def _digest(ls: LoadedScenario) -> str:
    w, sc = _run(ls)
    h = hashlib.sha256()
    for a in (w.truth.t, w.truth.x, w.truth.y, w.truth.yaw, w.odometry.x, w.odometry.y,
              w.odometry.yaw, w.odometry.local_x, w.odometry.local_y, w.radio.measured,
              w.radio.true_range):
        h.update(np.ascontiguousarray(a).tobytes())
    for line in w.radio.lines:
        h.update(line)
    h.update(sc.points.tobytes())
    h.update(sc.time_offset.tobytes())
    d = _dock(ls)
    h.update(repr((d.x_m, d.y_m, d.yaw_deg, ls.site.robot.lidar_pose)).encode())
    return h.hexdigest()[:16]


def test_absent_table_is_todays_world_bit_for_bit() -> None:
    # Pinned before the [world] table existed (paper-corridor seed 3, dock-start seed 1,
    # family:corridor:7): truth, odometry, local SLAM, radio, lines, LiDAR and the site's
    # dock. A deliberate change of the world model must update these.
    pins = {("paper-corridor", 3): "3ef02155bf7dd8a9", ("dock-start", 1): "ab61dae68785855e",
            ("family:corridor:7", 7): "e3e416392efeafbe"}
    for (name, seed), pin in pins.items():
        assert _digest(with_overrides(load_any(name), seed=seed)) == pin, name


def test_an_all_zero_table_is_the_absent_one(base: tuple[LoadedScenario, World, LidarTrace]
                                             ) -> None:
    ls, w0, s0 = base
    zero = {k: type(v)(0) for k, v in REALISTIC.items()}
    lz = with_world(ls, **zero)
    assert world_is_site(lz.scenario.world)
    w1, s1 = _run(lz)
    assert _same_truth(w0, w1) and _same_odometry(w0, w1) and _same_radio(w0, w1)
    assert _same_lidar(s0, s1) and lz.site == ls.site


def test_realistic_fills_what_is_not_given() -> None:
    t = resolve_world(WorldTable(realistic=True, bend_deg=0.0))
    assert t.bend_deg == 0.0
    for k, v in REALISTIC.items():
        if k != "bend_deg":
            assert getattr(t, k) == v
    assert resolve_world(WorldTable()).glass_fraction == 0.0
    shipped = load_scenario("paper-corridor-real-world")
    assert shipped.scenario.world.realistic and not world_is_site(shipped.scenario.world)
    # The shipped scenario is paper-corridor plus the table, and the companion's site is the
    # same file (only the dock the simulator writes differs, by the dock error).
    plain = load_scenario("paper-corridor")
    assert msgspec.structs.replace(shipped.scenario, name=plain.scenario.name,
                                   description=plain.scenario.description,
                                   world=WorldTable()) == plain.scenario
    assert shipped.site.anchors == plain.site.anchors
    assert shipped.site.corridor == plain.site.corridor


def _with(ls: LoadedScenario, **fields: Any) -> tuple[LoadedScenario, World, LidarTrace]:
    lw = with_world(ls, random_signs=False, **fields)
    return (lw, *_run(lw))


def test_survey_errors_move_only_the_anchors_the_radio_ranges_to(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    lw, w1, s1 = _with(ls, anchor_survey_sigma_m=0.05, anchor_offsets_m={"A": (0.3, 0.0, 0.0)})
    assert _same_truth(w0, w1) and _same_odometry(w0, w1) and _same_lidar(s0, s1)
    assert lw.site == ls.site  # the companion still has the surveyed positions
    tw = true_world(lw)
    surveyed = np.array([[a.x, a.y, a.z] for a in ls.site.anchors])
    moved = tw.anchor_xyz - surveyed
    j = [a.id for a in ls.site.anchors].index("A")
    assert moved[j, 0] == pytest.approx(0.3, abs=0.25)
    assert 0.0 < np.abs(np.delete(moved, j, axis=0)).max() < 0.3
    expect = np.linalg.norm(
        np.stack([np.interp(w1.radio.t, w1.truth.t, w1.truth.x),
                  np.interp(w1.radio.t, w1.truth.t, w1.truth.y),
                  np.full(w1.radio.t.size, ls.site.robot.tag_height_m)], axis=1)[:, None, :]
        - tw.anchor_xyz[None, :, :], axis=2)
    np.testing.assert_allclose(w1.radio.true_range, expect, atol=1e-9)
    # The radio's noise is the same draw: the measured ranges move with the true ones.
    diff = w1.radio.measured - w0.radio.measured - (w1.radio.true_range - w0.radio.true_range)
    assert np.nanmax(np.abs(diff)) <= 0.011  # the 1 cm print quantum
    # The lec lines keep the configured (surveyed) positions.
    assert w1.radio.lines[5].split(b",")[4:7] == w0.radio.lines[5].split(b",")[4:7]


def test_a_corridor_off_and_rotated_moves_path_and_walls_together(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    lw, w1, s1 = _with(ls, wall_offset_m=0.1)
    np.testing.assert_array_equal(w1.truth.x, w0.truth.x)
    np.testing.assert_allclose(w1.truth.y - w0.truth.y, 0.1, atol=1e-12)
    # The robot drives along the walls: relative to it they are where they were (up to
    # rounding), and so is its odometry.
    assert np.array_equal(s1.start, s0.start) and np.allclose(s1.points, s0.points, atol=1e-9)
    np.testing.assert_allclose(w1.odometry.dx, w0.odometry.dx, atol=1e-12)
    assert not np.array_equal(w1.radio.true_range, w0.radio.true_range)
    assert lw.site.corridor == ls.site.corridor and lw.site.anchors == ls.site.anchors
    assert _dock(lw).y_m == pytest.approx(_dock(ls).y_m + 0.1)

    lr, w2, s2 = _with(ls, corridor_rotation_deg=1.0)
    far = int(np.argmax(w0.truth.x))
    px, py = true_world(lr).pivot
    ang = math.atan2(w2.truth.y[far] - py, w2.truth.x[far] - px) - math.atan2(
        w0.truth.y[far] - py, w0.truth.x[far] - px)
    assert ang == pytest.approx(math.radians(1.0), abs=1e-9)
    np.testing.assert_allclose(w2.truth.yaw - w0.truth.yaw, math.radians(1.0), atol=1e-9)
    # A rigid world: the same scans (the end walls turn with it).
    assert np.array_equal(s2.start, s0.start) and np.allclose(s2.points, s0.points, atol=1e-6)
    assert not np.array_equal(w2.radio.true_range, w0.radio.true_range)
    assert _dock(lr).yaw_deg == pytest.approx(_dock(ls).yaw_deg + 1.0)


def test_a_bend_turns_the_walls_and_the_path_beyond_its_knee(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    lb, w1, s1 = _with(ls, bend_deg=3.0, bend_at_m=10.0)
    before = w0.truth.x < 10.0 - 1.01
    after = w0.truth.x > 10.0 + 1.01
    np.testing.assert_array_equal(w1.truth.y[before], w0.truth.y[before])
    np.testing.assert_allclose((w1.truth.yaw - w0.truth.yaw)[after], math.radians(3.0),
                               atol=1e-9)
    # The far piece's side walls are turned by 3°.
    segs = corridor_segments(lb)
    wall = segs[(segs[:, 0] > 20.0) & (np.abs(segs[:, 2] - segs[:, 0]) > 5.0)]
    slopes = np.degrees(np.arctan2(wall[:, 3] - wall[:, 1], wall[:, 2] - wall[:, 0]))
    np.testing.assert_allclose(slopes, 3.0, atol=1e-6)
    assert lb.site.frame.dock == ls.site.frame.dock  # the start is before the knee
    assert not _same_lidar(s0, s1)
    assert lb.site.corridor == ls.site.corridor


def test_width_glass_and_open_doors_change_only_the_walls_the_lidar_sees(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    for fields in ({"width_error_m": 0.2}, {"glass_fraction": 0.3}, {"open_doors": 3}):
        lw, w1, s1 = _with(ls, **fields)
        assert _same_truth(w0, w1) and _same_odometry(w0, w1) and _same_radio(w0, w1), fields
        assert lw.site == ls.site, fields
        assert not _same_lidar(s0, s1), fields
    # Glass lets rays through: with nothing behind it there are fewer returns.
    _, _, sg = _with(ls, glass_fraction=0.3)
    assert sg.points.shape[0] < s0.points.shape[0]
    tw = true_world(with_world(ls, glass_fraction=0.3))
    length = ls.site.corridor.length_m
    total = sum(b - a for _, a, b in tw.glass)
    assert total == pytest.approx(0.3 * 2.0 * length, rel=0.05)
    # An open doorway: rays reach the room's back wall, 3 m beyond the side wall.
    _, _, s3 = _with(ls, open_doors=3)
    assert np.abs(s3.points[:, 1]).max() > np.abs(s0.points[:, 1]).max() + 2.0


def test_the_dock_error_changes_only_the_dock_the_site_claims(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    lw, w1, s1 = _with(ls, dock_error_m=0.05, dock_error_deg=2.0)
    assert _same_truth(w0, w1) and _same_odometry(w0, w1) and _same_radio(w0, w1)
    assert _same_lidar(s0, s1)
    d0, d1 = _dock(ls), _dock(lw)
    assert math.hypot(d1.x_m - d0.x_m, d1.y_m - d0.y_m) == pytest.approx(0.05)
    assert d1.yaw_deg - d0.yaw_deg == pytest.approx(2.0)
    # The map frame is still the true start.
    assert w1.odometry.site_from_map == w0.odometry.site_from_map
    # The draw follows the seed, and is the same for the same seed.
    other = with_overrides(with_world(ls, dock_error_m=0.05), seed=SEED + 1)
    again = with_overrides(with_world(ls, dock_error_m=0.05), seed=SEED + 1)
    assert other.site.frame.dock != with_world(ls, dock_error_m=0.05).site.frame.dock
    assert other.site.frame.dock == again.site.frame.dock


def test_the_lidar_mount_moves_the_rays_and_its_error_distorts_the_scan(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    lm, w1, s1 = _with(ls, lidar_pose=(0.1, 0.0, 0.0))
    assert _same_truth(w0, w1) and _same_odometry(w0, w1) and _same_radio(w0, w1)
    assert lm.site.robot.lidar_pose == (0.1, 0.0, 0.0)  # the robot's description says it
    assert s1.origin == (0.1, 0.0)
    # Told right: the walls are where they were in the tracking frame (up to what the
    # nearer origin occludes), so the across positions of the side-wall hits agree.
    side = np.abs(s0.points[:, 0]) < 0.3
    side1 = np.abs(s1.points[:, 0]) < 0.3
    assert np.median(np.abs(s1.points[side1, 1])) == pytest.approx(
        np.median(np.abs(s0.points[side, 1])), abs=0.03)
    # Told 2° wrong: the side walls come out turned by 2° in the tracking frame.
    le, w2, s2 = _with(ls, lidar_pose=(0.1, 0.0, 0.0), lidar_mount_error_deg=2.0)
    assert le.site.robot.lidar_pose == (0.1, 0.0, 0.0)
    assert _same_truth(w0, w2) and _same_radio(w0, w2)
    t, p, _ = s2.scan(5)  # standing still at the start
    left = p[(p[:, 1] > 0.8) & (p[:, 0] > 0.5) & (p[:, 0] < 6.0)]
    slope = np.degrees(np.polyfit(left[:, 0], left[:, 1], 1)[0])
    yaw0 = math.degrees(float(np.interp(t, w0.truth.t, w0.truth.yaw)))
    # The wall is at -yaw0 in the robot frame; the mount error turns it by -2° more.
    assert slope == pytest.approx(-yaw0 - 2.0, abs=0.3)


def test_dropouts_remove_runs_of_rays_and_keep_the_rest(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    lw, w1, s1 = _with(ls, lidar_dropout=0.2)
    assert _same_truth(w0, w1) and _same_radio(w0, w1) and lw.site == ls.site
    lost = 1.0 - s1.points.shape[0] / s0.points.shape[0]
    assert 0.13 < lost < 0.22
    # The same noise draw: every kept return is one of the full world's.
    full = {tuple(p) for p in np.round(s0.points, 9)}
    assert all(tuple(p) in full for p in np.round(s1.points[::97], 9))


def test_people_are_moving_obstacles_in_the_scans_only(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    lw, w1, s1 = _with(ls, people=6)
    assert _same_truth(w0, w1) and _same_radio(w0, w1) and _same_odometry(w0, w1)
    assert lw.site == ls.site
    # Someone walked past: returns closer than the side walls, and fewer than all of them.
    near = np.hypot(s1.points[:, 0], s1.points[:, 1]) < 0.9
    near0 = np.hypot(s0.points[:, 0], s0.points[:, 1]) < 0.9
    assert near.sum() > near0.sum()
    tw = true_world(lw)
    assert all(1.1 <= p.speed <= 1.5 for p in tw.people)
    xs = tw.people[0].x_at(np.linspace(0.0, 300.0, 3001))
    assert xs.min() >= tw.people[0].xa - 1e-9 and xs.max() <= tw.people[0].xb + 1e-9
    assert np.abs(np.diff(xs)).max() <= tw.people[0].speed * 0.1 + 1e-9


def test_odometry_drift_and_wheel_asymmetry_change_only_the_odometry(
        base: tuple[LoadedScenario, World, LidarTrace]) -> None:
    ls, w0, s0 = base
    _, w1, s1 = _with(ls, odometry_scale_drift_per_100m=0.02)
    assert _same_truth(w0, w1) and _same_radio(w0, w1) and _same_lidar(s0, s1)
    np.testing.assert_array_equal(w1.odometry.dyaw, w0.odometry.dyaw)
    extra = (w1.odometry.dx - w0.odometry.dx)[:-1]
    ds = np.diff(w0.truth.x) * np.cos(w0.truth.yaw[:-1]) + np.diff(w0.truth.y) * np.sin(
        w0.truth.yaw[:-1])
    np.testing.assert_allclose(extra, ds * 0.02 / 100.0 * w0.truth.s[:-1], atol=1e-12)
    _, w2, s2 = _with(ls, odometry_turn_asymmetry=0.002)
    assert _same_truth(w0, w2) and _same_radio(w0, w2) and _same_lidar(s0, s2)
    dth = (w2.odometry.dyaw - w0.odometry.dyaw)[:-1]
    np.testing.assert_allclose(dth, 0.002 * ds / 0.3, atol=1e-12)  # a heading drift per metre
    turn = np.diff(w0.truth.yaw)
    ddx = (w2.odometry.dx - w0.odometry.dx)[:-1]
    np.testing.assert_allclose(ddx, 0.002 * 0.3 * np.arctan2(np.sin(turn), np.cos(turn)) / 4.0,
                               atol=1e-12)


def test_signs_are_drawn_per_seed_unless_fixed() -> None:
    ls = load_scenario("paper-corridor")
    signs = {math.copysign(1.0, true_world(with_overrides(with_world(ls, bend_deg=1.0),
                                                          seed=s)).bend) for s in range(12)}
    assert signs == {1.0, -1.0}
    fixed = {true_world(with_overrides(with_world(ls, bend_deg=1.0, random_signs=False),
                                       seed=s)).bend for s in range(5)}
    assert fixed == {math.radians(1.0)}


def test_bad_world_values_are_errors_naming_the_key() -> None:
    path = Path(load_scenario("paper-corridor").source)
    text, folder = path.read_text(encoding="utf-8"), path.parent
    cases = {'bend = 1.0': "bend", 'bend_deg = "x"': "bend_deg",
             "glass_fraction = 1.5": "world.glass_fraction", "people = -1": "world.people",
             "people = 1.5": "people", "corridor_rotation_deg = 20.0":
             "world.corridor_rotation_deg", "wall_offset_m = 2.0": "world.wall_offset_m",
             "bend_at_m = 500.0": "world.bend_at_m",
             'anchor_offsets_m = { Z = [0.1, 0.0, 0.0] }': "world.anchor_offsets_m",
             "lidar_dropout_run_rays = 0.0": "world.lidar_dropout_run_rays"}
    for line, key in cases.items():
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            parse_scenario(text + f"\n[world]\n{line}\n", "s.toml", folder)
    with pytest.raises(ConfigError, match="bend_degs"):
        with_world(load_scenario("paper-corridor"), bend_degs=1.0)


def test_the_perturbed_family_is_the_corridor_family_in_a_drawn_world() -> None:
    for i in range(4):
        p, c = generate("perturbed", i), generate("corridor", i)
        assert p.site.anchors == c.site.anchors and p.site.corridor == c.site.corridor
        assert p.scenario.world == generate("perturbed", i).scenario.world
        assert world_is_site(c.scenario.world)
    worlds = [resolve_world(generate("perturbed", i).scenario.world) for i in range(20)]
    for k in REALISTIC:
        on = [getattr(w, k) for w in worlds if getattr(w, k)]
        assert 0 < len(on) < 20, k
        assert all(0.5 * REALISTIC[k] - 1e-9 <= v <= 2.0 * REALISTIC[k] + 1 for v in on), k
    # A member runs (a short stretch of it).
    ls = generate("perturbed", 1)
    ls = msgspec.structs.replace(ls, scenario=msgspec.structs.replace(ls.scenario,
                                                                      duration_s=10.0))
    w, sc = _run(ls)
    assert sc.count > 0 and np.isfinite(w.radio.true_range).all()


def test_world_fields_from_the_command_line() -> None:
    from tools.sim.cli import parse_overrides, split_world

    lua, world = split_world(parse_overrides(
        ["POSE_GRAPH.optimize_every_n_nodes=10", "world.bend_deg=2", "world.realistic=true",
         "world.lidar_pose=[0.1,0,0]"]))
    assert lua == {"POSE_GRAPH.optimize_every_n_nodes": 10}
    assert world == {"bend_deg": 2, "realistic": True, "lidar_pose": [0.1, 0, 0]}
    ls = with_world(load_scenario("paper-corridor"), **world)
    assert ls.scenario.world.bend_deg == 2.0 and ls.site.robot.lidar_pose == (0.1, 0.0, 0.0)
    with pytest.raises(ConfigError, match="world"):
        split_world({"world.": 1})
