"""The odometry relay's message side: pose out of the message, the relayed message back."""

from __future__ import annotations

import math

import pytest

from companion.errors import CompanionError, RosMessageError
from companion.ros.messages import Odometry, get_codec
from companion.ros.odometry import planar_pose, relay_odometry, relayed_odometry

CODEC = get_codec("jazzy")


def _odom(yaw: float, roll: float = 0.0, x: float = 3.0) -> Odometry:
    cz, sz = math.cos(yaw / 2), math.sin(yaw / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return Odometry(
        7, "odom", "base_link", x, -1.0, 0.2, sr * cz, sr * sz, cr * sz, cr * cz,
        pose_covariance=(0.1,) * 36, vx=1.0, vy=-0.2, vz=0.05, wx=0.01, wy=0.02, wz=0.3,
        twist_covariance=(0.2,) * 36,
    )


class FakeLoop:
    """Records the poses it is given; shifts x by 1 and reports a scale of 1.25."""

    def __init__(self) -> None:
        self.poses: list[tuple[float, float, float]] = []

    def on_odometry(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        if not math.isfinite(x):
            raise CompanionError("not finite")
        self.poses.append((x, y, yaw))
        return (x + 1.0, y, yaw)

    @property
    def odometry_scale(self) -> float:
        return 1.25


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi - 1e-6])
def test_planar_pose_takes_the_yaw_of_a_tilted_quaternion(yaw: float) -> None:
    x, y, got = planar_pose(_odom(yaw, roll=0.05))
    assert (x, y) == (3.0, -1.0)
    assert got == pytest.approx(yaw, abs=1e-12)


def test_relayed_message_keeps_all_but_x_y_and_linear_twist() -> None:
    raw = _odom(0.4, roll=0.05)
    out = relayed_odometry(raw, (10.0, 20.0, 0.4), 1.5)
    assert (out.x, out.y, out.z) == (10.0, 20.0, raw.z)
    assert (out.qx, out.qy, out.qz, out.qw) == (raw.qx, raw.qy, raw.qz, raw.qw)
    assert (out.vx, out.vy, out.vz) == (1.5, raw.vy * 1.5, raw.vz * 1.5)
    assert (out.wx, out.wy, out.wz) == (raw.wx, raw.wy, raw.wz)
    assert (out.stamp_ns, out.frame_id, out.child_frame_id) == (7, "odom", "base_link")
    assert out.pose_covariance == raw.pose_covariance
    assert out.twist_covariance == raw.twist_covariance


def test_relay_odometry_goes_through_the_loop() -> None:
    loop = FakeLoop()
    raw = _odom(0.4)
    out = CODEC.decode_odometry(relay_odometry(CODEC, CODEC.encode_odometry(raw), loop))
    assert loop.poses == [pytest.approx((3.0, -1.0, 0.4))]
    assert (out.x, out.vx) == (4.0, 1.25)


def test_relay_odometry_raises_and_the_loop_never_sees_bad_bytes() -> None:
    loop = FakeLoop()
    with pytest.raises(RosMessageError, match="Odometry"):
        relay_odometry(CODEC, b"\x00\x01\x00\x00junk", loop)
    assert loop.poses == []
    with pytest.raises(CompanionError):
        relay_odometry(CODEC, CODEC.encode_odometry(_odom(0.0, x=math.nan)), loop)
