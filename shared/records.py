"""Wire records exchanged over Zenoh, as compact msgspec/MessagePack structs.

The format is pinned by a golden-bytes test. Rules for evolving it:

* every record is ``array_like`` and tagged; its first field is the schema
  major version, so a decoder rejects an incompatible peer loudly;
* new fields are only ever appended, with defaults, so an older decoder
  ignores them and a newer decoder fills them in;
* ranges travel as integer millimetres and confidences as per-mille, which
  keeps a 4-anchor update well under 96 bytes without losing anything the
  devices report (they print centimetres or millimetres).
"""

from __future__ import annotations

import enum
import math
import re
from enum import StrEnum
from typing import Annotated, Final, TypeVar

import msgspec

from shared.errors import RecordError

SCHEMA_VERSION: Final = 1
"""Major version of the wire schema; bumped only on incompatible changes."""


class RangeFlag(enum.IntFlag):
    """Why a range was rejected or down-weighted. Combined bitwise."""

    NONE = 0
    NOT_FINITE = 1 << 0
    """The device reported NaN or infinity."""
    NEGATIVE = 1 << 1
    """The device reported a negative distance."""
    BELOW_MIN = 1 << 2
    """Below the anchor's configured minimum valid range."""
    ABOVE_MAX = 1 << 3
    """Above the anchor's configured maximum valid range."""
    GATED = 1 << 4
    """Rejected by the Kalman filter's innovation gate (a spike)."""
    RATE = 1 << 5
    """Implied range rate exceeds what the robot's top speed allows."""
    STUCK = 1 << 6
    """The same reading has repeated for too long."""
    UNSTABLE = 1 << 7
    """Short-term variance is high."""
    INCONSISTENT = 1 << 8
    """Statistically inconsistent with the recent history."""
    FILTER_RESET = 1 << 9
    """The filter was re-initialised (first sample or after a long gap)."""
    TIME_BACKWARDS = 1 << 10
    """The sample's stamp is earlier than the previous sample of its anchor."""
    UNKNOWN_ANCHOR = 1 << 11
    """The anchor id is not in the site configuration."""
    DEAD = 1 << 12
    """The anchor has not reported for longer than the dead-anchor limit."""

    @classmethod
    def rejecting(cls) -> RangeFlag:
        """Flags that mean the range must not be used at all."""
        return (
            cls.NOT_FINITE
            | cls.NEGATIVE
            | cls.BELOW_MIN
            | cls.ABOVE_MAX
            | cls.GATED
            | cls.STUCK
            | cls.TIME_BACKWARDS
            | cls.UNKNOWN_ANCHOR
            | cls.DEAD
        )


class AnchorRange(msgspec.Struct, array_like=True, frozen=True, omit_defaults=True):
    """One anchor's range in a tag update, raw and processed.

    Attributes:
        anchor: Anchor id as configured in the site file (e.g. ``"A"`` or ``"022E"``).
        raw_mm: The device's reading in mm; None if it was NaN or infinite.
        filtered_mm: The filtered, smoothed range in mm; None while no estimate exists.
        confidence_pm: Smart Anomaly Detector confidence in per-mille (700..1000);
            0 when the range is rejected.
        flags: ``RangeFlag`` bits.
        rx_power_cdbm: RX power in centi-dBm where the device reports it.
        fp_power_cdbm: First-path power in centi-dBm where the device reports it.
    """

    anchor: str
    raw_mm: int | None
    filtered_mm: int | None
    confidence_pm: int
    flags: int = 0
    rx_power_cdbm: int | None = None
    fp_power_cdbm: int | None = None

    @property
    def raw_m(self) -> float:
        """Raw range in metres (NaN when the device reported a non-finite value)."""
        return math.nan if self.raw_mm is None else self.raw_mm / 1000.0

    @property
    def filtered_m(self) -> float:
        """Filtered range in metres (NaN while no estimate exists)."""
        return math.nan if self.filtered_mm is None else self.filtered_mm / 1000.0

    @property
    def confidence(self) -> float:
        """Confidence as a fraction in [0, 1]."""
        return self.confidence_pm / 1000.0

    @property
    def usable(self) -> bool:
        """True when no rejecting flag is set and a filtered value exists."""
        # A plain int: ``IntFlag`` arithmetic builds enum members on every call, and this
        # runs for every anchor of every fusion cycle.
        return self.filtered_mm is not None and not (self.flags & _REJECTING)


