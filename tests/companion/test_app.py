"""The companion app in-process on loopback Zenoh: landmarks, degrade/recover, counters."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from companion.app import AppConfig, CompanionApp
from companion.core.loop import ClockOffset
from companion.ros.bridge import BridgeConfig, decode_attachment
from companion.ros.messages import LandmarkList, PoseStamped, Transform, get_codec
from shared import keys
from shared.config import load_site, with_companion
from shared.records import (
    SCHEMA_VERSION,
    AnchorRange,
    CompanionStatus,
    RangeUpdate,
    decode_status,
    encode,
)
from shared.zenoh_session import open_session
from tests.companion.ros.loopback import connect_opts, free_port, listen_opts, wait_for
from tests.conftest import SITE_EXAMPLE

ROBOT = "t1"
CODEC = get_codec("jazzy")


class World:
    """The companion's session plus an 'edge' and a 'cartographer' session."""

    def __init__(self) -> None:
        port = free_port()
        self.comp = open_session(listen_opts(port))
        self.edge = open_session(connect_opts(port))
        self.carto = open_session(connect_opts(port))
        # An edge with no resume state answers so (edge.daemon): the app starts at once.
        self._resume_q = self.edge.declare_queryable(
            keys.resume_state(ROBOT), lambda q: q.reply_err(b"no resume state yet"))
        time.sleep(0.3)
        self.lists: list[tuple[float, LandmarkList, bytes | None]] = []
        self.statuses: list[CompanionStatus] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.ranges_on = threading.Event()
        self.ranges_on.set()
        self.range_stamp_offset_ns = 0
        self.seq = 0
        self.token: Any = None
        self.handles: list[Any] = [
            self.edge.declare_subscriber(keys.status(ROBOT), self._on_status)
        ]

    def _on_status(self, s: Any) -> None:
        with self.lock:
            self.statuses.append(decode_status(s.payload.to_bytes()))

    def listen_landmarks(self, key: str) -> None:
        def cb(s: Any) -> None:
            att = s.attachment
            lst = CODEC.decode_landmark_list(s.payload.to_bytes())
            with self.lock:
                self.lists.append(
                    (time.monotonic(), lst, None if att is None else att.to_bytes())
                )

        self.handles.append(self.carto.declare_subscriber(key, cb))

    def edge_token(self, on: bool) -> None:
        if on and self.token is None:
            self.token = self.edge.liveliness().declare_token(keys.edge_alive(ROBOT))
        elif not on and self.token is not None:
            self.token.undeclare()
            self.token = None

    def range_update(self, stamp: int) -> RangeUpdate:
        self.seq += 1
        return RangeUpdate(
            v=SCHEMA_VERSION, stamp_ns=stamp, seq=self.seq,
            ranges=(AnchorRange("B", 2420, 2420, 950, 0),),
        )

    def start_ranges(self, hz: float = 20.0) -> None:
        def run() -> None:
            while not self.stop.is_set():
                if self.ranges_on.is_set():
                    u = self.range_update(time.time_ns() + self.range_stamp_offset_ns)
                    self.edge.put(keys.ranges(ROBOT), encode(u))
                time.sleep(1 / hz)

        self._spawn(run)

    def start_poses(self, key: str, kind: str = "tf", hz: float = 20.0,
                    with_map: bool = True) -> None:
        def run() -> None:
            while not self.stop.is_set():
                t = time.time_ns()
                if kind == "tf":
                    tfs = [Transform(t, "odom", "base_link", 10.0, 1.0, 0.0, 0, 0, 0, 1)]
                    if with_map:
                        tfs.insert(0, Transform(t, "map", "odom", 0.0, 0.0, 0.0, 0, 0, 0, 1))
                    self.carto.put(key, CODEC.encode_tf(tfs))
                else:
                    p = PoseStamped(t, "map", 10.0, 1.0, 0.0, 0, 0, 0, 1)
                    self.carto.put(key, CODEC.encode_pose_stamped(p))
                time.sleep(1 / hz)

        self._spawn(run)

    def _spawn(self, fn: Any) -> None:
        th = threading.Thread(target=fn, daemon=True)
        th.start()
        self.threads.append(th)

    def lists_since(self, t: float) -> list[LandmarkList]:
        with self.lock:
            return [lst for (tt, lst, _) in self.lists if tt >= t]

    def close(self) -> None:
        self.stop.set()
        for th in self.threads:
            th.join(2)
        for h in self.handles:
            h.undeclare()
        self.edge_token(False)
        for s in (self.carto, self.edge, self.comp):
            s.close()


