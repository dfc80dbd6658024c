"""The odometry relay's message side: raw ``nav_msgs/Odometry`` CDR in, the relayed CDR out.

Pure: ``relay_odometry(codec, cdr, relay)`` decodes the robot's raw wheel odometry, hands
its planar pose (x, y, yaw of the quaternion) to ``relay.on_odometry`` (in the companion,
``companion.core.loop.CompanionLoop``, whose ``OdometryRelay`` re-integrates it with the
estimated distance scale) and returns the CDR of the odometry Cartographer takes
(``relayed_odometry``):

* header and ``child_frame_id`` unchanged (the relayed pose is in the same odom frame);
* position x, y from the relay, z unchanged;
* orientation unchanged: the relay rescales translations only, so its heading is the raw
  one, and the original quaternion keeps roll and pitch bit for bit;
* twist linear × the current scale (a body-frame velocity scales like the increments it
  integrates to), angular unchanged;
* both covariances copied (cartographer_ros reads only the pose).

The shell (``companion.app.CompanionApp``) owns the Zenoh side and the thread.
"""

from __future__ import annotations

from typing import Protocol

import msgspec

from companion.ros.messages import Odometry, RosCodec
from companion.ros.tf import yaw_of

__all__ = ["OdometryRelayTarget", "planar_pose", "relay_odometry", "relayed_odometry"]


class OdometryRelayTarget(Protocol):
    """What ``relay_odometry`` needs: ``companion.core.loop.CompanionLoop`` has both."""

    def on_odometry(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """One raw odometry pose in, the relayed one out (raises ``CompanionError``)."""
        ...

    @property
    def odometry_scale(self) -> float:
        """The distance scale applied now."""
        ...


def planar_pose(odom: Odometry) -> tuple[float, float, float]:
    """``(x, y, yaw)`` of an odometry message's pose (yaw from its quaternion)."""
    return odom.x, odom.y, yaw_of((odom.qx, odom.qy, odom.qz, odom.qw))


def relayed_odometry(raw: Odometry, pose: tuple[float, float, float], scale: float) -> Odometry:
    """The relayed message: ``raw`` with the relayed x, y and its linear twist scaled.

    Args:
        raw: The robot's odometry message.
        pose: The relayed ``(x, y, yaw)``; its yaw is the raw heading, so the original
            quaternion is kept (module docstring).
        scale: The distance scale in force for this message.
    """
    x, y, _ = pose
    return msgspec.structs.replace(
        raw, x=x, y=y, vx=raw.vx * scale, vy=raw.vy * scale, vz=raw.vz * scale
    )


def relay_odometry(codec: RosCodec, cdr: bytes, relay: OdometryRelayTarget) -> bytes:
    """One raw ``nav_msgs/Odometry`` (CDR) in, the relayed one (CDR) out.

    Args:
        codec: The CDR codec.
        cdr: The robot's message, with its 4-byte header.
        relay: Takes the pose and supplies the scale (the companion's loop).

    Raises:
        RosMessageError: the bytes are not a ``nav_msgs/Odometry`` (or it cannot be
            re-encoded); the relay has not seen the message.
        CompanionError: the relay refused the pose (not finite).
    """
    raw = codec.decode_odometry(cdr)
    pose = relay.on_odometry(*planar_pose(raw))
    return codec.encode_odometry(relayed_odometry(raw, pose, relay.odometry_scale))
