"""The wall fit's message side: a robot's ``sensor_msgs/LaserScan`` CDR to tracking-frame points.

Pure: ``scan_points(scan, lidar_pose)`` turns one decoded scan into the ``(n, 2)`` array
``companion.core.loop.CompanionLoop.on_scan`` takes (x forward, y left, metres, in the
tracking frame):

* a reading is a return when it is finite and within ``[range_min, range_max]``; the
  others (NaN, inf, the drivers' 0 or max-range "no echo") are dropped;
* reading ``i`` lies at ``angle_min + i * angle_increment`` in the LiDAR's frame, so the
  point there is ``(r cos a, r sin a)`` (``angle_max`` is not used: drivers round it);
* the point goes into the tracking frame through ``robot.lidar_pose = (x_m, y_m,
  yaw_deg)``: rotated by the yaw, then translated.

``feed_scan(codec, cdr, target, lidar_pose)`` decodes, converts and hands the points to
the loop with the scan's header stamp. All of it is vectorised: a scan has up to a few
thousand readings and comes at 10-40 Hz. The shell (``companion.app.CompanionApp``) owns
the Zenoh side and the thread.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import numpy.typing as npt

from companion.errors import RosMessageError
from companion.ros.messages import LASER_SCAN, LaserScan, RosCodec

__all__ = ["ScanTarget", "feed_scan", "scan_points"]

LidarPose = tuple[float, float, float]
"""``(x_m, y_m, yaw_deg)`` of the LiDAR in the tracking frame (``RobotConfig.lidar_pose``)."""


class ScanTarget(Protocol):
    """What ``feed_scan`` needs: ``companion.core.loop.CompanionLoop`` has it."""

    def on_scan(self, stamp_ns: int, points: np.ndarray) -> object:
        """One scan as ``(n, 2)`` tracking-frame points (m)."""
        ...


def scan_points(scan: LaserScan,
                lidar_pose: LidarPose = (0.0, 0.0, 0.0)) -> npt.NDArray[np.float64]:
    """The returns of one scan as ``(n, 2)`` points in the tracking frame (m).

    Args:
        scan: The decoded scan.
        lidar_pose: The LiDAR's ``(x_m, y_m, yaw_deg)`` in the tracking frame.

    Returns:
        One row ``(x, y)`` per kept reading, in reading order (``(0, 2)`` when none).

    Raises:
        RosMessageError: an angle or range limit that is not finite (no reading could be
            placed), or ranges that are not one-dimensional.
    """
    limits = (scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max)
    if not all(math.isfinite(v) for v in limits):
        raise RosMessageError(
            f"{LASER_SCAN} has a non-finite angle or range limit: angle_min "
            f"{scan.angle_min}, angle_increment {scan.angle_increment}, range_min "
            f"{scan.range_min}, range_max {scan.range_max}")
    r = np.asarray(scan.ranges, dtype=np.float64)
    if r.ndim != 1:
        raise RosMessageError(f"{LASER_SCAN} ranges must be one-dimensional, not {r.shape}")
    # NaN fails both comparisons and +-inf one of them (the limits are finite), so the
    # range test alone drops them.
    keep = np.flatnonzero((r >= scan.range_min) & (r <= scan.range_max))
    rk = r[keep]
    x0, y0, yaw_deg = lidar_pose
    # Rotating the point (r cos a, r sin a) by the yaw is the point at angle a + yaw.
    a = scan.angle_min + keep * scan.angle_increment + math.radians(yaw_deg)
    out = np.empty((rk.size, 2), dtype=np.float64)
    out[:, 0] = x0 + rk * np.cos(a)
    out[:, 1] = y0 + rk * np.sin(a)
    return out


def feed_scan(codec: RosCodec, cdr: bytes, target: ScanTarget,
              lidar_pose: LidarPose = (0.0, 0.0, 0.0)) -> int:
    """One ``sensor_msgs/LaserScan`` (CDR) into ``target.on_scan``.

    Args:
        codec: The CDR codec.
        cdr: The robot's message, with its 4-byte header.
        target: Takes the stamp (header, ns) and the points (the companion's loop).
        lidar_pose: The LiDAR's ``(x_m, y_m, yaw_deg)`` in the tracking frame.

    Returns:
        How many points the target got.

    Raises:
        RosMessageError: the bytes are not a usable ``sensor_msgs/LaserScan``; the
            target has not seen the message.
    """
    scan = codec.decode_laser_scan(cdr)
    pts = scan_points(scan, lidar_pose)
    target.on_scan(scan.stamp_ns, pts)
    return int(pts.shape[0])