_REJECTING: Final = int(RangeFlag.rejecting())


class RangeUpdate(msgspec.Struct, array_like=True, frozen=True, tag="r", tag_field="k"):
    """One tag update (one device frame) with every anchor it carried.

    Attributes:
        v: Schema major version (``SCHEMA_VERSION``).
        stamp_ns: Edge clock (UNIX epoch ns) when the frame arrived at the host.
        seq: Per-edge sequence number, +1 per record; gaps mean loss.
        ranges: The anchors of this frame.
    """

    v: int
    stamp_ns: int
    seq: int
    ranges: tuple[AnchorRange, ...]


class AnchorHealth(msgspec.Struct, array_like=True, frozen=True, omit_defaults=True):
    """Per-anchor health as seen by the edge.

    Attributes:
        anchor: Anchor id.
        rate_hz: Ranges received per second over the last health period.
        last_age_ms: Age of the last range at the time of the health record; -1 if never.
        confidence_pm: Last confidence in per-mille.
        state: ``ok``, ``stuck``, ``dead``, ``never`` or ``rejecting``.
        rejected: Ranges rejected since start.
    """

    anchor: str
    rate_hz: float
    last_age_ms: int
    confidence_pm: int
    state: str
    rejected: int = 0


class EdgeHealth(msgspec.Struct, array_like=True, frozen=True, tag="h", tag_field="k"):
    """The edge daemon's 1 Hz health record.

    Attributes:
        v: Schema major version.
        stamp_ns: Edge clock (UNIX epoch ns).
        seq: Health record sequence number.
        source_state: ``open``, ``closed``, ``reopening``, ``error`` (serial/replay state).
        source: The source URL the daemon reads.
        frames: Frames parsed since start.
        parse_errors: Parse-error events since start.
        queue_drops: Frames dropped by full queues since start.
        publish_errors: Publications that failed since start.
        reopen_count: Times the source was reopened since start.
        anchors: Per-anchor health.
        last_range_seq: Sequence number of the last range record published.
        network: Zenoh state (appended): ``connecting`` (no session yet), ``up``
            (a router or peer connected), ``down`` (session open, no link).
        unsent: Range records processed but not sent since start (no session or no
            link; appended).
    """

    v: int
    stamp_ns: int
    seq: int
    source_state: str
    source: str
    frames: int
    parse_errors: int
    queue_drops: int
    publish_errors: int
    reopen_count: int
    anchors: tuple[AnchorHealth, ...]
    last_range_seq: int = -1
    network: str = ""
    unsent: int = 0


class WeightFactors(msgspec.Struct, array_like=True, frozen=True):
    """Every factor of the landmark weight (eq. 4), for the status record.

    ``geometry`` (appended) is the mirror-ambiguity guard of ``companion.core.weights``.
    """

    base: float
    confidence: float
    drift: float
    distance: float
    transition: float
    ai_boost: float
    geometry: float = 1.0