@pytest.fixture
def world() -> Iterator[World]:
    w = World()
    yield w
    w.close()


def make_app(w: World, bridge: BridgeConfig | None = None, **kw: Any) -> CompanionApp:
    cfg = AppConfig(robot=ROBOT, bridge=bridge or BridgeConfig())
    site = with_companion(load_site(SITE_EXAMPLE), mode="uwb", discover_timeout_s=0.2, **kw)
    app = CompanionApp(w.comp, site, cfg)
    app.start()
    return app


def first_empty_after(w: World, t0: float, timeout: float = 2.0) -> float | None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with w.lock:
            for tt, lst, _ in w.lists:
                if tt >= t0 and not lst.landmarks:
                    return tt - t0
        time.sleep(0.01)
    return None


def nonempty_after(w: World, t0: float, timeout: float = 3.0) -> bool:
    return wait_for(lambda: any(lst.landmarks for lst in w.lists_since(t0)), timeout)


def test_landmarks_flow_degrade_on_liveliness_loss_and_stale_data_then_recover(
    world: World,
) -> None:
    world.listen_landmarks("landmark")
    app = make_app(world)
    try:
        world.edge_token(True)
        world.start_ranges()
        world.start_poses("tf")
        assert nonempty_after(world, 0.0)
        lst = next(x for x in world.lists_since(0.0) if x.landmarks)
        assert [e.id for e in lst.landmarks] == ["B"]
        assert lst.frame_id == "base_link"
        e = lst.landmarks[0]
        assert math.hypot(e.x, e.y) == pytest.approx(math.sqrt(2.42**2 - 1.7**2), abs=0.02)
        assert e.translation_weight > 0 and e.rotation_weight == 0.0

        # 1) the edge's liveliness token goes (data still flowing): empty within 0.5 s.
        t0 = time.monotonic()
        world.edge_token(False)
        dt = first_empty_after(world, t0)
        assert dt is not None and dt < 0.5, dt
        time.sleep(0.3)
        t1 = time.monotonic()
        time.sleep(0.3)
        after = world.lists_since(t1)
        assert after and all(not x.landmarks for x in after)  # every cycle, all empty
        assert app.last_status is not None and app.last_status.reason == "edge_lost"
        assert not app.last_status.edge_alive
        # recovers by itself
        t2 = time.monotonic()
        world.edge_token(True)
        assert nonempty_after(world, t2)

        # 2) the data goes stale (token still there): empty within 0.5 s, then back.
        t3 = time.monotonic()
        world.ranges_on.clear()
        dt = first_empty_after(world, t3)
        assert dt is not None and dt < 0.5, dt
        time.sleep(0.2)
        assert app.last_status is not None and app.last_status.reason == "edge_stale"
        t4 = time.monotonic()
        world.ranges_on.set()
        assert nonempty_after(world, t4)
        c = app.counters()
        assert c["landmark_lists"] == c["cycles"] > 20
        assert c["decode_errors"] == 0 and c["cycle_errors"] == 0
        # about 20 Hz of lists, one per cycle
        assert wait_for(lambda: bool(world.statuses))
        assert 10 < world.statuses[-1].pose_rate_hz < 30
    finally:
        app.stop()


def test_decode_failures_and_sequence_gaps_are_counted_not_fatal(world: World) -> None:
    world.listen_landmarks("landmark")
    app = make_app(world)
    try:
        world.edge_token(True)
        k = keys.ranges(ROBOT)
        now = time.time_ns()
        # Under load the app's subscriber may not be matched yet: repeat one bad
        # record until it is counted, then count from there.
        assert wait_for(
            lambda: world.edge.put(k, b"\x00garbage") or app.counters()["decode_errors"] >= 1
        )
        time.sleep(0.5)  # let warm-up records still in flight be counted too
        base = app.counters()["decode_errors"]
        world.edge.put(k, b"")
        world.edge.put(k, encode(CompanionStatus(
            SCHEMA_VERSION, 1, 1, "uwb", "", None, None, 0.0, 0.0, 0.0, 0.0, 0.0, None, "off", 0
        )))  # a valid record of the wrong kind
        for seq in (1, 2, 5, 6, 10):  # gaps: 3,4 and 7,8,9 -> 5 lost
            world.seq = seq - 1
            world.edge.put(k, encode(world.range_update(now + seq)))
        assert wait_for(lambda: app.counters()["ranges"] == 5)
        c = app.counters()
        assert c["decode_errors"] == base + 2
        assert c["seq_gaps"] == 5
        # an edge restart (sequence back to 1) is not a gap
        world.seq = 0
        world.edge.put(k, encode(world.range_update(now + 20)))
        assert wait_for(lambda: app.counters()["edge_restarts"] == 1)
        assert app.counters()["seq_gaps"] == 5
        # garbage on /tf is counted too, never fatal
        world.carto.put("tf", b"\x00\x01\x00\x00junk")
        world.carto.put("tf", CODEC.encode_string("not a TFMessage"))
        assert wait_for(lambda: app.counters()["tf_errors"] == 2)
        # still alive and publishing, with the counters in the status record
        world.start_ranges()
        world.start_poses("tf")
        assert nonempty_after(world, 0.0)
        assert wait_for(
            lambda: bool(world.statuses) and world.statuses[-1].decode_errors == base + 2
        )
        assert world.statuses[-1].seq_gaps == 5
        assert app.counters()["cycle_errors"] == 0
    finally:
        app.stop()


