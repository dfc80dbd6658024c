"""The companion's sans-I/O loop: range records, poses and a clock in; LandmarkLists, status out.

``CompanionLoop`` owns every rule that decides what Cartographer gets; its callers own
I/O and time (h11's ``Connection`` is the pattern). The Zenoh shell
(``companion.app.CompanionApp``), ``uwb-carto replay`` (``companion.recording.record.replay_bag``),
the simulator's lockstep runner and the tests all drive this one object, so a replay of
a recording reproduces what the live run published.

Inputs, each with ``now_ns``, the companion's clock at arrival (the live shell passes the
wall clock, which is also the log time of a recording, so a replay sees the same clock):

* ``on_ranges(update)``: an edge range record. Records older than the last one
  (reordered or duplicated on the way) are rejected and counted (``out_of_order``);
  sequence gaps are counted (``seq_gaps``; the only place they are counted); a restarted
  sequence is an edge restart, not a gap. ``on_decode_error`` counts one that did not
  decode.
* ``on_alive(alive)``: the edge's liveliness token came or went.
* ``on_health(health)``: an edge health record (frames and parse errors, for the
  site-mistake rule below).
* ``on_pose(pose)``: Cartographer's pose as a decoded ``Pose2D`` (the shell composes it
  from ``/tf`` or ``tracked_pose``, ``companion.ros.poses.PoseFeed``; the simulator hands
  it over directly); ``on_pose_error(stamp, why)`` says a pose message arrived whose pose
  could not be had (``no_pose``), ``on_pose_message_error(text)`` that one did not decode.
  Each runs at most one cycle, at most ``max_rate_hz`` by pose stamps.
* ``tick()``: time passes (the shell calls it when idle); a stalled pose source then
  yields empty lists with reason ``pose_stale``.

Outputs: every call returns a list of ``Published`` (one LandmarkList + its status
record, published every cycle, empty when degraded) and ``Notice`` (a log line the
shell should emit: degraded/recovered, clocks off, dropped records).

Degraded mode: no landmarks while the edge's token is gone (``edge_lost``, once it was
seen) or no range record arrived for ``edge_timeout_s`` (``edge_stale``); it recovers by
itself when data flows again (not in ``baseline`` mode, which never publishes landmarks).

Site mistakes, each said once as a warning Notice and in ``site_warning`` of every status
record while it lasts, within ``UNKNOWN_IDS_AFTER_S`` of its start:

* range records whose anchor ids match no anchor of the site (a tag whose short
  addresses were never put into ``device_id``): the warning names the ids the tag
  reports and the ids the site expects (also ``unknown_ids``); it clears once no unknown
  id came for 10 s;
* range records that keep coming without a single range from an anchor of the site,
  and no unknown id either (every anchor group of the tag's lines was unreadable, e.g. a
  site id no device prints, which a simulated tag prints anyway); it clears when an
  anchor of the site reports;
* the edge's health records (``on_health``) counting frames and parse errors while no
  range record arrives at all (the live edge publishes no record for a frame whose every
  group failed); it clears when a range record arrives.

``summary_warnings`` says at the end of a run what went wrong for all of it (a landmark
mode that published no landmark at all, each site warning raised).

Resuming (``resume_state`` / ``restore``). The loop's ``shared.records.ResumeState`` carries
what a companion started after this one needs so that what Cartographer gets does not jump:
the odometry relay (last raw and relayed poses, travel, the scale estimator's segments) and
the fusion's zone, side tracker, range-slope sides and range bias. ``restore`` takes one
before the first odometry pose and cycle, for the same robot and within
``companion.resume_max_age_s``; otherwise it changes nothing and says why (counted,
``resume_refused``; ``resumed`` when taken).

Status. Every status record is built by ``companion.core.fusion.make_status``; the fusion
cycle fills the cycle's fields and this loop adds its own once, in ``_publish``
(``seq``, the edge and clock health, the rates, the bridge). The fields are documented
once, on ``shared.records.CompanionStatus``; the reasons on ``shared.records.Reason``.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, Any, Final, Literal

import msgspec

from companion.core.fusion import FusionCycle, LandmarkObservation, Mode, Pose2D, make_status
from companion.core.odomscale import OdometryRelay
from companion.errors import CompanionError
from shared.config import SiteConfig
from shared.records import (
    RESUME_FORMAT,
    SCHEMA_VERSION,
    CompanionStatus,
    EdgeHealth,
    RangeUpdate,
    Reason,
    ResumeState,
)

if TYPE_CHECKING:
    import numpy as np

    from companion.core.predictor import DriftPredictor
    from companion.core.zones import ZoneSelector

_OPTIONS = ("across = walls", "odometry_scale = estimate")
"""The corridor options with a self-check, in ``_option_reasons`` order."""

COUNTERS: Final = (
    "ranges", "decode_errors", "out_of_order", "seq_gaps", "edge_restarts", "tf_errors",
    "pose_errors", "cycles", "landmark_lists", "nonempty_lists", "resumed", "resume_refused",
)
"""The loop's counters (``CompanionLoop.counters``)."""
UNKNOWN_IDS_AFTER_S: Final = 3.0
"""Unknown anchor ids for longer than this (companion clock) raise the site warning."""
_UNKNOWN_GAP_S: Final = 10.0  # no unknown id for this long: the episode is over
_MAX_UNKNOWN: Final = 16  # bound on the ids remembered (garbage must not grow memory)