class Reason(StrEnum):
    """Why a cycle published no landmark (``CompanionStatus.reason``; a str on the wire).

    From the fusion cycle (``companion.core.fusion``): ``baseline`` (the mode publishes none),
    ``pose_glitch`` (a non-adjacent zone jump is being rejected), ``no_range`` (the zone's
    anchor never reported), ``unknown_anchor`` (flagged unknown by the edge, or only ids
    the site does not know reported: an edge/companion site mismatch), ``stale`` (range
    older, or further ahead, than ``fusion.range.max_age_s``), ``invalid`` (rejected by
    the edge), ``low_confidence`` (below ``fusion.range.min_confidence``),
    ``degenerate_geometry`` (pose on the anchor, bearing undefined),
    ``ambiguous_geometry`` (the mirror ambiguity along the corridor, weight 0),
    ``bad_pose`` (non-finite pose), ``pose_out_of_order`` (stamp not after the last),
    ``ai_refused`` (``ai`` mode: the drift predictor's refuse head judged the zone anchor's
    range bad, above ``fusion.ai.refuse_above``, or the caller's ``refuse_override``),
    ``range_step`` (the NLOS step guard, ``fusion.step_guard.m``: the zone anchor's range
    jumped longer than the pose allows).
    From the loop (``companion.core.loop``): ``edge_lost`` (the edge's liveliness token went),
    ``edge_stale`` (no range record for ``companion.edge_timeout_s``), ``pose_stale`` (no
    pose for ``companion.pose_timeout_s``), ``no_pose`` (the pose could not be looked up).
    From the companion's shell (``companion.app``): ``odom_stale`` (the odometry relay is on
    and no wheel odometry arrived for ``companion.odom_timeout_s``).
    """

    BASELINE = "baseline"
    POSE_GLITCH = "pose_glitch"
    NO_RANGE = "no_range"
    UNKNOWN_ANCHOR = "unknown_anchor"
    STALE = "stale"
    INVALID = "invalid"
    LOW_CONFIDENCE = "low_confidence"
    DEGENERATE_GEOMETRY = "degenerate_geometry"
    AMBIGUOUS_GEOMETRY = "ambiguous_geometry"
    BAD_POSE = "bad_pose"
    POSE_OUT_OF_ORDER = "pose_out_of_order"
    AI_REFUSED = "ai_refused"
    RANGE_STEP = "range_step"
    EDGE_LOST = "edge_lost"
    EDGE_STALE = "edge_stale"
    POSE_STALE = "pose_stale"
    NO_POSE = "no_pose"
    ODOM_STALE = "odom_stale"


class CompanionStatus(msgspec.Struct, array_like=True, frozen=True, tag="s", tag_field="k"):
    """One fusion cycle's outcome, published by the companion every cycle.

    Attributes:
        v: Schema major version.
        stamp_ns: Pose stamp of the cycle (ns).
        seq: Status sequence number.
        mode: ``baseline``, ``uwb`` or ``ai``.
        zone: Active zone name ("" before the first pose).
        anchor: Anchor used this cycle, or None.
        reason: Why no landmark was produced (a ``Reason`` value), or None when a
            landmark was sent. A plain str on the wire, so a newer companion's reason
            still decodes.
        x: Pose x in the site (survey) frame (m).
        y: Pose y in the site (survey) frame (m).
        drift_m: Drift (eq. 2) in m, NaN when not computable.
        drift_velocity_mps: Drift velocity (eq. 3) in m/s.
        weight: Final translation weight (0 when no landmark).
        factors: The factors of the weight, or None when no landmark.
        ai_source: ``model``, ``fallback:<why>`` or ``off``.
        landmarks: Number of landmark entries published this cycle.
        range_age_ms: Age of the range used (or considered), -1 if none.
        edge_alive: Whether the edge's liveliness token is present.
        seq_gaps: Range records lost (sequence gaps) since start.
        decode_errors: Records that failed to decode since start.
        turnaround: Whether the pose is inside a turnaround area.
        zone_glitches: Non-adjacent zone jumps (pose glitches) rejected since start.
        cycles_since_switch: Cycles since the last anchor switch (-1 before the first pose).
        horizontal_range_m: Measured horizontal range to the anchor used or
            considered (m), NaN if none.
        anchor_switches: Anchor switches since start.
        clock_offset_ms: Estimated companion-minus-edge clock offset (ms): the smallest
            recent arrival time minus record stamp, i.e. offset plus the minimum latency.
        clock_ok: False when ``|clock_offset_ms|`` exceeds the app's limit (clocks not
            synchronised: range ages and staleness are then wrong).
        range_rate_hz: Range records received per second (recent window).
        pose_rate_hz: Poses (fusion cycles) per second (recent window).
        bridge: ROS bridge summary, e.g. ``rmw_zenoh hash=liveliness`` or ``ros2dds``.
        pose_clock_offset_ms: Estimated companion-minus-Cartographer clock offset (ms),
            from pose arrivals; with ``clock_offset_ms`` it shows whether range and pose
            stamps share a clock (e.g. Cartographer on ``use_sim_time``).
        out_of_order: Range records rejected since start because they were older than
            the last one (a lower or equal sequence number and an older or equal stamp:
            reordered or duplicated on the way), not an edge restart.
        map_x: Pose x in Cartographer's map frame (m); ``x``/``y`` are the site frame.
        map_y: Pose y in Cartographer's map frame (m).
        frame_check: The start-pose consistency check (``companion.core.frames.FrameCheck``):
            ``pending``, ``ok`` or ``mismatch`` (the site's ``[frame.dock]`` disagrees
            with the ranges), "" when not run.
        frame_residual_m: The check's median |measured − predicted| horizontal range (m).
        site_warning: A site mistake the companion sees, e.g. ranges from anchor ids that
            match no anchor for seconds ("set device_id"); "" when none.
        unknown_ids: The anchor ids the tag reports that match no anchor of the site
            (while ``site_warning`` names them).
        odometry_scale: The distance scale the odometry relay applies
            (``fusion.odometry_scale = "estimate"``; 1 while it is not ready or off).
        odometry_segments: Range segments the scale estimate rests on (0 when off).
        walls_check: The wall fit's self-check (``companion.core.wallcheck``): ``pending``,
            ``ok`` or ``corrected`` (the walls are not where the site says: the fix is moved
            by ``walls_offset_m``), "" when ``across`` is not ``walls``.
        walls_offset_m: The last decisive anchor pass's wall offset (m), NaN before one.
        scale_check: The odometry scale's self-check (``ScaleEstimator.check``):
            ``pending``, ``ok``, ``hold`` (its latest segments disagree: the last agreed
            scale is held) or ``off`` (they never agreed: 1), "" when ``odometry_scale`` is
            off.
        option_warning: What a corridor option's self-check did and why ("" while
            nothing).
    """

    v: int
    stamp_ns: int
    seq: int
    mode: str
    zone: str
    anchor: str | None
    reason: str | None
    x: float
    y: float
    drift_m: float
    drift_velocity_mps: float
    weight: float
    factors: WeightFactors | None
    ai_source: str
    landmarks: int
    range_age_ms: int = -1
    edge_alive: bool = True
    seq_gaps: int = 0
    decode_errors: int = 0
    turnaround: bool = False
    zone_glitches: int = 0
    cycles_since_switch: int = -1
    horizontal_range_m: float = math.nan
    anchor_switches: int = 0
    clock_offset_ms: float = 0.0
    clock_ok: bool = True
    range_rate_hz: float = 0.0
    pose_rate_hz: float = 0.0
    bridge: str = ""
    pose_clock_offset_ms: float = 0.0
    out_of_order: int = 0
    map_x: float = math.nan
    map_y: float = math.nan
    frame_check: str = ""
    frame_residual_m: float = math.nan
    site_warning: str = ""
    unknown_ids: tuple[str, ...] = ()
    odometry_scale: float = 1.0
    odometry_segments: int = 0
    walls_check: str = ""
    walls_offset_m: float = math.nan
    scale_check: str = ""
    option_warning: str = ""


