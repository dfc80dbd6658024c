"""Drift between Cartographer's pose and the UWB range (eq. 2) and its velocity (eq. 3).

Geometry. A UWB range is a slant distance between the anchor (height ``z_a``) and the
tag (height ``tag_height_m``). The pose is 2D, so the range is first reduced to the
horizontal plane, ``r_h = sqrt(r² − (z_a − z_tag)²)``; a range shorter than the height
difference (noise right under an anchor) is clamped to ``r_h = 0`` and reported as
clamped. The UWB-implied position is the point at ``r_h`` from the anchor on the line
from the anchor toward the Cartographer position, so the drift (eq. 2) reduces to
``|d_h − r_h|`` with ``d_h`` the horizontal pose-to-anchor distance: the radial part of
the pose error as seen from that anchor.

Drift velocity (eq. 3). The paper's form ``(drift_t − drift_{t−N}) / (t − t_N)`` uses
two samples, so the noise of each endpoint goes straight into the slope. This module
fits the least-squares slope over the window of the last N samples using their real
stamps. For N equally spaced samples of noise σ its variance is
``12σ² / (N(N²−1)Δt²)`` against ``2σ² / ((N−1)²Δt²)`` for the endpoint form, a ratio of
``N(N+1) / (6(N−1))`` (2× lower variance at N = 10, growing with N); it is unbiased for
a linear trend like the endpoint form, and uneven spacing or a missing sample changes
only the abscissae, never the formula. Samples older than ``max_span_s`` behind the newest
leave the window, so a range outage does not make a slope out of stale drift.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from shared.records import SideResume


def horizontal_range(slant_m: float, dz_m: float) -> tuple[float, bool]:
    """Reduce a slant range to the horizontal plane.

    Args:
        slant_m: Measured (filtered) range, anchor to tag (m).
        dz_m: Anchor height minus tag height (m).

    Returns:
        ``(r_h, clamped)``: the horizontal range, and whether the slant range was
        shorter than ``|dz|`` so ``r_h`` was clamped to 0.
    """
    sq = slant_m * slant_m - dz_m * dz_m
    if sq <= 0.0:
        return 0.0, sq < 0.0
    return math.sqrt(sq), False


@dataclass(frozen=True)
class Drift:
    """Eq. 2 for one cycle.

    Attributes:
        drift_m: Distance between the Cartographer and UWB-implied positions (m).
        uwb_x: UWB-implied position x (map frame); NaN when the pose sits on the anchor.
        uwb_y: UWB-implied position y (map frame); NaN when the pose sits on the anchor.
        distance_m: Horizontal distance from the pose to the anchor (m).
        horizontal_range_m: The measured horizontal range used (m).
    """

    drift_m: float
    uwb_x: float
    uwb_y: float
    distance_m: float
    horizontal_range_m: float


def compute_drift(
    anchor_x: float, anchor_y: float, pose_x: float, pose_y: float, horizontal_range_m: float
) -> Drift:
    """Drift (eq. 2) of a pose against one anchor's horizontal range.

    Args:
        anchor_x: Anchor x in the map frame (m).
        anchor_y: Anchor y in the map frame (m).
        pose_x: Cartographer x (m).
        pose_y: Cartographer y (m).
        horizontal_range_m: Measured horizontal range (see ``horizontal_range``).

    Returns:
        The drift and the UWB-implied position. With the pose exactly on the anchor the
        direction is undefined; every point of the range circle is then ``r_h`` away, so
        the drift is ``r_h`` and the implied position is NaN.
    """
    dx = pose_x - anchor_x
    dy = pose_y - anchor_y
    d = math.hypot(dx, dy)
    if d == 0.0:
        return Drift(horizontal_range_m, math.nan, math.nan, 0.0, horizontal_range_m)
    k = horizontal_range_m / d
    ux = anchor_x + dx * k
    uy = anchor_y + dy * k
    return Drift(abs(d - horizontal_range_m), ux, uy, d, horizontal_range_m)


class DriftVelocity:
    """Least-squares drift slope (m/s) over the last N stamped samples (eq. 3)."""

    def __init__(self, window: int, max_span_s: float = math.inf) -> None:
        """Create an empty window.

        Args:
            window: N, the number of samples kept (>= 2).
            max_span_s: Samples older than this behind the newest are dropped.

        Raises:
            ValueError: ``window`` < 2 or ``max_span_s`` <= 0.
        """
        if window < 2:
            raise ValueError(f"drift velocity window must be >= 2 samples, got {window}")
        if not max_span_s > 0.0:
            raise ValueError(f"drift velocity max span must be > 0 s, got {max_span_s}")
        self._samples: deque[tuple[int, float]] = deque(maxlen=window)
        self._max_span_ns = max_span_s * 1e9

    def __len__(self) -> int:
        """Number of samples in the window."""
        return len(self._samples)

    def reset(self) -> None:
        """Forget every sample (after an anchor switch: drift against another anchor)."""
        self._samples.clear()

    def add(self, stamp_ns: int, drift_m: float) -> None:
        """Add one sample.

        A sample with the newest stamp replaces it; one older than the newest means the
        time base restarted (a replay loop), so the window restarts with it. Non-finite
        drift is ignored.
        """
        if not math.isfinite(drift_m):
            return
        s = self._samples
        if s:
            last = s[-1][0]
            if stamp_ns == last:
                s.pop()
            elif stamp_ns < last:
                s.clear()
        s.append((stamp_ns, drift_m))
        limit = stamp_ns - self._max_span_ns
        while s and s[0][0] < limit:
            s.popleft()

    @property
    def value(self) -> float:
        """The slope in m/s; 0.0 with fewer than two samples."""
        s = self._samples
        n = len(s)
        if n < 2:
            return 0.0
        t_ref = s[-1][0]
        # Integer subtraction before the float conversion keeps ns resolution at epoch stamps.
        ts = [(t - t_ref) * 1e-9 for t, _ in s]
        t_mean = sum(ts) / n
        d_mean = sum(d for _, d in s) / n
        sxx = 0.0
        sxy = 0.0
        for t, (_, d) in zip(ts, s, strict=True):
            dt = t - t_mean
            sxx += dt * dt
            sxy += dt * (d - d_mean)
        if sxx <= 0.0:
            return 0.0
        return sxy / sxx


@dataclass(frozen=True)
class SidePrediction:
    """Where the side tracker expects the robot along the corridor.

    Attributes:
        along_m: Predicted true along-corridor coordinate (m): the pose plus the offset
            the last well-conditioned fix found.
        uncertainty_m: Bound on the prediction's error (m): the fix's own uncertainty
            plus the drift the pose may have accumulated since, plus pose jumps.
    """

    along_m: float
    uncertainty_m: float


class SideTracker:
    """Tracks the offset between the pose and the last well-conditioned UWB fix.

    A single range-only anchor fixes the along-corridor position only up to a mirror
    image across the anchor. The pose alone picks the side, which is wrong exactly when
    the pose has drifted past the anchor. This tracker remembers the along-corridor
    offset ``fix − pose`` of the last fix that was unambiguous and carries it forward:
    the prediction is ``pose + offset`` with an uncertainty that grows with the pose's
    travel since the fix (``drift_rate`` m per m, the worst odometry/scan-matcher drift
    assumed) and with every pose jump (a global optimization moves the published pose
    without the robot moving; whether that correction was right is unknown, so the
    whole jump is added to the uncertainty). The first pose is its own fix (the map
    starts at the robot), with uncertainty ``u0``.
    """

    def __init__(self, u0_m: float, drift_rate: float) -> None:
        """Create the tracker.

        Args:
            u0_m: Uncertainty of a fresh fix (m).
            drift_rate: Along drift per metre travelled (m/m).
        """
        self._u0 = u0_m
        self._rate = drift_rate
        self._offset = 0.0
        self._u = u0_m
        self._last: float | None = None

    def advance(self, along_m: float, max_step_m: float = math.inf) -> SidePrediction:
        """Move to the next pose and predict.

        Args:
            along_m: The pose's along-corridor coordinate (m).
            max_step_m: Largest along step since the previous pose the robot itself can
                have made (top speed × elapsed time); the excess is a pose jump.
        """
        if self._last is not None and math.isfinite(along_m):
            step = abs(along_m - self._last)
            jump = max(0.0, step - max_step_m)
            self._u += self._rate * (step - jump) + jump
        if math.isfinite(along_m):
            self._last = along_m
        return SidePrediction(along_m + self._offset, self._u)

    def fix(self, pose_along_m: float, fix_along_m: float) -> None:
        """Record a well-conditioned fix at this pose."""
        self._offset = fix_along_m - pose_along_m
        self._u = self._u0

    @property
    def offset_m(self) -> float:
        """The current offset ``fix − pose`` (m)."""
        return self._offset

    def state(self) -> SideResume:
        """The tracker's state to resume from (``restore``)."""
        return SideResume(self._offset, self._u, self._last)

    def restore(self, state: SideResume) -> None:
        """Go on from a saved state: the next pose's travel since it adds uncertainty."""
        self._offset, self._u, self._last = state.offset_m, state.uncertainty_m, state.last_along_m