class Published(msgspec.Struct, frozen=True):
    """One LandmarkList to publish and the status record of its cycle.

    Attributes:
        stamp_ns: Header stamp of the list (the pose stamp).
        frame: Header frame of the list (the tracking frame).
        landmarks: The entries (empty: Cartographer still expects the list).
        status: The status record.
        features: The fusion's feature vector, None when no fusion cycle ran.
    """

    stamp_ns: int
    frame: str
    landmarks: tuple[LandmarkObservation, ...]
    status: CompanionStatus
    features: tuple[float, ...] | None = None


class Notice(msgspec.Struct, frozen=True):
    """A line for the log.

    Attributes:
        level: ``info`` or ``warning``.
        text: The message.
    """

    level: Literal["info", "warning"]
    text: str


Output = Published | Notice


class ClockOffset:
    """Companion-minus-source clock offset from arrival times and record stamps.

    The minimum of ``arrival − stamp`` over a window is the offset plus the smallest
    transport latency (a few ms on a LAN), robust to queueing delays.
    """

    def __init__(self, window: int = 50, tolerance_ms: float = 200.0) -> None:
        self._d: deque[int] = deque(maxlen=max(1, window))
        self.tolerance_ms = tolerance_ms

    def add(self, arrival_ns: int, stamp_ns: int) -> None:
        """Record one arrival."""
        self._d.append(arrival_ns - stamp_ns)

    @property
    def offset_ms(self) -> float:
        """The estimate (ms); 0.0 before any record."""
        return min(self._d) / 1e6 if self._d else 0.0

    @property
    def ok(self) -> bool:
        """Whether the estimate is within tolerance (True before any record)."""
        return abs(self.offset_ms) <= self.tolerance_ms


class _Rate:
    """Events per second over the last ``span_ns`` (by the caller's clock)."""

    def __init__(self, span_ns: int = 2 * 10**9) -> None:
        self._t: deque[int] = deque()
        self._span = span_ns

    def tick(self, now_ns: int) -> None:
        self._t.append(now_ns)
        self._trim(now_ns)

    def _trim(self, now_ns: int) -> None:
        while self._t and now_ns - self._t[0] > self._span:
            self._t.popleft()

    def hz(self, now_ns: int) -> float:
        self._trim(now_ns)
        if len(self._t) < 2:
            return 0.0
        dt = self._t[-1] - self._t[0]
        return (len(self._t) - 1) * 1e9 / dt if dt > 0 else 0.0


def wants_odometry(site: SiteConfig, mode: Mode) -> bool:
    """Whether a loop of this site and mode relays the odometry (``CompanionLoop.relay``).

    ``fusion.odometry_scale = "estimate"`` outside ``baseline`` mode (which must leave
    Cartographer's inputs as they are).
    """
    return site.fusion.odometry_scale == "estimate" and mode != "baseline"