RESUME_FORMAT: Final = 1
"""Format version of ``ResumeState``'s content: a state of another format is refused (the
meaning of its parts changed), whatever the schema version says."""

_MAX_SEGMENTS: Final = 2048
_MAX_SAMPLES: Final = 4096
_MAX_ANCHORS: Final = 64
_MAX_FITS: Final = 1024
_Pose = tuple[float, float, float]


class SegmentState(msgspec.Struct, array_like=True, frozen=True):
    """One kept segment of the odometry-scale estimator (``companion.core.odomscale.Segment``).

    Attributes:
        anchor: The anchor ranged to.
        k: Fitted scale (true / reported distance).
        span_m: Raw odometry travel it spans (m).
        samples: Samples kept after outlier rejection.
        rms_m: RMS residual of the fit (m).
    """

    anchor: str
    k: float
    span_m: float
    samples: int
    rms_m: float


class OpenSegmentState(msgspec.Struct, array_like=True, frozen=True):
    """The segment the scale estimator is still collecting.

    Attributes:
        anchor: The anchor ranged to.
        yaw0: Raw heading at the segment's start (rad).
        slope_sign: Sign of the along offset's slope once known, 0 before.
        travel_m: Raw travel of each sample (m).
        along_m: Along offset of each sample (m), as many as ``travel_m``.
    """

    anchor: str
    yaw0: float
    slope_sign: int
    travel_m: Annotated[tuple[float, ...], msgspec.Meta(max_length=_MAX_SAMPLES)]
    along_m: Annotated[tuple[float, ...], msgspec.Meta(max_length=_MAX_SAMPLES)]


