"""A small synthetic corridor run for the driver tests: truth, odometry, scans, anchors.

A straight corridor 2 m wide (walls at y = ±1) far longer than the scanner's range, so a
scan of it carries no information along x, like the paper's corridor; the robot starts at
the map origin (Cartographer's map frame is the trajectory's first pose) and drives along
+x. Wheel odometry has a scale error, so the along-axis position drifts; anchors above the
corridor give landmark observations computed from the true pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.cartographer import LandmarkObservationData, RealCartographer
from tools.sim.lidar import cast_rays

WALLS = np.array([[-200.0, -1.0, 400.0, -1.0], [-200.0, 1.0, 400.0, 1.0]])
ANCHORS: dict[str, tuple[float, float, float]] = {
    f"a{i}": (2.0 + 4.0 * i, 0.9 if i % 2 else -0.9, 1.5) for i in range(6)
}


@dataclass(frozen=True)
class CorridorRun:
    """Sensor streams of one run (sorted by time when merged by ``feed``)."""

    truth: np.ndarray  # (K, 4) t, x, y, yaw at the odometry rate
    odometry: np.ndarray  # (K, 4) t, x, y, yaw (odometry frame)
    scans: list[tuple[float, np.ndarray]]  # (t, points (N, 2) in the tracking frame)

    def truth_at(self, t: float) -> tuple[float, float, float]:
        """Interpolated true pose."""
        x = float(np.interp(t, self.truth[:, 0], self.truth[:, 1]))
        y = float(np.interp(t, self.truth[:, 0], self.truth[:, 2]))
        yaw = float(np.interp(t, self.truth[:, 0], self.truth[:, 3]))
        return x, y, yaw


def make_run(duration_s: float = 20.0, speed: float = 1.0, odo_scale: float = 1.04,
             seed: int = 0, max_range: float = 8.0, range_noise: float = 0.01) -> CorridorRun:
    """A run along the corridor with a small lateral weave (so local SLAM sees turns)."""
    rng = np.random.default_rng(seed)
    dt = 0.02
    t = np.arange(0.0, duration_s + 1e-9, dt)
    # Standing at the origin heading +x for the first 0.5 s: Cartographer's map frame is the
    # pose of the first scan, so the map frame is the truth frame.
    tau = np.maximum(t - 0.5, 0.0)
    x = speed * tau
    y = 0.15 * (1.0 - np.cos(2 * math.pi * tau / 10.0))
    yaw = np.where(t > 0.5, np.arctan2(0.15 * 2 * math.pi / 10.0
                                       * np.sin(2 * math.pi * tau / 10.0), speed), 0.0)
    truth = np.column_stack([t, x, y, yaw])
    # Odometry: the true increments in the body frame, scaled (wheel radius error).
    odo = np.zeros_like(truth)
    odo[:, 0] = t
    for k in range(1, len(t)):
        c, s = math.cos(yaw[k - 1]), math.sin(yaw[k - 1])
        dxw, dyw = x[k] - x[k - 1], y[k] - y[k - 1]
        fwd, lat = c * dxw + s * dyw, -s * dxw + c * dyw
        fwd *= odo_scale
        oy = odo[k - 1, 3]
        co, so = math.cos(oy), math.sin(oy)
        odo[k, 1] = odo[k - 1, 1] + co * fwd - so * lat
        odo[k, 2] = odo[k - 1, 2] + so * fwd + co * lat
        odo[k, 3] = oy + (yaw[k] - yaw[k - 1])
    angles = np.deg2rad(np.arange(-180.0, 180.0, 1.0))
    scans = []
    for ts in np.arange(0.1, duration_s, 0.1):
        px = float(np.interp(ts, t, x))
        py = float(np.interp(ts, t, y))
        pyaw = float(np.interp(ts, t, yaw))
        r = cast_rays(np.tile([px, py], (len(angles), 1)), angles + pyaw, WALLS)
        r = r + rng.normal(0.0, range_noise, r.shape)
        keep = np.isfinite(r) & (r < max_range) & (r > 0.1)
        pts = np.column_stack([r[keep] * np.cos(angles[keep]), r[keep] * np.sin(angles[keep])])
        scans.append((round(float(ts), 6), pts))
    return CorridorRun(truth=truth, odometry=odo, scans=scans)


def observations(run: CorridorRun, t: float, weight: float,
                 anchors: dict[str, tuple[float, float, float]] = ANCHORS,
                 max_dist: float = 6.0) -> list[LandmarkObservationData]:
    """Perfect observations of the anchors within ``max_dist``, from the true pose at ``t``."""
    x, y, yaw = run.truth_at(t)
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for aid, (ax, ay, az) in anchors.items():
        dx, dy = ax - x, ay - y
        if math.hypot(dx, dy) > max_dist:
            continue
        out.append(LandmarkObservationData(
            id=aid, translation=(c * dx + s * dy, -s * dx + c * dy, az),
            rotation=(1.0, 0.0, 0.0, 0.0), translation_weight=weight, rotation_weight=0.0))
    return out


def feed(carto: RealCartographer, run: CorridorRun, landmark_weight: float | None = None,
         landmark_period_s: float = 0.5) -> list[tuple[float, tuple[float, float, float]]]:
    """Feed the run in time order; returns ``(t, published pose)`` after every scan.

    ``t`` is the time of the newest local SLAM result (the scan before the one just fed: the
    collator holds a scan until odometry newer than it arrives).

    ``landmark_weight`` None feeds no landmarks at all.
    """
    events: list[tuple[float, int, int]] = [(float(r[0]), 0, i) for i, r in
                                            enumerate(run.odometry)]
    events += [(ts, 1, i) for i, (ts, _) in enumerate(run.scans)]
    if landmark_weight is not None:
        for j, tl in enumerate(np.arange(landmark_period_s, run.truth[-1, 0], landmark_period_s)):
            events.append((round(float(tl), 6), 2, j))
    events.sort()
    published = []
    for t, kind, i in events:
        if kind == 0:
            _, ox, oy, oyaw = run.odometry[i]
            carto.add_odometry(t, float(ox), float(oy), float(oyaw))
        elif kind == 1:
            carto.add_scan(t, run.scans[i][1])
            local, pose = carto.local_pose(), carto.published_pose()
            if local is not None and pose is not None:
                published.append((local[0], pose))
        else:
            assert landmark_weight is not None
            carto.add_landmarks(t, observations(run, t, landmark_weight))
    return published


def node_errors(carto: RealCartographer, run: CorridorRun) -> np.ndarray:
    """Distance of each optimized node from the truth at its time."""
    nodes = carto.node_poses()
    return np.array([math.hypot(n[1] - run.truth_at(n[0])[0], n[2] - run.truth_at(n[0])[1])
                     for n in nodes])
