"""Submap grids fused into one map-frame occupancy grid, in Cartographer's cell convention."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tools.cartographer import SubmapGrid, combine_submaps


def _submap(pose: tuple[float, float, float], cells: dict[tuple[int, int], float],
            shape: tuple[int, int] = (10, 20), res: float = 0.1) -> SubmapGrid:
    prob = np.full(shape, np.nan, dtype=np.float32)
    for (j, i), p in cells.items():
        prob[j, i] = p
    return SubmapGrid(index=0, finished=True, pose=pose, resolution=res, max_xy=(1.0, 2.0),
                      probability=prob)


def test_cell_centre_follows_map_limits() -> None:
    # MapLimits: cell_index (i, j) is centred at
    # x = max_x - res (j + 0.5), y = max_y - res (i + 0.5).
    sub = _submap((0.0, 0.0, 0.0), {(3, 7): 0.9})
    pts, prob = sub.known_cells_in_map()
    assert pts[0].tolist() == pytest.approx([1.0 - 0.35, 2.0 - 0.75])
    assert prob.tolist() == pytest.approx([0.9])


def test_submap_pose_moves_and_rotates_cells() -> None:
    sub = _submap((5.0, -1.0, math.pi / 2), {(3, 7): 0.9})
    (x, y), = sub.known_cells_in_map()[0].tolist()
    lx, ly = 0.65, 1.25
    assert (x, y) == pytest.approx((5.0 - ly, -1.0 + lx))


def test_combined_grid_places_and_fuses_evidence() -> None:
    a = _submap((0.0, 0.0, 0.0), {(3, 7): 0.9, (3, 8): 0.2})
    b = _submap((0.0, 0.0, 0.0), {(3, 7): 0.9})
    g = combine_submaps([a, b])
    assert g.resolution == pytest.approx(0.1)
    known = ~np.isnan(g.probability)
    assert known.sum() == 2
    # The cell both submaps call occupied comes out more certain than either.
    occ = np.nanmax(g.probability)
    assert occ > 0.9
    row, col = np.argwhere(g.probability == occ)[0]
    x = g.origin[0] + (col + 0.5) * g.resolution
    y = g.origin[1] + (row + 0.5) * g.resolution
    assert (x, y) == pytest.approx((0.65, 1.25), abs=0.051)
    left, right, bottom, top = g.extent()
    assert right - left == pytest.approx(g.probability.shape[1] * 0.1)
    assert top - bottom == pytest.approx(g.probability.shape[0] * 0.1)


def test_no_submaps_gives_an_empty_grid() -> None:
    assert combine_submaps([]).probability.shape == (0, 0)