class ScaleState(msgspec.Struct, array_like=True, frozen=True):
    """What ``companion.core.odomscale.ScaleEstimator`` needs to go on: its segments, not a scale.

    Attributes:
        segments: The kept segments (the newest ``_MAX_SEGMENTS``), oldest first.
        rejected: Segments fitted and rejected so far.
        open: The segment being collected, None when none is open.
        held: The last agreed scale, held while the latest segments disagree (None
            before one was agreed).
    """

    segments: Annotated[tuple[SegmentState, ...], msgspec.Meta(max_length=_MAX_SEGMENTS)]
    rejected: int
    open: OpenSegmentState | None = None
    held: float | None = None


class RelayOdometryState(msgspec.Struct, array_like=True, frozen=True):
    """The odometry relay's continuity (``companion.core.odomscale.OdometryRelay``).

    Attributes:
        raw: The last raw odometry pose (x, y, yaw; odom frame).
        out: The last relayed pose; a resumed relay goes on from it.
        travel_m: Cumulative raw forward travel (m).
        scale: The scale estimator's state.
    """

    raw: _Pose
    out: _Pose
    travel_m: float
    scale: ScaleState


class ZoneResume(msgspec.Struct, array_like=True, frozen=True):
    """The zone selector's state (``companion.core.zones``).

    Attributes:
        zone: The active zone's name.
        since: Cycles since the last switch (the landmark ramp and the cooldown).
        switches: Anchor switches so far.
        glitches: Pose glitches rejected so far.
    """

    zone: str
    since: int
    switches: int
    glitches: int


class SideResume(msgspec.Struct, array_like=True, frozen=True):
    """The side tracker's state (``companion.core.drift.SideTracker``).

    Attributes:
        offset_m: Along offset fix − pose of the last fix (m).
        uncertainty_m: Its uncertainty now (m).
        last_along_m: The last pose's along coordinate (m), None before one.
    """

    offset_m: float
    uncertainty_m: float
    last_along_m: float | None


class RangeSideAnchor(msgspec.Struct, array_like=True, frozen=True):
    """One anchor of the range-slope side estimate (``companion.core.rangeside``).

    Attributes:
        anchor: Anchor id.
        side: +1, -1 or 0 (unknown).
        slope: Last fitted slope (NaN when none).
        fixed_at_m: Jump-free along coordinate of the last confident fit (NaN when none).
        offset_then_m: The along offset then (m).

    Its range samples are not carried: the slope is fitted over the last ``window_m`` of
    travel, which the robot has left behind by the time a restarted companion runs, and
    they would make the state larger than Zenoh sends without its shared-memory pool.
    """

    anchor: str
    side: int
    slope: float
    fixed_at_m: float
    offset_then_m: float


class RangeSideState(msgspec.Struct, array_like=True, frozen=True):
    """The range-slope side estimate's state.

    Attributes:
        along_m: The jump-free along coordinate (m).
        last_along_m: The last pose's along coordinate, None before one.
        anchors: Per anchor.
    """

    along_m: float
    last_along_m: float | None
    anchors: Annotated[tuple[RangeSideAnchor, ...], msgspec.Meta(max_length=_MAX_ANCHORS)]


class BiasAnchor(msgspec.Struct, array_like=True, frozen=True):
    """One anchor's accepted range-bias passes (``companion.core.rangebias``).

    Attributes:
        anchor: Anchor id.
        fits: The offset each accepted pass implied (m), oldest first.
        rejected: Passes dropped.
    """

    anchor: str
    fits: Annotated[tuple[float, ...], msgspec.Meta(max_length=_MAX_FITS)]
    rejected: int


class FusionResume(msgspec.Struct, array_like=True, frozen=True):
    """The parts of the fusion cycle that shape the landmarks published next.

    Attributes:
        zone: The zone selector's state, None before the first pose.
        side: The side tracker's state.
        range_side: The range-slope side estimate's state.
        bias: Per-anchor range-bias passes (``fusion.range_bias = "estimate"``; else empty).
    """

    zone: ZoneResume | None
    side: SideResume
    range_side: RangeSideState
    bias: Annotated[tuple[BiasAnchor, ...], msgspec.Meta(max_length=_MAX_ANCHORS)] = ()


