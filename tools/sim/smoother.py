"""Reference smoother: a non-causal batch estimate using every range; the floor for causal methods.

One GTSAM ``Pose2`` node per tag update (10 Hz). Factors, all with the true
noise models of the scenario:

* local-SLAM relative poses between consecutive nodes (odometry plus the scan
  matcher), with σ along the heading from the odometry model after the scan
  matcher (white noise, scale uncertainty and the matcher's own noise; slip is
  left to a Huber kernel), σ across and in heading from the scan-matcher's
  AR(1) errors;
* a range factor for every anchor of every update (all anchors, not only the
  zone's) to its surveyed position: the measured slant range minus the known
  per-anchor offset, turned into a horizontal range with the known height
  difference, σ = LOS σ scaled by slant/horizontal, in a robust kernel (NLOS and
  spikes are outliers);
* the known start pose;
* the across-corridor position the scan matcher sees against the walls: a prior on the
  local-SLAM pose per node, tight only across the heading (nodes turning in place are
  left out), σ = the AR(1) lateral σ inflated by the square root of the nodes
  per correlation time (the errors are correlated, not independent). Without it the
  lateral position is only a random walk of the relative poses, and on a long corridor
  with every anchor on one wall the ranges are symmetric about that wall: measured past
  x ≈ 100 m the solution crossed to the mirror image (y ≈ 3.8 m in a 2.6 m corridor).

``anchors = "zone"`` keeps only the range of the zone's anchor at each update (zone from
the true position): the information the companion uses, so a second floor for it.

Solved by Levenberg-Marquardt from the local-SLAM trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np

from shared.config import SiteConfig
from tools.sim.radio import RadioTrace
from tools.sim.scenario import LoadedScenario
from tools.sim.world import Odometry, Truth


@dataclass(frozen=True)
class SmootherResult:
    """The reference smoother's trajectory.

    Attributes:
        t: Node times (s).
        x: x (m).
        y: y (m).
        yaw: Heading (rad).
        iterations: LM iterations.
        range_factors: Range factors used.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    iterations: int
    range_factors: int

    def at(self, t: np.ndarray) -> np.ndarray:
        """Positions (N × 2) at times ``t`` (linear interpolation)."""
        return np.stack([np.interp(t, self.t, self.x), np.interp(t, self.t, self.y)], axis=1)


def _kernel(name: str, k: float) -> gtsam.noiseModel.mEstimator.Base:
    m = gtsam.noiseModel.mEstimator
    if name == "huber":
        return m.Huber.Create(k)
    if name == "tukey":
        return m.Tukey.Create(k)
    return m.Cauchy.Create(k)


def zone_anchor_index(site: SiteConfig, x: np.ndarray) -> np.ndarray:
    """Index (site anchor order) of the zone's anchor at along positions ``x`` (map x)."""
    ids = [a.id for a in site.anchors]
    out = np.full(x.shape, -1, dtype=np.int64)
    for z in site.zones:
        lo = -math.inf if z.start_m is None else z.start_m
        hi = math.inf if z.end_m is None else z.end_m
        out[(x >= lo) & (x < hi)] = ids.index(z.anchor)
    return out


