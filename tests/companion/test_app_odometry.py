"""The app's odometry relay on loopback Zenoh: raw odometry in, rescaled odometry out."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest

from companion.app import AppConfig, CompanionApp
from companion.core.odomscale import Segment
from companion.ros.bridge import BridgeConfig, decode_attachment
from companion.ros.messages import Odometry, RosCodec, Transform, get_codec
from shared.config import load_site, with_companion
from tests.companion.ros.loopback import wait_for
from tests.companion.test_app import ROBOT, World
from tests.conftest import SITE_EXAMPLE

CODEC = get_codec("jazzy")
ODOM_TYPE = "nav_msgs::msg::dds_::Odometry_"
JAZZY_ODOM = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
HEADING = math.radians(30.0)
# Three consistent segments of k = 1.1 (ScaleConfig.min_segments): the estimator is ready
# and its scale is ~1.099 (combined with the prior of 1), far enough from 1 that an
# unscaled relay fails.
SEGMENTS = [Segment("A", 1.1, 10.0, 100, 0.01), Segment("B", 1.1, 10.0, 100, 0.01),
            Segment("C", 1.1, 10.0, 100, 0.01)]


@pytest.fixture
def world() -> Iterator[World]:
    w = World()
    yield w
    w.close()


class OdomRx:
    """The robot side: collects the relayed odometry (and attachments) from the companion."""

    def __init__(self, codec: RosCodec = CODEC) -> None:
        self.codec = codec
        self.got: list[tuple[Odometry, bytes | None]] = []
        self.lock = threading.Lock()

    def __call__(self, s: Any) -> None:
        att = s.attachment
        o = self.codec.decode_odometry(s.payload.to_bytes())
        with self.lock:
            self.got.append((o, None if att is None else att.to_bytes()))

    def __len__(self) -> int:
        with self.lock:
            return len(self.got)

    def last(self) -> Odometry:
        with self.lock:
            return self.got[-1][0]


def raw_odom(i: float, stamp: int = 1_000_000_000, x: float | None = None) -> Odometry:
    """Raw odometry after ``i`` metres along HEADING, from (2, 1), z 0.05, tilted slightly."""
    roll = 0.02
    # A heading quaternion with a little roll: the relay must keep it as it is.
    cz, sz = math.cos(HEADING / 2), math.sin(HEADING / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    q = (sr * cz, sr * sz, cr * sz, cr * cz)  # Rz(heading) * Rx(roll)
    return Odometry(
        stamp_ns=stamp, frame_id="odom", child_frame_id="base_footprint",
        x=2.0 + i * math.cos(HEADING) if x is None else x, y=1.0 + i * math.sin(HEADING),
        z=0.05, qx=q[0], qy=q[1], qz=q[2], qw=q[3],
        pose_covariance=tuple(float(k) for k in range(36)),
        vx=0.5, vy=0.01, vz=0.0, wx=0.0, wy=0.0, wz=0.1,
        twist_covariance=tuple(float(-k) for k in range(36)),
    )


def relay_app(w: World, bridge: BridgeConfig | None = None, mode: str = "uwb",
              scale: str = "estimate", segments: bool = True) -> CompanionApp:
    site = with_companion(load_site(SITE_EXAMPLE), mode=mode, discover_timeout_s=0.2)
    site = msgspec.structs.replace(
        site, fusion=msgspec.structs.replace(site.fusion, odometry_scale=scale))
    app = CompanionApp(w.comp, site, AppConfig(robot=ROBOT, bridge=bridge or BridgeConfig()))
    if segments and app.loop.relay is not None:
        app.loop.relay.estimator.segments[:] = SEGMENTS  # before the worker starts
    app.start()
    return app


def warm_up(w: World, key: str, rx: OdomRx, attachment: bytes | None = None) -> None:
    """Repeat the first raw pose until the relay answers (the routes are then matched).

    A repeated pose is a zero increment, so the relayed pose stays the first one.
    """
    data = CODEC.encode_odometry(raw_odom(0.0))

    def put() -> None:
        if attachment is None:
            w.carto.put(key, data)
        else:
            w.carto.put(key, data, attachment=attachment)

    assert wait_for(lambda: put() or len(rx) > 0, timeout=5.0)


def test_relays_raw_odometry_with_the_estimated_scale(world: World) -> None:
    rx = OdomRx()
    world.handles.append(world.carto.declare_subscriber("odom_scaled", rx))
    app = relay_app(world)
    try:
        k = app.loop.odometry_scale
        assert app.loop.relay is not None and app.loop.relay.estimator.ready
        assert 1.09 < k < 1.1
        warm_up(world, "odom", rx)
        first, raw0 = rx.last(), raw_odom(0.0)
        assert (first.x, first.y, first.vx) == (raw0.x, raw0.y, raw0.vx * k)  # first passes
        # Stamps increase as a robot's do: one not after the last is refused as overtaken.
        for n, i in enumerate((1.0, 2.0, 3.5)):
            world.carto.put("odom", CODEC.encode_odometry(raw_odom(i, stamp=2_000_000_000 + n)))
        assert wait_for(lambda: abs(rx.last().x - (2.0 + 3.5 * k * math.cos(HEADING))) < 1e-9)
        out, raw = rx.last(), raw_odom(3.5, stamp=2_000_000_002)
        # translation from the first pose scaled by k, along the same heading
        assert out.x == pytest.approx(2.0 + 3.5 * k * math.cos(HEADING), abs=1e-9)
        assert out.y == pytest.approx(1.0 + 3.5 * k * math.sin(HEADING), abs=1e-9)
        assert out.x != pytest.approx(raw.x, abs=0.1)  # the scale really was applied
        # header, child frame, z, the quaternion and both covariances are the raw ones
        assert (out.stamp_ns, out.frame_id, out.child_frame_id) == (
            raw.stamp_ns, "odom", "base_footprint")
        assert (out.z, out.qx, out.qy, out.qz, out.qw) == (raw.z, raw.qx, raw.qy, raw.qz, raw.qw)
        assert out.pose_covariance == raw.pose_covariance
        assert out.twist_covariance == raw.twist_covariance
        # linear twist scaled, angular untouched
        assert (out.vx, out.vy, out.vz) == (raw.vx * k, raw.vy * k, raw.vz * k)
        assert (out.wx, out.wy, out.wz) == (raw.wx, raw.wy, raw.wz)
        c = app.counters()
        assert c["odom_relayed"] == len(rx) and c["odom_errors"] == 0
        assert c["cycle_errors"] == 0
        assert all(att is None for _, att in rx.got)  # ros2dds: no attachment
    finally:
        app.stop()


def test_bad_odometry_bytes_are_counted_and_the_relay_goes_on(world: World) -> None:
    rx = OdomRx()
    world.handles.append(world.carto.declare_subscriber("odom_scaled", rx))
    world.listen_landmarks("landmark")
    app = relay_app(world)
    try:
        k = app.loop.odometry_scale
        warm_up(world, "odom", rx)
        bad = [
            b"\x00garbage",
            b"",
            CODEC.encode_tf([Transform(2_500_000_000, "odom", "base_link", 0, 0, 0, 0, 0, 0, 1)]),
            CODEC.encode_odometry(raw_odom(1.0, stamp=3_000_000_000, x=float("nan"))),  # refused
            CODEC.encode_odometry(raw_odom(1.0, stamp=3_000_000_001, x=float("inf"))),
        ]
        for data in bad:
            world.carto.put("odom", data)
        assert wait_for(lambda: app.counters()["odom_errors"] == len(bad))
        # a good message after them: relayed from the last good pose, the NaN left no trace
        world.carto.put("odom", CODEC.encode_odometry(raw_odom(2.0, stamp=5_000_000_000)))
        assert wait_for(lambda: rx.last().stamp_ns == 5_000_000_000)
        out = rx.last()
        assert out.x == pytest.approx(2.0 + 2.0 * k * math.cos(HEADING), abs=1e-9)
        with rx.lock:
            stamps = [o.stamp_ns for o, _ in rx.got]
        assert not {3_000_000_000, 3_000_000_001} & set(stamps)  # nothing for the bad ones
        assert all(math.isfinite(o.x) for o, _ in rx.got)
        c = app.counters()
        assert c["odom_errors"] == len(bad) and c["odom_relayed"] == len(stamps)
        assert c["cycle_errors"] == 0
        # the app is still alive: the landmark stream runs when poses come
        world.edge_token(True)
        world.start_ranges()
        world.start_poses("tf")
        assert wait_for(lambda: bool(world.lists_since(0.0)))
    finally:
        app.stop()


def test_rmw_zenoh_relay_keys_attachment_and_humble_publishers(world: World) -> None:
    rx = OdomRx()
    world.handles.append(
        world.carto.declare_subscriber(f"0/odom_scaled/{ODOM_TYPE}/{JAZZY_ODOM}", rx))
    app = relay_app(world, bridge=BridgeConfig(kind="rmw_zenoh", distro="jazzy"))
    try:
        k = app.loop.odometry_scale
        # The robot runs Humble (no hash in its key) and attaches its own attachment.
        key = f"0/odom/{ODOM_TYPE}/TypeHashNotSupported"
        from companion.ros.bridge import encode_attachment

        warm_up(world, key, rx, attachment=encode_attachment(1, 1, b"\x02" * 16))
        world.carto.put(key, CODEC.encode_odometry(raw_odom(1.0, stamp=2_000_000_000)))
        assert wait_for(lambda: abs(rx.last().x - (2.0 + k * math.cos(HEADING))) < 1e-9)
        with rx.lock:
            atts = [a for _, a in rx.got]
        assert all(a is not None and len(a) == 33 for a in atts)
        seqs = [decode_attachment(a).seq for a in atts if a is not None]
        assert seqs == list(range(1, len(seqs) + 1))
        b = app.bridge
        assert b is not None
        assert any("/MS/" in t and "%odom/" in t for t in b.token_keys)
        assert any("/MP/" in t and "%odom_scaled/" in t and JAZZY_ODOM in t
                   for t in b.token_keys)
    finally:
        app.stop()


@pytest.mark.parametrize(("mode", "scale"), [("uwb", "off"), ("baseline", "estimate")])
def test_no_relay_when_off_or_baseline(world: World, mode: str, scale: str) -> None:
    rx = OdomRx()
    world.handles.append(world.carto.declare_subscriber("odom_scaled", rx))
    app = relay_app(world, mode=mode, scale=scale)
    try:
        assert app.loop.relay is None
        b = app.bridge
        assert b is not None and b.odometry_published == 0
        for _ in range(10):
            world.carto.put("odom", CODEC.encode_odometry(raw_odom(0.0)))
        # Nothing to wait for: give the messages the time a relay answers in above.
        assert not wait_for(lambda: len(rx) > 0, timeout=0.5)
        assert app.counters()["odom_relayed"] == 0
    finally:
        app.stop()