class CompanionLoop:
    """The companion of one robot, without I/O (see the module docstring).

    Args:
        site: Site configuration; ``site.companion`` holds the loop's knobs.
        predictor: The drift predictor for ``ai`` mode (None: ai_boost 1.0, said in status).
        mode: Overrides ``site.companion.mode``.
        zones: The zone selector (see ``companion.core.fusion.FusionCycle``).
    """

    def __init__(
        self,
        site: SiteConfig,
        predictor: DriftPredictor | None = None,
        *,
        mode: Mode | None = None,
        zones: ZoneSelector | None = None,
    ) -> None:
        cfg = site.companion
        self.site = site
        self.config = cfg
        self.mode: Mode = cfg.mode if mode is None else mode
        self.fusion = FusionCycle(site, self.mode, predictor, zones=zones)
        self.frame = cfg.base_frame or site.fusion.tracking_frame
        """The tracking frame: the LandmarkLists' header frame and the pose's child frame."""
        self.bridge_text = ""
        """Bridge summary the status records carry (set by the shell)."""
        self._period_ns = round(1e9 / cfg.max_rate_hz)
        self._edge_timeout_ns = round(cfg.edge_timeout_s * 1e9)
        self._pose_timeout_ns = round(cfg.pose_timeout_s * 1e9)
        self._last_seq: int | None = None
        self._last_range_stamp = 0
        self._last_range_now: int | None = None
        self._edge_token = False
        self._edge_token_seen = False
        self._last_cycle_stamp: int | None = None
        self._last_cycle_now: int | None = None
        self._next_due_stamp: int | None = None
        self._last_stall_now: int | None = None
        self._status_seq = 0
        self._clock = ClockOffset(cfg.clock_window, cfg.clock_tolerance_ms)
        self._clock_flagged = False
        self._pose_clock = ClockOffset(cfg.clock_window, cfg.clock_tolerance_ms)
        self._pose_clock_flagged = False
        self._range_rate = _Rate()
        self._pose_rate = _Rate()
        self._degraded: Reason | None = Reason.EDGE_STALE
        self._pose_errors_noted = 0
        self._counters = dict.fromkeys(COUNTERS, 0)
        self.last_status: CompanionStatus | None = None
        self._unknown_ids: dict[str, int] = {}
        self._unknown_since: int | None = None
        self._unknown_last: int | None = None
        self._site_warning = ""
        self._warning_kind = ""  # which rule raised _site_warning: ids, no_match, parse
        self._site_warnings_seen: list[str] = []
        self._records_since: int | None = None  # first record while no site anchor matched
        self._records_unmatched = 0
        self._matched = False  # some range of some record came from an anchor of the site
        self._health_base: tuple[int, int, int] | None = None  # (now, frames, parse_errors)
        self._reasons: dict[str, int] = {}
        self.relay: OdometryRelay | None = (
            OdometryRelay() if wants_odometry(site, self.mode) else None)
        """The odometry relay (``wants_odometry``), None when off."""
        self.wants_scans = self.fusion.wants_scans
        """Whether the loop takes LiDAR scans (``companion.core.fusion.wants_scans``): the
        shells subscribe to the robot's scans, and a replay feeds the recorded ones, only
        then."""
        self._anchor_y = {a.id: a.y for a in site.anchors}
        self._resume_seq = 0
        self._option_said = ("", "")  # the (walls, scale) reasons last announced
        self._option_warning = ""  # the status's option_warning, built from them

    @property
    def odometry_scale(self) -> float:
        """The scale the odometry relay applies now (1 when the relay is off)."""
        return self.relay.estimator.scale if self.relay is not None else 1.0

    def on_odometry(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """One raw wheel-odometry pose (odom frame); the pose to hand to Cartographer.

        With ``fusion.odometry_scale = "off"`` (or in ``baseline`` mode) it is returned as is.

        Raises:
            CompanionError: a non-finite odometry pose.
        """
        if self.relay is None:
            return (x, y, yaw)
        try:
            return self.relay.relay(x, y, yaw)
        except ValueError as e:
            raise CompanionError(str(e)) from e

    def on_scan(self, stamp_ns: int, points: np.ndarray) -> None:
        """One 2D LiDAR scan (tracking frame, m) for the wall fit (used if ``wants_scans``)."""
        self.fusion.on_scan(stamp_ns, points)

    def _feed_scale(self, status: CompanionStatus) -> None:
        relay = self.relay
        if relay is None:
            return
        along = None
        anchor = status.anchor if status.reason is None else None
        if anchor is not None and anchor in self._anchor_y:
            c = status.y - self._anchor_y[anchor]
            r2 = status.horizontal_range_m**2 - c * c
            along = math.sqrt(r2) if r2 > 0.0 else None
        relay.estimator.add(relay.travel_m, relay.yaw, anchor, along)

    def counters(self) -> dict[str, int]:
        """A copy of the counters (``COUNTERS``)."""
        return dict(self._counters)

    # ----------------------------------------------------------------- resuming
    def resume_state(self, robot: str, now_ns: int) -> ResumeState:
        """What a companion started after this one needs to go on (``restore``).

        Args:
            robot: The robot id the state is for (a restarted companion checks it).
            now_ns: The companion clock: the state's stamp, which its age is judged by.
        """
        self._resume_seq += 1
        relay = self.relay.state() if self.relay is not None else None
        return ResumeState(SCHEMA_VERSION, RESUME_FORMAT, robot, now_ns, self._resume_seq,
                           relay, self.fusion.resume_state())

    def restore(self, state: ResumeState, robot: str, now_ns: int) -> Notice:
        """Go on from the state a previous companion left, or say why not.

        Taken only before this loop has relayed odometry or run a cycle, for the same
        robot, and when not older (nor newer) than ``companion.resume_max_age_s``. Then
        the odometry relay goes on from the saved relayed pose with the saved scale
        estimate, so the odometry Cartographer takes does not jump, and the fusion cycle
        from the saved zone, side and range bias (``FusionCycle.restore``). A refused
        state is counted (``resume_refused``) and changes nothing.

        Returns:
            An ``info`` notice saying what was taken, or a ``warning`` saying why nothing was.
        """
        why = None
        age_s = (now_ns - state.stamp_ns) / 1e9
        limit = self.config.resume_max_age_s
        if state.robot != robot:
            why = f"it is robot {state.robot!r}'s, this companion is robot {robot!r}'s"
        elif not -limit <= age_s <= limit:
            why = (f"it is {age_s:.1f} s old (companion.resume_max_age_s {limit:g} s)"
                   if age_s > 0 else f"it is stamped {-age_s:.1f} s ahead of this clock")
        elif self._counters["cycles"] or (self.relay is not None and self.relay.started):
            why = "this companion has run already"
        if why is not None:
            self._counters["resume_refused"] += 1
            return Notice("warning", f"resume state refused: {why}; starting fresh")
        said = [f"resuming from the state of {age_s:.1f} s ago"]
        relay = self.relay
        if relay is not None and state.relay is not None:
            try:
                relay.restore(state.relay)
            except ValueError as err:  # checked on decode; a state made in-process too
                self._counters["resume_refused"] += 1
                return Notice("warning", f"resume state refused: {err}; starting fresh")
            said.append(f"odometry relay at scale {relay.estimator.scale:.4f} from "
                        f"{len(relay.estimator.segments)} segments")
        elif relay is not None:
            said.append("no odometry relay state in it: the relay starts fresh")
        if state.fusion is not None:
            left = self.fusion.restore(state.fusion)
            z = state.fusion.zone
            said.append(f"zone {z.zone}" if z is not None else "no zone yet")
            said += [f"not taken: {x}" for x in left]
        self._counters["resumed"] += 1
        return Notice("info", "; ".join(said))

    # ----------------------------------------------------------------- edge inputs
    def on_decode_error(self, what: str) -> list[Output]:
        """A range record that did not decode (``what`` says why): counted, dropped."""
        self._counters["decode_errors"] += 1
        return [Notice("warning", f"range record dropped: {what}")]

    def on_alive(self, alive: bool, now_ns: int) -> list[Output]:
        """The edge's liveliness token appeared (True) or went (False)."""
        self._edge_token = alive
        self._edge_token_seen = self._edge_token_seen or alive
        out = self.tick(now_ns)
        out.append(Notice("info", "edge liveliness token " + ("present" if alive else "gone")))
        return out

    def on_ranges(self, update: RangeUpdate, now_ns: int) -> list[Output]:
        """One decoded range record from the edge, arrived at ``now_ns``."""
        out = self.tick(now_ns)
        last = self._last_seq
        if last is not None and update.seq <= last and update.stamp_ns <= self._last_range_stamp:
            # Reordered or repeated on the way (older than the last record): rejected and
            # counted; it is not an edge restart (a restarted edge's stamps move on), and
            # taking it would make the next in-order record look like a gap.
            self._counters["out_of_order"] += 1
            out.append(Notice("warning", f"range record {update.seq} (after {last}) is out "
                                         "of order: dropped"))
            return out
        self._counters["ranges"] += 1
        if last is not None:
            if update.seq > last + 1:
                self._counters["seq_gaps"] += update.seq - last - 1
            elif update.seq <= last:
                self._counters["edge_restarts"] += 1
                out.append(Notice("info", f"edge sequence restarted ({update.seq} after {last})"))
        self._last_seq = update.seq
        self._last_range_stamp = update.stamp_ns
        self._last_range_now = now_ns
        self._range_rate.tick(now_ns)
        self._clock.add(now_ns, update.stamp_ns)
        if self._clock.ok == self._clock_flagged:
            self._clock_flagged = not self._clock.ok
            if self._clock_flagged:
                out.append(Notice(
                    "warning",
                    f"edge clock is {self._clock.offset_ms:.0f} ms off the companion's "
                    f"(tolerance {self._clock.tolerance_ms:.0f} ms): synchronise the clocks "
                    "(chrony/PTP) or ranges look stale",
                ))
            else:
                out.append(Notice("info", "edge clock offset back within tolerance "
                                          f"({self._clock.offset_ms:.0f} ms)"))
        self.fusion.on_ranges(update)
        self._note_unknown(update, now_ns, out)
        return out

    def _raise_site_warning(self, kind: str, text: str, out: list[Output]) -> None:
        self._site_warning = text
        self._warning_kind = kind
        if text not in self._site_warnings_seen:
            self._site_warnings_seen.append(text)
        out.append(Notice("warning", text))

    def _clear_site_warning(self, kind: str, text: str, out: list[Output]) -> None:
        if self._warning_kind == kind:
            self._site_warning = ""
            self._warning_kind = ""
            out.append(Notice("info", text))

    def _expected_ids(self) -> list[str]:
        return sorted(a.device_id or a.id for a in self.site.anchors)

    def _note_unmatched(self, update: RangeUpdate, now_ns: int, out: list[Output]) -> None:
        """Records keep coming and none carries a range of a site anchor (module docstring)."""
        if any(self.site.anchor(r.anchor) is not None for r in update.ranges):
            self._matched = True
            self._records_since = None
            self._clear_site_warning("no_match", "ranges from the site's anchors arrive", out)
            return
        if self._matched:
            return  # anchors of the site reported before: an outage, not a site mistake
        if self._records_since is None:
            self._records_since = now_ns
            self._records_unmatched = 0
        self._records_unmatched += 1
        if (self._site_warning or update.ranges
                or now_ns - self._records_since < UNKNOWN_IDS_AFTER_S * 1e9):
            return  # unknown ids have their own, more precise warning
        self._raise_site_warning("no_match", (
            f"the edge sent {self._records_unmatched} range records in "
            f"{(now_ns - self._records_since) / 1e9:.0f} s and none carries a range from an "
            f"anchor of the site (expected ids {self._expected_ids()}): the tag's anchor "
            "groups are unreadable, e.g. a site anchor id no device prints; "
            "`uwb-carto check-config SITE` names such ids"), out)

    def on_health(self, health: EdgeHealth, now_ns: int) -> list[Output]:
        """One edge health record: frames parsed but no range record = unreadable anchors."""
        out = self.tick(now_ns)
        last = self._last_range_now
        if last is not None and now_ns - last <= UNKNOWN_IDS_AFTER_S * 1e9:
            self._health_base = None  # ranges flow: nothing to diagnose from the counters
            return out
        base = self._health_base
        if base is None or health.frames < base[1] or health.parse_errors < base[2]:
            self._health_base = (now_ns, health.frames, health.parse_errors)  # (re)start
            return out
        t0, frames0, errors0 = base
        frames, errors = health.frames - frames0, health.parse_errors - errors0
        if (self._site_warning or frames <= 0 or errors <= 0
                or now_ns - t0 < UNKNOWN_IDS_AFTER_S * 1e9):
            return out
        self._raise_site_warning("parse", (
            f"the edge parses the tag's frames ({frames} in {(now_ns - t0) / 1e9:.0f} s) but "
            f"sends no range record ({errors} parse errors): every anchor group of the tag's "
            f"lines is unreadable, e.g. a site anchor id no device prints (expected ids "
            f"{self._expected_ids()}); `uwb-carto check-config SITE` names such ids, the "
            "edge's log shows the lines"), out)
        return out

    def _note_unknown(self, update: RangeUpdate, now_ns: int, out: list[Output]) -> None:
        """Track ids that match no anchor; warn once they persist (module docstring)."""
        self._health_base = None
        self._clear_site_warning("parse", "range records arrive from the edge", out)
        self._note_unmatched(update, now_ns, out)
        unknown = [r.anchor for r in update.ranges if self.site.anchor(r.anchor) is None]
        last = self._unknown_last
        if last is not None and now_ns - last > _UNKNOWN_GAP_S * 1e9:
            # The episode ended (the ids stopped coming): clear the warning.
            self._unknown_ids.clear()
            self._unknown_since = None
            self._unknown_last = None
            self._clear_site_warning("ids", "no more ranges from unknown anchor ids", out)
        if not unknown:
            return
        for aid in unknown:
            self._unknown_ids.pop(aid, None)
            self._unknown_ids[aid] = now_ns
            if len(self._unknown_ids) > _MAX_UNKNOWN:
                del self._unknown_ids[next(iter(self._unknown_ids))]
        if self._unknown_since is None:
            self._unknown_since = now_ns
        self._unknown_last = now_ns
        if not self._site_warning and now_ns - self._unknown_since >= UNKNOWN_IDS_AFTER_S * 1e9:
            known = [a.id for a in self.site.anchors if a.id in self.fusion.reported_ids]
            self._raise_site_warning("ids", (
                f"the tag reports anchor ids {sorted(self._unknown_ids)} that match no anchor "
                f"of the site (for {(now_ns - self._unknown_since) / 1e9:.0f} s); the site "
                f"expects {self._expected_ids()}"
                + ("" if known else ", and no anchor of the site has reported at all")
                + ": set device_id in [[anchors]] to the id the tag prints"), out)

    def summary_warnings(self) -> list[str]:
        """What went wrong for the whole run so far (empty: nothing to say).

        A landmark mode (``uwb``/``ai``) that published no landmark in any cycle says so
        with the reasons it gave; each site warning raised during the run is repeated.
        """
        out: list[str] = []
        c = self._counters
        if self.mode != "baseline" and c["cycles"] > 0 and c["nonempty_lists"] == 0:
            top = sorted(self._reasons.items(), key=lambda kv: -kv[1])[:4]
            out.append(
                f"mode {self.mode} published no landmark in {c['cycles']} cycles (reasons: "
                + ", ".join(f"{k} {n}" for k, n in top) + ")"
            )
        out.extend(self._site_warnings_seen)
        return out

    # ----------------------------------------------------------------- pose inputs
    def on_pose_message_error(self, text: str) -> list[Output]:
        """A pose message (``/tf``, ``tracked_pose``) that did not decode or had a bad entry.

        Counted (``tf_errors``); ``text`` says which and why, for the log.
        """
        self._counters["tf_errors"] += 1
        return [Notice("warning", text)]

    def on_pose_error(self, stamp_ns: int, why: str, now_ns: int) -> list[Output]:
        """A pose message for ``stamp_ns`` whose pose could not be had (``why``).

        A TF lookup that failed, a ``tracked_pose`` in the wrong frame: when the stamp is
        due, the cycle publishes an empty list with reason ``no_pose``.
        """
        out: list[Output] = []
        self._pose_arrival(now_ns, stamp_ns, out)
        if self._due(stamp_ns):
            out += self._pose_error(stamp_ns, why, now_ns)
        return out

    def on_pose(
        self,
        pose: Pose2D,
        now_ns: int,
        boost_override: float | None = None,
        refuse_override: bool | None = None,
    ) -> list[Output]:
        """Cartographer's pose (map frame, the tracking frame's), arrived at ``now_ns``.

        ``boost_override`` and ``refuse_override`` as ``FusionCycle.step`` (the simulator).
        """
        out: list[Output] = []
        self._pose_arrival(now_ns, pose.stamp_ns, out)
        if self._due(pose.stamp_ns):
            out += self._cycle(pose, now_ns, boost_override, refuse_override)
        return out

    def tick(self, now_ns: int) -> list[Output]:
        """Time passed: a stalled pose source yields an empty list (``pose_stale``)."""
        # A stalled pose source (Cartographer hung, bridge down) runs no cycle: keep the
        # landmark stream going with empty lists that say why, stamped on the pose clock.
        last, stamp = self._last_cycle_now, self._last_cycle_stamp
        if last is None or stamp is None or now_ns - last < self._pose_timeout_ns:
            return []
        if self._last_stall_now is not None and now_ns - self._last_stall_now < self._period_ns:
            return []
        self._last_stall_now = now_ns
        stamp += now_ns - last
        status = make_status(stamp, self.mode, reason=Reason.POSE_STALE)
        return [self._publish(stamp, (), status, now_ns, None)]

    # ------------------------------------------------------------------- rules
    def degraded_reason(self, now_ns: int) -> Reason | None:
        """``edge_lost``, ``edge_stale`` or None at ``now_ns``."""
        if self._edge_token_seen and not self._edge_token:
            return Reason.EDGE_LOST
        last = self._last_range_now
        if last is None or now_ns - last > self._edge_timeout_ns:
            return Reason.EDGE_STALE
        return None

    def _pose_arrival(self, now_ns: int, stamp: int, out: list[Output]) -> None:
        self._pose_clock.add(now_ns, stamp)
        if self._pose_clock.ok == self._pose_clock_flagged:
            self._pose_clock_flagged = not self._pose_clock.ok
            if self._pose_clock_flagged:
                out.append(Notice(
                    "warning",
                    f"Cartographer's stamps are {self._pose_clock.offset_ms:.0f} ms off the "
                    f"companion clock (tolerance {self._pose_clock.tolerance_ms:.0f} ms): "
                    "use_sim_time, or clocks not synchronised?",
                ))

    def _due(self, stamp: int) -> bool:
        # Cycles on a grid of the period with a quarter-period tolerance: /tf at exactly
        # max_rate_hz comes with jitter, and a strict "stamp - last >= period" skipped
        # every pose that came a little early (12 cycles/s from a 20 Hz /tf).
        last, due, period = self._last_cycle_stamp, self._next_due_stamp, self._period_ns
        if last is None or due is None or stamp < last - 10**9 or stamp - due > period:
            self._next_due_stamp = stamp + period
            return True
        if stamp >= due - period // 4:
            self._next_due_stamp = due + period
            return True
        return False

    def _pose_error(self, stamp: int, why: str, now_ns: int) -> list[Output]:
        self._last_cycle_now = now_ns
        self._counters["pose_errors"] += 1
        out: list[Output] = []
        if self._pose_errors_noted < 5 or self._pose_errors_noted % 100 == 0:
            out.append(Notice("warning", f"no pose at {stamp}: {why}"))
        self._pose_errors_noted += 1
        status = make_status(stamp, self.mode, reason=Reason.NO_POSE)
        out.append(self._publish(stamp, (), status, now_ns, None))
        return out

    def _cycle(
        self, pose: Pose2D, now_ns: int, boost: float | None, refuse: bool | None
    ) -> list[Output]:
        self._last_cycle_stamp = pose.stamp_ns
        self._last_cycle_now = now_ns
        res = self.fusion.step(pose, boost_override=boost, refuse_override=refuse)
        landmarks, status = res.landmarks, res.status
        degraded = self.degraded_reason(now_ns)
        out: list[Output] = []
        if degraded != self._degraded:
            out.append(Notice("info", "edge data flowing: landmarks resume") if degraded is None
                       else Notice("warning", f"degraded ({degraded}): publishing empty "
                                              "landmark lists"))
            self._degraded = degraded
        if degraded is not None and self.mode != "baseline":
            landmarks = ()
            status = msgspec.structs.replace(
                status, reason=degraded, anchor=None, weight=0.0, factors=None, landmarks=0
            )
        self._feed_scale(status)
        self._option_notices(out)
        out.append(self._publish(pose.stamp_ns, landmarks, status, now_ns, res.features))
        return out

    def _check_fields(self) -> dict[str, Any]:
        """The status fields of the options' self-checks (``CompanionStatus``)."""
        walls = self.fusion.walls
        relay = self.relay
        return {
            "walls_check": walls.state if walls is not None else "",
            "walls_offset_m": (walls.last.offset_m if walls is not None and walls.last
                               else math.nan),
            "scale_check": relay.estimator.check if relay is not None else "",
            "option_warning": self._option_warning,
        }

    def _option_reasons(self) -> tuple[str, str]:
        walls = self.fusion.walls
        relay = self.relay
        return (walls.reason if walls is not None else "",
                relay.estimator.reason if relay is not None else "")

    def _option_notices(self, out: list[Output]) -> None:
        """A warning when a corridor option's self-check steps in, a notice when it ends.

        Rate-limited by the checks themselves: the wall check changes only at an anchor
        pass, the scale check only when a segment closes.
        """
        said = self._option_said
        now = self._option_reasons()
        if now == said:
            return
        for name, was, reason in zip(_OPTIONS, said, now, strict=True):
            if reason and reason != was:
                out.append(Notice("warning", f"{name}, self-check: {reason}"))
            elif was and not reason:
                out.append(Notice("info", f"{name}, self-check: the site's model fits again"))
        self._option_said = now
        self._option_warning = "; ".join(
            f"{name}: {r}" for name, r in zip(_OPTIONS, now, strict=True) if r)

    def _publish(
        self,
        stamp: int,
        landmarks: tuple[LandmarkObservation, ...],
        status: CompanionStatus,
        now_ns: int,
        features: tuple[float, ...] | None,
    ) -> Published:
        self._pose_rate.tick(now_ns)
        self._status_seq += 1
        c = self._counters
        status = msgspec.structs.replace(
            status,
            seq=self._status_seq,
            edge_alive=self._edge_token,
            seq_gaps=c["seq_gaps"],
            decode_errors=c["decode_errors"],
            out_of_order=c["out_of_order"],
            clock_offset_ms=self._clock.offset_ms,
            clock_ok=self._clock.ok,
            range_rate_hz=self._range_rate.hz(now_ns),
            pose_rate_hz=self._pose_rate.hz(now_ns),
            pose_clock_offset_ms=self._pose_clock.offset_ms,
            bridge=self.bridge_text,
            site_warning=self._site_warning,
            unknown_ids=(tuple(sorted(self._unknown_ids)) if self._warning_kind == "ids"
                         else ()),
            odometry_scale=self.odometry_scale,
            odometry_segments=len(self.relay.estimator.segments) if self.relay else 0,
            **self._check_fields(),
        )
        key = str(status.reason) if status.reason is not None else "landmark"
        self._reasons[key] = self._reasons.get(key, 0) + 1
        c["cycles"] += 1
        c["landmark_lists"] += 1
        if landmarks:
            c["nonempty_lists"] += 1
        self.last_status = status
        return Published(stamp, self.frame, landmarks, status, features)


def first_published(outputs: list[Output]) -> Published | None:
    """The ``Published`` among ``outputs``, if any (a call publishes at most one)."""
    for o in outputs:
        if isinstance(o, Published):
            return o
    return None


__all__ = [
    "COUNTERS", "ClockOffset", "CompanionLoop", "Notice", "Output", "Published",
    "first_published", "wants_odometry",
]
