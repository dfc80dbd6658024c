"""Wheel-odometry scale from the UWB ranges, and the relay that applies it (odometry_scale).

Why. Landmarks only correct the pose after the fact; between corrections the published
pose runs on the wheel odometry, so an odometry *scale* error (a wheel calibration a few
per cent off, floor compliance) keeps coming back, and in a corridor it is the largest
term of the error. Correcting the scale at its source removes it from every cycle.

What is measured. Away from an anchor (horizontal along offset ``u = sqrt(r_h² − c²)``
above ``min_along_m``, ``c`` the across distance from the pose to the anchor), ``u`` is a
linear function of the distance the wheels report, ``u = u0 ± k·D``, inside one *segment*:
one anchor, one direction of travel, one side of the anchor. Its slope ``k`` is the ratio
of true to reported distance, whatever the pose's absolute error, so it needs neither the
pose's along coordinate nor the side of the anchor, and it is independent of any correction
the relay already applies (``D`` is the *raw* odometry). A segment is fitted by least
squares with one pass of outlier rejection (NLOS bias, spikes), and kept only when it spans
``min_span_m`` of travel, fits within ``max_rms_m`` and gives a plausible ``k``.

The estimate. Each kept segment is one measurement of ``k`` with a floor on its variance
(``sigma_segment``: slip, lag and the across error make segments disagree more than their
fit says). They are combined with a prior of 1 (``sigma_prior``); once three are in, a
segment more than ``outlier`` from the median of the others is left out. The relay uses the
estimate only once ``min_segments`` segments are kept and the segments agree (their median
absolute deviation at most ``max_spread``): early segments biased by NLOS episodes or slips
would otherwise rescale the odometry wrongly for tens of metres.

The self-check. Only the latest ``window`` segments count, so a scale that drifts along
the run (load, tyre wear) is followed; when they disagree (the spread test above) the
model of one scale does not fit the latest odometry, and the relay steps back from
following it: it holds the last agreed scale (``hold``; back to 1 would bring the whole
scale error back at once), with the reason in ``ScaleEstimator.reason`` (the status
stream's ``scale_check`` and ``option_warning``), until the latest segments agree again.
Early segments that disagree before the estimate was ever applied are ``pending`` (1 is
applied); a full window of segments that never agreed is ``off`` (1).

The relay. ``OdometryRelay`` re-integrates the raw odometry with the translation of each
increment multiplied by the current scale (rotation untouched), so the odometry
Cartographer receives is continuous when the scale changes: only later motion is rescaled.

Resuming. ``OdometryRelay.state`` / ``restore`` (and ``ScaleEstimator``'s) carry the relay
across a companion restart as a ``shared.records.RelayOdometryState``: the last raw and
relayed poses, the travel, and the estimator's segments (kept and open, not just the scale,
so it goes on estimating as it would have). A restored relay treats its first pose as the
next increment from the saved raw pose, so the relayed odometry goes on from the saved
relayed pose instead of jumping to the raw one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shared.records import (
    OpenSegmentState,
    RelayOdometryState,
    ScaleState,
    SegmentState,
)

__all__ = ["OdometryRelay", "ScaleConfig", "ScaleEstimator", "Segment", "scale_increment"]


@dataclass(frozen=True)
class ScaleConfig:
    """Knobs of the scale estimator (set on simulated corridors, clean and NLOS-heavy).

    Attributes:
        min_along_m: Samples with a smaller along offset are not used (poor geometry near
            the anchor) and end the segment.
        min_span_m: A segment must span this much raw odometry travel.
        min_samples: ... and hold this many samples after outlier rejection.
        max_rms_m: ... and fit within this RMS residual.
        max_gap_m: Raw travel without a sample that ends a segment (an outage).
        max_turn_rad: Heading change since the segment's start that ends it (a turn).
        k_min: Smallest plausible scale.
        k_max: Largest plausible scale.
        sigma_segment: Floor on one segment's standard deviation of ``k``.
        sigma_prior: Standard deviation of the prior ``k = 1``.
        outlier: A segment farther than this from the others' median is left out.
        min_segments: Kept segments needed before the relay applies the estimate.
        max_spread: ... and the segments' median absolute deviation must be at most
            this: segments that disagree (NLOS episodes, slips) are not applied yet.
        window: Only the latest this many segments count (a drifting scale is followed).
    """

    min_along_m: float = 2.0
    min_span_m: float = 4.0
    min_samples: int = 20
    max_rms_m: float = 0.15
    max_gap_m: float = 1.0
    max_turn_rad: float = 0.35
    k_min: float = 0.6
    k_max: float = 1.6
    sigma_segment: float = 0.02
    sigma_prior: float = 0.1
    outlier: float = 0.06
    min_segments: int = 3
    max_spread: float = 0.04
    window: int = 8


@dataclass(frozen=True)
class Segment:
    """One kept segment.

    Attributes:
        anchor: The anchor ranged to.
        k: Fitted scale (true / reported distance).
        span_m: Raw odometry travel it spans.
        samples: Samples kept after outlier rejection.
        rms_m: RMS residual of the fit.
    """

    anchor: str
    k: float
    span_m: float
    samples: int
    rms_m: float


def _fit(d: np.ndarray, u: np.ndarray) -> tuple[float, float, np.ndarray]:
    a = np.vstack([d, np.ones_like(d)]).T
    (m, b), *_ = np.linalg.lstsq(a, u, rcond=None)
    return float(m), float(b), u - (m * d + b)


@dataclass
class ScaleEstimator:
    """The odometry scale from segments of along offset against raw travel (module doc).

    Args:
        config: The knobs.
    """

    config: ScaleConfig = field(default_factory=ScaleConfig)
    segments: list[Segment] = field(default_factory=list)
    rejected: int = 0
    _anchor: str | None = None
    _d: list[float] = field(default_factory=list)
    _u: list[float] = field(default_factory=list)
    _yaw0: float = 0.0
    _slope_sign: int = 0
    _cache: tuple[object, float, bool, str, str] | None = None
    _held: float | None = None

    def add(self, travel_m: float, yaw: float, anchor: str | None, along_m: float | None) -> None:
        """One cycle.

        Args:
            travel_m: Cumulative raw odometry travel (m, forward distance, never decreasing
                while driving forward; reversing counts negative).
            yaw: Raw odometry heading (rad), to cut the segment at a turn.
            anchor: The anchor whose range is used this cycle, None if none.
            along_m: Its horizontal along offset ``sqrt(r_h² − c²)`` (m), None if unknown.
        """
        cfg = self.config
        if anchor is None or along_m is None or not math.isfinite(along_m) \
                or along_m < cfg.min_along_m:
            self._close()
            return
        if anchor != self._anchor or (self._d and (
                abs(travel_m - self._d[-1]) > cfg.max_gap_m
                or abs(math.remainder(yaw - self._yaw0, math.tau)) > cfg.max_turn_rad)):
            self._close()
        if not self._d:
            self._anchor, self._yaw0, self._slope_sign = anchor, yaw, 0
        elif abs(travel_m - self._d[0]) > 1.0:
            # The side of the anchor is fixed inside a segment: once the slope's sign is
            # known, a sample that reverses it (passing the anchor without going under
            # min_along_m, on a wide corridor) starts a new segment.
            sign = 1 if along_m > self._u[0] else -1
            if self._slope_sign == 0:
                self._slope_sign = sign
            elif sign != self._slope_sign and abs(along_m - self._u[0]) > 0.5:
                self._close()
                self._anchor, self._yaw0, self._slope_sign = anchor, yaw, 0
        self._d.append(travel_m)
        self._u.append(along_m)

    def finish(self) -> None:
        """Fit the open segment (at the end of a run)."""
        self._close()

    def state(self, max_segments: int = 2048, max_samples: int = 4096) -> ScaleState:
        """Everything the estimator needs to go on (``restore``): segments and open samples.

        Args:
            max_segments: Only the newest this many kept segments (the record's bound).
            max_samples: Only the newest this many samples of the open segment.
        """
        segs = tuple(SegmentState(g.anchor, g.k, g.span_m, g.samples, g.rms_m)
                     for g in self.segments[-max_segments:])
        open_ = None
        if self._anchor is not None and self._d:
            open_ = OpenSegmentState(self._anchor, self._yaw0, self._slope_sign,
                                     tuple(self._d[-max_samples:]),
                                     tuple(self._u[-max_samples:]))
        self._cached()  # _held is brought up to date with the segments
        return ScaleState(segs, self.rejected, open_, self._held)

    def restore(self, state: ScaleState) -> None:
        """Replace this estimator's segments and open samples with ``state``'s."""
        self.segments = [Segment(g.anchor, g.k, g.span_m, g.samples, g.rms_m)
                         for g in state.segments]
        self.rejected = state.rejected
        self._held = state.held
        o = state.open
        if o is None or not o.travel_m:
            self._anchor, self._d, self._u, self._yaw0, self._slope_sign = None, [], [], 0.0, 0
        else:
            self._anchor, self._yaw0, self._slope_sign = o.anchor, o.yaw0, o.slope_sign
            self._d, self._u = list(o.travel_m), list(o.along_m)
        self._cache = None

    def _close(self) -> None:
        cfg = self.config
        d, u, anchor = np.asarray(self._d), np.asarray(self._u), self._anchor
        self._d, self._u, self._anchor, self._slope_sign = [], [], None, 0
        if anchor is None or d.size < cfg.min_samples or np.ptp(d) < cfg.min_span_m:
            return
        m, _, res = _fit(d, u)
        mad = float(np.median(np.abs(res - np.median(res))))
        keep = np.abs(res) <= max(3.0 * 1.4826 * mad, 0.05)
        if int(keep.sum()) < cfg.min_samples or np.ptp(d[keep]) < cfg.min_span_m:
            self.rejected += 1
            return
        m, _, res = _fit(d[keep], u[keep])
        rms = float(np.sqrt(np.mean(res**2)))
        k = abs(m)
        if rms > cfg.max_rms_m or not cfg.k_min <= k <= cfg.k_max:
            self.rejected += 1
            return
        self.segments.append(Segment(anchor, k, float(np.ptp(d[keep])), int(keep.sum()), rms))

    def _kept(self) -> list[Segment]:
        segs = self.segments[-self.config.window:]
        if len(segs) < 3:
            return segs
        out = []
        for i, s in enumerate(segs):
            others = [o.k for j, o in enumerate(segs) if j != i]
            if abs(s.k - float(np.median(others))) <= self.config.outlier:
                out.append(s)
        return out

    @property
    def estimate(self) -> float:
        """The scale (true / reported distance); 1 with no segment."""
        cfg = self.config
        w0 = 1.0 / cfg.sigma_prior**2
        num, den = w0, w0
        for s in self._kept():
            # A segment's own slope variance (residual² / (n·var(D))) plus its floor.
            var = s.rms_m**2 * 12.0 / (s.samples * s.span_m**2) + cfg.sigma_segment**2
            num += s.k / var
            den += 1.0 / var
        return num / den

    @property
    def spread(self) -> float:
        """Median absolute deviation of the segments' ``k`` (NaN with none)."""
        if not self.segments:
            return math.nan
        ks = np.array([s.k for s in self.segments[-self.config.window:]])
        return float(np.median(np.abs(ks - np.median(ks))))

    @property
    def ready(self) -> bool:
        """Enough segments, agreeing well enough, for the relay to use the estimate."""
        cfg = self.config
        return len(self._kept()) >= cfg.min_segments and self.spread <= cfg.max_spread

    @property
    def check(self) -> str:
        """The self-check: ``pending``, ``ok``, ``hold`` or ``off``.

        ``pending``: too few segments yet (1 is applied); ``ok``: the estimate is applied;
        ``hold``: the latest segments disagree, the last agreed estimate is held; ``off``:
        a full window of segments that never agreed (1 is applied).
        """
        return self._cached()[3]

    @property
    def reason(self) -> str:
        """Why the current estimate is not followed ("" while it is, or while pending)."""
        return self._cached()[4]

    @property
    def scale(self) -> float:
        """What the relay applies (see ``check``).

        ``estimate`` while ``ready``; the last agreed estimate while the latest segments
        disagree after one (``hold``); else 1. Cached until a segment is added (it is
        read for every odometry pose).
        """
        return self._cached()[1]

    def _cached(self) -> tuple[object, float, bool, str, str]:
        # (segment count, last segment) -> (applied scale, ready, check, reason): read
        # every pose and every cycle, so computed once per new segment.
        segs = self.segments
        key = (len(segs), segs[-1] if segs else None)
        c = self._cache
        if c is not None and c[0] == key:
            return c
        if self.ready:
            self._held = self.estimate
            scale, ready, check = self._held, True, "ok"
        elif self._held is not None:
            # Segments that stop agreeing after an estimate was applied do not undo it:
            # back to 1 would re-create the whole scale error at once (13 % on the
            # paper's robot), so the last agreed scale is held, not followed.
            scale, ready, check = self._held, False, "hold"
        else:
            # Early segments that disagree are the estimate not being ready yet (NLOS
            # episodes, the first slips); with the window full they never agreed.
            full = len(segs) >= self.config.window
            scale, ready, check = 1.0, False, "off" if full else "pending"
        reason = ""
        if check in ("hold", "off"):
            ks = ", ".join(f"{s.k:.3f}" for s in segs[-self.config.window:])
            what = (f"the relay holds the last agreed scale {scale:.4f}" if check == "hold"
                    else "the relay applies 1")
            reason = (f"the latest segments disagree (median absolute deviation "
                      f"{self.spread:.3f} > {self.config.max_spread:g}; k = {ks}): {what}")
        c = (key, scale, ready, check, reason)
        self._cache = c
        return c


def scale_increment(prev: tuple[float, float, float], cur: tuple[float, float, float],
                    out_prev: tuple[float, float, float], scale: float
                    ) -> tuple[float, float, float]:
    """The relayed pose after one raw increment ``prev → cur`` with its translation scaled.

    Args:
        prev: Previous raw odometry pose (x, y, yaw).
        cur: Current raw odometry pose.
        out_prev: Previous relayed pose.
        scale: Factor on the increment's translation (body frame of ``prev``).

    Returns:
        The current relayed pose.
    """
    c, s = math.cos(prev[2]), math.sin(prev[2])
    dx, dy = cur[0] - prev[0], cur[1] - prev[1]
    bx, by = c * dx + s * dy, -s * dx + c * dy
    bx, by = bx * scale, by * scale
    co, so = math.cos(out_prev[2]), math.sin(out_prev[2])
    dyaw = math.remainder(cur[2] - prev[2], math.tau)
    return (out_prev[0] + co * bx - so * by, out_prev[1] + so * bx + co * by,
            math.remainder(out_prev[2] + dyaw, math.tau))


@dataclass
class OdometryRelay:
    """Raw wheel odometry in, odometry with the estimated scale out (module doc).

    Attributes:
        estimator: The scale estimator the relay feeds and reads.
        travel_m: Cumulative raw forward travel (m).
    """

    estimator: ScaleEstimator = field(default_factory=ScaleEstimator)
    travel_m: float = 0.0
    _raw: tuple[float, float, float] | None = None
    _out: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def relay(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """One raw odometry pose; the relayed one (the first is passed through).

        Raises:
            ValueError: a non-finite pose (it would corrupt every later relayed pose).
        """
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            raise ValueError(f"odometry pose ({x}, {y}, {yaw}) is not finite")
        cur = (x, y, yaw)
        if self._raw is None:
            self._raw, self._out = cur, cur
            return cur
        prev = self._raw
        c, s = math.cos(prev[2]), math.sin(prev[2])
        self.travel_m += c * (x - prev[0]) + s * (y - prev[1])
        self._out = scale_increment(prev, cur, self._out, self.estimator.scale)
        self._raw = cur
        return self._out

    @property
    def yaw(self) -> float:
        """The latest raw heading (0 before the first pose)."""
        return self._raw[2] if self._raw is not None else 0.0

    @property
    def started(self) -> bool:
        """Whether the relay has a pose (relayed one, or restored one)."""
        return self._raw is not None

    def state(self) -> RelayOdometryState | None:
        """The relay's state to resume from (``restore``); None before the first pose."""
        if self._raw is None:
            return None
        return RelayOdometryState(self._raw, self._out, self.travel_m, self.estimator.state())

    def restore(self, state: RelayOdometryState) -> None:
        """Go on from a saved state: the next pose is an increment from ``state.raw``.

        The relayed pose after it is ``state.out`` plus that increment with its translation
        scaled, so the relayed trajectory continues the saved one.

        Raises:
            ValueError: this relay has relayed a pose already (its own trajectory would
                be cut), or the state's poses are not finite.
        """
        if self._raw is not None:
            raise ValueError("the relay has relayed odometry already: restore only a fresh one")
        if not all(math.isfinite(v) for v in (*state.raw, *state.out, state.travel_m)):
            raise ValueError("the saved relay state is not finite")
        self.estimator.restore(state.scale)
        self._raw, self._out = state.raw, state.out
        self.travel_m = state.travel_m
