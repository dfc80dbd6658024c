"""The companion's 20 Hz fusion cycle: pose + latest ranges in, landmark entries + status out.

Pure and stamp-driven: no clocks, no I/O, no randomness. Two ``FusionCycle`` objects fed
the same ``on_ranges``/``step`` calls produce identical outputs, so the live app, the
simulator's lockstep runner, replays and training all run this code unchanged. Range
stamps (edge clock) are compared with pose stamps, so both must be on one clock: the
caller corrects a known edge-to-companion offset before ``on_ranges``. The status fields
this cycle cannot know (``seq``, ``edge_alive``, ``seq_gaps``, clock and rate figures)
keep their defaults for ``companion.core.loop.CompanionLoop`` to fill in; every status record
is built by ``make_status``.

Frames. ``step`` takes Cartographer's pose in its ``map`` frame (the robot's start pose)
and converts it first into the site (survey) frame with the site's ``[frame.dock]``
(``companion.core.frames``): zones, anchor selection, drift, features and the status
``x``/``y`` are site-frame (``map_x``/``map_y`` keep the map-frame pose). LandmarkList
entries are tracking-frame vectors, the same in either frame. During the first metres
``companion.core.frames.FrameCheck`` compares every anchor's range with the site-frame
geometry and sets ``frame_check = "mismatch"`` (and logs a warning) when the dock is wrong.

One cycle (``step``):

1. the zone from the pose (``companion.core.zones``): its along-corridor coordinate on a
   corridor, the nearest anchor with hysteresis on an open site (``layout = "open"``);
2. the zone's anchor, if its latest range is fresh (``|pose stamp − range stamp|`` within
   ``range.max_age_s``: a range far *ahead* of the pose is as unusable as an old one), not
   flagged unknown by the edge, usable (no rejecting flag, a positive filtered range) and
   confident (``min_confidence``); otherwise no landmark and the reason in the status:
   ``stale``, ``unknown_anchor`` (also when the zone's anchor never reported but ids the
   site does not know did: an edge/companion site mismatch), ``invalid``,
   ``low_confidence``, ``no_range``. Other reasons: ``baseline`` (mode), ``pose_glitch``
   (a non-adjacent zone jump is being rejected), ``degenerate_geometry`` (the pose within
   ``geometry.min_bearing_distance_m`` of the anchor, bearing undefined), ``ambiguous_geometry``
   (the geometry guard, below; the status carries the factors with ``geometry = 0`` and
   weight 0), ``bad_pose`` (non-finite pose), ``pose_out_of_order`` (stamp not after the
   previous pose; the state is left untouched and ``features`` is None), ``ai_refused``
   (step 5) and ``range_step`` (step 3);
3. drift (eq. 2) and drift velocity (eq. 3) with the horizontal range
   (``companion.core.drift``), computed whenever the range is fresh and usable, even if not
   confident enough; with ``fusion.step_guard.m`` > 0 the NLOS step guard
   (``companion.core.stepguard``) judges the range's signed innovation, and a range it
   refuses is handled as a refusal (step 5) with reason ``range_step``;
4. the feature vector (``companion.core.features``) and, in ``ai`` mode, the drift
   predictor (run every cycle so its trace is continuous);
5. the weight (``companion.core.weights``) and the landmark entry. In ``ai`` mode, when the
   predictor's refuse head (``Boost.refuse``) says the range is bad with a probability
   above ``fusion.ai.refuse_above`` (or ``step``'s ``refuse_override`` is True), the zone
   anchor's entry is dropped and, with no other entry, the reason is ``ai_refused`` (the
   factors with weight 0, as for ``ambiguous_geometry``). The entry is still computed, so
   the side tracker and everything else evolve exactly as without the refusal and only
   the LandmarkList differs: the same semantics as the error budget's oracle refusal
   (``tools/evaluate/budget.py``), which drops observations after the fusion made them.
   With ``fusion.anchors = "all"`` the other anchors' entries are kept (the head judged
   the zone anchor's range only).

Which anchors (``fusion.anchors``). ``zone`` (default) is the paper's rule: only the zone's
anchor, at most one entry per list. ``all`` adds an entry for every other anchor whose
latest range passes the same selection, each weighted by the same rules from its own
confidence, drift, distance, side and geometry guard, and its own transition ramp counted
from its *first sighting* (with every anchor in use a zone switch introduces no new
landmark, but an anchor coming into range does). The zone's anchor comes first, the others
in site order. The zone, cooldown, drift velocity, predictor features and side-tracker
re-fixes stay the zone anchor's (the LSTM was trained on its features), and in ``ai`` mode
ai_boost multiplies only the zone anchor's weight (the others take their ``uwb`` weight).
The status describes the zone anchor's entry when it is in the list, else the heaviest;
``landmarks`` counts every entry. The paper's distance factor (``1 − r/20 m``) gives far
anchors the floor weight, where they add lateral error without fixing the along drift;
``weight.distance_scale_m`` large turns the attenuation off.

Open sites (``layout = "open"``). There is no corridor axis and so no along-axis mirror
image to resolve: the bearing is predicted from the pose (the paper's rule), the geometry
guard, the side from the range and the side tracker are off, and the start-pose check
allows the drift in every direction.

The landmark entry. The anchor's surveyed position ``a`` seen from the tracking frame,
``p̂ = R(yaw)ᵀ (a_xy − t_xy)`` (site-frame anchor and pose) with ``z = a_z − tag_height``,
rescaled so its horizontal part has the measured horizontal range ``r_h`` (z kept, so the
3D length is the measured slant range unless it was shorter than the height difference),
identity rotation, ``translation_weight = w``, ``rotation_weight = 0``. With a tag lever
arm (``robot.tag_offset_m`` = ``o``) the bearing and the range start at the tag: the entry
is ``o + (p̂ − o)·k`` with ``k`` scaling the horizontal part of ``p̂ − o`` to ``r_h``, and
``z = a_z − tag_height + o_z`` (``companion.core.frames.landmark_z``, also the pbstream's z).

What the weight means in Cartographer. ``LandmarkCostFunction2D`` multiplies the
tracking-frame translation residual ``e`` (m) by ``translation_weight`` and the residual
block goes through ``HuberLoss(10)``: while ``‖w·e‖ <= 10`` the cost is ``½ (w·e)²``, a
Gaussian with ``σ = 1/w`` (the weight is 1/σ, not 1/σ²); beyond ``‖e‖ ≈ 10/w`` the loss
grows linearly, so a larger weight also caps the pull of a large disagreement sooner,
which bounds what an NLOS-biased range can do.

Why the bearing is self-confirming. Only the length of the vector is measured; its
direction is predicted from the current pose and the surveyed anchor, so at the current
estimate the cross-range residual is zero by construction and the observation asserts
"the bearing is what you already believe" with the same weight as the range. It brings no
lateral or heading information and only stiffens the graph against correcting them; with
a free landmark the landmark position absorbs the first observations. Hence a weight of
the range's σ, shrunk by the drift and distance factors when pose and range disagree.

The mirror ambiguity, and the geometry guard. Along a corridor one range-only anchor
allows two positions, ``anchor ± sqrt(r_h² − across²)``. The bearing predicted from the
pose picks the pose's side, which is wrong exactly when the pose has drifted past the
anchor (or not yet reached it while the robot has): the observation then pulls the pose to
the right range on the wrong side, and each optimization pushes it further. So the side
comes from elsewhere. ``fusion.side.source = "tracked"`` takes it from
``companion.core.drift.SideTracker`` (the along offset between the pose and the last
well-conditioned fix, carried forward with an uncertainty that grows with the travel since,
``side.drift_rate``, and with every pose jump); once that tracker locks onto the wrong side
(NLOS, a jump it mis-attributes) its flipped entries and re-fixes confirm each other. The
default, ``fusion.side.source = "range"``, takes the side from the slope of the range against the
robot's own travel (``companion.core.rangeside``: the range shrinks before the anchor and
grows past it, whatever the pose's absolute error) and falls back to the pose's side,
guarded, while no slope is known. When the chosen side is not the pose's, the entry is
predicted from the pose moved along the corridor to that side (``mirrored_observation``:
same across coordinate and heading), so it says "the anchor is behind me" when the robot
is past it. Either way the geometry factor (``companion.core.weights.geometry_factor``)
ramps the weight from 0 to 1 as the predicted distance to the anchor exceeds the tracker's
uncertainty, and a cycle with factor 0 is refused (``ambiguous_geometry``). A fix updates
the tracker only when the factor is 1 and it agrees with the prediction within the
uncertainty plus ``drift.bound_m``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final, Literal, TypedDict, get_args

import msgspec

from companion.core.drift import (
    DriftVelocity,
    SidePrediction,
    SideTracker,
    compute_drift,
    horizontal_range,
)
from companion.core.features import FeatureBuilder
from companion.core.frames import FrameCheck, SiteFrames, drift_tolerant_residual, tag_position
from companion.core.rangebias import RangeBias
from companion.core.rangeside import RangeSide
from companion.core.stepguard import StepGuard
from companion.core.wallcheck import WallCheck
from companion.core.walls import WallFix, WallsConfig, across_from_scan
from companion.core.weights import compute_weight, geometry_factor
from companion.core.zones import (
    NearestAnchorSelector,
    ZoneMap,
    ZoneSelector,
    ZoneState,
    ZoneTracker,
    make_zone_selector,
)
from shared.config import AnchorConfig, SiteConfig
from shared.errors import ConfigError
from shared.records import (
    SCHEMA_VERSION,
    AnchorRange,
    CompanionStatus,
    FusionResume,
    RangeFlag,
    RangeUpdate,
    Reason,
    WeightFactors,
)

if TYPE_CHECKING:
    import numpy as np

    from companion.core.predictor import DriftPredictor

_log = logging.getLogger(__name__)

Mode = Literal["baseline", "uwb", "ai"]
MODES: Final[tuple[str, ...]] = get_args(Mode)

_MAX_UNKNOWN_IDS: Final = 32
# A plain int for the per-cycle flag test (IntFlag arithmetic builds enum members).
_UNKNOWN_ANCHOR: Final = int(RangeFlag.UNKNOWN_ANCHOR)
# Slack on the top-speed step limit of the side tracker (pose noise, stamp jitter).
_STEP_SLACK: Final = 1.25
# Reasons that concern only the zone anchor's own range: with fusion.anchors = "all" the
# other anchors are still looked at (unlike baseline mode or a rejected pose glitch).
_PER_ANCHOR_REASONS: Final = (
    Reason.STALE, Reason.UNKNOWN_ANCHOR, Reason.INVALID, Reason.LOW_CONFIDENCE, Reason.NO_RANGE,
)


class Pose2D(msgspec.Struct, frozen=True):
    """Cartographer's pose of the tracking frame in the map frame.

    Attributes:
        stamp_ns: Pose stamp (ns), the clock the range stamps are compared against.
        x: Map x (m).
        y: Map y (m).
        yaw: Heading (rad).
    """

    stamp_ns: int
    x: float
    y: float
    yaw: float


class LandmarkObservation(msgspec.Struct, frozen=True):
    """One ``cartographer_ros_msgs/LandmarkEntry``: the anchor in the tracking frame.

    Attributes:
        id: Landmark id (the anchor's site id).
        x: Anchor x in the tracking frame (m).
        y: Anchor y in the tracking frame (m).
        z: Anchor z in the tracking frame (m): anchor height minus tag height.
        translation_weight: The weight w (a 1/σ, see the module docstring).
        rotation_weight: Always 0: the orientation is not observed (identity rotation).
    """

    id: str
    x: float
    y: float
    z: float
    translation_weight: float
    rotation_weight: float = 0.0


class FusionOutput(msgspec.Struct, frozen=True):
    """The outcome of one cycle.

    Attributes:
        landmarks: Entries to publish (empty: Cartographer still expects the list).
        status: The status record of the cycle.
        features: The feature vector (``companion.core.features.FEATURE_NAMES`` order), None
            when the pose was rejected (``bad_pose``, ``pose_out_of_order``).
    """

    landmarks: tuple[LandmarkObservation, ...]
    status: CompanionStatus
    features: tuple[float, ...] | None


@dataclass(frozen=True)
class RangeSelection:
    """The zone anchor's latest range and whether it can be used.

    Attributes:
        anchor: Site id of the zone's anchor.
        range: Its latest range, None if it never reported.
        age_ms: Pose stamp minus range stamp (ms), -1 if none.
        reason: Why it cannot be used, None if it can.
    """

    anchor: str
    range: AnchorRange | None
    age_ms: int
    reason: Reason | None


class _Common(TypedDict):
    drift_m: float
    drift_velocity_mps: float
    range_age_ms: int
    horizontal_range_m: float


@dataclass(frozen=True)
class _CorridorFix:
    """Where one corridor range puts the robot along the corridor (``FusionCycle._corridor_fix``).

    Attributes:
        along_m: The UWB fix: the along position the range and its side give.
        inconsistency_m: The fix minus the side tracker's prediction.
        uncertainty_m: The side tracker's uncertainty of that prediction.
        geometry: The geometry factor (1 when the side is known from the range's slope).
        flipped: The fix is on the other side of the anchor than the pose.
    """

    along_m: float
    inconsistency_m: float
    uncertainty_m: float
    geometry: float
    flipped: bool


@dataclass(frozen=True)
class _Entry:
    """One anchor's observation this cycle, or why it gave none (``FusionCycle._entry``)."""

    anchor: str
    landmark: LandmarkObservation | None
    weight: float
    factors: WeightFactors
    reason: Reason | None


def make_status(
    stamp_ns: int,
    mode: str,
    *,
    reason: Reason | None,
    zone: str = "",
    anchor: str | None = None,
    x: float = math.nan,
    y: float = math.nan,
    ai_source: str = "off",
    drift_m: float = math.nan,
    drift_velocity_mps: float = math.nan,
    weight: float = 0.0,
    factors: WeightFactors | None = None,
    landmarks: int = 0,
    range_age_ms: int = -1,
    horizontal_range_m: float = math.nan,
    turnaround: bool = False,
    zone_glitches: int = 0,
    cycles_since_switch: int = -1,
    anchor_switches: int = 0,
    map_x: float = math.nan,
    map_y: float = math.nan,
    frame_check: str = "",
    frame_residual_m: float = math.nan,
) -> CompanionStatus:
    """The one builder of status records (fields: ``shared.records.CompanionStatus``).

    The fusion cycle fills the cycle's fields; ``seq`` is 0 and the loop's fields (edge
    and clock health, rates, bridge) keep their defaults until ``companion.core.loop`` sets them.
    """
    return CompanionStatus(
        v=SCHEMA_VERSION, stamp_ns=stamp_ns, seq=0, mode=mode, zone=zone, anchor=anchor,
        reason=reason, x=x, y=y, drift_m=drift_m, drift_velocity_mps=drift_velocity_mps,
        weight=weight, factors=factors, ai_source=ai_source, landmarks=landmarks,
        range_age_ms=range_age_ms, horizontal_range_m=horizontal_range_m,
        turnaround=turnaround, zone_glitches=zone_glitches,
        cycles_since_switch=cycles_since_switch, anchor_switches=anchor_switches,
        map_x=map_x, map_y=map_y, frame_check=frame_check, frame_residual_m=frame_residual_m,
    )


def landmark_observation(
    anchor: AnchorConfig,
    pose: Pose2D,
    tag_height_m: float,
    horizontal_range_m: float,
    weight: float,
    min_bearing_distance_m: float,
    tag_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> LandmarkObservation | None:
    """The landmark entry for one anchor range (see the module docstring).

    ``pose`` and ``anchor`` must be in the same frame (the site frame); the entry is in
    the tracking frame, the same whatever frame they were in. With a tag lever arm
    ``tag_offset_m`` the range is measured from the tag: the bearing is predicted from
    the tag, the measured horizontal range laid along it from the tag, and the entry is
    that point seen from the tracking frame's origin.

    Returns:
        The entry, or None when the tag is horizontally on the anchor (bearing undefined).
    """
    dx = anchor.x - pose.x
    dy = anchor.y - pose.y
    c = math.cos(pose.yaw)
    s = math.sin(pose.yaw)
    px = c * dx + s * dy - tag_offset_m[0]
    py = -s * dx + c * dy - tag_offset_m[1]
    h = math.hypot(px, py)
    if h < min_bearing_distance_m or h == 0.0:
        return None
    return _scaled(anchor, px, py, h, tag_height_m, horizontal_range_m, weight, tag_offset_m)


def mirrored_observation(
    anchor: AnchorConfig,
    pose: Pose2D,
    axis: str,
    fix_along_m: float,
    tag_height_m: float,
    horizontal_range_m: float,
    weight: float,
    tag_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> LandmarkObservation | None:
    """The landmark entry seen from the pose moved along the corridor to the UWB fix.

    Used when the side tracker puts the robot on the other side of the anchor than the
    pose: the bearing predicted from the pose would point the wrong way along the
    corridor, so it is predicted from the fix (same across-corridor coordinate and
    heading as the pose) instead.

    Returns:
        The entry, or None when that point is horizontally on the anchor.
    """
    fx, fy = (fix_along_m, pose.y) if axis == "x" else (pose.x, fix_along_m)
    dx = anchor.x - fx
    dy = anchor.y - fy
    c = math.cos(pose.yaw)
    s = math.sin(pose.yaw)
    px = c * dx + s * dy - tag_offset_m[0]
    py = -s * dx + c * dy - tag_offset_m[1]
    h = math.hypot(px, py)
    if h == 0.0:
        return None
    return _scaled(anchor, px, py, h, tag_height_m, horizontal_range_m, weight, tag_offset_m)


def _scaled(
    anchor: AnchorConfig, px: float, py: float, h: float, tag_height_m: float,
    horizontal_range_m: float, weight: float, tag_offset_m: tuple[float, float, float],
) -> LandmarkObservation:
    # (px, py): tag -> anchor in the tracking frame's axes; the entry is anchor - origin.
    k = horizontal_range_m / h
    return LandmarkObservation(
        id=anchor.id,
        x=tag_offset_m[0] + px * k,
        y=tag_offset_m[1] + py * k,
        z=anchor.z - tag_height_m + tag_offset_m[2],
        translation_weight=weight,
        rotation_weight=0.0,
    )


def wants_scans(site: SiteConfig, mode: Mode) -> bool:
    """Whether the companion takes LiDAR scans for this site and mode: the one place it is decided.

    ``fusion.across = "walls"``, outside ``baseline`` mode (which publishes no landmark,
    so it has no bearing to correct). ``FusionCycle.wants_scans`` and
    ``companion.core.loop.CompanionLoop.wants_scans`` carry it; the shells ask the loop.
    """
    return site.fusion.across == "walls" and mode != "baseline"


class FusionCycle:
    """The fusion cycle of one robot (see the module docstring)."""

    def __init__(
        self,
        site: SiteConfig,
        mode: Mode,
        predictor: DriftPredictor | None = None,
        zones: ZoneSelector | None = None,
    ) -> None:
        """Create the cycle.

        Args:
            site: Site configuration (anchors, zones, robot, ``fusion`` tuning).
            mode: ``baseline`` (no landmarks), ``uwb`` (ai_boost = 1) or ``ai``.
            predictor: The drift predictor for ``ai`` mode; None makes ``ai`` fall back
                to ai_boost = 1 with ``ai_source = "fallback:no_model"`` unless
                ``step`` gets a ``boost_override``. Ignored in the other modes.
            zones: The zone selector; None = the site's (``make_zone_selector``: the
                corridor zones, or the nearest anchor on a ``layout = "open"`` site).

        Raises:
            ValueError: unknown mode.
            ConfigError: a predictor built for another window. (The tuning's own rules
                are checked when the site is decoded: ``shared.config``.)
        """
        if mode not in MODES:
            raise ValueError(f"unknown fusion mode {mode!r}; expected one of {MODES}")
        self.site = site
        self.mode: Mode = mode
        self._cfg = site.fusion
        self._predictor = predictor if mode == "ai" else None
        if self._predictor is not None and self._predictor.window != self._cfg.ai.window:
            raise ConfigError(
                f"the drift predictor keeps {self._predictor.window} feature vectors but "
                f"fusion.ai.window is {self._cfg.ai.window}: build it with the site's fusion config"
            )
        self._anchors = {a.id: a for a in site.anchors}
        self._tag_h = site.robot.tag_height_m
        self._robot = site.robot
        self._tag_off = site.robot.tag_offset_m
        self.frames = SiteFrames.of(site)
        self._frame_check = FrameCheck()
        self._frame_state = ""
        self._frame_residual = math.nan
        self._map_xy = (math.nan, math.nan)
        self._max_age_ns = self._cfg.range.max_age_s * 1e9
        self._zones: ZoneSelector = make_zone_selector(site) if zones is None else zones
        # The along-corridor axis (side from the range, side tracker, frame check); an
        # open site has none and takes the bearing from the pose.
        self._open = site.layout == "open"
        self.wants_scans = wants_scans(site, mode)
        """Whether ``on_scan`` uses the scans it gets (``wants_scans``)."""
        self._zmap = ZoneMap(site)
        self._all = self._cfg.anchors == "all"
        self._cycle = 0
        # fusion.anchors = "all": per anchor, the cycle its current run of sightings
        # started and the last cycle it was usable (the transition ramp per anchor).
        self._runs: dict[str, tuple[int, int]] = {}
        self._features = FeatureBuilder(site)
        self._drift_vel = DriftVelocity(
            self._cfg.drift.velocity_window, self._cfg.drift.velocity_max_span_s
        )
        self._drift_anchor: str | None = None
        self._step = (StepGuard(self._cfg.step_guard.m, self._cfg.step_guard.rate_mps,
                                self._cfg.step_guard.hold_s)
                      if self._cfg.step_guard.m > 0 and mode != "baseline" else None)
        self._side = SideTracker(self._cfg.side.u0_m, self._cfg.side.drift_rate)
        self._rside = RangeSide()
        self._rside_seen: dict[str, int] = {}
        self._bias = RangeBias() if self._cfg.range_bias == "estimate" else None
        self._latest: dict[str, tuple[int, AnchorRange]] = {}
        self._unknown: dict[str, int] = {}
        self.reported_ids: set[str] = set()
        """Site ids of the anchors that have reported at least once."""
        self._prev_pose: Pose2D | None = None
        self._walls_cfg = WallsConfig()
        self._wall_fix: tuple[int, float] | None = None  # (scan stamp, across), site frame
        self.wall_fixes = 0
        """Scans that gave an across position (``fusion.across = "walls"``)."""
        self.walls: WallCheck | None = (
            WallCheck() if self.wants_scans and not self._open else None)
        """The wall fit's self-check (``companion.core.wallcheck``), None without walls."""
        self._glitches = 0
        self._switches = 0
        self._since = -1
        self._turnaround = False

    # ----------------------------------------------------------------- scans
    def on_scan(self, stamp_ns: int, points: np.ndarray) -> WallFix | None:
        """One 2D LiDAR scan (tracking frame): the across position from the walls.

        Used only when ``wants_scans`` (``fusion.across = "walls"``, not in ``baseline``
        mode) on a corridor site, and only after a pose: the scan is turned into the
        corridor's frame with the latest pose's heading (``companion.core.walls``). The fix
        replaces the pose's across coordinate in the bearing of the landmark entries while
        it is within ``range.max_age_s`` of the pose, moved by the walls' offset from the
        site's lines when the wall check found one (``walls``,
        ``companion.core.wallcheck``, fed by the zone anchor's ranges in ``step``).
        """
        pose = self._prev_pose
        if not self.wants_scans or self._open or pose is None:
            return None
        c = self.site.corridor
        o, w = c.across_origin_m, c.width_m
        if c.axis == "x":
            fix = across_from_scan(points, pose.yaw, o, w, self._walls_cfg)
            across = None if fix is None else fix.across_m
        else:
            # The lateral axis of a y corridor points to -x: walls at -(o + w) and -o.
            fix = across_from_scan(points, pose.yaw - math.pi / 2, -(o + w), w,
                                   self._walls_cfg)
            across = None if fix is None else -fix.across_m
        if across is not None:
            self._wall_fix = (stamp_ns, across)
            self.wall_fixes += 1
        return fix

    def _bearing_pose(self, pose: Pose2D) -> Pose2D:
        """The pose the landmark bearings start from: the walls' across position if fresh."""
        fix = self._fresh_wall_fix(pose)
        if fix is None:
            return pose
        walls = self.walls
        if walls is not None and walls.correction_m:
            # The walls do not stand where the site says: move the fix by how far off
            # they were found at the last anchor pass (companion.core.wallcheck).
            fix = (fix[0], fix[1] - walls.correction_m)
        if self.site.corridor.axis == "x":
            return Pose2D(pose.stamp_ns, pose.x, fix[1], pose.yaw)
        return Pose2D(pose.stamp_ns, fix[1], pose.y, pose.yaw)

    def _fresh_wall_fix(self, pose: Pose2D) -> tuple[int, float] | None:
        fix = self._wall_fix
        if fix is None or abs(pose.stamp_ns - fix[0]) > self._max_age_ns:
            return None
        return fix

    def _check_walls(self, pose: Pose2D, tag: tuple[float, float], anchor: AnchorConfig,
                     slant_m: float) -> None:
        """Feed the wall check one usable range of the zone anchor (``WallCheck.add_range``).

        ``tag`` is the tag's position at ``pose`` (``tag_position``), ``slant_m`` the
        range as the cycle uses it (``_debiased``).
        """
        fix = self._fresh_wall_fix(pose)
        if self.walls is None or fix is None or not math.isfinite(slant_m):
            return
        zmap = self._zmap
        tx, ty = tag
        if zmap.axis == "x":
            across, a_across = fix[1] + (ty - pose.y), anchor.y
        else:
            across, a_across = fix[1] + (tx - pose.x), anchor.x
        self.walls.add_range(anchor.id, zmap.along(tx, ty), zmap.along(anchor.x, anchor.y),
                             a_across, anchor.z - self._tag_h, across, slant_m,
                             smooth_along_m=self._rside.along_m)

    # ----------------------------------------------------------------- ranges
    def on_ranges(self, update: RangeUpdate) -> None:
        """Keep the latest range per anchor, stamped with the record's edge stamp.

        Device ids are mapped to site ids (``SiteConfig.anchor``); ids the site does not
        know are remembered only to explain a missing range. An update older than the
        one held for an anchor does not replace it. (Sequence gaps are the loop's
        business: ``companion.core.loop.CompanionLoop`` counts them.)
        """
        for r in update.ranges:
            cfg = self.site.anchor(r.anchor)
            if cfg is None:
                self._unknown.pop(r.anchor, None)
                self._unknown[r.anchor] = update.stamp_ns
                if len(self._unknown) > _MAX_UNKNOWN_IDS:  # garbage ids must not grow memory
                    del self._unknown[next(iter(self._unknown))]
                continue
            self.reported_ids.add(cfg.id)
            held = self._latest.get(cfg.id)
            if held is None or update.stamp_ns >= held[0]:
                self._latest[cfg.id] = (update.stamp_ns, r)

    def select(self, anchor_id: str, stamp_ns: int) -> RangeSelection:
        """The latest range of ``anchor_id`` judged at pose stamp ``stamp_ns``."""
        held = self._latest.get(anchor_id)
        if held is None:
            unknown_recent = any(
                abs(stamp_ns - t) <= self._max_age_ns for t in self._unknown.values()
            )
            return RangeSelection(
                anchor_id, None, -1, Reason.UNKNOWN_ANCHOR if unknown_recent else Reason.NO_RANGE
            )
        t, r = held
        age_ns = stamp_ns - t
        age_ms = round(age_ns / 1e6)
        reason: Reason | None = None
        if abs(age_ns) > self._max_age_ns:
            reason = Reason.STALE
        elif r.flags & _UNKNOWN_ANCHOR:
            reason = Reason.UNKNOWN_ANCHOR
        elif not r.usable or not r.filtered_m > 0.0:
            reason = Reason.INVALID
        elif not r.confidence >= self._cfg.range.min_confidence:
            reason = Reason.LOW_CONFIDENCE
        return RangeSelection(anchor_id, r, age_ms, reason)

    def _debiased(self, anchor_id: str, slant_m: float) -> float:
        """The slant range less the anchor's estimated constant offset (``range_bias``)."""
        if self._bias is None:
            return slant_m
        return slant_m - self._bias.bias(anchor_id)

    # ------------------------------------------------------------------ cycle
    def _status(
        self,
        pose: Pose2D,
        zone: str,
        anchor: str | None,
        reason: Reason | None,
        ai_source: str,
        *,
        drift_m: float = math.nan,
        drift_velocity_mps: float = math.nan,
        weight: float = 0.0,
        factors: WeightFactors | None = None,
        landmarks: int = 0,
        range_age_ms: int = -1,
        horizontal_range_m: float = math.nan,
    ) -> CompanionStatus:
        return make_status(
            pose.stamp_ns, self.mode, reason=reason, zone=zone, anchor=anchor, x=pose.x,
            y=pose.y, ai_source=ai_source, drift_m=drift_m,
            drift_velocity_mps=drift_velocity_mps, weight=weight, factors=factors,
            landmarks=landmarks, range_age_ms=range_age_ms,
            horizontal_range_m=horizontal_range_m, turnaround=self._turnaround,
            zone_glitches=self._glitches, cycles_since_switch=self._since,
            anchor_switches=self._switches, map_x=self._map_xy[0], map_y=self._map_xy[1],
            frame_check=self._frame_state, frame_residual_m=self._frame_residual,
        )

    def _to_site(self, pose: Pose2D) -> Pose2D:
        f = self.frames
        if f.site_from_map.is_identity:
            return pose
        return Pose2D(pose.stamp_ns, *f.pose_to_site(pose.x, pose.y, pose.yaw))

    def _check_frame(self, pose: Pose2D) -> None:
        """Feed the start-pose check with every anchor's fresh range (see ``FrameCheck``)."""
        fc = self._frame_check
        if fc.state == "mismatch":
            return
        tx, ty = tag_position(self._robot, pose.x, pose.y, pose.yaw)
        if not fc.judging:
            # Travel only grows, so the check never judges again: it needs the tag's
            # position (the distance driven), not this cycle's residuals.
            v = fc.update(pose.stamp_ns, tx, ty, {})
            self._frame_state = v.state
            self._frame_residual = v.residual_m
            return
        zmap = self._zmap
        t_along = zmap.along(tx, ty)
        t_across = ty if zmap.axis == "x" else tx
        bound = fc.along_bound()
        residuals: dict[str, float] = {}
        for a in self.site.anchors:
            if a.id not in self._latest:
                continue
            sel = self.select(a.id, pose.stamp_ns)
            if sel.reason is not None or sel.range is None:
                continue
            r_h, clamped = horizontal_range(sel.range.filtered_m, a.z - self._tag_h)
            if clamped:
                continue
            if self._open:
                # No degenerate direction on an open site: the drift may move the pose
                # toward or away from the anchor by up to the bound.
                residuals[a.id] = drift_tolerant_residual(
                    r_h, math.hypot(tx - a.x, ty - a.y), 0.0, bound
                )
            else:
                a_across = a.y if zmap.axis == "x" else a.x
                residuals[a.id] = drift_tolerant_residual(
                    r_h, t_along - zmap.along(a.x, a.y), t_across - a_across, bound
                )
        v = fc.update(pose.stamp_ns, tx, ty, residuals)
        self._frame_state = v.state
        self._frame_residual = v.residual_m
        if v.changed and v.state == "mismatch":
            d = self.site.frame.dock
            dock = (
                f"[frame.dock] x_m={d.x_m} y_m={d.y_m} yaw_deg={d.yaw_deg}" if d is not None
                else "no [frame.dock] (start assumed at the site origin facing +x)"
            )
            _log.warning(
                "start pose inconsistent with the ranges: median |measured - predicted| "
                "horizontal range %.2f m over %d ranges after %.1f m of driving; the site "
                "says %s. Check the robot's start pose in the %r frame (or calibrate the "
                "ranges: uwb-carto calibrate)",
                v.residual_m, v.samples, fc.travelled_m, dock, self.site.frame.name,
            )

    def _reject(self, pose: Pose2D, reason: Reason) -> FusionOutput:
        z = self._zones.current
        src = "off" if self.mode != "ai" else "fallback:" + reason
        return FusionOutput((), self._status(pose, z.name if z else "", None, reason, src), None)

    # ----------------------------------------------------------------- resuming
    def resume_state(self) -> FusionResume:
        """The state that shapes the next landmarks: zone, side tracker, range side, bias.

        ``restore`` in a new cycle (a restarted companion) makes its next cycles judge the
        zone, the anchor's side and the range offsets as this one would have.
        """
        zones = self._zones
        zone = zones.state() if isinstance(zones, ZoneTracker | NearestAnchorSelector) else None
        return FusionResume(zone, self._side.state(), self._rside.state(),
                            self._bias.state() if self._bias is not None else ())

    def restore(self, state: FusionResume) -> list[str]:
        """Take a saved state (``resume_state``) before the first pose; what was left out.

        Returns:
            One line per part not taken (a zone this site does not have, a custom zone
            selector, anchors this site does not have); empty when all was.
        """
        left: list[str] = []
        zones = self._zones
        if state.zone is not None:
            if not isinstance(zones, ZoneTracker | NearestAnchorSelector):
                left.append("the zone (a custom zone selector)")
            elif not zones.restore(state.zone):
                left.append(f"the zone: this site has no zone {state.zone.zone!r}")
        self._side.restore(state.side)
        rs = state.range_side
        unknown = sorted(({a.anchor for a in rs.anchors} | {b.anchor for b in state.bias})
                         - set(self._anchors))
        if unknown:
            left.append(f"the side and bias of anchors {unknown}: not anchors of this site")
        self._rside.restore(msgspec.structs.replace(
            rs, anchors=tuple(a for a in rs.anchors if a.anchor in self._anchors)))
        if self._bias is not None:
            self._bias.restore(tuple(b for b in state.bias if b.anchor in self._anchors))
        return left

    def step(
        self,
        pose: Pose2D,
        boost_override: float | None = None,
        refuse_override: bool | None = None,
    ) -> FusionOutput:
        """Run one cycle for a Cartographer pose.

        Args:
            pose: The pose (its stamp drives everything; it must increase).
            boost_override: In ``ai`` mode, use this ai_boost instead of the predictor
                (clipped like the predictor's; ``ai_source = "override"``). Training
                injects its expert gain through it. It replaces the whole prediction:
                without a ``refuse_override`` nothing is refused.
            refuse_override: In ``ai`` mode, decide the refusal instead of the
                predictor's refuse head: True drops the zone anchor's entry this cycle
                (``ai_refused``), False never does. Training's closed-loop teacher
                injects its refusals through it. Alone it leaves ai_boost to the
                predictor (``ai_source`` stays the predictor's).

        Returns:
            Landmark entries (possibly empty), the status record and the features.

        Raises:
            ValueError: ``boost_override`` or ``refuse_override`` outside ``ai`` mode.
        """
        if boost_override is not None and self.mode != "ai":
            raise ValueError(f"boost_override needs mode 'ai' (this cycle runs {self.mode!r})")
        if refuse_override is not None and self.mode != "ai":
            raise ValueError(
                f"refuse_override needs mode 'ai' (this cycle runs {self.mode!r})"
            )
        if not (math.isfinite(pose.x) and math.isfinite(pose.y) and math.isfinite(pose.yaw)):
            return self._reject(pose, Reason.BAD_POSE)
        prev = self._prev_pose
        if prev is not None and pose.stamp_ns <= prev.stamp_ns:
            return self._reject(self._to_site(pose), Reason.POSE_OUT_OF_ORDER)
        self._map_xy = (pose.x, pose.y)
        # Cartographer's pose is in its map frame (the start pose); the zones, anchors,
        # drift and status all live in the site frame.
        pose = self._to_site(pose)
        self._prev_pose = pose
        self._check_frame(pose)

        zs = self._zones.update_xy(pose.x, pose.y)
        self._glitches = zs.glitches
        self._switches = zs.switches
        self._since = zs.cycles_since_switch
        self._turnaround = zs.turnaround
        anchor = self._anchors[zs.zone.anchor]
        self._cycle += 1

        speed = 0.0
        max_step = math.inf
        if prev is not None:
            dt = (pose.stamp_ns - prev.stamp_ns) * 1e-9
            speed = math.hypot(pose.x - prev.x, pose.y - prev.y) / dt
            max_step = self.site.robot.max_speed_mps * dt * _STEP_SLACK
        along = math.nan
        pred: SidePrediction | None = None
        if not self._open:
            zmap = self._zmap
            along = zmap.along(pose.x, pose.y)
            pred = self._side.advance(along, max_step)
            self._rside.advance(along, max_step)
            for aid, (t_r, r_new) in self._latest.items():
                if self._rside_seen.get(aid) == t_r:
                    continue
                self._rside_seen[aid] = t_r
                a_cfg = self._anchors[aid]
                if r_new.usable and r_new.filtered_m > 0.0 and abs(pose.stamp_ns - t_r) <= (
                    self._max_age_ns
                ):
                    self._rside.add(
                        aid, horizontal_range(r_new.filtered_m, a_cfg.z - self._tag_h)[0]
                    )
                    if self._bias is not None:
                        dz = a_cfg.z - self._tag_h
                        c = (a_cfg.y - pose.y) if zmap.axis == "x" else (a_cfg.x - pose.x)
                        self._bias.add(aid, self._rside.along_m, r_new.filtered_m,
                                       math.sqrt(c * c + dz * dz))

        sel = self.select(anchor.id, pose.stamp_ns)
        if anchor.id != self._drift_anchor:
            self._drift_vel.reset()
            self._drift_anchor = anchor.id
        confidence: float | None = None
        drift_m: float | None = None
        drift_v: float | None = None
        step = False  # the NLOS step guard refuses this range (fusion.step_guard.m)
        r_h = math.nan
        if sel.range is not None and sel.reason in (None, Reason.LOW_CONFIDENCE):
            slant = self._debiased(anchor.id, sel.range.filtered_m)
            r_h, _clamped = horizontal_range(slant, anchor.z - self._tag_h)
            tx, ty = tag_position(self._robot, pose.x, pose.y, pose.yaw)
            d = compute_drift(anchor.x, anchor.y, tx, ty, r_h)
            self._drift_vel.add(pose.stamp_ns, d.drift_m)
            confidence = sel.range.confidence
            drift_m = d.drift_m
            if sel.reason is None:
                self._check_walls(pose, (tx, ty), anchor, slant)
            drift_v = self._drift_vel.value
            if self._step is not None and sel.reason is None:
                # Signed: an NLOS bias makes the range longer than the pose's distance.
                step = self._step.check(anchor.id, pose.stamp_ns,
                                        d.horizontal_range_m - d.distance_m)

        # The predictor's features are the zone anchor's in both anchor modes: the model
        # was trained on them (see the ``all`` notes in ``_other_entries``).
        features = self._features.build(
            zone_index=zs.zone.index,
            x=pose.x,
            y=pose.y,
            confidence=confidence,
            drift_m=drift_m,
            drift_velocity_mps=drift_v,
            speed_mps=speed,
            turnaround=zs.turnaround,
            cycles_since_switch=zs.cycles_since_switch,
        )

        refuse = False
        refuse_reason = Reason.AI_REFUSED
        if self.mode == "ai":
            if self._predictor is not None:
                self._predictor.push(features)
            if boost_override is not None:
                boost, ai_source = boost_override, "override"
            elif self._predictor is not None:
                b = self._predictor.predict()
                boost, ai_source = b.value, b.source
                refuse = b.refuse is not None and b.refuse > self._cfg.ai.refuse_above
            else:
                boost, ai_source = 1.0, "fallback:no_model"
            if refuse_override is not None:
                refuse = refuse_override
        else:
            boost, ai_source = 1.0, "off"

        reason: Reason | None
        if self.mode == "baseline":
            reason = Reason.BASELINE
        elif zs.glitch:
            reason = Reason.POSE_GLITCH
        else:
            reason = sel.reason

        common = _Common(
            drift_m=math.nan if drift_m is None else drift_m,
            drift_velocity_mps=math.nan if drift_v is None else drift_v,
            range_age_ms=sel.age_ms,
            horizontal_range_m=r_h,
        )
        ramp = zs.cycles_since_switch
        if self._all:
            self._note_runs(pose.stamp_ns)
            ramp = self._ramp(anchor.id)
        zone_entry: _Entry | None = None
        if reason is None:
            assert confidence is not None and drift_m is not None
            zone_entry = self._entry(
                anchor, self._bearing_pose(pose), zs, along, pred, r_h, confidence, drift_m,
                ramp, boost,
                fix_side=True,
            )
        if step and not refuse:
            refuse, refuse_reason = True, Reason.RANGE_STEP
        refused: _Entry | None = None
        if refuse and zone_entry is not None and zone_entry.landmark is not None:
            # Computed (side re-fix included) and then dropped: see step 5 of the module
            # docstring.
            refused, zone_entry = zone_entry, None
        others: list[tuple[_Entry, _Common]] = []
        if self._all and reason in (None, *_PER_ANCHOR_REASONS):
            others = self._other_entries(pose, zs, along, pred, anchor.id)
        if zone_entry is not None and zone_entry.landmark is not None:
            entries = [(zone_entry, common), *others]
        else:
            entries = others
        entries = [(e, c) for e, c in entries if e.landmark is not None]
        if entries:
            # The status describes one anchor: the zone's when it is used, else the
            # heaviest; ``landmarks`` counts every entry of the list.
            lead, lead_common = entries[0] if entries[0][0] is zone_entry else max(
                entries, key=lambda ec: ec[0].weight
            )
            status = self._status(
                pose, zs.zone.name, lead.anchor, None, ai_source,
                weight=lead.weight, factors=lead.factors, landmarks=len(entries),
                **lead_common,
            )
            lms = tuple(e.landmark for e, _ in entries if e.landmark is not None)
            return FusionOutput(lms, status, features)
        if refused is not None:
            status = self._status(
                pose, zs.zone.name, None, refuse_reason, ai_source,
                factors=refused.factors, **common,
            )
            return FusionOutput((), status, features)
        if zone_entry is not None:
            if zone_entry.reason == Reason.AMBIGUOUS_GEOMETRY:
                status = self._status(
                    pose, zs.zone.name, None, Reason.AMBIGUOUS_GEOMETRY, ai_source,
                    factors=zone_entry.factors, **common,
                )
                return FusionOutput((), status, features)
            reason = zone_entry.reason
        status = self._status(pose, zs.zone.name, None, reason, ai_source, **common)
        return FusionOutput((), status, features)

    # ------------------------------------------------------- one anchor's entry
    def _entry(
        self,
        anchor: AnchorConfig,
        pose: Pose2D,
        zs: ZoneState,
        along: float,
        pred: SidePrediction | None,
        r_h: float,
        confidence: float,
        drift_m: float,
        ramp_cycles: int,
        boost: float,
        *,
        fix_side: bool,
    ) -> _Entry:
        """The weight and landmark entry of one usable anchor range (module docstring).

        ``pred`` is None on an open site: the bearing is then the pose's (no corridor axis,
        no mirror image along it). ``fix_side``: this range may re-fix the side tracker
        (the zone anchor's only, as in the paper's one-anchor rule).
        """
        cfg = self._cfg
        fix = None if pred is None else self._corridor_fix(anchor, pose, along, pred, r_h)
        w, factors = compute_weight(
            cfg,
            turnaround=zs.turnaround,
            confidence=confidence,
            drift_m=drift_m,
            distance_m=r_h,
            cycles_since_switch=ramp_cycles,
            ai_boost=boost,
            geometry=1.0 if fix is None else fix.geometry,
            inconsistency_m=None if fix is None else fix.inconsistency_m,
            uncertainty_m=None if fix is None else fix.uncertainty_m,
        )
        if fix is not None:
            if (
                fix_side
                and fix.geometry >= 1.0
                and abs(fix.inconsistency_m) <= fix.uncertainty_m + cfg.drift.bound_m
            ):
                self._side.fix(along, fix.along_m)
            if not w > 0.0 and fix.geometry <= 0.0:
                return _Entry(anchor.id, None, w, factors, Reason.AMBIGUOUS_GEOMETRY)
        if fix is not None and fix.flipped:
            lm = mirrored_observation(
                anchor, pose, self._zmap.axis, fix.along_m, self._tag_h, r_h, w, self._tag_off
            )
        else:
            lm = landmark_observation(
                anchor, pose, self._tag_h, r_h, w, cfg.geometry.min_bearing_distance_m,
                self._tag_off,
            )
        return _Entry(
            anchor.id, lm, w, factors, None if lm is not None else Reason.DEGENERATE_GEOMETRY
        )

    def _corridor_fix(
        self, anchor: AnchorConfig, pose: Pose2D, along: float, pred: SidePrediction, r_h: float
    ) -> _CorridorFix:
        """Where along the corridor this range puts the robot, and how far to trust it."""
        cfg = self._cfg
        zmap = self._zmap
        # The two along-corridor positions the range allows, and which one to trust.
        a_along = zmap.along(anchor.x, anchor.y)
        across = (anchor.y - pose.y) if zmap.axis == "x" else (anchor.x - pose.x)
        meas_off = math.sqrt(max(r_h * r_h - across * across, 0.0))
        pose_off = along - a_along
        est = self._rside.estimate(anchor.id, meas_off) if cfg.side.source == "range" else None
        if est is not None and est.side != 0:
            # The side from the range's slope against travel (companion.core.rangeside),
            # not from the pose: the pose is on the wrong side exactly when it drifted.
            side = float(est.side)
            geometry = 1.0
        else:
            # No slope-based side (too little travel yet, standing still, a noisy
            # window): the side tracker's side in ``range`` mode (its fixes came from
            # slope-decided sides), else as configured; guarded by its uncertainty.
            ref_off = pred.along_m - a_along if cfg.side.source != "pose" else pose_off
            side = math.copysign(1.0, ref_off if ref_off != 0.0 else pose_off)
            geometry = geometry_factor(
                cfg,
                predicted_offset_m=ref_off,
                uncertainty_m=pred.uncertainty_m,
                measured_offset_m=meas_off,
            )
        fix_along = a_along + side * meas_off
        return _CorridorFix(
            along_m=fix_along,
            inconsistency_m=fix_along - pred.along_m,
            uncertainty_m=pred.uncertainty_m,
            geometry=geometry,
            flipped=side * pose_off < 0.0 and meas_off > 0.0,
        )

    # ------------------------------------------------------- fusion.anchors = "all"
    def _note_runs(self, stamp_ns: int) -> None:
        """Advance every anchor's run of sightings (``all``: the per-anchor ramp).

        A run starts at the first cycle an anchor's range is usable (fresh, valid,
        confident) and goes on while it stays usable with gaps of at most
        ``fusion.zone.cooldown_cycles`` cycles: the hold-off that separates two anchor switches
        also separates two first sightings of one anchor, so a short dropout does not
        restart its ramp but an anchor that comes back into range enters softly again.
        """
        gap = self._cfg.zone.cooldown_cycles
        k = self._cycle
        for aid in self._latest:
            if self.select(aid, stamp_ns).reason is not None:
                continue
            run = self._runs.get(aid)
            if run is None or k - run[1] > gap + 1:
                self._runs[aid] = (k, k)
            else:
                self._runs[aid] = (run[0], k)

    def _ramp(self, anchor_id: str) -> int:
        """Cycles since the anchor's run of sightings started (0 on its first, -1: none)."""
        run = self._runs.get(anchor_id)
        return -1 if run is None or run[1] != self._cycle else self._cycle - run[0]

    def _other_entries(
        self,
        pose: Pose2D,
        zs: ZoneState,
        along: float,
        pred: SidePrediction | None,
        zone_anchor: str,
    ) -> list[tuple[_Entry, _Common]]:
        """``all``: an entry for every other anchor whose range is usable now (site order).

        Each follows the zone anchor's rules (selection, drift, side, geometry guard,
        weight) with its own range, confidence, drift and ramp. ``ai``: the drift
        predictor was trained on the zone anchor's features (its confidence, drift and
        drift velocity) and runs once per cycle on them, so its ai_boost multiplies only
        the zone anchor's weight; the other entries take ai_boost = 1, their ``uwb``
        weight (feeding the model another anchor's features would be input it never saw).
        Only the zone anchor re-fixes the side tracker (the robot's along position), as
        with one anchor; drift velocity is the zone anchor's (a predictor feature only).
        """
        out: list[tuple[_Entry, _Common]] = []
        tx, ty = tag_position(self._robot, pose.x, pose.y, pose.yaw)
        for a in self.site.anchors:
            if a.id == zone_anchor or a.id not in self._latest:
                continue
            sel = self.select(a.id, pose.stamp_ns)
            if sel.reason is not None or sel.range is None:
                continue
            r_h, _clamped = horizontal_range(
                self._debiased(a.id, sel.range.filtered_m), a.z - self._tag_h
            )
            d = compute_drift(a.x, a.y, tx, ty, r_h)
            e = self._entry(
                a, self._bearing_pose(pose), zs, along, pred, r_h, sel.range.confidence,
                d.drift_m,
                self._ramp(a.id), 1.0, fix_side=False,
            )
            out.append((e, _Common(
                drift_m=d.drift_m, drift_velocity_mps=math.nan, range_age_ms=sel.age_ms,
                horizontal_range_m=r_h,
            )))
        return out