class ResumeState(msgspec.Struct, array_like=True, frozen=True, tag="c", tag_field="k"):
    """What a restarted companion needs to go on without a jump (``companion.core.loop``).

    The companion publishes it about once a second (and when it stops) on
    ``shared.keys.resume_state``; the robot's edge daemon keeps the latest and answers a
    query for it, so a companion started again (a crash, a new laptop) finds it in the
    stream, not in a file. ``decode_resume_state`` checks its content.

    Attributes:
        v: Schema major version.
        format: ``RESUME_FORMAT`` of the companion that made it.
        robot: Robot id; a state of another robot is refused.
        stamp_ns: The companion's clock when it was made (ns): its age decides whether
            it is still worth resuming from.
        seq: Sequence number of the states of one companion run.
        relay: The odometry relay's state, None when the relay is off or saw no pose.
        fusion: The fusion cycle's state.
    """

    v: int
    format: int
    robot: str
    stamp_ns: int
    seq: int
    relay: RelayOdometryState | None
    fusion: FusionResume | None


Record = RangeUpdate | EdgeHealth | CompanionStatus | ResumeState
"""Any record that travels on the wire."""

_T = TypeVar("_T", RangeUpdate, EdgeHealth, CompanionStatus, ResumeState)

_ENCODER: Final = msgspec.msgpack.Encoder()
_DECODER: Final = msgspec.msgpack.Decoder(Record)
_RANGE_DECODER: Final = msgspec.msgpack.Decoder(RangeUpdate)
_HEALTH_DECODER: Final = msgspec.msgpack.Decoder(EdgeHealth)
_STATUS_DECODER: Final = msgspec.msgpack.Decoder(CompanionStatus)
_RESUME_DECODER: Final = msgspec.msgpack.Decoder(ResumeState)


def encode(record: Record) -> bytes:
    """Encode a record to its wire bytes."""
    return _ENCODER.encode(record)


def _check_version(record: Record) -> Record:
    if record.v != SCHEMA_VERSION:
        raise RecordError(
            f"{type(record).__name__} has schema version {record.v}, "
            f"this build speaks version {SCHEMA_VERSION}"
        )
    return record


def decode(data: bytes | memoryview) -> Record:
    """Decode any wire record, checking its schema version.

    Raises:
        RecordError: malformed, truncated, unknown tag, or another schema version.
    """
    try:
        record = _DECODER.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        raise RecordError(f"undecodable record ({len(data)} bytes): {err}") from err
    return _check_version(record)


def _decode_as(
    decoder: msgspec.msgpack.Decoder[_T], data: bytes | memoryview
) -> _T:
    try:
        record = decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        raise RecordError(f"undecodable record ({len(data)} bytes): {err}") from err
    _check_version(record)
    return record


def decode_range_update(data: bytes | memoryview) -> RangeUpdate:
    """Decode a ``RangeUpdate``; any other record is an error (``RecordError``)."""
    return _decode_as(_RANGE_DECODER, data)


def decode_health(data: bytes | memoryview) -> EdgeHealth:
    """Decode an ``EdgeHealth``; any other record is an error (``RecordError``)."""
    return _decode_as(_HEALTH_DECODER, data)


def decode_status(data: bytes | memoryview) -> CompanionStatus:
    """Decode a ``CompanionStatus``; any other record is an error (``RecordError``)."""
    return _decode_as(_STATUS_DECODER, data)


def _field_path(tp: object, path: str) -> str:
    """``$[5][0][2]`` of an array-like record turned into its field names (``relay.raw[2]``)."""
    import msgspec.inspect

    info: object = msgspec.inspect.type_info(tp)  # type: ignore[arg-type]
    out: list[str] = []
    for idx in (int(i) for i in re.findall(r"\[(\d+)\]", path)):
        while isinstance(info, msgspec.inspect.UnionType):  # X | None: the struct
            info = next((t for t in info.types if not isinstance(t, msgspec.inspect.NoneType)),
                        info.types[0])
        if isinstance(info, msgspec.inspect.StructType):
            fields = info.fields
            k = idx - (1 if info.tag is not None else 0)  # the tag takes the first place
            if not 0 <= k < len(fields):
                out.append(f"[{idx}]")
                break
            out.append(("." if out else "") + fields[k].name)
            info = fields[k].type
        elif isinstance(info, msgspec.inspect.VarTupleType | msgspec.inspect.ListType):
            out.append(f"[{idx}]")
            info = info.item_type
        elif isinstance(info, msgspec.inspect.TupleType) and idx < len(info.item_types):
            out.append(f"[{idx}]")
            info = info.item_types[idx]
        else:
            out.append(f"[{idx}]")
            break
    return "".join(out) or "the record"


