"""The companion's Zenoh/thread shell around ``companion.core.loop.CompanionLoop``.

``CompanionApp(session, site, config)`` subscribes to the edge's range records
(``shared.keys.ranges``), liveliness token (``shared.keys.edge_alive``, with history) and
health records (``shared.keys.health``: frames and parse errors, for the loop's
site-mistake rule), receives Cartographer's pose from ``/tf`` or ``tracked_pose`` through
the bridge mapping (``companion.ros.bridge``, decoded by ``companion.ros.poses.PoseFeed``),
feeds everything to the loop with the wall clock at arrival, and publishes what the loop
returns: the LandmarkList (CDR, every cycle) and the
``CompanionStatus`` (``shared.keys.status``), and at ``site.companion.markers_hz`` the
RViz/Foxglove MarkerArray (``companion.ros.markers.MarkerStream``) on the bridge's
``uwb_carto/markers`` topic. Every rule (rate gate, degraded mode, gap
and clock accounting, the status record) is the loop's; see ``companion.core.loop``.

Odometry relay (``fusion.odometry_scale = "estimate"``, not in ``baseline`` mode): the app
also subscribes to the robot's raw ``nav_msgs/Odometry`` (``BridgeConfig.odom_in_topic``)
and publishes each message relayed through ``CompanionLoop.on_odometry`` on
``BridgeConfig.odom_out_topic`` (``companion.ros.odometry.relay_odometry``), counting
``odom_relayed``; a message that does not decode or has a non-finite pose is counted
(``odom_errors``), logged, and not published.

Wall fit (``fusion.across = "walls"``, not in ``baseline`` mode): the app also subscribes
to the robot's ``sensor_msgs/LaserScan`` (``BridgeConfig.scan_topic``) and hands each
scan, as tracking-frame points (``companion.ros.scan.feed_scan`` with
``robot.lidar_pose``), to ``CompanionLoop.on_scan``, counting ``scans``; a scan that does
not decode is counted (``scan_errors``), logged, and dropped. Only the newest scan waits
for the worker: one arriving while another is still pending replaces it, and one that
finds the queue full is dropped (both counted, ``scan_drops``), so scans never take more
than one queue place from the ranges and the pose, and never block a Zenoh thread.

Robot inputs (``companion.ros.inputwatch.StampWatch``, one per stream): an odometry
message or a scan whose header stamp is not after the last one's, on an unchanged clock,
was overtaken on the way: it is refused and counted (``odom_out_of_order``,
``scan_out_of_order``); a step of the robot's clock (arrival minus stamp moving by more
than a second) is accepted and counted (``clock_steps``). With the relay on, odometry
silent for ``companion.odom_timeout_s`` after its first message makes every cycle
publish an empty list with reason ``odom_stale`` (counted, ``odom_stale_cycles``) until it
flows again: Cartographer, remapped to the relay, is getting no odometry either.

Resuming after a restart (``companion.resume_timeout_s`` > 0): ``start`` first asks the
robot's edge for the state the last companion left (``resume``; ``shared.keys.resume_state``,
kept by the edge daemon) and hands it to ``CompanionLoop.restore``, so the odometry relay
goes on from the last relayed pose with the scale estimate it had (the odometry
Cartographer takes does not jump) and the fusion from its zone, side and range bias; with
none (or one too old, or another robot's) it starts fresh and says so. The worker
publishes the loop's ``ResumeState`` about once a second (``RESUME_PERIOD_NS``) and ``stop``
once more at the end (``resume_published``; a state that does not decode: ``resume_bad``).

Threading: Zenoh callbacks only enqueue (bytes, arrival time); one worker thread decodes,
runs the loop and publishes, so the loop needs no lock. A queue half full sheds arriving
poses (``/tf``, ``tracked_pose``; counted, ``pose_shed``), keeping the other half for
the range records, the odometry and the rest; a full queue drops the newest
item and counts it (``queue_drops``); an exception while handling one message is logged
and counted (``cycle_errors``), never fatal.

Public API: ``AppConfig``, ``CompanionApp`` (``start()``, ``stop()``, ``resume()``,
``publish_resume_state()``, ``counters()``,
``last_status``), ``run_companion``, ``watch_status``, ``status_table``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Final

import msgspec

from companion.core.loop import CompanionLoop, Notice, Output, Published
from companion.errors import CompanionError
from companion.ros.bridge import BridgeConfig, ZenohBridge
from companion.ros.inputwatch import StampWatch, header_stamp_ns
from companion.ros.markers import MarkerStream
from companion.ros.messages import RosCodec, get_codec
from companion.ros.odometry import relay_odometry
from companion.ros.poses import PoseFeed
from companion.ros.scan import feed_scan
from shared import keys
from shared.config import SiteConfig
from shared.errors import RecordError
from shared.records import (
    CompanionStatus,
    Reason,
    ResumeState,
    decode_health,
    decode_range_update,
    decode_resume_state,
)
from shared.records import encode as encode_record

if TYPE_CHECKING:
    import zenoh

    from companion.core.predictor import DriftPredictor
    from companion.recording.record import BagRecorder

log = logging.getLogger(__name__)

_STOP: Final = object()
RESUME_PERIOD_NS: Final = 1_000_000_000
"""Period of the ``ResumeState`` publication (companion clock)."""


class AppConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Who the companion is on the network (its rules are ``site.companion``).

    Attributes:
        robot: Robot id (the ``<robot>`` chunk of the project's keys).
        bridge: The ROS ↔ Zenoh mapping.
    """

    robot: str = "robot1"
    bridge: BridgeConfig = msgspec.field(default_factory=BridgeConfig)


