"""TF buffer: composition, interpolation, staleness, missing edges, tracked_pose."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.errors import TransformError
from companion.ros.messages import PoseStamped, Transform, get_codec
from companion.ros.tf import (
    TfBuffer,
    compose,
    pose_from_tracked_pose,
    quat_slerp,
    yaw_of,
)

S = 1_000_000_000


def yaw_q(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def tf(stamp: int, parent: str, child: str, x: float, y: float, yaw: float) -> Transform:
    q = yaw_q(yaw)
    return Transform(stamp, parent, child, x, y, 0.0, *q)


def test_compose_map_odom_with_odom_base() -> None:
    buf = TfBuffer()
    # map->odom: odom origin at (10, 0), rotated 90°; base 1 m ahead along odom x.
    assert buf.add_all([tf(S, "map", "odom", 10.0, 0.0, math.pi / 2),
                        tf(S, "odom", "base_link", 1.0, 0.0, 0.0)])
    p = buf.lookup(S)
    assert (p.x, p.y) == pytest.approx((10.0, 1.0))
    assert p.yaw == pytest.approx(math.pi / 2)
    assert p.stamp_ns == S


def test_combined_and_separate_messages_give_the_same_pose() -> None:
    combined = TfBuffer()
    separate = TfBuffer()
    for k in range(5):
        t = S + k * 50_000_000
        mo = tf(t, "map", "odom", 0.1 * k, 0.0, 0.01 * k)
        ob = tf(t, "odom", "base_link", 1.0 + k, 0.5, 0.2)
        combined.add_all([mo, ob])
        separate.add_all([ob])
        separate.add_all([mo])
    for t in (S, S + 75_000_000, S + 200_000_000):
        assert combined.lookup(t) == separate.lookup(t)


def test_interpolates_translation_and_yaw() -> None:
    buf = TfBuffer(odom_frame=None)
    buf.add(tf(S, "map", "base_link", 0.0, 0.0, 0.0))
    buf.add(tf(2 * S, "map", "base_link", 2.0, 4.0, math.pi / 2))
    p = buf.lookup(S + S // 2)
    assert (p.x, p.y) == pytest.approx((1.0, 2.0))
    assert p.yaw == pytest.approx(math.pi / 4)
    # Across ±π the short way round.
    buf2 = TfBuffer(odom_frame=None)
    buf2.add(tf(S, "map", "base_link", 0.0, 0.0, math.pi - 0.1))
    buf2.add(tf(2 * S, "map", "base_link", 0.0, 0.0, -math.pi + 0.1))
    assert abs(buf2.lookup(S + S // 2).yaw) == pytest.approx(math.pi)


def test_out_of_order_samples_are_sorted() -> None:
    buf = TfBuffer(odom_frame=None)
    buf.add(tf(3 * S, "map", "base_link", 3.0, 0.0, 0.0))
    buf.add(tf(S, "map", "base_link", 1.0, 0.0, 0.0))
    assert buf.lookup(2 * S).x == pytest.approx(2.0)
    assert buf.latest_stamp() == 3 * S


def test_missing_edge_is_a_clear_error() -> None:
    buf = TfBuffer()
    buf.add(tf(S, "odom", "base_link", 1.0, 0.0, 0.0))
    with pytest.raises(TransformError, match=r"missing transform map->odom"):
        buf.lookup(S)
    with pytest.raises(TransformError, match="missing"):
        TfBuffer().latest_pose()


def test_stale_and_too_old_requests_are_errors() -> None:
    buf = TfBuffer(max_extrapolation_s=0.1, map_odom_extrapolation_s=0.5)
    buf.add_all([tf(S, "map", "odom", 0.0, 0.0, 0.0), tf(S, "odom", "base_link", 1.0, 0.0, 0.0)])
    # Within tolerance: held, not extrapolated.
    assert buf.lookup(S + 50_000_000).x == pytest.approx(1.0)
    with pytest.raises(TransformError, match=r"stale transform odom->base_link.*0\.200 s"):
        buf.lookup(S + 200_000_000)
    # map->odom has the looser tolerance: a fresh odom->base with an old map->odom works...
    buf.add(tf(S + 400_000_000, "odom", "base_link", 2.0, 0.0, 0.0))
    assert buf.lookup(S + 400_000_000).x == pytest.approx(2.0)
    # ...until it is older than its own limit.
    buf.add(tf(S + 700_000_000, "odom", "base_link", 3.0, 0.0, 0.0))
    with pytest.raises(TransformError, match="stale transform map->odom"):
        buf.lookup(S + 700_000_000)
    with pytest.raises(TransformError, match="before the oldest"):
        buf.lookup(S - 1)


def test_history_is_bounded_by_time_and_count() -> None:
    buf = TfBuffer(odom_frame=None, history_s=1.0, max_samples=50)
    for k in range(200):
        buf.add(tf(k * 10_000_000, "map", "base_link", float(k), 0.0, 0.0))
    with pytest.raises(TransformError, match="before the oldest"):
        buf.lookup(0)
    assert buf.lookup(199 * 10_000_000).x == 199.0
    assert buf.lookup(151 * 10_000_000).x == 151.0
    with pytest.raises(TransformError):
        buf.lookup(140 * 10_000_000)  # dropped by the 50-sample bound (1 s would keep it)


def test_unrelated_frames_are_ignored_and_leading_slashes_tolerated() -> None:
    buf = TfBuffer(map_frame="map", odom_frame="odom", base_frame="base_footprint")
    assert not buf.add(tf(S, "odom", "base_link", 1.0, 0.0, 0.0))
    assert buf.add(tf(S, "/odom", "base_footprint", 1.0, 0.0, 0.0))
    assert buf.frames == ("map", "odom", "base_footprint")


def test_non_finite_transform_rejected_but_others_kept() -> None:
    buf = TfBuffer()
    with pytest.raises(TransformError, match="non-finite"):
        buf.add_all([tf(S, "map", "odom", math.nan, 0.0, 0.0),
                     tf(S, "odom", "base_link", 1.0, 0.0, 0.0)])
    assert buf.latest_stamp() == S


def test_slerp_and_yaw_helpers() -> None:
    q = quat_slerp(yaw_q(0.0), yaw_q(1.0), 0.25)
    assert yaw_of(q) == pytest.approx(0.25)
    a = tf(0, "a", "b", 1.0, 0.0, math.pi)
    b = tf(0, "b", "c", 1.0, 0.0, 0.0)
    c = compose(a, b)
    assert (c.x, c.y) == pytest.approx((0.0, 0.0), abs=1e-12)
    with pytest.raises(TransformError, match="cannot compose"):
        compose(b, a)


def test_tracked_pose() -> None:
    q = yaw_q(0.3)
    p = pose_from_tracked_pose(PoseStamped(S, "map", 1.0, 2.0, 0.0, *q))
    assert (p.x, p.y, p.yaw, p.stamp_ns) == pytest.approx((1.0, 2.0, 0.3, S))
    with pytest.raises(TransformError, match="frame 'odom'"):
        pose_from_tracked_pose(PoseStamped(S, "odom", 1.0, 2.0, 0.0, *q))
    with pytest.raises(TransformError, match="norm"):
        pose_from_tracked_pose(PoseStamped(S, "map", 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def test_real_bag_tf_matches_the_recorded_poses(datasets: Path) -> None:
    """The bag's world->uwb_02 /tf, interpolated, agrees with its PoseStamped stream."""
    from rosbags.rosbag2 import Reader

    codec = get_codec("humble")
    buf = TfBuffer(map_frame="world", odom_frame=None, base_frame="uwb_02",
                   history_s=30.0, max_samples=10_000)
    poses = []
    with Reader(datasets / "tiers_rosbag2" / "over_parallel") as reader:
        for conn, _t, raw in reader.messages():
            if conn.topic == "/tf":
                buf.add_all(codec.decode_tf(raw))
            elif conn.topic == "/vrpn_client_node/uwb_02/pose":
                poses.append(codec.decode_pose_stamped(raw))
    checked = 0
    for ps in poses[10:-10]:
        try:
            p = buf.lookup(ps.stamp_ns)
        except TransformError:
            continue
        assert p.x == pytest.approx(ps.x, abs=0.02)
        assert p.y == pytest.approx(ps.y, abs=0.02)
        checked += 1
    assert checked > 400
