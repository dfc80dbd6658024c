"""``Pose2D`` from ``companion.fusion``, with a same-shape fallback while that module is absent.

The fusion core is written in parallel; until it lands, this keeps the ROS I/O
importable and tested with a Struct of exactly the agreed fields.
"""

from __future__ import annotations

import msgspec

try:
    from companion.fusion import Pose2D  # type: ignore[import-untyped,unused-ignore]
except ImportError:  # pragma: no cover - only before companion/fusion.py exists

    class Pose2D(msgspec.Struct, frozen=True):  # type: ignore[no-redef]
        """A 2-D pose in the map frame (same fields as ``companion.fusion.Pose2D``)."""

        stamp_ns: int
        x: float
        y: float
        yaw: float


__all__ = ["Pose2D"]
