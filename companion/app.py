"""The companion's Zenoh I/O shell: edge ranges + Cartographer pose in, LandmarkLists out.

``CompanionApp(session, site, config)`` wires everything around the pure
``companion.fusion.FusionCycle``:

* subscribes to the edge's range records (``shared.keys.ranges``); records that fail to
  decode are counted (``decode_errors``), never fatal; sequence gaps are counted
  (``seq_gaps``), a restarted sequence is counted as an edge restart, not a gap;
* watches the edge's liveliness token (``shared.keys.edge_alive``, with history);
* receives Cartographer's pose from ``/tf`` (``companion.ros.tf.TfBuffer``) or from
  ``tracked_pose``, through the bridge mapping (``companion.ros.bridge``);
* runs one fusion cycle per pose update, at most ``max_rate_hz`` by pose stamps
  (Cartographer publishes /tf at up to 200 Hz; the paper's cycle is 20 Hz);
* publishes the LandmarkList **every cycle**, empty when degraded, and a
  ``CompanionStatus`` on ``shared.keys.status``;
* degrades to empty lists when the edge's token goes (``edge_lost``) or no range record
  arrived for ``edge_timeout_s`` (``edge_stale``), and recovers by itself when data
  flows again;
* estimates the edge→companion clock offset (minimum of arrival time minus record stamp
  over a recent window) and flags it when beyond ``clock_tolerance_ms``.

Threading: Zenoh callbacks only enqueue (bytes, arrival time); one worker thread does
all decoding, fusion and publishing, so the fusion state needs no lock. A full queue
drops the newest item and counts it (``queue_drops``).

Public API: ``AppConfig``, ``CompanionApp`` (``start()``, ``stop()``, ``counters()``,
``last_status``), ``ClockOffset``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Final, Literal

import msgspec

from companion.errors import CompanionError
from companion.fusion import FusionCycle, LandmarkObservation, Mode, Pose2D
from companion.ros.bridge import BridgeConfig, ZenohBridge
from companion.ros.messages import RosCodec, get_codec
from companion.ros.tf import TfBuffer, pose_from_tracked_pose
from shared import keys
from shared.config import SiteConfig
from shared.errors import RecordError
from shared.records import SCHEMA_VERSION, CompanionStatus, decode_range_update
from shared.records import encode as encode_record

if TYPE_CHECKING:
    import zenoh

    from companion.predictor import DriftPredictor
    from companion.record import BagRecorder

log = logging.getLogger(__name__)

_STOP: Final = object()


class AppConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How the companion app runs.

    Attributes:
        robot: Robot id (the ``<robot>`` chunk of the project's keys).
        mode: Fusion mode: ``baseline``, ``uwb`` or ``ai``.
        bridge: The ROS ↔ Zenoh mapping.
        pose_source: ``tf`` (compose map→odom→base) or ``tracked_pose``.
        map_frame: Cartographer's map frame.
        odom_frame: The odom frame, or "" when Cartographer publishes map→base directly.
        base_frame: The robot frame to localise; None = ``site.fusion.tracking_frame``.
        max_rate_hz: Upper bound of fusion cycles per second (by pose stamps).
        edge_timeout_s: No range record for this long (arrival time) = ``edge_stale``.
        clock_tolerance_ms: Clock offset beyond which the status flags the clocks.
        clock_window: Records in the clock-offset window.
        discover_timeout_s: rmw_zenoh: how long to wait for Cartographer's tokens at start.
        queue_size: Hand-off queue length between Zenoh threads and the worker.
        pose_timeout_s: No pose for this long (arrival time) after the first one = the
            pose source stalled: empty lists with reason ``pose_stale`` at ``max_rate_hz``.
    """

    robot: str = "robot1"
    mode: Mode = "uwb"
    bridge: BridgeConfig = msgspec.field(default_factory=BridgeConfig)
    pose_source: Literal["tf", "tracked_pose"] = "tf"
    map_frame: str = "map"
    odom_frame: str = "odom"
    base_frame: str | None = None
    max_rate_hz: float = 20.0
    edge_timeout_s: float = 0.3
    clock_tolerance_ms: float = 200.0
    clock_window: int = 50
    discover_timeout_s: float = 1.0
    queue_size: int = 2000
    pose_timeout_s: float = 0.5


