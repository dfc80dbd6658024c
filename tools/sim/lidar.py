"""Simulated 2D LiDAR: scans ray-cast on the scenario's corridor from the true pose (numpy).

The world is a set of wall segments (``corridor_segments``): the two side walls, the
two end walls (``lidar.end_margin_m`` beyond the corridor's ends) and the sparse
features a scenario declares under ``[[lidar.features]]``: door recesses (an opening
in the wall with a box behind it), pillars and cabinets (boxes against a wall). The
scanner sits at the tracking frame's origin and turns counter-clockwise once per scan;
each ray is cast from the true pose *at its own time*, so a scan taken while driving
is distorted exactly as a real rotating scanner's is, and Cartographer has to unwarp
it with its pose extrapolator. Range noise is Gaussian, single rays drop out with
``dropout_probability``, and readings outside ``[min_range_m, max_range_m]`` are left
out (cartographer_ros drops out-of-range LaserScan readings, so they never reach the
library).

Nothing here models the corridor's along-axis degeneracy: a scan of two parallel
walls simply carries no information along them, and whatever the scan matcher makes
of that is the real Cartographer's doing.

Python API::

    from tools.sim.lidar import simulate_lidar
    scans = simulate_lidar(loaded, truth, np.random.default_rng(0))
    for i in range(scans.count):
        t, points_xy, time_offsets = scans.scan(i)   # points in the tracking frame
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.sim.perturb import WORLD_STREAM as _WORLD_STREAM
from tools.sim.perturb import TrueWorld, cast_people, dropout_mask, people_xy
from tools.sim.scenario import LoadedScenario, true_world, world_is_site
from tools.sim.world import Truth


def corridor_segments(loaded: LoadedScenario) -> np.ndarray:
    """The corridor's walls as line segments where they really stand (site frame).

    The site's corridor with the scenario's features; with a ``[world]`` table the true
    walls (``tools.sim.perturb``): the left wall ``width_error`` farther out, glass panels
    left out (rays pass), open doorways into rooms, and the whole rotated, shifted and bent.

    Returns:
        (M, 4) array of ``x0, y0, x1, y1``.
    """
    if world_is_site(loaded.scenario.world):
        return _nominal_segments(loaded, None)
    w = true_world(loaded)
    segs = _nominal_segments(loaded, w)
    return _warp_segments(segs, w) if w.warps else segs


def _nominal_segments(loaded: LoadedScenario, w: TrueWorld | None) -> np.ndarray:
    corridor, li = loaded.site.corridor, loaded.scenario.lidar
    xa = corridor.origin_m - li.end_margin_m
    xb = corridor.origin_m + corridor.length_m + li.end_margin_m
    w_left = corridor.width_m + (w.width_error if w is not None else 0.0)
    segs: list[tuple[float, float, float, float]] = [(xa, 0.0, xa, w_left),
                                                     (xb, 0.0, xb, w_left)]
    for side, y_wall, outward in (("right", 0.0, -1.0), ("left", w_left, 1.0)):
        # Openings in the wall, in x order: recesses (a box behind), open doorways (a room
        # behind) and glass panels (nothing the LiDAR sees).
        openings: list[tuple[float, float]] = []
        for f in li.features:
            if f.side != side:
                continue
            a, b = f.x_m - f.width_m / 2.0, f.x_m + f.width_m / 2.0
            # A recess opens the wall and goes outward; a box stands on the wall, inward.
            y_far = y_wall + (outward if f.kind == "recess" else -outward) * f.depth_m
            if f.kind == "recess":
                openings.append((a, b))
            segs += [(a, y_wall, a, y_far), (a, y_far, b, y_far), (b, y_far, b, y_wall)]
        if w is not None:
            for d_side, x in w.doors:
                if d_side != side:
                    continue
                h, r = w.door_width / 2.0, w.room_width / 2.0
                openings.append((x - h, x + h))
                y_back = y_wall + outward * w.room_depth
                segs += [(x - r, y_wall, x - r, y_back), (x - r, y_back, x + r, y_back),
                         (x + r, y_back, x + r, y_wall), (x - r, y_wall, x - h, y_wall),
                         (x + h, y_wall, x + r, y_wall)]
            openings += [(a, b) for g_side, a, b in w.glass if g_side == side]
        x = xa
        for a, b in sorted(openings):
            if a > x:
                segs.append((x, y_wall, a, y_wall))
            x = max(x, b)
        segs.append((x, y_wall, xb, y_wall))
    return np.array(segs, dtype=float)


def _warp_segments(segs: np.ndarray, w: TrueWorld) -> np.ndarray:
    """Segments of the nominal corridor where the true one stands (split at the bend)."""
    out = [segs]
    if w.bend:
        k = w.bend_at
        x0, x1 = segs[:, 0], segs[:, 2]
        cross = (np.minimum(x0, x1) < k) & (np.maximum(x0, x1) > k)
        if cross.any():
            c = segs[cross]
            f = (k - c[:, 0]) / (c[:, 2] - c[:, 0])
            yk = c[:, 1] + f * (c[:, 3] - c[:, 1])
            # Each crossing segment becomes its piece before the knee, its piece after (turned
            # with it) and a short join across the gap the turn opens on the outer side.
            before = np.stack([c[:, 0], c[:, 1], np.full_like(yk, k), yk], axis=1)
            after = np.stack([np.full_like(yk, k + 1e-9), yk, c[:, 2], c[:, 3]], axis=1)
            join = np.stack([np.full_like(yk, k), yk, np.full_like(yk, k + 1e-9), yk], axis=1)
            out = [segs[~cross], before, after, join]
    allsegs = np.concatenate(out)
    ax, ay = w.warp_points(allsegs[:, 0], allsegs[:, 1])
    bx, by = w.warp_points(allsegs[:, 2], allsegs[:, 3])
    return np.stack([ax, ay, bx, by], axis=1)


def cast_rays(origins: np.ndarray, angles: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance along each ray to the nearest segment (``inf`` when none is hit).

    Args:
        origins: (N, 2) ray origins in the map frame.
        angles: (N,) ray directions in the map frame (rad).
        segments: (M, 4) segments ``x0, y0, x1, y1``.

    Returns:
        (N,) ranges.
    """
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    ax, ay = segments[None, :, 0], segments[None, :, 1]
    ex, ey = segments[None, :, 2] - ax, segments[None, :, 3] - ay
    wx, wy = ax - origins[:, 0:1], ay - origins[:, 1:2]
    denom = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / denom
        u = (wx * dy - wy * dx) / denom
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
    out: np.ndarray = np.where(hit, t, np.inf).min(axis=1)
    return out