def test_clock_offset_is_estimated_and_flagged(world: World) -> None:
    world.listen_landmarks("landmark")
    app = make_app(world, clock_tolerance_ms=200.0)
    try:
        world.edge_token(True)
        world.range_stamp_offset_ns = -3_000_000_000  # edge clock 3 s behind
        world.start_ranges()
        world.start_poses("tf")
        assert wait_for(lambda: app.last_status is not None and not app.last_status.clock_ok)
        st = app.last_status
        assert st is not None
        assert st.clock_offset_ms == pytest.approx(3000.0, abs=150.0)
        assert abs(st.pose_clock_offset_ms) < 150.0  # Cartographer's clock is fine
        # ranges 3 s old by the pose clock: no landmark
        assert all(not x.landmarks for x in world.lists_since(0.0))
    finally:
        app.stop()


def test_missing_map_odom_gives_empty_lists_with_no_pose(world: World) -> None:
    world.listen_landmarks("landmark")
    app = make_app(world)
    try:
        world.edge_token(True)
        world.start_ranges()
        world.start_poses("tf", with_map=False)
        assert wait_for(lambda: len(world.lists) >= 5)
        assert all(not x.landmarks for x in world.lists_since(0.0))
        assert app.last_status is not None and app.last_status.reason == "no_pose"
        assert app.counters()["pose_errors"] >= 5
    finally:
        app.stop()


def test_rmw_zenoh_with_tracked_pose(world: World) -> None:
    bridge = BridgeConfig(kind="rmw_zenoh", distro="humble", domain=3)
    lm_key = "3/landmark/cartographer_ros_msgs::msg::dds_::LandmarkList_/TypeHashNotSupported"
    world.listen_landmarks(lm_key)
    app = make_app(world, bridge=bridge, pose_source="tracked_pose")
    try:
        world.edge_token(True)
        world.start_ranges()
        world.start_poses(
            "3/tracked_pose/geometry_msgs::msg::dds_::PoseStamped_/TypeHashNotSupported",
            kind="pose",
        )
        assert nonempty_after(world, 0.0)
        with world.lock:
            atts = [a for _, _, a in world.lists]
        assert all(a is not None and len(a) == 33 for a in atts)
        seqs = [decode_attachment(a).seq for a in atts if a is not None]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert app.last_status is not None
        assert app.last_status.bridge == "rmw_zenoh hash=computed"
    finally:
        app.stop()


def test_clock_offset_estimator() -> None:
    c = ClockOffset(window=3, tolerance_ms=100.0)
    assert c.ok and c.offset_ms == 0.0
    for arrival, stamp in ((1_050_000_000, 1_000_000_000), (2_010_000_000, 2_000_000_000),
                           (3_300_000_000, 3_000_000_000)):
        c.add(arrival, stamp)
    assert c.offset_ms == pytest.approx(10.0)  # the minimum: least-delayed record
    assert c.ok
    c.add(4_500_000_000, 4_000_000_000)
    c.add(5_500_000_000, 5_000_000_000)
    c.add(6_500_000_000, 6_000_000_000)
    assert c.offset_ms == pytest.approx(500.0) and not c.ok


def test_ai_mode_without_a_model_falls_back_and_says_so(world: World, tmp_path: Any) -> None:
    from companion.errors import ModelError
    from companion.predictor import load_predictor, open_predictor

    site = with_companion(load_site(SITE_EXAMPLE), mode="ai", discover_timeout_s=0.2)
    with pytest.raises(ModelError, match="no such file"):  # an explicit model must exist
        load_predictor(site.fusion, tmp_path / "missing.onnx")
    pred = open_predictor(tmp_path / "missing.onnx", site.fusion)  # the shipped default's case
    assert pred.fallback_reason == "no_model"
    world.listen_landmarks("landmark")
    app = CompanionApp(world.comp, site, AppConfig(robot=ROBOT), predictor=pred)
    app.start()
    try:
        world.edge_token(True)
        world.start_ranges()
        world.start_poses("tf")
        assert nonempty_after(world, 0.0)
        assert app.last_status is not None
        assert app.last_status.ai_source == "fallback:no_model"
        assert app.last_status.mode == "ai"
    finally:
        app.stop()