class ClockOffset:
    """Companion-minus-edge clock offset from arrival times and record stamps.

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
    """Events per second over the last ``span_s`` (by the caller's clock)."""

    def __init__(self, span_s: float = 2.0) -> None:
        self._t: deque[float] = deque()
        self._span = span_s

    def tick(self, now: float) -> None:
        self._t.append(now)
        self._trim(now)

    def _trim(self, now: float) -> None:
        while self._t and now - self._t[0] > self._span:
            self._t.popleft()

    def hz(self, now: float) -> float:
        self._trim(now)
        if len(self._t) < 2:
            return 0.0
        dt = self._t[-1] - self._t[0]
        return (len(self._t) - 1) / dt if dt > 0 else 0.0


class CompanionApp:
    """The running companion (see the module docstring).

    Args:
        session: An open Zenoh session (the app does not close it).
        site: Site configuration.
        config: App configuration.
        predictor: Drift predictor for ``ai`` mode (None: ai_boost 1.0, said in status).
        recorder: Optional bag recorder; called from the worker thread only.
        codec: CDR codec; default the cached one of ``config.bridge.distro``.
        wall_ns: Wall clock (ns) used only for arrival times (clock offset).
        monotonic: Monotonic clock (s) used only for the edge timeout and rates.
    """

    def __init__(
        self,
        session: zenoh.Session,
        site: SiteConfig,
        config: AppConfig,
        predictor: DriftPredictor | None = None,
        recorder: BagRecorder | None = None,
        codec: RosCodec | None = None,
        wall_ns: Callable[[], int] = time.time_ns,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        keys.check_robot(config.robot)
        if config.max_rate_hz <= 0 or config.edge_timeout_s <= 0:
            raise CompanionError("max_rate_hz and edge_timeout_s must be > 0")
        self.site = site
        self.config = config
        self._session = session
        self._codec = codec or get_codec(config.bridge.distro)
        self._wall_ns = wall_ns
        self._mono = monotonic
        self.recorder = recorder
        """Optional bag recorder (set before ``start``); written by the worker only."""
        self.fusion = FusionCycle(site, config.mode, predictor)
        self._frame = config.base_frame or site.fusion.tracking_frame
        self.tf = TfBuffer(
            map_frame=config.map_frame,
            odom_frame=config.odom_frame or None,
            base_frame=self._frame,
        )
        self._min_period_ns = round(1e9 / config.max_rate_hz)
        self._q: queue.Queue[Any] = queue.Queue(maxsize=config.queue_size)
        self._worker: threading.Thread | None = None
        self._handles: list[Any] = []
        self._token: Any = None
        self._bridge: ZenohBridge | None = None
        self._status_pub: Any = None
        self._lock = threading.Lock()  # guards the counters read by other threads
        # state touched only by the worker thread
        self._last_seq: int | None = None
        self._last_range_stamp = 0
        self._last_range_mono: float | None = None
        self._edge_token = False
        self._edge_token_seen = False
        self._last_cycle_stamp: int | None = None
        self._last_cycle_mono: float | None = None
        self._next_due_stamp: int | None = None
        self._last_stall_mono = 0.0
        self._status_seq = 0
        self._clock = ClockOffset(config.clock_window, config.clock_tolerance_ms)
        self._clock_flagged = False
        self._pose_clock = ClockOffset(config.clock_window, config.clock_tolerance_ms)
        self._pose_clock_flagged = False
        self._range_rate = _Rate()
        self._pose_rate = _Rate()
        self._degraded: str | None = "edge_stale"
        self._pose_errors_logged = 0
        self._counters: dict[str, int] = {
            "ranges": 0,
            "decode_errors": 0,
            "out_of_order": 0,
            "seq_gaps": 0,
            "edge_restarts": 0,
            "queue_drops": 0,
            "tf_errors": 0,
            "pose_errors": 0,
            "cycles": 0,
            "landmark_lists": 0,
            "nonempty_lists": 0,
            "cycle_errors": 0,
        }
        self.last_status: CompanionStatus | None = None

    # ----------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Declare the subscriptions, the bridge and the tokens; start the worker."""
        s = self._session
        robot = self.config.robot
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
        on_tf = on_tp = None
        if self.config.pose_source == "tf":
            on_tf = self._raw_handler("tf")
        else:
            on_tp = self._raw_handler("pose")
        self._bridge = ZenohBridge(s, self.config.bridge, self._codec, on_tf=on_tf,
                                   on_tracked_pose=on_tp)
        self._bridge.start(self.config.discover_timeout_s)
        self._token = s.liveliness().declare_token(keys.companion_alive(robot))
        log.info(
            "companion %s: mode %s, pose from %s, %s", robot, self.config.mode,
            self.config.pose_source, self._bridge.status_text,
        )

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

    def counters(self) -> dict[str, int]:
        """A copy of the counters (safe from any thread)."""
        with self._lock:
            return dict(self._counters)

    @property
    def bridge(self) -> ZenohBridge | None:
        """The bridge (after ``start``)."""
        return self._bridge

    # ------------------------------------------------------------ zenoh threads
    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counters[name] += n

    def _put(self, item: tuple[str, Any, int, float]) -> None:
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
        self._put((kind, payload, self._wall_ns(), self._mono()))

    def _raw_handler(self, kind: str) -> Callable[[bytes], None]:
        def handler(data: bytes) -> None:
            self._put((kind, data, self._wall_ns(), self._mono()))

        return handler

    # ------------------------------------------------------------------- worker
    def _run(self) -> None:
        while True:
            try:
                item = self._q.get(timeout=self._min_period_ns / 1e9)
            except queue.Empty:
                item = ("idle", None, 0, self._mono())
            if item is _STOP:
                return
            kind, payload, wall, mono = item
            try:
                if kind not in ("tf", "pose"):
                    self._pose_stall_check(mono)
                if kind == "ranges":
                    self._on_ranges(payload, wall, mono)
                elif kind == "alive":
                    self._on_alive(bool(payload))
                elif kind == "tf":
                    self._on_tf(payload, wall, mono)
                elif kind == "pose":
                    self._on_tracked_pose(payload, wall, mono)
            except Exception:  # the daemon must survive anything one message does
                self._count("cycle_errors")
                log.exception("companion: error handling a %s message", kind)

    def _on_alive(self, alive: bool) -> None:
        self._edge_token = alive
        self._edge_token_seen = self._edge_token_seen or alive
        log.info("edge %s: liveliness token %s", self.config.robot,
                 "present" if alive else "gone")

    def _on_ranges(self, data: bytes, wall: int, mono: float) -> None:
        try:
            update = decode_range_update(data)
        except RecordError as err:
            self._count("decode_errors")
            log.warning("range record dropped: %s", err)
            return
        if (self._last_seq is not None and update.seq <= self._last_seq
                and update.stamp_ns <= self._last_range_stamp):
            # Reordered or repeated on the way (older than the last record): rejected and
            # counted; it is not an edge restart (a restarted edge's stamps move on), and
            # taking it would make the next in-order record look like a gap.
            self._count("out_of_order")
            log.warning("range record %d (after %d) is out of order: dropped",
                        update.seq, self._last_seq)
            return
        self._count("ranges")
        if self._last_seq is not None:
            if update.seq > self._last_seq + 1:
                self._count("seq_gaps", update.seq - self._last_seq - 1)
            elif update.seq <= self._last_seq:
                self._count("edge_restarts")
                log.info("edge sequence restarted (%d after %d)", update.seq, self._last_seq)
        self._last_seq = update.seq
        self._last_range_stamp = update.stamp_ns
        self._last_range_mono = mono
        self._range_rate.tick(mono)
        self._clock.add(wall, update.stamp_ns)
        if self._clock.ok != (not self._clock_flagged):
            self._clock_flagged = not self._clock.ok
            if self._clock_flagged:
                log.warning(
                    "edge clock is %.0f ms off the companion's (tolerance %.0f ms): "
                    "synchronise the clocks (chrony/PTP) or ranges look stale",
                    self._clock.offset_ms, self._clock.tolerance_ms,
                )
            else:
                log.info("edge clock offset back within tolerance (%.0f ms)",
                         self._clock.offset_ms)
        self.fusion.on_ranges(update)
        if self.recorder is not None:
            self.recorder.write_ranges(wall, update)

    def _pose_arrival(self, wall: int, stamp: int) -> None:
        self._pose_clock.add(wall, stamp)
        if self._pose_clock.ok == self._pose_clock_flagged:
            self._pose_clock_flagged = not self._pose_clock.ok
            if self._pose_clock_flagged:
                log.warning(
                    "Cartographer's stamps are %.0f ms off the companion clock (tolerance "
                    "%.0f ms): use_sim_time, or clocks not synchronised?",
                    self._pose_clock.offset_ms, self._pose_clock.tolerance_ms,
                )

    def _on_tf(self, data: bytes, wall: int, mono: float) -> None:
        try:
            transforms = self._codec.decode_tf(data)
        except CompanionError as err:
            self._count("tf_errors")
            log.warning("/tf message dropped: %s", err)
            return
        if self.recorder is not None:
            self.recorder.write_tf(self._wall_ns(), data)
        try:
            updated = self.tf.add_all(transforms)
        except CompanionError as err:
            self._count("tf_errors")
            log.warning("/tf: %s", err)
            updated = True
        if not updated:
            return
        stamp = self.tf.latest_stamp()
        if stamp is None:
            return
        self._pose_arrival(wall, stamp)
        if not self._due(stamp):
            return
        try:
            pose = self.tf.lookup(stamp)
        except CompanionError as err:
            self._pose_error(stamp, str(err), mono)
            return
        self._cycle(pose, mono)

    def _on_tracked_pose(self, data: bytes, wall: int, mono: float) -> None:
        try:
            ps = self._codec.decode_pose_stamped(data)
        except CompanionError as err:
            self._count("tf_errors")
            log.warning("tracked_pose message dropped: %s", err)
            return
        if self.recorder is not None:
            self.recorder.write_tracked_pose(self._wall_ns(), data)
        self._pose_arrival(wall, ps.stamp_ns)
        if not self._due(ps.stamp_ns):
            return
        try:
            pose = pose_from_tracked_pose(ps, self.config.map_frame)
        except CompanionError as err:
            self._pose_error(ps.stamp_ns, str(err), mono)
            return
        self._cycle(pose, mono)

    def _due(self, stamp: int) -> bool:
        # Cycles on a grid of the period with a quarter-period tolerance: /tf at exactly
        # max_rate_hz comes with jitter, and a strict "stamp - last >= period" skipped
        # every pose that came a little early (12 cycles/s from a 20 Hz /tf).
        last, due, period = self._last_cycle_stamp, self._next_due_stamp, self._min_period_ns
        if last is None or due is None or stamp < last - 10**9 or stamp - due > period:
            self._next_due_stamp = stamp + period
            return True
        if stamp >= due - period // 4:
            self._next_due_stamp = due + period
            return True
        return False

    def _pose_stall_check(self, mono: float) -> None:
        # A stalled pose source (Cartographer hung, bridge down) runs no cycle: keep the
        # landmark stream going with empty lists that say why, stamped on the pose clock.
        last, stamp = self._last_cycle_mono, self._last_cycle_stamp
        if last is None or stamp is None or mono - last < self.config.pose_timeout_s:
            return
        if mono - self._last_stall_mono < self._min_period_ns / 1e9:
            return
        self._last_stall_mono = mono
        stamp += round((mono - last) * 1e9)
        status = CompanionStatus(
            v=SCHEMA_VERSION, stamp_ns=stamp, seq=0, mode=self.config.mode, zone="",
            anchor=None, reason="pose_stale", x=math.nan, y=math.nan, drift_m=math.nan,
            drift_velocity_mps=math.nan, weight=0.0, factors=None, ai_source="off",
            landmarks=0,
        )
        self._publish(stamp, (), status, mono)

    def _pose_error(self, stamp: int, why: str, mono: float) -> None:
        self._last_cycle_mono = mono
        self._count("pose_errors")
        if self._pose_errors_logged < 5 or self._pose_errors_logged % 100 == 0:
            log.warning("no pose at %d: %s", stamp, why)
        self._pose_errors_logged += 1
        status = CompanionStatus(
            v=SCHEMA_VERSION, stamp_ns=stamp, seq=0, mode=self.config.mode, zone="",
            anchor=None, reason="no_pose", x=math.nan, y=math.nan, drift_m=math.nan,
            drift_velocity_mps=math.nan, weight=0.0, factors=None, ai_source="off",
            landmarks=0,
        )
        self._publish(stamp, (), status, mono)

    def degraded_reason(self, mono: float | None = None) -> str | None:
        """``edge_lost``, ``edge_stale`` or None (worker thread, or tests)."""
        now = self._mono() if mono is None else mono
        if self._edge_token_seen and not self._edge_token:
            return "edge_lost"
        last = self._last_range_mono
        if last is None or now - last > self.config.edge_timeout_s:
            return "edge_stale"
        return None

    def _cycle(self, pose: Pose2D, mono: float) -> None:
        self._last_cycle_stamp = pose.stamp_ns
        self._last_cycle_mono = mono
        out = self.fusion.step(pose)
        landmarks = out.landmarks
        status = out.status
        degraded = self.degraded_reason(mono)
        if degraded != self._degraded:
            if degraded is None:
                log.info("edge data flowing: landmarks resume")
            else:
                log.warning("degraded (%s): publishing empty landmark lists", degraded)
            self._degraded = degraded
        if degraded is not None and self.config.mode != "baseline":
            landmarks = ()
            status = msgspec.structs.replace(
                status, reason=degraded, anchor=None, weight=0.0, factors=None, landmarks=0
            )
        self._publish(pose.stamp_ns, landmarks, status, mono)

    def _publish(
        self,
        stamp: int,
        landmarks: tuple[LandmarkObservation, ...],
        status: CompanionStatus,
        mono: float,
    ) -> None:
        self._pose_rate.tick(mono)
        self._status_seq += 1
        c = self.counters()
        bridge = self._bridge
        status = msgspec.structs.replace(
            status,
            seq=self._status_seq,
            edge_alive=self._edge_token,
            seq_gaps=c["seq_gaps"],
            decode_errors=c["decode_errors"],
            out_of_order=c["out_of_order"],
            clock_offset_ms=self._clock.offset_ms,
            clock_ok=self._clock.ok,
            range_rate_hz=self._range_rate.hz(mono),
            pose_rate_hz=self._pose_rate.hz(mono),
            pose_clock_offset_ms=self._pose_clock.offset_ms,
            bridge="" if bridge is None else (
                bridge.config.kind if bridge.config.kind == "ros2dds"
                else f"rmw_zenoh hash={bridge.hash_source}"
            ),
        )
        cdr = self._codec.encode_landmark_list(stamp, self._frame, landmarks)
        if bridge is not None:
            bridge.publish_landmarks(cdr)
        if self._status_pub is not None:
            try:
                self._status_pub.put(encode_record(status))
            except Exception as err:
                log.warning("status publication failed: %s", err)
        with self._lock:
            self._counters["cycles"] += 1
            self._counters["landmark_lists"] += 1
            if landmarks:
                self._counters["nonempty_lists"] += 1
        self.last_status = status
        if self.recorder is not None:
            now = self._wall_ns()
            self.recorder.write_landmarks(now, cdr)
            self.recorder.write_status(now, status)


__all__ = ["AppConfig", "ClockOffset", "CompanionApp"]


# --------------------------------------------------------------------- runners (CLI)
def make_predictor(mode: Mode, site: SiteConfig, model: str | None) -> DriftPredictor | None:
    """The drift predictor for ``ai`` mode (None otherwise).

    A missing model file is not an error: the predictor then gives ai_boost 1.0 and the
    status says ``fallback:no_model``; the caller is told through the log.

    Raises:
        ModelError: the model exists but is unusable.
    """
    if mode != "ai":
        return None
    from companion.predictor import MODEL_PATH, DriftPredictor

    pred = DriftPredictor(model or MODEL_PATH, site.fusion)
    if pred.fallback_reason is not None:
        log.warning(
            "ai mode without a usable model (%s): ai_boost falls back to 1.0, status "
            "ai_source says so", pred.fallback_reason,
        )
    return pred


def run_companion(
    session: zenoh.Session,
    site: SiteConfig,
    config: AppConfig,
    stop: threading.Event,
    model: str | None = None,
    record: str | None = None,
    duration_s: float | None = None,
) -> dict[str, int]:
    """Run the app until ``stop`` is set (or ``duration_s`` passes); return its counters."""
    # Everything that can refuse the configuration comes before the bag is created, so
    # a bad option leaves no half-written bag behind.
    predictor = make_predictor(config.mode, site, model)
    app = CompanionApp(session, site, config, predictor=predictor)
    if record:
        from companion.record import BagRecorder

        app.recorder = BagRecorder(record, get_codec(config.bridge.distro))
    try:
        app.start()
        stop.wait(duration_s)
    finally:
        app.stop()
        if app.recorder is not None:
            app.recorder.close()
            log.info("recorded %s: %s", app.recorder.path, dict(app.recorder.counts))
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
    t.add_row("pose", f"x {f(st.x, ' m')}  y {f(st.y, ' m')}")
    t.add_row("drift", f"{f(st.drift_m, ' m', 3)}  velocity {f(st.drift_velocity_mps, ' m/s', 3)}")
    t.add_row("range", f"horizontal {f(st.horizontal_range_m, ' m')}  age {st.range_age_ms} ms")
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
        stop: Set to end the view.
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
    try:
        if not got.wait(timeout_s):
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
