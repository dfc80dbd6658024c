"""The app's LiDAR feed on loopback Zenoh: the robot's LaserScan to the wall fit."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import numpy as np
import pytest

from companion.app import AppConfig, CompanionApp
from companion.core.walls import across_from_scan
from companion.ros.bridge import BridgeConfig, encode_attachment
from companion.ros.messages import LaserScan, Transform, get_codec
from companion.ros.scan import scan_points
from shared.config import load_site, with_companion
from tests.companion.ros.loopback import wait_for
from tests.companion.test_app import ROBOT, World
from tests.conftest import SITE_EXAMPLE

CODEC = get_codec("jazzy")
SCAN_TYPE = "sensor_msgs::msg::dds_::LaserScan_"
W = 2.54  # the example site's corridor: walls at y = 0 and y = 2.54
LIDAR = (0.2, 0.0, 180.0)  # mounted backwards, 0.2 m ahead of the tracking frame
TRUE_Y = 1.6  # where the robot really is across; World's /tf says y = 1.0


@pytest.fixture
def world() -> Iterator[World]:
    w = World()
    yield w
    w.close()


def corridor_scan(y_lidar: float, heading: float, stamp: int | None = None,
                  noise: float = 0.01, seed: int = 0) -> LaserScan:
    """What a 360-reading LiDAR at across ``y_lidar`` facing ``heading`` sees of the corridor.

    Readings beyond 12 m are ``inf`` (no echo), as drivers report them; the two sides
    are the only walls (an endless corridor).
    """
    rng = np.random.default_rng(seed)
    # The angles go through the message as float32: ray-cast at exactly those.
    amin, inc = float(np.float32(-math.pi)), float(np.float32(math.radians(1.0)))
    th = heading + amin + inc * np.arange(360)
    dy = np.sin(th)
    with np.errstate(divide="ignore"):
        t = np.where(dy > 1e-6, (W - y_lidar) / dy, np.where(dy < -1e-6, -y_lidar / dy, np.inf))
    r = t + noise * rng.standard_normal(t.size)
    r = np.where(r > 12.0, np.inf, r)
    return LaserScan(time.time_ns() if stamp is None else stamp, "laser", amin,
                     amin + 359 * inc, inc, 0.0, 0.1, 0.15, 12.0, r.astype(np.float32),
                     np.zeros(0, dtype=np.float32))


def walls_app(w: World, bridge: BridgeConfig | None = None, mode: str = "uwb",
              across: str = "walls", lidar_pose: tuple[float, float, float] = LIDAR,
              spy: Any = None) -> CompanionApp:
    site = with_companion(load_site(SITE_EXAMPLE), mode=mode, discover_timeout_s=0.2)
    site = msgspec.structs.replace(
        site, fusion=msgspec.structs.replace(site.fusion, across=across),
        robot=msgspec.structs.replace(site.robot, lidar_pose=lidar_pose))
    app = CompanionApp(w.comp, site, AppConfig(robot=ROBOT, bridge=bridge or BridgeConfig()))
    if spy is not None:
        spy.wrap(app)  # before the worker starts
    app.start()
    return app


class Spy:
    """Wraps ``app.loop.on_scan``: keeps what the loop gets, optionally slowly."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.got: list[tuple[int, np.ndarray]] = []
        self.lock = threading.Lock()
        self.delay_s = delay_s
        self.in_flight = 0  # scans inside on_scan now (the worker is busy with one)

    def wrap(self, app: CompanionApp) -> None:
        inner = app.loop.on_scan

        def on_scan(stamp_ns: int, points: np.ndarray) -> None:
            with self.lock:
                self.got.append((stamp_ns, points))
                self.in_flight += 1
            try:
                time.sleep(self.delay_s)
                inner(stamp_ns, points)
            finally:
                with self.lock:
                    self.in_flight -= 1

        app.loop.on_scan = on_scan  # type: ignore[method-assign]


def put_scans_until(w: World, key: str, pred: Any, timeout: float = 5.0,
                    attachment: bytes | None = None) -> bool:
    """Put fresh corridor scans (one every 50 ms) until ``pred()`` holds."""

    def put() -> bool:
        data = CODEC.encode_laser_scan(corridor_scan(TRUE_Y, math.pi))
        if attachment is None:
            w.carto.put(key, data)
        else:
            w.carto.put(key, data, attachment=attachment)
        return bool(pred())

    return wait_for(put, timeout=timeout, step=0.05)


def test_scans_reach_the_wall_fit_in_the_tracking_frame(world: World) -> None:
    spy = Spy()
    app = walls_app(world, spy=spy)
    try:
        world.start_poses("tf")  # the fit needs a pose's heading: /tf at 20 Hz
        assert wait_for(lambda: app.counters()["cycles"] > 0)
        assert put_scans_until(world, "scan", lambda: app.loop.fusion.wall_fixes >= 3)
        c = app.counters()
        assert c["scans"] >= 3 and c["wall_fixes"] >= 3
        assert c["scan_errors"] == 0 and c["cycle_errors"] == 0
        with spy.lock:
            stamp, pts = spy.got[-1]
        assert abs(stamp - time.time_ns()) < 5 * 10**9  # the header stamp, in ns
        # The loop got the points through lidar_pose: the walls put the robot where the
        # scan was taken (1.6 m), not where /tf says (1.0 m). Without the 180 degrees
        # the left and right walls swap and the robot would be at 2.54 - 1.6 = 0.94 m.
        fix = across_from_scan(pts, 0.0, 0.0, W)
        assert fix is not None and fix.walls == 2
        assert fix.across_m == pytest.approx(TRUE_Y, abs=0.03)
        unturned = across_from_scan(scan_points(corridor_scan(TRUE_Y, math.pi)), 0.0, 0.0, W)
        assert unturned is not None and unturned.across_m == pytest.approx(W - TRUE_Y, abs=0.03)
        # every finite reading is a point (the inf ones dropped), 0.2 m ahead of the LiDAR
        ranges = corridor_scan(TRUE_Y, math.pi).ranges
        assert pts.shape == (int(np.isfinite(ranges).sum()), 2)
        assert np.isfinite(pts).all()
    finally:
        app.stop()


