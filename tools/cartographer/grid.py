"""Submap probability grids of Cartographer fused into one map-frame occupancy grid."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import numpy.typing as npt

from tools.cartographer.conversion import Pose2


class SubmapGrid(msgspec.Struct, frozen=True):
    """One 2D submap's ``ProbabilityGrid`` as the driver returns it.

    Cartographer's ``MapLimits`` convention: ``probability[j, i]`` is the cell with
    ``cell_index = (i, j)``, centred in the trajectory's local frame at
    ``x = max_x - resolution * (j + 0.5)``, ``y = max_y - resolution * (i + 0.5)``.

    Attributes:
        index: Submap index in the trajectory.
        finished: True once no more scans are inserted.
        pose: The local frame in map (``global submap pose ∘ local submap pose⁻¹``).
        resolution: Cell size (m).
        max_xy: ``MapLimits::max()`` in the local frame.
        probability: Occupancy probability per cell, NaN where unknown.
    """

    index: int
    finished: bool
    pose: Pose2
    resolution: float
    max_xy: tuple[float, float]
    probability: npt.NDArray[np.float32]

    def known_cells_in_map(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """``(points (K, 2) of cell centres in map, probabilities (K,))`` of known cells."""
        j, i = np.nonzero(~np.isnan(self.probability))
        lx = self.max_xy[0] - self.resolution * (j + 0.5)
        ly = self.max_xy[1] - self.resolution * (i + 0.5)
        c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
        pts = np.column_stack([self.pose[0] + c * lx - s * ly, self.pose[1] + s * lx + c * ly])
        return pts, self.probability[j, i].astype(np.float64)


class OccupancyGrid(msgspec.Struct, frozen=True):
    """A map-frame occupancy grid, row 0 at the lowest y (draw with ``origin='lower'``).

    Attributes:
        probability: (H, W) occupancy probability, NaN where no submap saw the cell.
        origin: Map coordinates (x, y) of the lower-left corner of cell [0, 0].
        resolution: Cell size (m).
    """

    probability: npt.NDArray[np.float32]
    origin: tuple[float, float]
    resolution: float

    @property
    def prob(self) -> npt.NDArray[np.float32]:
        """Alias of ``probability``."""
        return self.probability

    @property
    def x0(self) -> float:
        """Map x of the grid's left edge."""
        return self.origin[0]

    @property
    def y0(self) -> float:
        """Map y of the grid's bottom edge."""
        return self.origin[1]

    def extent(self) -> tuple[float, float, float, float]:
        """``(left, right, bottom, top)`` in map metres, for ``matplotlib.imshow``."""
        h, w = self.probability.shape
        x0, y0 = self.origin
        return (x0, x0 + w * self.resolution, y0, y0 + h * self.resolution)


def combine_submaps(submaps: list[SubmapGrid], resolution: float | None = None) -> OccupancyGrid:
    """Fuse submaps: per output cell, the sum over submaps of each one's mean log-odds.

    Cartographer inserts every scan into two overlapping submaps, so evidence is counted
    about twice; for a picture of walls and free space that only sharpens it. Cells no
    submap knows stay NaN.

    Args:
        submaps: From ``RealCartographer.submaps()``.
        resolution: Output cell size (default: the first submap's).
    """
    if not submaps:
        return OccupancyGrid(np.full((0, 0), np.nan, dtype=np.float32), (0.0, 0.0),
                             resolution or 0.05)
    res = resolution or submaps[0].resolution
    cells = [s.known_cells_in_map() for s in submaps]
    all_pts = [p for p, _ in cells if len(p)]
    if not all_pts:
        return OccupancyGrid(np.full((0, 0), np.nan, dtype=np.float32), (0.0, 0.0), res)
    stacked = np.vstack(all_pts)
    x0 = math.floor(stacked[:, 0].min() / res) * res
    y0 = math.floor(stacked[:, 1].min() / res) * res
    w = math.floor((stacked[:, 0].max() - x0) / res) + 1
    h = math.floor((stacked[:, 1].max() - y0) / res) + 1
    logit_sum = np.zeros(h * w)
    seen = np.zeros(h * w, dtype=bool)
    for pts, prob in cells:
        if not len(pts):
            continue
        col = np.clip(((pts[:, 0] - x0) / res).astype(np.int64), 0, w - 1)
        row = np.clip(((pts[:, 1] - y0) / res).astype(np.int64), 0, h - 1)
        flat = row * w + col
        p = np.clip(prob, 1e-4, 1 - 1e-4)
        lo = np.log(p / (1 - p))
        sums = np.bincount(flat, weights=lo, minlength=h * w)
        counts = np.bincount(flat, minlength=h * w)
        hit = counts > 0
        logit_sum[hit] += sums[hit] / counts[hit]
        seen |= hit
    out = np.full(h * w, np.nan)
    out[seen] = 1.0 / (1.0 + np.exp(-logit_sum[seen]))
    return OccupancyGrid(out.reshape(h, w).astype(np.float32), (x0, y0), res)