def test_pose_to_landmark_latency_on_loopback(world: World) -> None:
    """/tf put → LandmarkList received (header stamp = the TF stamp), median over ~2 s."""
    import statistics

    lat: list[float] = []

    def cb(s: Any) -> None:
        lst = CODEC.decode_landmark_list(s.payload.to_bytes())
        lat.append((time.time_ns() - lst.stamp_ns) / 1e6)

    world.handles.append(world.carto.declare_subscriber("landmark", cb))
    app = make_app(world)
    try:
        world.edge_token(True)
        world.start_ranges()
        world.start_poses("tf")
        assert wait_for(lambda: len(lat) >= 40, timeout=5.0)
        med = statistics.median(lat)
        print(f"pose->landmark latency on loopback: median {med:.2f} ms, max {max(lat):.2f} ms "
              f"over {len(lat)} cycles")
        assert med < 50.0
    finally:
        app.stop()


def test_status_table_renders_every_field() -> None:
    from rich.console import Console

    from companion.app import status_table
    from shared.records import WeightFactors

    st = CompanionStatus(
        SCHEMA_VERSION, 1, 7, "ai", "A", "A", None, 30.0, 1.27, 0.12, -0.01, 8.5,
        WeightFactors(10.0, 0.95, 0.97, 0.9, 1.0, 1.1), "model", 1, clock_offset_ms=4.0,
        range_rate_hz=10.0, pose_rate_hz=20.0, bridge="ros2dds", pose_clock_offset_ms=2.0,
        odometry_scale=1.1493, odometry_segments=12,
    )
    con = Console(width=120, record=True)
    con.print(status_table(st, "bot1", 0.2))
    text = con.export_text()
    for needle in ("A / A", "0.120 m", "8.500", "conf 0.95", "ai 1.10", "model", "10.0 Hz",
                   "20.0 Hz", "edge 4 ms (ok), Cartographer 2 ms", "ros2dds", "0.2 s ago",
                   "scale 1.1493 from 12 segments"):
        assert needle in text, (needle, text)


def test_odometry_that_stops_is_named_within_a_second_and_reordered_odometry_is_refused(
    world: World,
) -> None:
    """The example site relays the odometry: its silence is ``odom_stale``, then recovery."""
    from companion.ros.messages import Odometry

    world.listen_landmarks("landmark")
    odom_on = threading.Event()
    odom_on.set()
    late: list[int] = []

    def odometry() -> None:
        x = 0.0
        while not world.stop.is_set():
            if odom_on.is_set():
                t = time.time_ns()
                x += 0.01
                world.carto.put("odom", CODEC.encode_odometry(
                    Odometry(t, "odom", "base_link", x, 0.0, 0.0, 0, 0, 0, 1)))
                if late:  # a message overtaken on the way: older than the one just sent
                    world.carto.put("odom", CODEC.encode_odometry(
                        Odometry(late.pop(), "odom", "base_link", x, 0.0, 0.0, 0, 0, 0, 1)))
            time.sleep(0.02)

    app = make_app(world)
    try:
        assert app.loop.relay is not None, "the example site relays the odometry"
        world.edge_token(True)
        world.start_ranges()
        world.start_poses("tf")
        world._spawn(odometry)
        assert nonempty_after(world, 0.0, timeout=5.0)
        late.append(time.time_ns() - 200_000_000)
        assert wait_for(lambda: app.counters()["odom_out_of_order"] == 1, 3.0)
        t0 = time.time_ns()
        odom_on.clear()
        assert wait_for(lambda: any(s.reason == "odom_stale" for s in world.statuses), 3.0)
        with world.lock:
            said = next(s for s in world.statuses if s.reason == "odom_stale")
        assert said.landmarks == 0 and said.anchor is None
        assert (said.stamp_ns - t0) / 1e9 < 1.0, "odom_stale later than 1 s after the stop"
        t1 = time.monotonic()
        odom_on.set()
        assert nonempty_after(world, t1, timeout=3.0)
        c = app.counters()
        assert c["odom_stale_cycles"] > 0 and c["odom_errors"] == 0 and c["cycle_errors"] == 0
    finally:
        app.stop()