class CompanionApp:
    """The running companion (see the module docstring).

    Args:
        session: An open Zenoh session (the app does not close it).
        site: Site configuration (``site.companion``: mode, frames, rates, timeouts).
        config: Robot id and bridge mapping.
        predictor: Drift predictor for ``ai`` mode (None: ai_boost 1.0, said in status).
        recorder: Optional bag recorder; called from the worker thread only.
        codec: CDR codec; default the cached one of ``config.bridge.distro``.
        clock: The companion's clock (ns): arrival times, timeouts; also the log time
            of a recording, so a replay sees the same clock.
    """

    def __init__(
        self,
        session: zenoh.Session,
        site: SiteConfig,
        config: AppConfig | None = None,
        predictor: DriftPredictor | None = None,
        recorder: BagRecorder | None = None,
        codec: RosCodec | None = None,
        clock: Callable[[], int] = time.time_ns,
    ) -> None:
        config = config or AppConfig()
        keys.check_robot(config.robot)
        self.site = site
        self.config = config
        self._session = session
        self._codec = codec or get_codec(config.bridge.distro)
        self._clock = clock
        self.recorder = recorder
        """Optional bag recorder (set before ``start``); written by the worker only."""
        self.loop = CompanionLoop(site, predictor)
        self.poses = PoseFeed(self.loop, self._codec)
        """Decodes Cartographer's pose messages for the loop (and keeps the TF buffer)."""
        self._idle_s = 1.0 / site.companion.max_rate_hz
        self._q: queue.Queue[Any] = queue.Queue(maxsize=site.companion.queue_size)
        self._worker: threading.Thread | None = None
        self._handles: list[Any] = []
        self._token: Any = None
        self._bridge: ZenohBridge | None = None
        self._status_pub: Any = None
        self._lock = threading.Lock()  # guards the shell's counters read by other threads
        self._counters = {"queue_drops": 0, "cycle_errors": 0, "odom_relayed": 0,
                          "odom_errors": 0, "scans": 0, "scan_errors": 0, "scan_drops": 0,
                          "odom_out_of_order": 0, "scan_out_of_order": 0, "clock_steps": 0,
                          "odom_stale_cycles": 0, "pose_shed": 0, "resume_bad": 0,
                          "resume_published": 0}
        self._resume_pub: Any = None
        self._resume_at = 0  # companion clock of the last resume state published (worker)
        self._resumed = False
        self._shed_at = max(1, site.companion.queue_size // 2)
        cc0 = site.companion
        self._odom_watch = StampWatch(round(cc0.odom_timeout_s * 1e9))
        self._scan_watch = StampWatch(round(cc0.odom_timeout_s * 1e9))
        self._odom_stale = False  # the last cycle said odom_stale (worker only)
        self._published: CompanionStatus | None = None  # the last status published
        self._scan_pending: bytes | None = None  # the newest scan not yet handled (_lock)
        self._scan_said = False  # the first good scan was logged (worker only)
        self._scale_said = 1.0  # the odometry scale last logged (worker only)
        self._last_now = 0
        cc = site.companion
        self.markers: MarkerStream | None = (
            MarkerStream(site, self._codec, cc.markers_hz, cc.map_frame)
            if cc.markers_hz > 0 else None)
        """The RViz/Foxglove picture (``site.companion.markers_hz``; None when off)."""

    @property
    def last_status(self) -> CompanionStatus | None:
        """The last status record published."""
        return self._published or self.loop.last_status

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Resume (``resume``); declare the subscriptions, bridge and tokens; start the worker."""
        s = self._session
        robot = self.config.robot
        # Before any subscription: no odometry is relayed before the relay knows where the
        # last companion left it.
        self.resume()
        self._resume_pub = s.declare_publisher(keys.resume_state(robot))
        self._worker = threading.Thread(target=self._run, name="uwb-carto-worker", daemon=True)
        self._worker.start()
        self._status_pub = s.declare_publisher(keys.status(robot))
        self._handles.append(
            s.declare_subscriber(keys.ranges(robot), lambda smp: self._enqueue("ranges", smp))
        )
        self._handles.append(
            s.liveliness().declare_subscriber(
                keys.edge_alive(robot), lambda smp: self._enqueue("alive", smp), history=True
            )
        )
        # The edge's health counts the frames it parses: with no range record coming, it
        # tells a tag whose anchor groups are all unreadable from a silent one.
        self._handles.append(
            s.declare_subscriber(keys.health(robot), lambda smp: self._enqueue("health", smp))
        )
        on_tf = on_tp = None
        if self.site.companion.pose_source == "tf":
            on_tf = self._raw_handler("tf")
        else:
            on_tp = self._raw_handler("pose")
        # Odometry goes through the worker's queue like /tf, so the loop (whose relay
        # the fusion cycles feed) stays single-threaded.
        on_od = self._raw_handler("odom") if self.loop.relay is not None else None
        # Scans too (the wall fit reads the fusion's latest pose), through the one slot.
        on_sc = self._on_scan if self.loop.wants_scans else None
        self._bridge = ZenohBridge(s, self.config.bridge, self._codec, on_tf=on_tf,
                                   on_tracked_pose=on_tp, markers=self.markers is not None,
                                   on_odometry=on_od, on_scan=on_sc)
        self._bridge.start(self.site.companion.discover_timeout_s)
        self._token = s.liveliness().declare_token(keys.companion_alive(robot))
        log.info(
            "companion %s: mode %s, pose from %s, %s", robot, self.loop.mode,
            self.site.companion.pose_source, self._bridge.status_text,
        )
        if on_od is not None:
            p = self._bridge.plan
            log.info("companion %s: odometry relay %r -> %r", robot, p.odom_in_key,
                     p.odom_out_key)
        if on_sc is not None:
            log.info("companion %s: across from the walls, scans on %r, lidar_pose %s", robot,
                     self._bridge.plan.scan_key, self.site.robot.lidar_pose)

    def resume(self) -> ResumeState | None:
        """Ask the robot's edge for the last companion's state and go on from it.

        Queries ``shared.keys.resume_state`` (answered by the edge daemon,
        ``edge.resume``) again every 0.1 s until the edge answers or
        ``companion.resume_timeout_s`` passes (the edge's link may come a moment after this
        session opens: with peers, the edge reconnecting to this companion's endpoint;
        landmarks wait for that link anyway), then hands the newest valid state to
        ``CompanionLoop.restore``, which takes it or says why not. No state (the edge's
        error reply says it has none), none valid, or no answer: the companion starts
        fresh and says so. Called by ``start``; a state that does not decode is counted
        (``resume_bad``) and logged, never fatal.

        Returns:
            The state taken, None when none was.
        """
        robot = self.config.robot
        timeout = self.site.companion.resume_timeout_s
        if self._resumed:
            return None
        self._resumed = True
        if timeout <= 0:
            log.info("companion %s: companion.resume_timeout_s = 0: not asking for a resume "
                     "state, starting fresh", robot)
            return None
        key = keys.resume_state(robot)
        deadline = time.monotonic() + timeout
        best: ResumeState | None = None
        bad: list[str] = []
        empty = False
        while best is None and not empty:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                replies = list(self._session.get(key, timeout=max(0.05, left)))
            except Exception as err:  # a closing session: start fresh
                log.warning("companion %s: resume state query failed: %s", robot, err)
                break
            for reply in replies:
                ok = reply.ok
                if ok is None:  # the edge answered that it has none
                    empty = True
                    continue
                try:
                    st = decode_resume_state(ok.payload.to_bytes())
                except RecordError as err:
                    self._count("resume_bad")
                    bad.append(str(err))
                    continue
                if best is None or st.stamp_ns > best.stamp_ns:
                    best = st
            if best is None and not bad and not empty:
                time.sleep(min(0.1, max(0.0, deadline - time.monotonic())))
            elif best is None:
                break
        for why in bad[:3]:
            log.warning("companion %s: resume state dropped: %s", robot, why)
        if best is None:
            if empty:
                log.info("companion %s: the edge has no resume state (%s): starting fresh",
                         robot, key)
            else:
                log.info("companion %s: no resume state from the edge within %.1f s (%s): "
                         "starting fresh", robot, timeout, key)
            return None
        notice = self.loop.restore(best, robot, self._clock())
        self._emit([notice], self._clock())
        return best if notice.level == "info" else None

    def publish_resume_state(self) -> None:
        """Publish the loop's ``ResumeState`` now (the worker, about 1 Hz; ``stop``, once)."""
        pub = self._resume_pub
        if pub is None:
            return
        try:
            pub.put(encode_record(self.loop.resume_state(self.config.robot, self._clock())))
            self._count("resume_published")
        except Exception as err:
            log.warning("resume state publication failed: %s", err)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Undeclare everything and stop the worker (the session stays open)."""
        for h in self._handles:
            with contextlib.suppress(Exception):
                h.undeclare()
        self._handles.clear()
        # The worker stops before the bridge closes, so no cycle publishes on a closed
        # bridge; samples still arriving meanwhile queue up behind the stop marker.
        if self._worker is not None:
            # The stop marker must get through even when the queue is full.
            while True:
                try:
                    self._q.put(_STOP, timeout=0.1)
                    break
                except queue.Full:
                    with contextlib.suppress(queue.Empty):
                        self._q.get_nowait()
            self._worker.join(timeout_s)
            if not self._worker.is_alive():  # the loop is ours again: its last state
                self.publish_resume_state()
            self._worker = None
        if self._bridge is not None:
            self._bridge.close()
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()
            self._token = None
        if self._status_pub is not None:
            with contextlib.suppress(Exception):
                self._status_pub.undeclare()
            self._status_pub = None
        if self._resume_pub is not None:
            with contextlib.suppress(Exception):
                self._resume_pub.undeclare()
            self._resume_pub = None

    def counters(self) -> dict[str, int]:
        """The loop's counters, the shell's and the wall fixes (safe from any thread)."""
        with self._lock:
            return {**self.loop.counters(), **self._counters,
                    "wall_fixes": self.loop.fusion.wall_fixes}

    @property
    def bridge(self) -> ZenohBridge | None:
        """The bridge (after ``start``)."""
        return self._bridge

    # ------------------------------------------------------------ zenoh threads
    def _count(self, name: str) -> None:
        with self._lock:
            self._counters[name] += 1

    def _put(self, item: tuple[str, Any, int]) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self._count("queue_drops")

    def _enqueue(self, kind: str, sample: Any) -> None:
        if kind == "alive":
            import zenoh

            payload: Any = sample.kind == zenoh.SampleKind.PUT
        else:
            payload = sample.payload.to_bytes()
        self._put((kind, payload, self._clock()))

    def _raw_handler(self, kind: str) -> Callable[[bytes], None]:
        if kind in ("tf", "pose"):
            def on_pose(data: bytes) -> None:
                # A worker behind (a starved CPU, a burst of late records after a congested
                # link) sheds poses before anything else: the loop cycles at max_rate_hz on
                # a 20-200 Hz pose stream, so the next pose serves as well, while a range
                # record dropped is a gap.
                if self._q.qsize() >= self._shed_at:
                    self._count("pose_shed")
                    return
                self._put((kind, data, self._clock()))

            return on_pose

        def handler(data: bytes) -> None:
            self._put((kind, data, self._clock()))

        return handler

    def _on_scan(self, data: bytes) -> None:
        # Only the newest scan matters to the wall fit, and a scan is large: keep one
        # pending, and put a marker on the queue only when there was none, so 40 Hz of
        # scans behind a slow worker cost one queue place and one scan of memory.
        now = self._clock()
        try:
            stamp = header_stamp_ns(data)
        except CompanionError:
            stamp = None  # feed_scan says why, on the worker
        with self._lock:
            # Order is judged here, at arrival, not on the worker: a scan overtaken on the
            # way would otherwise replace the newer one waiting in the slot.
            if stamp is not None:
                verdict = self._scan_watch.on_message(stamp, now)
                if verdict == "out_of_order":
                    self._counters["scan_out_of_order"] += 1
                    return
                if verdict == "clock_step":
                    self._counters["clock_steps"] += 1
            replaced = self._scan_pending is not None
            if replaced:
                self._counters["scan_drops"] += 1
            self._scan_pending = data
        if replaced:
            return
        try:
            self._q.put_nowait(("scan", None, now))
        except queue.Full:
            with self._lock:
                self._scan_pending = None
                self._counters["scan_drops"] += 1

    # ------------------------------------------------------------------- worker
    def _run(self) -> None:
        while True:
            try:
                item = self._q.get(timeout=self._idle_s)
            except queue.Empty:
                item = ("idle", None, self._clock())
            if item is _STOP:
                return
            kind, payload, now = item
            # Strictly increasing in handling order: two Zenoh threads may stamp and
            # enqueue in opposite orders, and a replay feeds the bag in log-time order,
            # so the clock the loop sees (and the recording logs) must follow the queue.
            now = self._last_now = max(now, self._last_now + 1)
            b = self._bridge
            if b is not None:  # the rmw_zenoh hash source can change after start
                self.loop.bridge_text = (b.config.kind if b.config.kind == "ros2dds"
                                         else f"rmw_zenoh hash={b.hash_source}")
            try:
                self._emit(self._handle(kind, payload, now), now)
            except Exception:  # the daemon must survive anything one message does
                self._count("cycle_errors")
                log.exception("companion: error handling a %s message", kind)
            if now - self._resume_at >= RESUME_PERIOD_NS:
                self._resume_at = now
                self.publish_resume_state()

    def _handle(self, kind: str, payload: Any, now: int) -> list[Output]:
        loop, rec = self.loop, self.recorder
        if kind == "ranges":
            try:
                update = decode_range_update(payload)
            except RecordError as err:
                return loop.on_decode_error(str(err))
            if rec is not None:
                rec.write_ranges(now, update)
            return loop.on_ranges(update, now)
        if kind == "alive":
            return loop.on_alive(bool(payload), now)
        if kind == "health":
            try:
                health = decode_health(payload)
            except RecordError:
                return []  # the health record is advisory; a bad one changes nothing
            return loop.on_health(health, now)
        if kind == "tf":
            if rec is not None:
                rec.write_tf(now, payload)
            return self.poses.on_tf(payload, now)
        if kind == "pose":
            if rec is not None:
                rec.write_tracked_pose(now, payload)
            return self.poses.on_tracked_pose(payload, now)
        if kind == "odom":
            return self._relay_odometry(payload, now)
        if kind == "scan":
            return self._feed_scan(now)
        return loop.tick(now)

    def _dropped(self, counter: str, what: str, err: Exception) -> list[Output]:
        """Count one dropped message; a notice for the first few, then one in a hundred.

        A robot or LiDAR sending garbage at 40–50 Hz must not flood the log (the counter
        has them all).
        """
        with self._lock:
            self._counters[counter] += 1
            n = self._counters[counter]
        if n <= 5 or n % 100 == 0:
            return [Notice("warning", f"{what} dropped (#{n}): {err}")]
        return []

    def _in_order(self, watch: StampWatch, data: bytes, now: int, what: str,
                  counter: str, errors: str) -> list[Output] | None:
        """None when the message may go on; else the outputs of refusing it."""
        try:
            verdict = watch.on_message(header_stamp_ns(data), now)
        except CompanionError as err:
            return self._dropped(errors, what, err)
        if verdict == "out_of_order":
            return self._dropped(counter, what, CompanionError(
                "its stamp is not after the last one's (overtaken on the way)"))
        if verdict == "clock_step":  # accepted: the stream goes on on its new clock
            self._count("clock_steps")
            log.warning("the robot's clock stepped (seen on the %s stamps)", what)
        return None

    def _feed_scan(self, now: int) -> list[Output]:
        with self._lock:
            data, self._scan_pending = self._scan_pending, None
        if data is None:
            return []
        if self.recorder is not None:  # as received, so a replay sees what the fit saw
            self.recorder.write_scan(now, data)
        try:
            n = feed_scan(self._codec, data, self.loop, self.site.robot.lidar_pose)
        except CompanionError as err:
            return self._dropped("scan_errors", "LiDAR scan", err)
        self._count("scans")
        if not self._scan_said:
            self._scan_said = True
            return [Notice("info", f"across from the walls: first scan, {n} returns")]
        return []

    def _relay_odometry(self, payload: bytes, now: int) -> list[Output]:
        rec = self.recorder
        if rec is not None:
            rec.write_odometry(now, payload)
        refused = self._in_order(self._odom_watch, payload, now, "odometry message",
                                 "odom_out_of_order", "odom_errors")
        if refused is not None:
            return refused
        try:
            cdr = relay_odometry(self._codec, payload, self.loop)
        except CompanionError as err:
            return self._dropped("odom_errors", "odometry message", err)
        if self._bridge is not None:
            self._bridge.publish_odometry(cdr)
        if rec is not None:
            rec.write_odometry_scaled(now, cdr)
        self._count("odom_relayed")
        scale = self.loop.odometry_scale
        if abs(scale - self._scale_said) > 0.005:
            self._scale_said = scale
            return [Notice("info", f"odometry relay: distance scale now {scale:.4f}")]
        return []

    def _odom_gate(self, o: Published, now: int) -> Published:
        """``o``, or its empty ``odom_stale`` version while the relayed odometry is silent."""
        stale = self.loop.relay is not None and self._odom_watch.stale(now)
        if stale != self._odom_stale:
            self._odom_stale = stale
            if stale:
                log.warning("no wheel odometry for %.2f s (odom_stale): publishing empty "
                            "landmark lists", self._odom_watch.age_ns(now) / 1e9)
            else:
                log.info("wheel odometry flowing again: landmarks resume")
        if not stale or self.loop.mode == "baseline":
            return o
        self._count("odom_stale_cycles")
        status = msgspec.structs.replace(o.status, reason=Reason.ODOM_STALE.value, anchor=None,
                                         weight=0.0, factors=None, landmarks=0)
        return msgspec.structs.replace(o, landmarks=(), status=status)

    def _emit(self, outputs: list[Output], now: int) -> None:
        for o in outputs:
            if isinstance(o, Notice):
                (log.warning if o.level == "warning" else log.info)("%s", o.text)
                continue
            o = self._odom_gate(o, now)
            self._published = o.status
            cdr = self._codec.encode_landmark_list(o.stamp_ns, o.frame, o.landmarks)
            if self._bridge is not None:
                self._bridge.publish_landmarks(cdr)
            if self._status_pub is not None:
                try:
                    self._status_pub.put(encode_record(o.status))
                except Exception as err:
                    log.warning("status publication failed: %s", err)
            if self.recorder is not None:
                now = self._clock()
                self.recorder.write_landmarks(now, cdr)
                self.recorder.write_status(now, o.status)
            if self.markers is not None:
                self._publish_markers(self.markers, o)

    def _publish_markers(self, markers: MarkerStream, o: Published) -> None:
        yaw = None
        with contextlib.suppress(CompanionError):  # tracked_pose, or no /tf yet
            yaw = self.poses.tf.lookup(o.stamp_ns).yaw
        mk = markers.on_cycle(o.status, o.landmarks, yaw)
        if mk is None:
            return
        if self._bridge is not None:
            self._bridge.publish_markers(mk)
        if self.recorder is not None:
            self.recorder.write_markers(self._clock(), mk)


__all__ = ["AppConfig", "CompanionApp", "run_companion", "status_table", "watch_status"]


# --------------------------------------------------------------------- runners (CLI)
def run_companion(
    session: zenoh.Session,
    site: SiteConfig,
    config: AppConfig,
    stop: threading.Event,
    model: str | None = None,
    record: str | None = None,
    duration_s: float | None = None,
    warnings: list[str] | None = None,
) -> dict[str, int]:
    """Run the app until ``stop`` is set (or ``duration_s`` passes); return its counters.

    ``warnings``, when given, receives the run's summary warnings
    (``companion.core.loop.CompanionLoop.summary_warnings``: no landmark in the whole run, site
    mistakes), which are also logged at the end.

    Raises:
        ModelError: ``model`` names a file that does not exist, or an unusable model.
    """
    from companion.predictor import load_predictor

    # Everything that can refuse the configuration comes before the bag is created, so
    # a bad option leaves no half-written bag behind.
    predictor = load_predictor(site.fusion, model) if site.companion.mode == "ai" else None
    app = CompanionApp(session, site, config, predictor=predictor)
    if record:
        from companion.recording.record import BagRecorder

        app.recorder = BagRecorder(record, get_codec(config.bridge.distro))
    try:
        app.start()
        stop.wait(duration_s)
    finally:
        app.stop()
        if app.recorder is not None:
            app.recorder.close()
            log.info("recorded %s: %s", app.recorder.path, dict(app.recorder.counts))
    said = app.loop.summary_warnings()
    for w in said:
        log.warning("run summary: %s", w)
    if warnings is not None:
        warnings.extend(said)
    return app.counters()


def status_table(st: CompanionStatus, robot: str, age_s: float | None = None) -> Any:
    """A rich ``Table`` of one status record (zone, anchor, drift, weights, rates...)."""
    from rich.table import Table

    def f(v: float, unit: str = "", nd: int = 2) -> str:
        return "–" if not math.isfinite(v) else f"{v:.{nd}f}{unit}"

    t = Table(title=f"uwb-carto {robot}: {st.mode}", show_header=False, expand=False)
    t.add_column("field", style="bold")
    t.add_column("value")
    state = "[green]landmark[/green]" if st.landmarks else f"[yellow]{st.reason}[/yellow]"
    t.add_row("cycle", f"#{st.seq}  {state}")
    t.add_row("zone / anchor", f"{st.zone or '–'} / {st.anchor or '–'}"
              + ("  (turnaround)" if st.turnaround else ""))
    t.add_row("pose", f"x {f(st.x, ' m')}  y {f(st.y, ' m')} (site)  "
              f"map x {f(st.map_x, ' m')}  y {f(st.map_y, ' m')}")
    if st.frame_check:
        fc = "[red]MISMATCH[/red]" if st.frame_check == "mismatch" else st.frame_check
        t.add_row("start pose", f"{fc}  residual {f(st.frame_residual_m, ' m')}")
    if st.site_warning:
        t.add_row("site", f"[red]{st.site_warning}[/red]")
    t.add_row("drift", f"{f(st.drift_m, ' m', 3)}  velocity {f(st.drift_velocity_mps, ' m/s', 3)}")
    t.add_row("range", f"horizontal {f(st.horizontal_range_m, ' m')}  age {st.range_age_ms} ms")
    if st.odometry_segments or st.odometry_scale != 1.0:
        t.add_row("odometry", f"scale {st.odometry_scale:.4f} from {st.odometry_segments} "
                  f"segments (relayed; check {st.scale_check or '–'})")
    if st.walls_check:
        t.add_row("walls", f"{st.walls_check}  offset at the last pass "
                  f"{f(st.walls_offset_m, ' m')}")
    if st.option_warning:
        t.add_row("options", f"[yellow]{st.option_warning}[/yellow]")
    t.add_row("weight", f(st.weight, "", 3))
    if st.factors is not None:
        fa = st.factors
        t.add_row(
            "factors",
            f"base {fa.base:.2f} conf {fa.confidence:.2f} drift {fa.drift:.2f} "
            f"dist {fa.distance:.2f} trans {fa.transition:.2f} ai {fa.ai_boost:.2f}",
        )
    t.add_row("ai", st.ai_source)
    t.add_row("rates", f"ranges {st.range_rate_hz:.1f} Hz  cycles {st.pose_rate_hz:.1f} Hz")
    edge = "[green]alive[/green]" if st.edge_alive else "[red]no token[/red]"
    t.add_row("edge", f"{edge}  gaps {st.seq_gaps}  decode errors {st.decode_errors}")
    clock = "ok" if st.clock_ok else "[red]OFF[/red]"
    t.add_row("clock offset", f"edge {st.clock_offset_ms:.0f} ms ({clock}), "
              f"Cartographer {st.pose_clock_offset_ms:.0f} ms")
    t.add_row("zones", f"switches {st.anchor_switches}  glitches {st.zone_glitches}  "
              f"since switch {st.cycles_since_switch}")
    t.add_row("bridge", st.bridge or "–")
    if age_s is not None:
        t.add_row("last record", f"{age_s:.1f} s ago")
    return t


def watch_status(
    session: zenoh.Session,
    robot: str,
    stop: threading.Event,
    once: bool = False,
    timeout_s: float | None = None,
) -> CompanionStatus | None:
    """Show the companion's status records live in the terminal (rich).

    Args:
        session: Open Zenoh session.
        robot: Robot id.
        stop: Set to end the view (checked at least every 0.1 s, also while waiting).
        once: Print the first record received and return it.
        timeout_s: Give up after this long without a record (None: wait forever).

    Returns:
        The last status seen, or None.
    """
    from rich.console import Console
    from rich.live import Live

    from shared.records import decode_status

    latest: list[tuple[float, CompanionStatus]] = []
    got = threading.Event()
    bad = [0]

    def cb(sample: Any) -> None:
        try:
            st = decode_status(sample.payload.to_bytes())
        except RecordError:
            bad[0] += 1
            return
        latest[:] = [(time.monotonic(), st)]
        got.set()

    sub: Any = session.declare_subscriber(keys.status(robot), cb)
    console = Console()
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    try:
        # Poll both events: a wait on ``got`` alone would ignore Ctrl-C/SIGTERM (``stop``)
        # until a companion shows up.
        while not got.wait(0.1):
            if stop.is_set():
                return None
            if deadline is not None and time.monotonic() >= deadline:
                console.print(f"no status record from robot {robot!r} on {keys.status(robot)}")
                return None
        if once:
            console.print(status_table(latest[0][1], robot))
            return latest[0][1]
        with Live(console=console, refresh_per_second=4) as live:
            while not stop.is_set():
                t, st = latest[0]
                live.update(status_table(st, robot, time.monotonic() - t))
                stop.wait(0.25)
        return latest[0][1]
    finally:
        sub.undeclare()
