"""Across-corridor position from a scan of the side walls (companion.core.walls)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.walls import across_from_scan

W = 2.54


def _scan(y_robot: float, yaw: float, rng: np.random.Generator, noise: float = 0.02,
          cabinet: bool = False, left: bool = True, right: bool = True) -> np.ndarray:
    """Ray-cast a straight corridor (walls y = 0 and y = W) from (0, y_robot, yaw)."""
    pts = []
    for th in np.radians(np.arange(-180.0, 180.0, 1.0)):
        dy = math.sin(yaw + th)
        dx = math.cos(yaw + th)
        hits = []
        if left and dy > 1e-6:
            hits.append((W - y_robot) / dy)
        if right and dy < -1e-6:
            hits.append(-y_robot / dy)
        if cabinet and dy < -1e-6:  # a 0.45 m deep box on the first wall, 2-3 m ahead
            t = (0.45 - y_robot) / dy
            if 2.0 <= t * dx <= 3.0:
                hits.append(t)
        if not hits:
            continue
        r = min(hits) + noise * rng.standard_normal()
        if 0.15 < r < 12.0:
            pts.append((r * math.cos(th), r * math.sin(th)))
    return np.array(pts)


@pytest.mark.parametrize(("y", "yaw_true", "yaw_est"), [
    (1.27, 0.0, 0.0), (0.6, 0.03, 0.0), (2.0, math.pi, math.pi + 0.02), (1.0, -0.05, -0.01),
])
def test_the_across_position_whatever_the_heading_error(y: float, yaw_true: float,
                                                        yaw_est: float) -> None:
    rng = np.random.default_rng(1)
    fix = across_from_scan(_scan(y, yaw_true, rng), yaw_est, 0.0, W)
    assert fix is not None and fix.walls == 2
    assert fix.across_m == pytest.approx(y, abs=0.02)


def test_a_cabinet_on_the_wall_drops_out_of_the_band() -> None:
    rng = np.random.default_rng(2)
    fix = across_from_scan(_scan(1.1, 0.0, rng, cabinet=True), 0.0, 0.0, W)
    assert fix is not None and fix.across_m == pytest.approx(1.1, abs=0.02)


def test_one_wall_is_enough_and_a_corridor_of_another_width_is_refused() -> None:
    rng = np.random.default_rng(3)
    fix = across_from_scan(_scan(1.5, 0.0, rng, left=False), 0.0, 0.0, W)
    assert fix is not None and fix.walls == 1 and fix.across_m == pytest.approx(1.5, abs=0.02)
    # The site says 3.0 m between the walls; the scan sees 2.54 m: the walls disagree.
    assert across_from_scan(_scan(1.5, 0.0, rng), 0.0, 0.0, 3.0) is None
    # One wall 3.0 m away in a 2.54 m corridor would put the robot outside it: refused.
    assert across_from_scan(_scan(-0.46, 0.0, rng, right=False), 0.0, 0.0, W) is None


def test_no_points_no_fix() -> None:
    assert across_from_scan(np.zeros((0, 2)), 0.0, 0.0, W) is None
    far = np.array([[20.0, 0.5], [21.0, -0.4]])
    assert across_from_scan(far, 0.0, 0.0, W) is None
