"""A short recorded run for the view tests: the real fusion driven along the corridor, bagged."""

from __future__ import annotations

import math
from pathlib import Path

from companion.core.fusion import FusionCycle
from companion.recording.record import BagRecorder
from companion.ros.messages import Transform, get_codec
from tests.companion.helpers import DT, pose, site, stamp, true_range, update

CODEC = get_codec()


def make_bag(path: Path, seconds: float = 20.0, x0: float = 5.0, speed: float = 1.0) -> Path:
    """Drive x0 → x0 + speed·seconds at 20 Hz; every topic a live companion records.

    The robot's odometry drifts 3 % long, so drift and weights move; ranges are the true
    ones. Returns the bag directory.
    """
    s = site()
    fusion = FusionCycle(s, "uwb")
    n = round(seconds * 1e9 / DT)
    with BagRecorder(path, CODEC) as rec:
        for k in range(n):
            t = stamp(k)
            x_true = x0 + speed * k * DT / 1e9
            x_est = x0 + 1.03 * speed * k * DT / 1e9
            if k % 2 == 0:  # ranges at 10 Hz, every anchor
                rec_ranges = update(t, {a.id: true_range(s, a.id, x_true, 1.27)
                                        for a in s.anchors}, seq=k // 2)
                fusion.on_ranges(rec_ranges)
                rec.write_ranges(t, rec_ranges)
            p = pose(k, x_est)
            rec.write_tf(t, CODEC.encode_tf([
                Transform(t, "map", "odom", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
                Transform(t, "odom", "base_link", p.x, p.y, 0.0, 0.0, 0.0,
                          math.sin(p.yaw / 2), math.cos(p.yaw / 2)),
            ]))
            out = fusion.step(p)
            rec.write_landmarks(t, CODEC.encode_landmark_list(t, "base_link", out.landmarks))
            rec.write_status(t, out.status)
    return rec.path