def _finite(name: str, *values: float) -> None:
    if not all(math.isfinite(x) for x in values):
        raise RecordError(f"ResumeState: {name} is not finite ({values})")


def check_resume_state(state: ResumeState) -> ResumeState:
    """Check what the types cannot: finite poses and travel, consistent sample lists.

    Raises:
        RecordError: naming the field (and the format version of another build).
    """
    if state.format != RESUME_FORMAT:
        raise RecordError(f"ResumeState: format {state.format}, this build resumes from format "
                          f"{RESUME_FORMAT}")
    r = state.relay
    if r is not None:
        _finite("relay.raw", *r.raw)
        _finite("relay.out", *r.out)
        _finite("relay.travel_m", r.travel_m)
        for i, sg in enumerate(r.scale.segments):
            _finite(f"relay.scale.segments[{i}]", sg.k, sg.span_m, sg.rms_m)
            if not (sg.k > 0.0 and sg.span_m > 0.0 and sg.samples > 0 and sg.rms_m >= 0.0):
                raise RecordError(f"ResumeState: relay.scale.segments[{i}] is not a fitted "
                                  f"segment (k {sg.k}, span {sg.span_m} m, {sg.samples} samples)")
        held = r.scale.held
        if held is not None and not (math.isfinite(held) and 0.0 < held < 10.0):
            raise RecordError(f"ResumeState: relay.scale.held {held} is not a scale")
        o = r.scale.open
        if o is not None:
            if len(o.travel_m) != len(o.along_m):
                raise RecordError(
                    f"ResumeState: relay.scale.open has {len(o.travel_m)} travel_m and "
                    f"{len(o.along_m)} along_m samples")
            _finite("relay.scale.open.yaw0", o.yaw0)
            _finite("relay.scale.open.travel_m", *o.travel_m)
            _finite("relay.scale.open.along_m", *o.along_m)
            if o.slope_sign not in (-1, 0, 1):
                raise RecordError(f"ResumeState: relay.scale.open.slope_sign {o.slope_sign}")
    f = state.fusion
    if f is not None:
        _finite("fusion.side", f.side.offset_m, f.side.uncertainty_m)
        if f.side.last_along_m is not None:
            _finite("fusion.side.last_along_m", f.side.last_along_m)
        rs = f.range_side
        _finite("fusion.range_side.along_m", rs.along_m)
        for a in rs.anchors:
            if a.side not in (-1, 0, 1):
                raise RecordError(f"ResumeState: fusion.range_side anchor {a.anchor!r} side "
                                  f"{a.side}")
        for b in f.bias:
            _finite(f"fusion.bias anchor {b.anchor!r} fits", *b.fits)
        if f.zone is not None and f.zone.since < 0:
            raise RecordError(f"ResumeState: fusion.zone.since {f.zone.since} < 0")
    return state


def decode_resume_state(data: bytes | memoryview) -> ResumeState:
    """Decode and check a ``ResumeState`` (``check_resume_state``).

    Raises:
        RecordError: another record, malformed, another schema or format version, or a
            content check failed; the message names the field.
    """
    try:
        record = _RESUME_DECODER.decode(data)
    except msgspec.ValidationError as err:
        text = str(err)
        where = text.rsplit(" - at ", 1)
        if len(where) == 2:
            text = f"{where[0]} (field {_field_path(ResumeState, where[1])})"
        raise RecordError(f"undecodable ResumeState ({len(data)} bytes): {text}") from err
    except msgspec.DecodeError as err:
        raise RecordError(f"undecodable ResumeState ({len(data)} bytes): {err}") from err
    _check_version(record)
    return check_resume_state(record)
