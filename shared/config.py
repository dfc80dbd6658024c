"""The site configuration (anchors, zones, robot, edge/fusion/companion tuning), from TOML.

Every rule lives in the Structs, so the one decode is the one check: each table is a
msgspec Struct with ``forbid_unknown_fields=True`` (a typo is an error naming the
field), bounds are ``msgspec.Meta`` constraints on the field types (the aliases below),
choices are ``Literal`` types, and the few rules that relate two fields are in one
function, ``cross_check``, run by ``SiteConfig.__post_init__``. ``parse_site`` and
``load_site`` turn every failure into one ``ConfigError`` naming the file and the field.
Numbers that the paper gives as defaults live here as defaults, not in the algorithms.

To add a knob: a field with a default and a constrained type on the table it belongs
to, a line in its docstring, and (if a user tunes it) a commented line in the example
site file.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Final, Literal

import msgspec

from shared.errors import ConfigError

# Constrained number types. NaN fails every bound, so each also rejects NaN; the finite
# bounds reject infinities.
_Finite = Annotated[float, msgspec.Meta(ge=-1e9, le=1e9)]
_Positive = Annotated[float, msgspec.Meta(gt=0.0, le=1e9)]
_NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
_Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
_Count = Annotated[int, msgspec.Meta(ge=0)]
_AtLeast1 = Annotated[int, msgspec.Meta(ge=1)]
_AtLeast2 = Annotated[int, msgspec.Meta(ge=2)]


class AnchorConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A surveyed UWB anchor.

    Attributes:
        id: Anchor id as the tag reports it (e.g. ``"022E"``) or a site name (``"A"``).
        x: Site-frame x (m).
        y: Site-frame y (m).
        z: Height above the floor (m).
        min_range_m: Shortest range accepted as valid.
        max_range_m: Longest range accepted as valid.
        offset_m: Calibration: true = scale * raw + offset.
        scale: Calibration scale.
        device_id: The id the tag reports when it differs from ``id`` (e.g. the
            DWM1001 short address for a site that names anchors B, A, C, D).
    """

    id: str
    x: _SiteM
    y: _SiteM
    z: _SiteM = 0.0
    min_range_m: _NonNegative = 0.1
    max_range_m: _Positive = 100.0
    offset_m: _Finite = 0.0
    scale: _Positive = 1.0
    device_id: str | None = None


class ZoneConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A zone along the corridor axis, owned by one anchor.

    Attributes:
        name: Zone name (by convention the anchor's id).
        anchor: Id of the anchor used while in this zone.
        start_m: Start along the corridor axis (inclusive); None = -inf.
        end_m: End along the corridor axis (exclusive); None = +inf.
    """

    name: str
    anchor: str
    start_m: _SiteM | None = None
    end_m: _SiteM | None = None


class CorridorConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Corridor geometry.

    Attributes:
        length_m: Corridor length.
        width_m: Corridor width.
        axis: Site-frame axis that runs along the corridor.
        origin_m: Axis coordinate of the corridor's start.
        turnaround_m: Length of the turnaround area at each end.
        across_origin_m: Across coordinate of the first side wall (the other is at
            ``across_origin_m + width_m``); used by ``fusion.across = "walls"``.
    """

    length_m: _Positive
    width_m: _Positive
    axis: Literal["x", "y"] = "x"
    origin_m: _SiteM = 0.0
    turnaround_m: _NonNegative = 4.0
    across_origin_m: _SiteM = 0.0


_LeverM = Annotated[float, msgspec.Meta(ge=-10.0, le=10.0)]
_Topic = Annotated[str, msgspec.Meta(min_length=1, pattern=r"^/?[A-Za-z_~][A-Za-z0-9_/]*$")]
_SiteM = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]


class RobotConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Robot limits the filters rely on, and where the tag sits on the robot.

    Attributes:
        max_speed_mps: Top speed; bounds the plausible range rate.
        tag_height_m: Height of the UWB tag (its antenna) above the floor.
        tag_offset_m: The tag's position (x forward, y left, z up) in the tracking
            frame (``fusion.tracking_frame``, Cartographer's ``tracking_frame``). The
            horizontal part moves the point the range is measured from; z only says how
            high the tracking frame is: it sits ``tag_height_m - z`` above the floor,
            so the anchors' z in the tracking (and map) frame is
            ``anchor.z - tag_height_m + z`` (``companion.core.frames.landmark_z``).
        lidar_pose: The 2D LiDAR's pose in the tracking frame, ``(x_m, y_m, yaw_deg)``:
            its scans are turned into the tracking frame with it before the wall fit
            (``fusion.across = "walls"``).
    """

    max_speed_mps: _Positive = 1.5
    tag_height_m: _NonNegative = 0.3
    tag_offset_m: tuple[_LeverM, _LeverM, _LeverM] = (0.0, 0.0, 0.0)
    lidar_pose: tuple[_LeverM, _LeverM, Annotated[float, msgspec.Meta(ge=-360.0, le=360.0)]] = (
        0.0, 0.0, 0.0)


class DockConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The robot's start pose (its tracking frame) in the site frame: a dock.

    Cartographer holds its first submap at identity, so its ``map`` frame is this pose;
    ``companion.core.frames`` converts between the two with it.

    Attributes:
        x_m: Site-frame x of the start pose (m).
        y_m: Site-frame y of the start pose (m).
        yaw_deg: Site-frame heading of the start pose (degrees, counter-clockwise from +x).
    """

    x_m: _SiteM
    y_m: _SiteM
    yaw_deg: Annotated[float, msgspec.Meta(ge=-360.0, le=360.0)] = 0.0


class FrameConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The site's survey frame and where the robot starts in it.

    Attributes:
        name: Name of the survey frame the anchors, zones and corridor are given in
            (labels status output and TUM files).
        dock: The robot's start pose in that frame; None = the robot starts at the
            frame's origin facing +x (map frame = site frame).
    """

    name: Annotated[str, msgspec.Meta(min_length=1, pattern=r"^[A-Za-z0-9_./-]+$")] = "site"
    dock: DockConfig | None = None


class EdgeFilterConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Tuning of the edge chain (validation, Kalman, smoothing, anomaly detector).

    Attributes:
        range_sigma_m: Measurement noise σ assumed by the Kalman filter.
        accel_sigma_mps2: Process noise: σ of the range acceleration.
        gate_sigma: Innovation gate in σ of the innovation.
        max_gated_in_row: After this many gated samples in a row the filter
            re-initialises (the innovation was a step, not a spike).
        smoothing_alpha: Exponential smoothing factor (weight of the new value).
        reset_gap_s: A gap longer than this resets the filter.
        stuck_s: Identical raw readings for longer than this flag the anchor stuck.
        dead_s: No data for longer than this marks the anchor dead.
        stability_window: Samples in the short-term stability window.
        min_confidence: Floor of the confidence for an accepted range.
        consistency_sigma: Normalised innovation up to which the consistency score is full.
        inconsistent_sigma: Normalised innovation above which a range is INCONSISTENT.
        rate_tolerance: RATE when the range rate exceeds (1 + this) x the robot's top speed.
        stable_std_x: Innovation std (in units of range_sigma_m) up to which the
            stability score is full.
        unstable_std_x: Innovation std (in units of range_sigma_m) above which a range
            is UNSTABLE.
        kalman_impl: ``inline`` (float algebra, fast) or ``filterpy`` (filterpy's own
            predict/update; the reference, several times slower).
        step_spread_sigma: A run of gated samples re-initialises the filter only if
            its spread (max - min) is within this many range_sigma_m (a persistent
            new level, not scattered outliers).
    """

    range_sigma_m: _Positive = 0.10
    accel_sigma_mps2: _Positive = 1.0
    gate_sigma: _Positive = 4.0
    max_gated_in_row: _Count = 5
    smoothing_alpha: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.6
    reset_gap_s: _Positive = 2.0
    stuck_s: _Positive = 2.0
    dead_s: _Positive = 3.0
    stability_window: _AtLeast2 = 10
    min_confidence: _Fraction = 0.7
    consistency_sigma: _NonNegative = 2.0
    inconsistent_sigma: _Positive = 3.0
    rate_tolerance: _Positive = 0.25
    stable_std_x: _NonNegative = 1.5
    unstable_std_x: _Positive = 3.0
    kalman_impl: Literal["inline", "filterpy"] = "inline"
    step_spread_sigma: _Positive = 8.0


class RangeUseConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Which edge ranges the fusion cycle uses (``[fusion.range]``).

    Attributes:
        max_age_s: A range older than this is stale.
        min_confidence: Below this the range is not used.
    """

    max_age_s: _Positive = 0.5
    min_confidence: _Fraction = 0.7


class ZoneSwitchConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """When the active anchor changes (``[fusion.zone]``, ``companion.core.zones``).

    Attributes:
        cooldown_cycles: Cycles between anchor switches (halved in turnarounds).
        hysteresis_m: To leave the current zone for an adjacent one the pose must be
            this far past the shared boundary (spatial hysteresis on top of the cooldown,
            so pose jitter at a boundary causes no switch at all).
        jump_accept_cycles: A non-adjacent zone (a pose glitch) that persists for this
            many consecutive cycles is accepted as a re-localisation.
    """

    cooldown_cycles: _Count = 20
    hysteresis_m: _NonNegative = 0.25
    jump_accept_cycles: _AtLeast1 = 40


class WeightConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The landmark weight, eq. 4 (``[fusion.weight]``, ``companion.core.weights``).

    Attributes:
        base: Base weight (Cartographer's ``translation_weight``, a 1/σ). It acts only
            relative to the pose graph's own chain weights: the default suits the
            ``corridor`` Cartographer profile (chain weights 1e3, ``[cartographer]``); at
            Cartographer's own 1e5 landmarks of this weight hardly move the graph.
        base_turnaround: Base weight inside turnaround zones.
        max: Upper bound of the final weight.
        min_factor: Lower bound of the drift, distance and confidence factors.
        distance_scale_m: Distance factor is 1 - distance / distance_scale_m (bounded).
        transition_cycles: Cycles of the weight ramp after an anchor switch.
    """

    base: _NonNegative = 1000.0
    base_turnaround: _NonNegative = 1500.0
    max: _Positive = 10000.0
    min_factor: _Fraction = 0.05
    distance_scale_m: _Positive = 20.0
    transition_cycles: _Count = 10


class DriftConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The drift (eq. 2), its velocity and the weight's drift factor (``[fusion.drift]``).

    Attributes:
        factor: ``paper`` (default: ``1 - drift / scale_m``, eq. 4), ``consistency``
            (1 while the UWB fix agrees with the side tracker's prediction within its
            uncertainty plus ``bound_m``, then ``bound / inconsistency``, Huber-like) or
            ``none`` (always 1). See ``companion.core.weights``.
        scale_m: The ``paper`` factor is 1 - drift / scale_m (bounded).
        bound_m: Slack added to the tracker's uncertainty in the ``consistency`` factor
            (range noise, NLOS residue).
        velocity_window: Samples in the drift-velocity window.
        velocity_max_span_s: Drift samples older than this (relative to the newest)
            leave the drift-velocity window even if it is not full.
    """

    factor: Literal["paper", "consistency", "none"] = "paper"
    scale_m: _Positive = 5.0
    bound_m: _NonNegative = 0.5
    velocity_window: _AtLeast2 = 10
    velocity_max_span_s: _Positive = 2.0


class GeometryConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The single anchor's geometry: mirror ambiguity and bearing (``[fusion.geometry]``).

    Attributes:
        guard: Apply the geometry factor (mirror ambiguity of a single range-only anchor
            along the corridor) and refuse ``ambiguous_geometry``.
        margin_m: Width of the geometry factor's 0→1 ramp (m).
        min_bearing_distance_m: Below this horizontal pose-to-anchor distance the bearing
            is undefined and no landmark is produced.
    """

    guard: bool = True
    margin_m: _Positive = 0.5
    min_bearing_distance_m: _NonNegative = 0.05


class SideConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Which side of the anchor the bearing assumes, and the side tracker (``[fusion.side]``).

    Attributes:
        source: ``range`` (default: the side from the slope of the range against the
            robot's travel, ``companion.core.rangeside``, falling back to ``pose`` while
            that slope is not known), ``pose`` (the side of the Cartographer pose, the
            paper's predicted bearing: wrong exactly when the pose has drifted past the
            anchor) or ``tracked`` (the side predicted from the last well-conditioned
            fixes; it can run away when the tracker locks onto the wrong side, see
            ``companion.core.fusion``). Corridor sites only: on an ``open`` site
            (``SiteConfig.layout``) the bearing is always the pose's (``range`` is
            ignored there, ``tracked`` is an error).
        u0_m: Along-corridor uncertainty of a fresh well-conditioned fix (m).
        drift_rate: Along-corridor drift the pose may accumulate per metre travelled
            since the last fix (m/m); grows the side tracker's uncertainty.
    """

    source: Literal["range", "pose", "tracked"] = "range"
    u0_m: _NonNegative = 0.3
    drift_rate: _NonNegative = 0.2


class AiConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The ``ai`` mode's drift predictor (``[fusion.ai]``, ``companion.core.predictor``).

    Attributes:
        boost_min: Lower clip of ai_boost (``companion.core.weights.clip_ai_boost``).
        boost_max: Upper clip of ai_boost; at least ``boost_min``.
        window: Feature vectors in the predictor's input window; a model whose metadata
            says otherwise is rejected.
        max_abs_z: ``ai`` mode falls back to ai_boost = 1 (``fallback:out_of_range``)
            while any normalised input of the predictor's window is farther than this
            from the training mean (in training standard deviations); 0 = never.
        refuse_above: When the model's refuse head (its ``refuse`` output) gives a
            probability above this that the zone anchor's current range is bad, the
            cycle sends no landmark from that anchor (reason ``ai_refused``); in [0, 1],
            and 1 never refuses (a probability is never above 1). A model without the
            head never refuses.
        feature_cycles_cap: ``cycles_since_switch`` is capped at this in the features.
    """

    boost_min: _Positive = 0.3
    boost_max: _Positive = 2.0
    window: _AtLeast1 = 10
    max_abs_z: _NonNegative = 4.0
    refuse_above: _Fraction = 0.5
    feature_cycles_cap: _Count = 100

    def __post_init__(self) -> None:
        if not self.boost_min <= self.boost_max:
            raise SiteRuleError(
                f"need boost_min <= boost_max, got {self.boost_min} and {self.boost_max}")


class StepGuardConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The NLOS-onset guard of ``uwb`` and ``ai`` modes (``[fusion.step_guard]``).

    A range whose innovation (measured horizontal range minus the pose's distance to the
    anchor) jumps *up* by more than ``m`` since the last range let through, plus
    ``rate_mps`` per second since then, is refused (reason ``range_step``;
    ``companion.core.stepguard``).

    Attributes:
        m: The jump that refuses a range (m); 0 (default) turns the guard off.
        rate_mps: How fast the pose may drift against the ranges (m/s): the guard's
            allowance grows by this per second since its reference.
        hold_s: Longest the guard refuses one anchor (s); then the next range re-anchors
            it, so a real pose jump never locks an anchor out.
    """

    m: _NonNegative = 0.0
    rate_mps: _NonNegative = 0.2
    hold_s: _NonNegative = 10.0


class FusionConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Tuning of the companion's fusion cycle (paper defaults), one table per feature.

    The feature switches are plain choices here; each feature's knobs are its own table
    (``[fusion.weight]``, ``[fusion.step_guard]``, ...). ``MOVED_FUSION_KEYS`` maps the
    flat keys of earlier site files to their tables.

    Attributes:
        tracking_frame: Frame id of the LandmarkList header.
        anchors: Which anchors become landmark observations: ``zone`` (default, the
            paper: only the anchor owning the robot's zone) or ``all`` (every anchor with a
            fresh, usable, confident range, each its own entry with its own weight; see
            ``companion.core.fusion``).
        across: Where the landmark bearings take the robot's across-corridor position
            from: ``pose`` (Cartographer's pose, the paper's rule) or ``walls`` (the side
            walls in the latest 2D LiDAR scan, ``companion.core.walls``; the pose's while no
            scan fits; needs the scans fed to the companion).
        odometry_scale: ``estimate``: estimate the wheel odometry's distance scale from
            the ranges and relay the odometry to Cartographer with it applied
            (``companion.core.odomscale``; needs Cartographer to take its odometry from
            the companion's relay); ``off``: the odometry is not touched.
        range_bias: ``estimate``: subtract each anchor's constant range offset, estimated
            online from the range minimum at every pass (``companion.core.rangebias``);
            ``off``: use the ranges as the edge calibrated them.
        range: Which ranges are used (``RangeUseConfig``).
        zone: When the active anchor changes (``ZoneSwitchConfig``).
        weight: The landmark weight (``WeightConfig``).
        drift: The drift and the weight's drift factor (``DriftConfig``).
        geometry: Mirror ambiguity and bearing (``GeometryConfig``).
        side: The anchor side of the bearing (``SideConfig``).
        ai: The drift predictor of ``ai`` mode (``AiConfig``).
        step_guard: The NLOS-onset guard (``StepGuardConfig``).
    """

    tracking_frame: str = "base_link"
    anchors: Literal["zone", "all"] = "zone"
    across: Literal["pose", "walls"] = "pose"
    odometry_scale: Literal["off", "estimate"] = "off"
    range_bias: Literal["off", "estimate"] = "off"
    range: RangeUseConfig = msgspec.field(default_factory=RangeUseConfig)
    zone: ZoneSwitchConfig = msgspec.field(default_factory=ZoneSwitchConfig)
    weight: WeightConfig = msgspec.field(default_factory=WeightConfig)
    drift: DriftConfig = msgspec.field(default_factory=DriftConfig)
    geometry: GeometryConfig = msgspec.field(default_factory=GeometryConfig)
    side: SideConfig = msgspec.field(default_factory=SideConfig)
    ai: AiConfig = msgspec.field(default_factory=AiConfig)
    step_guard: StepGuardConfig = msgspec.field(default_factory=StepGuardConfig)