@dataclass(frozen=True)
class LidarTrace:
    """All scans of one run, flattened.

    Attributes:
        t: (S,) time of each scan = the time of its last ray (s, sim clock), as
            Cartographer stamps a ``TimedPointCloudData``.
        start: (S + 1,) index of each scan's first point in ``points``.
        points: (P, 2) returns in the tracking frame at each ray's own time (m).
        time_offset: (P,) each point's time relative to its scan's ``t`` (s, ≤ 0).
        rays_per_scan: Rays cast per scan (returns may be fewer).
        origin: The LiDAR's position in the tracking frame as the robot's description
            gives it (the points were turned into the tracking frame with that mount).
    """

    t: np.ndarray
    start: np.ndarray
    points: np.ndarray
    time_offset: np.ndarray
    rays_per_scan: int
    origin: tuple[float, float] = (0.0, 0.0)

    @property
    def count(self) -> int:
        """Number of scans."""
        return int(self.t.size)

    def scan(self, i: int) -> tuple[float, np.ndarray, np.ndarray]:
        """Scan ``i`` as (time, points (n, 2), time offsets (n,))."""
        a, b = int(self.start[i]), int(self.start[i + 1])
        return float(self.t[i]), self.points[a:b], self.time_offset[a:b]


def ray_angles(fov_deg: float, resolution_deg: float) -> np.ndarray:
    """Ray angles in the sensor frame, counter-clockwise, centred on the heading."""
    n = max(1, round(fov_deg / resolution_deg))
    inc = math.radians(resolution_deg)
    if fov_deg >= 360.0:
        return -math.pi + inc * np.arange(n)
    return -math.radians(fov_deg) / 2.0 + inc * np.arange(n + 1)


