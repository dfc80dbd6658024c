"""Site (survey) frame versus Cartographer's map frame: the pure 2D rigid transforms.

Cartographer holds its first submap at identity, so its ``map`` frame is the pose of
the tracking frame when the trajectory started, not the frame the anchors were
surveyed in. The site file names that start pose (``[frame.dock]``, a
``shared.config.DockConfig``); with it ``site_from_map`` is the dock pose and every
conversion is one composition:

* a Cartographer pose (map frame) becomes a site-frame pose for zones, anchor
  selection, drift, status and recordings (``SiteFrames.pose_to_site``);
* a surveyed anchor becomes a map-frame landmark pose for the pbstream
  (``SiteFrames.point_to_map``);
* a LandmarkList translation is in the tracking frame, the same in both frames,
  provided the bearing is predicted from a site-frame anchor and a site-frame pose.

The tag lever arm (``robot.tag_offset_m``) also lives here: ``tag_position`` is where
the range is measured from, ``landmark_z`` the anchors' height in the tracking frame.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from shared.config import AnchorConfig, RobotConfig, SiteConfig


@dataclass(frozen=True)
class Rigid2:
    """A 2D rigid transform ``b_from_a``: a point ``p`` of frame a is ``R(yaw) p + t`` in b.

    Attributes:
        x: Translation x (m).
        y: Translation y (m).
        yaw: Rotation (rad).
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def __mul__(self, other: Rigid2) -> Rigid2:
        """Composition ``self ∘ other`` (``c_from_b * b_from_a = c_from_a``)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Rigid2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap(self.yaw + other.yaw),
        )

    def inverse(self) -> Rigid2:
        """The inverse transform ``a_from_b``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Rigid2(-(c * self.x + s * self.y), s * self.x - c * self.y, wrap(-self.yaw))

    def apply(self, x: float, y: float) -> tuple[float, float]:
        """A point of frame a expressed in frame b."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * x - s * y, self.y + s * x + c * y

    @property
    def is_identity(self) -> bool:
        """Exactly the identity (no conversion needed)."""
        return self.x == 0.0 and self.y == 0.0 and self.yaw == 0.0


def wrap(a: float) -> float:
    """An angle wrapped to (-π, π]."""
    return math.atan2(math.sin(a), math.cos(a))


def site_from_map(site: SiteConfig) -> Rigid2:
    """The dock pose of the site file: the map frame's origin in the site frame.

    Identity when the site names no dock (the robot starts at the site origin facing +x).
    """
    d = site.frame.dock
    if d is None:
        return Rigid2()
    return Rigid2(d.x_m, d.y_m, wrap(math.radians(d.yaw_deg)))


class SiteFrames:
    """Conversions between the map frame and the site frame for one trajectory."""

    def __init__(self, site_from_map: Rigid2) -> None:
        """Create the conversions from ``site_from_map`` (the start pose in the site frame)."""
        self.site_from_map = site_from_map
        self.map_from_site = site_from_map.inverse()

    @classmethod
    def of(cls, site: SiteConfig) -> SiteFrames:
        """The conversions of a site file's ``[frame.dock]``."""
        return cls(site_from_map(site))

    def pose_to_site(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """A map-frame pose of the tracking frame in the site frame."""
        p = self.site_from_map * Rigid2(x, y, yaw)
        return p.x, p.y, p.yaw

    def pose_to_map(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """A site-frame pose in the map frame."""
        p = self.map_from_site * Rigid2(x, y, yaw)
        return p.x, p.y, p.yaw

    def point_to_map(self, x: float, y: float) -> tuple[float, float]:
        """A site-frame point (an anchor) in the map frame."""
        return self.map_from_site.apply(x, y)

    def point_to_site(self, x: float, y: float) -> tuple[float, float]:
        """A map-frame point in the site frame."""
        return self.site_from_map.apply(x, y)


def tag_position(robot: RobotConfig, x: float, y: float, yaw: float) -> tuple[float, float]:
    """Where the tag is horizontally, for a tracking-frame pose (any frame, same frame out)."""
    ox, oy, _ = robot.tag_offset_m
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * ox - s * oy, y + s * ox + c * oy


def landmark_z(anchor: AnchorConfig, robot: RobotConfig) -> float:
    """The anchor's height in the tracking frame (and in the map frame, on a flat floor).

    The tracking frame sits ``tag_height_m - tag_offset_m[2]`` above the floor, so this
    is ``anchor.z - tag_height_m + tag_offset_m[2]``. The landmark observations and the
    pbstream's landmark poses both use it, so a frozen landmark and its observations agree.
    """
    return anchor.z - robot.tag_height_m + robot.tag_offset_m[2]


def anchor_in_map(site: SiteConfig, anchor: AnchorConfig) -> tuple[float, float, float]:
    """A surveyed anchor as a map-frame landmark position (x, y, z)."""
    x, y = SiteFrames.of(site).point_to_map(anchor.x, anchor.y)
    return x, y, landmark_z(anchor, site.robot)


def drift_tolerant_residual(
    measured_m: float, along_m: float, across_m: float, bound_m: float
) -> float:
    """How far a horizontal range is from every position an along-corridor drift allows.

    The tag is ``along_m`` along and ``across_m`` across the corridor from the anchor;
    Cartographer's pose may be off along the corridor (its degenerate direction) by up
    to ``bound_m``. The predicted range then lies in
    ``[hypot(min |along ± δ|, across), hypot(max |along ± δ|, across)]``; the residual is
    the signed distance of the measured range outside that interval (0 inside). Near
    closest approach the interval is narrow (range insensitive to along errors) and an
    across or yaw error of the start pose shows in full.
    """
    lo_along = max(0.0, abs(along_m) - bound_m)
    hi_along = abs(along_m) + bound_m
    lo = math.hypot(lo_along, across_m)
    hi = math.hypot(hi_along, across_m)
    if measured_m < lo:
        return measured_m - lo
    if measured_m > hi:
        return measured_m - hi
    return 0.0


@dataclass(frozen=True)
class FrameVerdict:
    """The start-pose consistency check's state after one cycle.

    Attributes:
        state: ``pending`` (not enough ranges yet), ``ok`` or ``mismatch``.
        residual_m: The largest per-anchor median |measured − predicted| horizontal
            range over the recent window (m), NaN before an anchor has enough ranges.
        samples: Ranges in that window.
        changed: True on the cycle the state became ``ok`` or ``mismatch``.
        judging: False once the robot has travelled past the check's distance (state frozen).
    """

    state: str
    residual_m: float
    samples: int
    changed: bool
    judging: bool


class FrameCheck:
    """Flags a wrong start pose from the first metres of driving (pure, stamp-driven).

    Right after the start Cartographer's pose is nearly exact in its map frame (odometry
    has had no time to drift), so the site-frame pose the dock gives predicts every
    anchor's horizontal range. A wrong dock moves (offset) or swings (yaw) that
    prediction, and the measured ranges disagree with it. The check keeps the residuals
    ``measured − predicted`` of every fresh, usable range of each anchor over the last
    ``window_s``; per anchor (the informative anchor is the one being passed, the
    others say little), with at least ``min_samples`` of them, their median is compared
    with ``threshold_m``. A median below ``-threshold_m`` (ranges shorter than the
    geometry allows: no radio effect does that) is a ``mismatch`` at once; one above
    ``+threshold_m`` is one only on two anchors at a time, or on one anchor for
    ``persist_s``, because NLOS makes one anchor's ranges too long for a few seconds
    (an NLOS bias of decimetres at the dock, for seconds). Corridor odometry drifts
    along the corridor quickly (the scan matcher cannot see that direction; several per
    cent of the distance in the paper's corridor), so the residual allows an
    along-corridor error of up to ``along_bound(travelled)`` (``drift_tolerant_residual``):
    an along error of the dock shows at the dock, before any drift; an across or yaw
    error shows when the robot passes an anchor, where the range does not depend on the
    along position. It judges only while the robot has travelled less than ``judge_m``
    and latches ``mismatch``. Uncalibrated ranges (a scale error of a few per cent) can
    trip it too, which is worth a warning as well.
    """

    def __init__(
        self,
        *,
        threshold_m: float = 0.4,
        window_s: float = 3.0,
        persist_s: float = 8.0,
        min_samples: int = 20,
        judge_m: float = 30.0,
        along_slack_m: float = 0.2,
        along_rate: float = 0.25,
    ) -> None:
        """Create the check (defaults set on simulated runs, see ``FrameCheck``)."""
        self.threshold_m = threshold_m
        self.along_slack_m = along_slack_m
        self.along_rate = along_rate
        self._window_ns = round(window_s * 1e9)
        self.min_samples = min_samples
        self.judge_m = judge_m
        self._res: dict[str, deque[tuple[int, float]]] = {}
        self._long_since: dict[str, int] = {}
        self._persist_ns = round(persist_s * 1e9)
        self._samples = 0
        self._state = "pending"
        self._travelled = 0.0
        self._last: tuple[float, float] | None = None
        self._median = math.nan

    @property
    def state(self) -> str:
        """``pending``, ``ok`` or ``mismatch``."""
        return self._state

    @property
    def judging(self) -> bool:
        """False once the check has stopped for good.

        That is after driving past ``judge_m`` or a latched ``mismatch``: from then on
        ``update`` ignores its residuals.
        """
        return self._travelled <= self.judge_m and self._state != "mismatch"

    def along_bound(self) -> float:
        """The along-corridor pose error allowed now (m): slack + rate x distance driven."""
        return self.along_slack_m + self.along_rate * self._travelled

    @property
    def travelled_m(self) -> float:
        """Distance the tag has moved since the first cycle (m)."""
        return self._travelled

    def update(
        self, stamp_ns: int, x: float, y: float, residuals: dict[str, float]
    ) -> FrameVerdict:
        """Add one cycle: the site-frame tag position and this cycle's residual per anchor."""
        if self._last is not None:
            self._travelled += math.hypot(x - self._last[0], y - self._last[1])
        self._last = (x, y)
        judging = self._travelled <= self.judge_m and self._state != "mismatch"
        changed = False
        if judging:
            cut = stamp_ns - self._window_ns
            for aid, r in residuals.items():
                if math.isfinite(r):
                    self._res.setdefault(aid, deque()).append((stamp_ns, r))
            worst = math.nan
            enough = False
            n_total = 0
            too_short = False
            too_long: list[str] = []
            for aid, q in self._res.items():
                while q and q[0][0] < cut:
                    q.popleft()
                n_total += len(q)
                if len(q) < self.min_samples:
                    self._long_since.pop(aid, None)
                    continue
                enough = True
                vals = sorted(r for _, r in q)
                n = len(vals)
                med = (vals[n // 2] + vals[(n - 1) // 2]) / 2.0
                if not abs(med) <= worst:
                    worst = abs(med)
                if med < -self.threshold_m:
                    too_short = True
                if med > self.threshold_m:
                    since = self._long_since.setdefault(aid, stamp_ns)
                    if stamp_ns - since >= self._persist_ns:
                        too_long.append(aid)
                    too_long.append(aid + "?")
                else:
                    self._long_since.pop(aid, None)
            self._median = worst
            self._samples = n_total
            persistent = any(not a.endswith("?") for a in too_long)
            several = sum(1 for a in too_long if a.endswith("?")) >= 2
            if enough:
                new = "mismatch" if (too_short or persistent or several) else "ok"
                changed = new != self._state and (new == "mismatch" or self._state == "pending")
                if new == "mismatch" or self._state == "pending":
                    self._state = new
        return FrameVerdict(self._state, self._median, self._samples, changed, judging)