MOVED_FUSION_KEYS: Final[dict[str, str]] = {
    "max_range_age_s": "range.max_age_s",
    "min_confidence": "range.min_confidence",
    "cooldown_cycles": "zone.cooldown_cycles",
    "zone_hysteresis_m": "zone.hysteresis_m",
    "zone_jump_accept_cycles": "zone.jump_accept_cycles",
    "w_base": "weight.base",
    "w_base_turnaround": "weight.base_turnaround",
    "max_weight": "weight.max",
    "min_factor": "weight.min_factor",
    "distance_scale_m": "weight.distance_scale_m",
    "transition_cycles": "weight.transition_cycles",
    "drift_factor": "drift.factor",
    "drift_scale_m": "drift.scale_m",
    "drift_bound_m": "drift.bound_m",
    "drift_velocity_window": "drift.velocity_window",
    "drift_velocity_max_span_s": "drift.velocity_max_span_s",
    "geometry_guard": "geometry.guard",
    "geometry_margin_m": "geometry.margin_m",
    "min_bearing_distance_m": "geometry.min_bearing_distance_m",
    "side": "side.source",
    "side_u0_m": "side.u0_m",
    "side_drift_rate": "side.drift_rate",
    "ai_boost_min": "ai.boost_min",
    "ai_boost_max": "ai.boost_max",
    "ai_window": "ai.window",
    "ai_max_abs_z": "ai.max_abs_z",
    "ai_refuse_above": "ai.refuse_above",
    "feature_cycles_cap": "ai.feature_cycles_cap",
    "step_guard_m": "step_guard.m",
    "step_guard_rate_mps": "step_guard.rate_mps",
    "step_guard_hold_s": "step_guard.hold_s",
}
"""The flat ``[fusion]`` keys of earlier site files -> their place now (``table.field``).

``side`` is both: a table now, and the old key when it holds a choice (``side = "pose"``).
"""


