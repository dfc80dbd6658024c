"""Error statistics and TUM trajectory files for simulated runs."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np


class Stats(msgspec.Struct, frozen=True):
    """Mean, standard deviation, maximum and RMSE of a non-negative error series (m).

    Attributes:
        mean: Mean.
        std: Population standard deviation.
        max: Maximum.
        rmse: Root mean square.
        n: Samples used (finite values only).
    """

    mean: float
    std: float
    max: float
    rmse: float
    n: int


def stats(values: np.ndarray) -> Stats:
    """Stats of the finite values of ``values`` (NaN stats when there are none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Stats(math.nan, math.nan, math.nan, math.nan, 0)
    return Stats(
        float(v.mean()), float(v.std()), float(v.max()), float(np.sqrt(np.mean(v * v))), int(v.size)
    )


def position_errors(est_xy: np.ndarray, true_xy: np.ndarray) -> np.ndarray:
    """Horizontal position error per sample (m)."""
    err: np.ndarray = np.hypot(est_xy[:, 0] - true_xy[:, 0], est_xy[:, 1] - true_xy[:, 1])
    return err


def write_tum(path: Path, t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> None:
    """Write a trajectory as TUM ``t x y z qx qy qz qw`` lines (z = 0, yaw about z)."""
    half = np.asarray(yaw) / 2.0
    qz, qw = np.sin(half), np.cos(half)
    zeros = np.zeros_like(qz)
    data = np.column_stack([t, x, y, zeros, zeros, zeros, qz, qw])
    np.savetxt(path, data, fmt=["%.6f"] + ["%.6f"] * 7, delimiter=" ")


def read_tum(path: Path) -> np.ndarray:
    """Read a TUM file into an (N × 8) array."""
    return np.loadtxt(path, ndmin=2)
