"""Simulated 2D LiDAR: geometry of the ray cast, scan timing, noise, the [lidar] table."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from shared.errors import ConfigError
from tools.sim.lidar import cast_rays, corridor_segments, ray_angles, simulate_lidar
from tools.sim.scenario import load_scenario, parse_scenario
from tools.sim.world import make_truth

SITE = Path(__file__).resolve().parents[3] / "deploy" / "site.example.toml"
BASE = f'name = "t"\ndescription = "d"\nsite_file = "{SITE.as_posix()}"\n'
W = 2.54


def _scenario(lidar: str = "", motion: str = "") -> object:
    return parse_scenario(BASE + "[motion]\nfar_x_m = 20.0\n" + motion + "[lidar]\n" + lidar,
                          "x.toml")


def test_cast_rays_hits_the_nearest_segment() -> None:
    segs = np.array([[2.0, -1.0, 2.0, 1.0], [5.0, -1.0, 5.0, 1.0]])
    r = cast_rays(np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 0.0]]),
                  np.array([0.0, math.pi, 0.0]), segs)
    assert r[0] == pytest.approx(2.0)
    assert math.isinf(r[1])
    assert r[2] == pytest.approx(2.0)
    # 45°: the segment at x = 2 is hit at y = 2 only if it reaches that far: it does not.
    r45 = cast_rays(np.array([[0.0, 0.0]]), np.array([math.pi / 4]), segs)
    assert math.isinf(r45[0])


def test_features_shape_the_walls() -> None:
    loaded = _scenario(
        "range_sigma_m = 0.0\n"
        '[[lidar.features]]\nkind = "recess"\nx_m = 5.0\nside = "left"\nwidth_m = 1.0\n'
        "depth_m = 0.4\n"
        '[[lidar.features]]\nkind = "cabinet"\nx_m = 10.0\nside = "right"\nwidth_m = 1.2\n'
        "depth_m = 0.5\n"
    )
    segs = corridor_segments(loaded)  # type: ignore[arg-type]
    y = W / 2
    up, down = math.pi / 2, -math.pi / 2
    o = np.array([[2.0, y], [5.0, y], [10.0, y], [10.0, y]])
    r = cast_rays(o, np.array([up, up, down, up]), segs)
    assert r[0] == pytest.approx(y)  # plain wall
    assert r[1] == pytest.approx(y + 0.4)  # into the door recess
    assert r[2] == pytest.approx(y - 0.5)  # onto the cabinet's face
    assert r[3] == pytest.approx(y)
    # The end wall stands end_margin_m (default 1 m) behind the corridor's start.
    back = cast_rays(np.array([[0.0, y]]), np.array([math.pi]), segs)
    assert back[0] == pytest.approx(1.0)


def test_scan_points_lie_on_the_walls_seen_from_the_pose_at_each_rays_time() -> None:
    # Zero noise: every return, put back into the map frame with the true pose at its
    # own time, must lie on a wall, which only holds if the sweep timing is right.
    loaded = _scenario("range_sigma_m = 0.0\nmax_range_m = 30.0\nrate_hz = 5.0\n",
                       "cruise_speed_mps = 1.5\n")
    truth = make_truth(loaded)  # type: ignore[arg-type]
    scans = simulate_lidar(loaded, truth, np.random.default_rng(1))  # type: ignore[arg-type]
    assert scans.count == math.floor(truth.t[-1] * 5.0 + 1e-9)
    yaw_u = np.unwrap(truth.yaw)
    moving = int(np.argmax(truth.speed > 1.0))
    i = int(np.searchsorted(scans.t, truth.t[moving])) + 2
    t, pts, off = scans.scan(i)
    assert off.max() == pytest.approx(0.0) and off.min() >= -0.2 - 1e-9
    tr = t + off
    x, y = np.interp(tr, truth.t, truth.x), np.interp(tr, truth.t, truth.y)
    th = np.interp(tr, truth.t, yaw_u)
    wx = x + np.cos(th) * pts[:, 0] - np.sin(th) * pts[:, 1]
    wy = y + np.sin(th) * pts[:, 0] + np.cos(th) * pts[:, 1]
    on_side = np.minimum(np.abs(wy), np.abs(wy - W)) < 1e-6
    on_end = np.minimum(np.abs(wx + 1.0), np.abs(wx - 73.0)) < 1e-6
    assert np.all(on_side | on_end)
    # Cast from the scan's end pose instead, the far returns miss the walls: the robot
    # moved 0.3 m during the sweep.
    wx_end = np.interp(t, truth.t, truth.x) + np.cos(th[-1]) * pts[:, 0]
    assert np.abs(wx_end - wx).max() > 0.2


def test_range_limits_noise_and_dropouts() -> None:
    loaded = _scenario("max_range_m = 4.0\nmin_range_m = 1.0\nrange_sigma_m = 0.05\n"
                       "dropout_probability = 0.2\n")
    truth = make_truth(loaded)  # type: ignore[arg-type]
    a = simulate_lidar(loaded, truth, np.random.default_rng(3))  # type: ignore[arg-type]
    b = simulate_lidar(loaded, truth, np.random.default_rng(3))  # type: ignore[arg-type]
    r = np.hypot(a.points[:, 0], a.points[:, 1])
    assert r.max() <= 4.0 and r.min() >= 1.0
    np.testing.assert_array_equal(a.points, b.points)
    # Noise: while the robot stands at the start, the perpendicular ray's return
    # scatters around the half-width.
    still = np.arange(a.points.shape[0]) < a.start[int(np.searchsorted(a.t, 0.95))]
    perp = still & (np.abs(np.arctan2(a.points[:, 1], a.points[:, 0]) - math.pi / 2) < 1e-6)
    assert perp.sum() >= 5
    assert 0.03 < float(np.std(r[perp])) < 0.08
    assert abs(float(np.mean(r[perp])) - W / 2) < 0.05
    # Dropouts: about 20 % fewer returns per scan than rays with a wall in range.
    per_scan = np.diff(a.start)
    assert per_scan.max() < a.rays_per_scan


def test_ray_angles() -> None:
    full = ray_angles(360.0, 1.0)
    assert full.size == 360 and full[0] == pytest.approx(-math.pi)
    part = ray_angles(270.0, 0.5)
    assert part.size == 541 and part[-1] == pytest.approx(math.radians(135.0))


def test_lidar_table_errors_name_field_and_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(BASE + "[lidar]\nmax_range = 10.0\n")
    with pytest.raises(ConfigError) as ei:
        load_scenario(p)
    assert "max_range" in str(ei.value) and str(p) in str(ei.value)
    with pytest.raises(ConfigError, match=r"x.toml: .*colour.*lidar.features\[0\]"):
        parse_scenario(BASE + '[[lidar.features]]\nkind = "recess"\nx_m = 3.0\ncolour = 1\n',
                       "x.toml")
    with pytest.raises(ConfigError, match=r"x.toml: lidar.rate_hz must be > 0"):
        parse_scenario(BASE + "[lidar]\nrate_hz = 0.0\n", "x.toml")
    with pytest.raises(ConfigError, match=r"lidar.features\[1\] overlaps lidar.features\[0\]"):
        parse_scenario(BASE + '[[lidar.features]]\nkind = "recess"\nx_m = 3.0\n'
                       '[[lidar.features]]\nkind = "pillar"\nx_m = 3.5\n', "x.toml")
    with pytest.raises(ConfigError, match=r"lidar.features\[0\]: x_m .* within the corridor"):
        parse_scenario(BASE + '[[lidar.features]]\nkind = "cabinet"\nx_m = 71.9\n', "x.toml")
    with pytest.raises(ConfigError, match=r"less than half the corridor width"):
        parse_scenario(BASE + '[[lidar.features]]\nkind = "cabinet"\nx_m = 5.0\ndepth_m = 1.5\n',
                       "x.toml")


def test_paper_corridor_declares_a_lidar() -> None:
    li = load_scenario("paper-corridor").scenario.lidar
    assert li.rate_hz > 0 and li.max_range_m > 0