def test_bad_scan_bytes_are_counted_and_the_feed_goes_on(world: World) -> None:
    world.listen_landmarks("landmark")
    app = walls_app(world)
    try:
        world.start_poses("tf")
        assert put_scans_until(world, "scan", lambda: app.counters()["scans"] > 0)
        nan_scan = msgspec.structs.replace(corridor_scan(TRUE_Y, math.pi),
                                           angle_increment=float("nan"))
        bad = [
            b"\x00garbage",
            b"",
            CODEC.encode_tf([Transform(1, "odom", "base_link", 0, 0, 0, 0, 0, 0, 1)]),
            CODEC.encode_laser_scan(nan_scan),  # decodes, but no reading can be placed
        ]
        for k, data in enumerate(bad, 1):
            # One at a time: two scans pending at once are coalesced (scan_drops).
            world.carto.put("scan", data)
            assert wait_for(lambda k=k: app.counters()["scan_errors"] == k)
        fixes = app.loop.fusion.wall_fixes
        assert put_scans_until(world, "scan", lambda: app.loop.fusion.wall_fixes > fixes)
        c = app.counters()
        assert c["scan_errors"] == len(bad) and c["cycle_errors"] == 0
        # the app is still alive: the landmark stream runs when the edge comes
        world.edge_token(True)
        world.start_ranges()
        assert wait_for(lambda: any(x.landmarks for x in world.lists_since(0.0)))
    finally:
        app.stop()


def test_rmw_zenoh_scans_from_a_humble_robot_and_the_token(world: World) -> None:
    app = walls_app(world, bridge=BridgeConfig(kind="rmw_zenoh", distro="jazzy"))
    try:
        world.start_poses("0/tf/tf2_msgs::msg::dds_::TFMessage_/TypeHashNotSupported")
        assert wait_for(lambda: app.counters()["cycles"] > 0)
        key = f"0/scan/{SCAN_TYPE}/TypeHashNotSupported"
        att = encode_attachment(1, time.time_ns(), b"\x04" * 16)
        assert put_scans_until(world, key, lambda: app.loop.fusion.wall_fixes > 0,
                               attachment=att)
        assert app.counters()["scan_errors"] == 0
        b = app.bridge
        assert b is not None
        assert [t for t in b.token_keys if "%scan/" in t and "/MS/" in t and SCAN_TYPE in t]
    finally:
        app.stop()


@pytest.mark.parametrize(("mode", "across"), [("uwb", "pose"), ("baseline", "walls")])
def test_no_scan_feed_when_across_pose_or_baseline(world: World, mode: str, across: str) -> None:
    spy = Spy()
    app = walls_app(world, mode=mode, across=across, spy=spy)
    try:
        world.start_poses("tf")
        assert wait_for(lambda: app.counters()["cycles"] > 0)
        # Nothing to wait for: give the scans the time a feed answers in above.
        assert not put_scans_until(world, "scan", lambda: app.counters()["scans"] > 0,
                                   timeout=0.5)
        assert spy.got == [] and app.loop.fusion.wall_fixes == 0
        b = app.bridge
        assert b is not None and not any("scan" in t for t in b.token_keys)
    finally:
        app.stop()


def quiet(app: CompanionApp, spy: Spy, hold_s: float = 0.3) -> bool:
    """True when no scan is pending or being handled and none arrives for ``hold_s``."""

    def seen() -> tuple[int, int, int]:
        c = app.counters()
        return c["scans"], c["scan_drops"], c["scan_out_of_order"]

    before = seen()
    if app._scan_pending is not None or spy.in_flight:
        return False
    time.sleep(hold_s)
    return seen() == before and app._scan_pending is None and not spy.in_flight


def test_a_slow_worker_drops_scans_instead_of_queueing_them(world: World) -> None:
    spy = Spy(delay_s=0.1)  # a worker that takes 100 ms per scan, behind 40 Hz scans
    app = walls_app(world, spy=spy)
    try:
        assert put_scans_until(world, "scan", lambda: app.counters()["scans"] > 0)
        # The warm-up is drained: nothing pending, the worker idle, and no late warm-up scan
        # arriving (the counts hold still for longer than one scan takes).
        assert wait_for(lambda: quiet(app, spy), timeout=10.0)
        c0 = app.counters()
        sent = 60
        for _ in range(sent):
            # Each scan with its own stamp: one not after the last is refused as overtaken.
            world.carto.put("scan", CODEC.encode_laser_scan(corridor_scan(TRUE_Y, math.pi)))
            # At most one scan waits, so at most one queue place is a scan (nothing else
            # feeds this app's queue here: no edge, no /tf).
            assert app._q.qsize() <= 1
            time.sleep(0.002)

        def accounted() -> bool:
            c = app.counters()
            return c["scans"] - c0["scans"] + c["scan_drops"] - c0["scan_drops"] == sent

        assert wait_for(accounted, timeout=5.0)
        c = app.counters()
        handled = c["scans"] - c0["scans"]
        # ~0.2 s of putting at 0.1 s per scan, plus the last; queued, all 60 would be.
        assert 1 <= handled <= 20
        assert c["scan_drops"] - c0["scan_drops"] >= sent - 20
        assert c["queue_drops"] == c0["queue_drops"] == 0
    finally:
        app.stop()
