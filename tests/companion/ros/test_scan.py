"""The wall fit's message side: LaserScan readings to tracking-frame points, into the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.errors import RosMessageError
from companion.ros.messages import LaserScan, get_codec
from companion.ros.scan import feed_scan, scan_points

CODEC = get_codec("jazzy")
NAN, INF = float("nan"), float("inf")


def _scan(ranges: list[float], angle_min: float = 0.0, inc: float = math.pi / 2,
          rmin: float = 0.2, rmax: float = 10.0, stamp: int = 5) -> LaserScan:
    return LaserScan(stamp, "laser", angle_min, angle_min + inc * (len(ranges) - 1), inc,
                     0.0, 0.1, rmin, rmax, np.array(ranges, dtype=np.float32),
                     np.zeros(0, dtype=np.float32))


class Target:
    """Records what it is given, like CompanionLoop.on_scan."""

    def __init__(self) -> None:
        self.got: list[tuple[int, np.ndarray]] = []

    def on_scan(self, stamp_ns: int, points: np.ndarray) -> None:
        self.got.append((stamp_ns, points))


def test_readings_at_angle_min_plus_i_increments_identity_pose() -> None:
    # 0, 90, 180, 270 degrees: (1, 0), (0, 2), (-3, 0), (0, -4) in the laser frame.
    pts = scan_points(_scan([1.0, 2.0, 3.0, 4.0]))
    assert pts.shape == (4, 2) and pts.dtype == np.float64
    np.testing.assert_allclose(pts, [[1, 0], [0, 2], [-3, 0], [0, -4]], atol=1e-12)


def test_out_of_range_nan_and_inf_readings_are_dropped() -> None:
    # range_min 0.2, range_max 10: 0.1 too short, 12 too long, NaN, +inf and -inf no
    # returns; 0.2 and 10.0 are on the limits and kept. Angles 0.1 rad apart from -0.3.
    ranges = [0.1, 0.2, NAN, 5.0, INF, 10.0, 12.0, -INF]
    pts = scan_points(_scan(ranges, angle_min=-0.3, inc=0.1))
    kept = [(1, 0.2), (3, 5.0), (5, 10.0)]
    want = [(r * math.cos(-0.3 + 0.1 * i), r * math.sin(-0.3 + 0.1 * i)) for i, r in kept]
    np.testing.assert_allclose(pts, want, atol=1e-6)  # float32 angles in the message
    assert np.isfinite(pts).all()


def test_a_clockwise_sweep_has_a_negative_increment() -> None:
    pts = scan_points(_scan([1.0, 1.0], angle_min=0.0, inc=-math.pi / 2))
    np.testing.assert_allclose(pts, [[1, 0], [0, -1]], atol=1e-12)


def test_lidar_pose_rotates_then_translates() -> None:
    # The LiDAR 0.3 m ahead, 0.1 m to the right, turned 90 degrees left. A return 2 m
    # straight ahead of it is 2 m to the robot's left: (0.3, -0.1) + (0, 2).
    # A return 1 m to the LiDAR's left (90 degrees) points backwards: (0.3 - 1, -0.1).
    pts = scan_points(_scan([2.0, 1.0]), (0.3, -0.1, 90.0))
    np.testing.assert_allclose(pts, [[0.3, 1.9], [-0.7, -0.1]], atol=1e-12)
    # 180 degrees (a LiDAR mounted backwards): ahead of it is behind the robot.
    pts = scan_points(_scan([2.0]), (-0.2, 0.0, 180.0))
    np.testing.assert_allclose(pts, [[-2.2, 0.0]], atol=1e-12)
    # -30 degrees, a general case: R(-30) (1.5 cos 45, 1.5 sin 45) + (0.05, 0.02).
    pts = scan_points(_scan([1.5], angle_min=math.pi / 4), (0.05, 0.02, -30.0))
    a = math.radians(45.0 - 30.0)
    np.testing.assert_allclose(pts, [[0.05 + 1.5 * math.cos(a), 0.02 + 1.5 * math.sin(a)]],
                               atol=1e-7)


def test_no_reading_kept_gives_an_empty_array() -> None:
    for ranges in ([], [NAN, INF, 0.0]):
        pts = scan_points(_scan(ranges))
        assert pts.shape == (0, 2)


@pytest.mark.parametrize("field", ["angle_min", "angle_increment", "range_min", "range_max"])
def test_a_non_finite_limit_is_refused(field: str) -> None:
    import msgspec

    sc = msgspec.structs.replace(_scan([1.0, 2.0]), **{field: NAN})
    with pytest.raises(RosMessageError, match="non-finite"):
        scan_points(sc)


def test_feed_scan_decodes_converts_and_gives_the_header_stamp() -> None:
    t = Target()
    cdr = CODEC.encode_laser_scan(_scan([1.0, NAN, 3.0], stamp=1_700_000_000_123_456_789))
    assert feed_scan(CODEC, cdr, t, (1.0, 0.0, 0.0)) == 2
    [(stamp, pts)] = t.got
    assert stamp == 1_700_000_000_123_456_789
    # The increment went through the message as a float32 (pi/2 rounded).
    np.testing.assert_allclose(pts, [[2.0, 0.0], [-2.0, 0.0]], atol=1e-6)


def test_feed_scan_raises_and_the_target_never_sees_bad_bytes() -> None:
    t = Target()
    for bad in (b"\x00\x01\x00\x00junk", b"", CODEC.encode_tf([]),
                CODEC.encode_laser_scan(_scan([1.0], inc=NAN))):
        with pytest.raises(RosMessageError, match="LaserScan"):
            feed_scan(CODEC, bad, t)
    assert t.got == []
