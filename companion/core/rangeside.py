"""Which side of an anchor the robot is on, from how the range changes as the robot moves.

Why. One range-only anchor allows two along-corridor positions, ``a ± sqrt(r_h² − c²)``
(``c`` the across distance). The paper's landmark predicts the bearing from the pose, so
it takes the pose's side, which is wrong exactly when the pose has drifted past the
anchor (or not reached it while the robot has). When the pose lags the truth past an
anchor, every observation of it is made on the wrong side and says "the robot went
backwards", and each global optimization shortens the trajectory further. A free
landmark initialised from a drifted first sighting is harmless by itself (it only ties
poses together); a wrong *bearing* is what drags the trajectory.

The sign of the along offset does not need the pose's absolute position. With ``u`` the
robot's along position minus the anchor's, ``r_h = sqrt(u² + c²)`` and
``dr_h/du = u / r_h``: the range grows with travel when the robot is past the anchor and
shrinks before it. The pose's *increments* are good even when its position has drifted
(scale error and shortening change the slope's size, never its sign), so the slope of
the horizontal range against the pose's along coordinate over the last metre of travel
gives the side. Global optimizations move the pose without the robot moving; those
jumps (steps beyond the robot's top speed) are removed from the along coordinate used
here. The side can only change by driving past the anchor, so once known it is kept
while the robot has travelled less than the along offset it had then (with a margin for
the pose's scale error); after that, or when the slope is flat or noisy (standing still,
an NLOS episode starting), the side is unknown and the caller refuses the observation
unless the robot is nearly abeam (where both sides are close).

Pure: no clocks, no I/O; driven by ``advance`` (one per fusion cycle) and ``add`` (one
per new range).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from shared.records import RangeSideAnchor, RangeSideState

_MIN_SAMPLES = 5


@dataclass(frozen=True)
class SideEstimate:
    """The side of one anchor.

    Attributes:
        side: +1 the robot is past the anchor along the corridor axis (larger along
            coordinate), -1 before it, 0 unknown.
        slope: The last fitted d r_h / d along (NaN when none).
        held: True when the side comes from an earlier fit, kept because the robot has
            not travelled far enough since to have crossed the anchor.
    """

    side: int
    slope: float
    held: bool


@dataclass
class _AnchorState:
    samples: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=200))
    side: int = 0
    slope: float = math.nan
    fixed_at: float = math.nan  # jump-free along coordinate of the last confident fit
    offset_then: float = 0.0  # |u| at that fit


class RangeSide:
    """Per-anchor side estimates from the range-versus-travel slope (module docstring)."""

    def __init__(
        self,
        window_m: float = 1.0,
        min_span_m: float = 0.4,
        min_slope: float = 0.3,
        max_residual_m: float = 0.08,
        hold_fraction: float = 0.7,
    ) -> None:
        """Create the estimator.

        Args:
            window_m: Travel over which the slope is fitted (m).
            min_span_m: Smallest along span of the samples for a fit (m).
            min_slope: |slope| below which the side is not decided (near abeam, or noise).
            max_residual_m: RMS residual of the fit above which it is not trusted (an NLOS
                bias or a spike inside the window).
            hold_fraction: A known side is kept while the travel since its fit is below
                this fraction of the along offset then (the pose may under-report travel).
        """
        self._window = window_m
        self._min_span = min_span_m
        self._min_slope = min_slope
        self._max_res = max_residual_m
        self._hold = hold_fraction
        self._s = 0.0  # jump-free along coordinate
        self._last_along: float | None = None
        self._anchors: dict[str, _AnchorState] = {}

    @property
    def along_m(self) -> float:
        """The jump-free along coordinate (m): the pose's along travel without jumps."""
        return self._s

    def advance(self, along_m: float, max_step_m: float = math.inf) -> None:
        """Move to this cycle's pose; a step longer than ``max_step_m`` is a jump, left out."""
        if not math.isfinite(along_m):
            return
        if self._last_along is not None:
            step = along_m - self._last_along
            if abs(step) <= max_step_m:
                self._s += step
        self._last_along = along_m

    def state(self) -> RangeSideState:
        """The estimator's state to resume from (``restore``): each anchor's side as held.

        Not the range samples (``shared.records.RangeSideAnchor`` says why): a resumed
        estimator keeps a known side while the robot is still within the hold distance,
        and fits a new slope from the ranges it gets.
        """
        return RangeSideState(self._s, self._last_along, tuple(
            RangeSideAnchor(a, st.side, st.slope, st.fixed_at, st.offset_then)
            for a, st in self._anchors.items()))

    def restore(self, state: RangeSideState) -> None:
        """Go on from a saved state (the next pose's step from ``last_along_m`` is travel)."""
        self._s, self._last_along = state.along_m, state.last_along_m
        self._anchors = {a.anchor: _AnchorState(side=a.side, slope=a.slope,
                                                fixed_at=a.fixed_at_m,
                                                offset_then=a.offset_then_m)
                         for a in state.anchors}

    def add(self, anchor: str, horizontal_range_m: float) -> None:
        """A new horizontal range of ``anchor`` at the current pose."""
        if not math.isfinite(horizontal_range_m):
            return
        st = self._anchors.setdefault(anchor, _AnchorState())
        st.samples.append((self._s, horizontal_range_m))

    def estimate(self, anchor: str, along_offset_m: float) -> SideEstimate:
        """The side of ``anchor`` now.

        Args:
            anchor: Anchor id.
            along_offset_m: ``sqrt(r_h² − c²)``, the along distance the current range
                implies (m); it bounds how far the robot is from crossing.
        """
        st = self._anchors.get(anchor)
        if st is None:
            return SideEstimate(0, math.nan, False)
        fit = self._fit(st)
        if fit is not None and abs(fit) >= self._min_slope:
            st.side = 1 if fit > 0 else -1
            st.slope = fit
            st.fixed_at = self._s
            st.offset_then = max(0.0, along_offset_m)
            return SideEstimate(st.side, fit, False)
        if st.side != 0 and abs(self._s - st.fixed_at) < self._hold * st.offset_then:
            return SideEstimate(st.side, st.slope, True)
        st.side = 0
        return SideEstimate(0, math.nan if fit is None else fit, False)

    def _fit(self, st: _AnchorState) -> float | None:
        s_now = self._s
        pts = [(s, r) for s, r in st.samples if abs(s - s_now) <= self._window]
        if len(pts) < _MIN_SAMPLES:
            return None
        ss = [p[0] for p in pts]
        if max(ss) - min(ss) < self._min_span:
            return None
        n = len(pts)
        ms = sum(ss) / n
        mr = sum(p[1] for p in pts) / n
        sxx = sum((s - ms) ** 2 for s in ss)
        sxy = sum((s - ms) * (r - mr) for s, r in pts)
        if sxx <= 0.0:
            return None
        k = sxy / sxx
        res = math.sqrt(sum((r - mr - k * (s - ms)) ** 2 for s, r in pts) / n)
        if res > self._max_res:
            return None
        return k