def smooth(
    loaded: LoadedScenario, truth: Truth, odo: Odometry, radio: RadioTrace,
    anchors: Literal["all", "zone"] = "all",
) -> SmootherResult:
    """Run the reference smoother over a whole run.

    Args:
        loaded: The scenario.
        truth: The true trajectory (start pose; zones for ``anchors = "zone"``).
        odo: Odometry and local SLAM.
        radio: Every tag update.
        anchors: ``all`` (every anchor's range) or ``zone`` (only the zone anchor's).
    """
    sc, site = loaded.scenario, loaded.site
    o, sm, rc, cfg = sc.odometry, sc.scan_matching, sc.radio, sc.smoother
    t = radio.t
    # The smoother knows the anchors in the site frame and the true start: it works there.
    sx, sy, syaw = odo.local_in_site()
    lx = np.interp(t, truth.t, sx)
    ly = np.interp(t, truth.t, sy)
    lth = np.unwrap(syaw)
    lth = np.interp(t, truth.t, lth)
    n = t.size
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    X = [gtsam.symbol("x", i) for i in range(n)]
    start = gtsam.Pose2(float(truth.x[0]), float(truth.y[0]), float(truth.yaw[0]))
    graph.add(gtsam.PriorFactorPose2(X[0], start, gtsam.noiseModel.Isotropic.Sigma(3, 1e-4)))
    poses = [gtsam.Pose2(float(lx[i]), float(ly[i]), float(lth[i])) for i in range(n)]
    for i in range(n):
        values.insert(X[i], poses[i])
    dt = float(t[1] - t[0]) if n > 1 else 0.1
    rho = math.exp(-dt / sm.correlation_s)
    across = max(1e-4, sm.across_sigma_m * math.sqrt(2.0 * (1.0 - rho)))
    yaw_s = max(1e-5, sm.yaw_sigma_rad * math.sqrt(2.0 * (1.0 - rho)))
    scale_sd = math.hypot(o.scale_error, o.scale_error_sd) + sm.along_gain_sd + abs(
        1.0 - sm.along_gain_mean
    )
    huber = gtsam.noiseModel.mEstimator.Huber.Create(3.0)
    for i in range(n - 1):
        rel = poses[i].between(poses[i + 1])
        d = math.hypot(rel.x(), rel.y())
        along = math.sqrt(
            o.noise_m_per_sqrt_m**2 * d + (scale_sd * d) ** 2 + sm.along_noise_m_per_sqrt_m**2 * d
        ) + 1e-4
        noise = gtsam.noiseModel.Robust.Create(
            huber, gtsam.noiseModel.Diagonal.Sigmas(np.array([along, across, yaw_s]))
        )
        graph.add(gtsam.BetweenFactorPose2(X[i], X[i + 1], rel, noise))
    lateral = gtsam.noiseModel.Diagonal.Sigmas(np.array([
        1e3, max(1e-3, sm.across_sigma_m * math.sqrt(max(1.0, 2.0 * sm.correlation_s / dt))), 1e3,
    ]))
    for i in range(1, n):
        # A prior on the local-SLAM pose, tight only across the heading: along and in yaw
        # it says nothing. Across the heading is across the corridor except while turning
        # in place, where those nodes are skipped.
        if abs(math.sin(lth[i])) < 0.3:
            graph.add(gtsam.PriorFactorPose2(X[i], poses[i], lateral))
    zone_j = zone_anchor_index(site, np.interp(t, truth.t, truth.x)) if anchors == "zone" else None
    kernel = _kernel(cfg.range_kernel, cfg.kernel_k)
    site_anchors = list(site.anchors)
    n_range = 0
    tag_h = site.robot.tag_height_m
    for j, a in enumerate(site_anchors):
        key = gtsam.symbol("a", j)
        pt = np.array([a.x, a.y])
        values.insert(key, pt)
        graph.add(gtsam.PriorFactorPoint2(key, pt, gtsam.noiseModel.Isotropic.Sigma(2, 1e-6)))
        dz = a.z - tag_h
        off = float(radio.offsets[j]) if cfg.known_offsets else 0.0
        col = radio.measured[:, j]
        usable = np.isfinite(col) if zone_j is None else np.isfinite(col) & (zone_j == j)
        for i in np.flatnonzero(usable).tolist():
            slant = float(col[i]) - off
            h2 = slant * slant - dz * dz
            if slant <= 0.0 or h2 <= 0.01:
                continue  # inside the height difference: no horizontal information
            h = math.sqrt(h2)
            sigma = rc.for_anchor(a.id).los_sigma_m * slant / h
            noise = gtsam.noiseModel.Robust.Create(
                kernel, gtsam.noiseModel.Isotropic.Sigma(1, sigma)
            )
            graph.add(gtsam.RangeFactor2D(X[i], key, h, noise))
            n_range += 1
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = opt.optimize()
    xs = np.array([result.atPose2(k).x() for k in X])
    ys = np.array([result.atPose2(k).y() for k in X])
    ths = np.array([result.atPose2(k).theta() for k in X])
    return SmootherResult(t, xs, ys, ths, int(opt.iterations()), n_range)