def moved_fusion_key(key: str, value: object = None) -> str | None:
    """The one-line "moved" message for an old flat ``[fusion]`` key, or None if it is not one.

    Args:
        key: The key under ``[fusion]``.
        value: Its value (``side`` is the old key only when it is not a table).
    """
    new = MOVED_FUSION_KEYS.get(key)
    if new is None or (key == "side" and isinstance(value, dict)):
        return None
    table, field = new.split(".")
    return f"fusion.{key} moved: use [fusion.{table}] {field}"


def _moved_in(raw: object) -> list[str]:
    """The moved-key messages for a decoded site document (its ``fusion`` table)."""
    fusion = raw.get("fusion") if isinstance(raw, dict) else None
    if not isinstance(fusion, dict):
        return []
    said = (moved_fusion_key(k, v) for k, v in fusion.items())
    return [m for m in said if m is not None]


def replace_fusion(
    fusion: FusionConfig, changes: Mapping[str, object], source: str = "--fusion"
) -> FusionConfig:
    """``fusion`` with some fields changed, checked like the file (the Structs' rules).

    Args:
        fusion: The fusion tuning to start from.
        changes: ``key -> value``; a key is a top-level field (``across``), a dotted
            ``table.field`` (``step_guard.m``) or a table with a dict of its fields
            (``step_guard = {"m": 0.3}``).
        source: Names the origin in errors (a CLI option, a file).

    Raises:
        ConfigError: an old flat key (naming its new place), an unknown key, or a value
            the Structs refuse.
    """
    raw: dict[str, Any] = msgspec.to_builtins(fusion)
    for key, value in changes.items():
        moved = None if "." in key else moved_fusion_key(key, value)
        if moved is not None:
            raise ConfigError(f"{source}: {moved} ({MOVED_FUSION_KEYS[key]}=...)")
        table, _, field = key.partition(".")
        if table not in raw:
            raise ConfigError(f"{source}: fusion has no field {key!r}")
        if field:
            if not isinstance(raw[table], dict) or field not in raw[table]:
                raise ConfigError(f"{source}: fusion has no field {key!r}")
            raw[table][field] = value
        elif isinstance(raw[table], dict) and isinstance(value, Mapping):
            raw[table] = raw[table] | dict(value)
        else:
            raw[table] = value
    try:  # through msgspec so the Structs' own bounds and choices apply
        return msgspec.convert(raw, FusionConfig)
    except msgspec.ValidationError as err:
        raise ConfigError(f"{source}: {str(err).replace('`$', '`$.fusion')}") from err


class CompanionConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How the companion runs (``uwb-carto run``/``replay``; CLI options override these).

    Attributes:
        mode: Fusion mode: ``baseline`` (no landmarks), ``uwb`` or ``ai``.
        pose_source: ``tf`` (compose map→odom→base) or ``tracked_pose``.
        map_frame: Cartographer's map frame.
        odom_frame: The odom frame, or "" when Cartographer publishes map→base directly.
        base_frame: The robot frame to localise; None = ``fusion.tracking_frame``.
        max_rate_hz: Upper bound of fusion cycles per second (by pose stamps).
        edge_timeout_s: No range record for this long (arrival time) = ``edge_stale``.
        pose_timeout_s: No pose for this long (arrival time) after the first one = the
            pose source stalled: empty lists with reason ``pose_stale`` at ``max_rate_hz``.
        odom_timeout_s: With the odometry relay on: no wheel odometry for this long
            (arrival time) after the first message = the topic stopped (Cartographer,
            remapped to the relay, gets none either): empty lists with reason
            ``odom_stale``.
        clock_tolerance_ms: Clock offset beyond which the status flags the clocks.
        clock_window: Records in the clock-offset window.
        discover_timeout_s: rmw_zenoh: how long to wait for Cartographer's tokens at start.
        queue_size: Hand-off queue length between Zenoh threads and the worker.
        markers_hz: RViz/Foxglove ``visualization_msgs/MarkerArray`` rate on the bridge's
            ``uwb_carto/markers`` topic (site, active anchor, range circle, observation;
            ``companion.ros.markers``), by pose stamps; 0 = off.
        odom_in_topic: The robot's raw wheel odometry the relay reads
            (``fusion.odometry_scale = "estimate"``; relative, follows the namespace).
        odom_out_topic: Where the relay publishes the rescaled odometry (Cartographer's
            ``odom`` is remapped to it); must differ from ``odom_in_topic``.
        scan_topic: The robot's 2D LiDAR the wall fit reads (``fusion.across = "walls"``).
        resume_timeout_s: At start, how long to ask the robot's edge for the state the
            last companion left (``shared.records.ResumeState``: the odometry relay, the
            scale estimate, zone, side, range bias) before starting fresh; 0 = never ask.
            Through a router the edge answers at once; with peers, where the edge must
            reconnect to a restarted companion's endpoint first, allow a few seconds.
        resume_max_age_s: A saved state older (or newer) than this by the companion's
            clock is not resumed from: the companion was down long enough for the robot's
            zone, side and odometry to have moved on by more than the state can bridge.
    """

    mode: Literal["baseline", "uwb", "ai"] = "uwb"
    pose_source: Literal["tf", "tracked_pose"] = "tf"
    map_frame: str = "map"
    odom_frame: str = "odom"
    base_frame: str | None = None
    max_rate_hz: _Positive = 20.0
    edge_timeout_s: _Positive = 0.3
    pose_timeout_s: _Positive = 0.5
    odom_timeout_s: _Positive = 0.5
    clock_tolerance_ms: _NonNegative = 200.0
    clock_window: _AtLeast1 = 50
    discover_timeout_s: _NonNegative = 1.0
    queue_size: _AtLeast1 = 2000
    markers_hz: Annotated[float, msgspec.Meta(ge=0.0, le=20.0)] = 2.0
    odom_in_topic: _Topic = "odom"
    odom_out_topic: _Topic = "odom_scaled"
    scan_topic: _Topic = "scan"
    resume_timeout_s: _NonNegative = 0.5
    resume_max_age_s: _Positive = 30.0


CartographerOptionValue = float | int | bool | str
"""A scalar Cartographer Lua option (an int option must be given an int)."""


class CartographerSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Which Cartographer configuration the site runs (``companion.cartographer``).

    ``uwb-carto cartographer-config`` renders it to the ``.lua`` cartographer_ros loads, and
    the simulator runs the same options, so what is evaluated is what is deployed.

    Attributes:
        profile: ``corridor`` (the pose-graph settings a feature-poor corridor needs before
            landmarks can move the graph: soft chain weights, frequent optimization, small
            submaps, no loop-closure search, frozen anchors from the pbstream),
            ``defaults`` (Cartographer's own 2D options, free landmarks) or ``auto``
            (default: ``corridor`` when ``layout = "corridor"``, else ``defaults``).
        options: Further Lua options on top of the profile, by dotted path (e.g.
            ``"POSE_GRAPH.optimize_every_n_nodes" = 10``); each must name an existing
            scalar option and keep its type.
    """

    profile: Literal["auto", "corridor", "defaults"] = "auto"
    options: dict[str, CartographerOptionValue] = msgspec.field(default_factory=dict)


class SiteConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A whole site: corridor, anchors, zones, robot limits and tuning.

    Attributes:
        name: Site name.
        corridor: Corridor geometry.
        anchors: Surveyed anchors.
        zones: Zones in order along the corridor axis.
        robot: Robot limits.
        edge: Edge chain tuning.
        fusion: Companion fusion tuning.
        frame: The survey frame and the robot's start pose in it.
        companion: How the companion runs (mode, frames, rates, timeouts).
        cartographer: The Cartographer configuration the site runs.
        layout: How zones are found (``companion.core.zones``): ``corridor`` (default:
            zones are intervals along ``corridor.axis``, turnaround areas at both ends,
            the anchor's side from the range's slope) or ``open`` (an open site, not a
            corridor: the anchor nearest to the pose in 2D owns the zone, switching only
            when another anchor is ``fusion.zone.hysteresis_m`` nearer and
            ``fusion.zone.cooldown_cycles`` have passed; no turnarounds; the bearing is the
            pose's). On an ``open`` site each zone names an anchor and has no
            ``start_m``/``end_m``; ``corridor`` only bounds the picture.
    """

    name: str
    corridor: CorridorConfig
    anchors: list[AnchorConfig]
    zones: list[ZoneConfig]
    robot: RobotConfig = msgspec.field(default_factory=RobotConfig)
    edge: EdgeFilterConfig = msgspec.field(default_factory=EdgeFilterConfig)
    fusion: FusionConfig = msgspec.field(default_factory=FusionConfig)
    frame: FrameConfig = msgspec.field(default_factory=FrameConfig)
    companion: CompanionConfig = msgspec.field(default_factory=CompanionConfig)
    layout: Literal["corridor", "open"] = "corridor"
    cartographer: CartographerSettings = msgspec.field(default_factory=CartographerSettings)

    def __post_init__(self) -> None:
        cross_check(self)

    @property
    def cartographer_profile(self) -> Literal["corridor", "defaults"]:
        """The Cartographer profile in force (``auto`` resolved by the layout)."""
        p = self.cartographer.profile
        if p == "auto":
            return "corridor" if self.layout == "corridor" else "defaults"
        return p

    def anchor(self, anchor_id: str) -> AnchorConfig | None:
        """The anchor with this id (or device id), or None."""
        for a in self.anchors:
            if anchor_id in (a.id, a.device_id):
                return a
        return None


class SiteRuleError(ConfigError, ValueError):
    """A cross-field rule failed; a ``ValueError`` too, so msgspec reports it with its path."""


def cross_check(site: SiteConfig) -> None:
    """The rules that relate fields to each other (the field types hold all the others).

    Raises:
        SiteRuleError: naming the anchor, zone or fields (msgspec reports it as a
            ``ValidationError`` with its path, ``parse_site`` as a ``ConfigError`` naming
            the file).
    """
    ids = [a.id for a in site.anchors]
    if not ids:
        raise SiteRuleError("no anchors defined")
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise SiteRuleError(f"duplicate anchor id(s): {sorted(dup)}")
    for i, a in enumerate(site.anchors):
        if not a.min_range_m < a.max_range_m:
            raise SiteRuleError(
                f"anchors[{i}] ({a.id}): need min_range_m < max_range_m, "
                f"got {a.min_range_m} and {a.max_range_m}"
            )
    if not site.zones:
        raise SiteRuleError("no zones defined")
    for i, z in enumerate(site.zones):
        if z.anchor not in ids:
            raise SiteRuleError(f"zones[{i}] ({z.name}) names unknown anchor {z.anchor!r}")
    e = site.edge
    if site.layout == "open":
        _check_open(site)
    else:
        _check_corridor_zones(site)
    if not e.consistency_sigma < e.inconsistent_sigma:
        raise SiteRuleError("edge: need consistency_sigma < inconsistent_sigma")
    if not e.stable_std_x < e.unstable_std_x:
        raise SiteRuleError("edge: need stable_std_x < unstable_std_x")
    _check_cartographer_options(site.cartographer.options)


_LUA_PATH: Final = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+")


def _check_cartographer_options(options: dict[str, CartographerOptionValue]) -> None:
    """``[cartographer] options``: dotted option paths and values Lua can hold as written."""
    for key, value in options.items():
        if not _LUA_PATH.fullmatch(key):
            raise SiteRuleError(
                f"cartographer.options: {key!r} is not a dotted Lua option path "
                "(e.g. \"POSE_GRAPH.optimize_every_n_nodes\")")
        if isinstance(value, float) and not math.isfinite(value):
            raise SiteRuleError(f"cartographer.options: {key} = {value} is not finite")
        if isinstance(value, str) and any(c in value for c in '"\\\n'):
            raise SiteRuleError(f"cartographer.options: {key}: quotes, backslashes and "
                                "newlines are not allowed in a string option")
    if options.get("TRAJECTORY_BUILDER_2D.use_imu_data") is True:
        raise SiteRuleError("cartographer.options: TRAJECTORY_BUILDER_2D.use_imu_data = true "
                            "needs an IMU, which this project does not feed (local SLAM "
                            "would never start)")


def _check_open(site: SiteConfig) -> None:
    """``layout = "open"``: zones are anchors (no bounds), no corridor-only fusion option."""
    seen: set[str] = set()
    for i, z in enumerate(site.zones):
        if z.start_m is not None or z.end_m is not None:
            raise SiteRuleError(
                f"zones[{i}] ({z.name}): layout = \"open\" zones have no start_m/end_m "
                "(the nearest anchor owns the zone)"
            )
        if z.anchor in seen:
            raise SiteRuleError(
                f"zones[{i}] ({z.name}): anchor {z.anchor!r} owns two zones; with layout = "
                "\"open\" each anchor owns at most one"
            )
        seen.add(z.anchor)
    f = site.fusion
    # These rely on the corridor (its axis, the mirror image of a range along it, its side
    # walls): asked for explicitly on an open site they would be silently meaningless.
    for path, value, why in _CORRIDOR_ONLY:
        got: Any = f
        for part in path.split("."):
            got = getattr(got, part)
        if got == value:
            raise SiteRuleError(
                f"fusion.{path}: \"{value}\" needs layout = \"corridor\" ({why})")


_CORRIDOR_ONLY: Final = (
    ("side.source", "tracked", "an open site takes the bearing from the pose"),
    ("drift.factor", "consistency", "it compares along-corridor fixes"),
    ("across", "walls", "an open site has no side walls"),
    ("odometry_scale", "estimate",
     "it measures the along-corridor offset from the anchor against the wheels' travel"),
)
"""``FusionConfig`` choices an open site refuses: (field path, value, why)."""

def _check_corridor_zones(site: SiteConfig) -> None:
    """``layout = "corridor"``: zones contiguous and in order along the axis."""
    prev_end: float | None = None
    for i, z in enumerate(site.zones):
        start = -math.inf if z.start_m is None else z.start_m
        end = math.inf if z.end_m is None else z.end_m
        if not start < end:
            raise SiteRuleError(f"zones[{i}] ({z.name}): start_m must be < end_m")
        if i > 0 and prev_end is not None and start != prev_end:
            raise SiteRuleError(
                f"zones[{i}] ({z.name}) starts at {start} but the previous zone ends at "
                f"{prev_end}: zones must be contiguous and in order"
            )
        prev_end = end


def with_companion(site: SiteConfig, source: str = "options", **changes: object) -> SiteConfig:
    """``site`` with some ``companion`` fields changed (CLI options), checked like the file.

    Raises:
        ConfigError: naming ``source`` and the field.
    """
    fields = msgspec.structs.asdict(site.companion) | changes
    try:
        companion = msgspec.convert(fields, CompanionConfig)
    except msgspec.ValidationError as err:
        raise ConfigError(f"{source}: {str(err).replace('`$', '`$.companion')}") from err
    return msgspec.structs.replace(site, companion=companion)


def parse_site(text: str | bytes, source: str = "<site>") -> SiteConfig:
    """Decode and validate a site config from TOML text.

    Args:
        text: TOML document.
        source: Name used in error messages (usually the file path).

    Raises:
        ConfigError: naming the file and the offending field.
    """
    try:
        return msgspec.toml.decode(text, type=SiteConfig)
    except msgspec.ValidationError as err:
        # An old flat [fusion] key: say where it went rather than "unknown field".
        moved = _moved_in(msgspec.toml.decode(text))
        raise ConfigError(f"{source}: {'; '.join(moved) or err}") from err
    except msgspec.DecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from err


def load_site(path: str | Path) -> SiteConfig:
    """Read, decode and validate a site config file.

    Raises:
        ConfigError: the file is missing or unreadable, or fails validation.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise ConfigError(f"{p}: cannot read site config: {err.strerror}") from err
    return parse_site(data, str(p))
