"""The layout of a recording: its topics, their message types, and the bag a name gives."""

from __future__ import annotations

from pathlib import Path
from typing import Final

from companion.ros.messages import (
    LANDMARK_LIST,
    LASER_SCAN,
    MARKER_ARRAY,
    ODOMETRY,
    POSE_STAMPED,
    STRING,
    TF_MESSAGE,
)

TOPIC_TF: Final = "/tf"
TOPIC_TRACKED_POSE: Final = "/tracked_pose"
TOPIC_LANDMARK: Final = "/landmark"
TOPIC_RANGES: Final = "/uwbcarto/ranges"
TOPIC_STATUS: Final = "/uwbcarto/status"
TOPIC_MARKERS: Final = "/uwb_carto/markers"
TOPIC_TRUTH: Final = "/uwbcarto/sim/truth"
TOPIC_ODOM: Final = "/odom"
TOPIC_ODOM_SCALED: Final = "/odom_scaled"
TOPIC_SCAN: Final = "/scan"
TOPICS: Final = {
    TOPIC_TF: TF_MESSAGE,
    TOPIC_TRACKED_POSE: POSE_STAMPED,
    TOPIC_LANDMARK: LANDMARK_LIST,
    TOPIC_RANGES: STRING,
    TOPIC_STATUS: STRING,
    TOPIC_MARKERS: MARKER_ARRAY,
    TOPIC_TRUTH: POSE_STAMPED,
    TOPIC_ODOM: ODOMETRY,
    TOPIC_ODOM_SCALED: ODOMETRY,
    TOPIC_SCAN: LASER_SCAN,
}
"""Topic → message type of every recording."""

OPTIONAL_TOPICS: Final = frozenset({TOPIC_TRUTH, TOPIC_ODOM, TOPIC_ODOM_SCALED, TOPIC_SCAN})
"""Topics only some sessions carry: the simulator's truth, and the odometry and scans the
companion reads only with ``fusion.odometry_scale = "estimate"`` / ``fusion.across = "walls"``."""


def bag_dir_for(path: Path | str) -> Path:
    """The rosbag2 directory for a requested ``OUT.mcap``: ``OUT/`` (with ``OUT/OUT.mcap``).

    A rosbag2 bag is a directory (``metadata.yaml`` + the storage file); a ``.mcap``
    suffix is dropped so ``record run1.mcap`` gives ``run1/run1.mcap``.
    """
    p = Path(path)
    return p.with_suffix("") if p.suffix == ".mcap" else p


__all__ = [
    "OPTIONAL_TOPICS", "TOPICS", "TOPIC_LANDMARK", "TOPIC_MARKERS", "TOPIC_ODOM",
    "TOPIC_ODOM_SCALED", "TOPIC_RANGES", "TOPIC_SCAN", "TOPIC_STATUS", "TOPIC_TF",
    "TOPIC_TRACKED_POSE", "TOPIC_TRUTH", "bag_dir_for",
]