def simulate_lidar(loaded: LoadedScenario, truth: Truth, rng: np.random.Generator,
                   chunk: int = 64) -> LidarTrace:
    """Ray-cast every scan of a run from the true trajectory.

    Args:
        loaded: The scenario (its ``[lidar]`` table and corridor).
        truth: The true trajectory (interpolated to each ray's time).
        rng: Noise source (range noise, dropouts).
        chunk: Scans cast per vectorised batch (bounds memory).

    Returns:
        The scans; the first ends one scan period after the start.
    """
    li = loaded.scenario.lidar
    segs = corridor_segments(loaded)
    w = None if world_is_site(loaded.scenario.world) else true_world(loaded)
    local = ray_angles(li.fov_deg, li.angular_resolution_deg)
    n_ray = local.size
    period = 1.0 / li.rate_hz
    # Ray i of a scan fires at (i + 1) / n_ray of the period: the last one at the scan's t.
    offsets = -period + period * (np.arange(n_ray) + 1) / n_ray
    t_end = np.arange(period, float(truth.t[-1]) + 1e-9, period)
    yaw_u = np.unwrap(truth.yaw)
    mount = w is not None and w.mount_differs
    lost = None
    if w is not None and w.lidar_dropout:
        lost = dropout_mask(w, t_end.size * n_ray, np.random.default_rng(
            [loaded.scenario.seed, _WORLD_STREAM, 0x44524F50]))
    pts: list[np.ndarray] = []
    offs: list[np.ndarray] = []
    counts = np.zeros(t_end.size, dtype=np.int64)
    for c0 in range(0, t_end.size, chunk):
        te = t_end[c0:c0 + chunk]
        tr = (te[:, None] + offsets[None, :]).ravel()
        x, y = np.interp(tr, truth.t, truth.x), np.interp(tr, truth.t, truth.y)
        yaw = np.interp(tr, truth.t, yaw_u)
        ang = np.tile(local, te.size)
        if mount:
            assert w is not None
            # Rays leave the true mount; the returns are reported through the told one.
            mx, my, myaw = w.mount_true
            x, y = x + np.cos(yaw) * mx - np.sin(yaw) * my, y + np.sin(yaw) * mx + np.cos(yaw) * my
            yaw = yaw + myaw
        origins = np.stack([x, y], axis=1)
        r = cast_rays(origins, yaw + ang, segs)
        if w is not None and w.people:
            px, py = people_xy(w, tr)
            r = np.minimum(r, cast_people(origins, yaw + ang, px, py, w.people_radius))
        r = r + li.range_sigma_m * rng.standard_normal(r.size)
        keep = np.isfinite(r) & (r >= li.min_range_m) & (r <= li.max_range_m)
        if li.dropout_probability > 0:
            keep &= rng.uniform(size=r.size) >= li.dropout_probability
        if lost is not None:
            keep &= ~lost[c0 * n_ray:c0 * n_ray + r.size]
        rk, ak = r[keep], ang[keep]
        p = np.stack([rk * np.cos(ak), rk * np.sin(ak)], axis=1)
        if mount:
            assert w is not None
            tx, ty, tyaw = w.mount_told
            c, s_ = math.cos(tyaw), math.sin(tyaw)
            p = np.stack([tx + c * p[:, 0] - s_ * p[:, 1], ty + s_ * p[:, 0] + c * p[:, 1]],
                         axis=1)
        pts.append(p)
        offs.append(np.tile(offsets, te.size)[keep])
        counts[c0:c0 + te.size] = keep.reshape(te.size, n_ray).sum(axis=1)
    start = np.concatenate([[0], np.cumsum(counts)])
    points = np.concatenate(pts) if pts else np.zeros((0, 2))
    time_offset = np.concatenate(offs) if offs else np.zeros(0)
    origin = (w.mount_told[0], w.mount_told[1]) if w is not None else (0.0, 0.0)
    return LidarTrace(t_end, start, points, time_offset, n_ray, origin)
