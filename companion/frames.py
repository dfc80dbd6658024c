"""Site (survey) frame versus Cartographer's map frame: the pure 2D rigid transforms.

Cartographer holds its first submap at identity, so its ``map`` frame is the pose of
the tracking frame when the trajectory started, not the frame the anchors were
surveyed in. The site file names that start pose (``[frame.dock]``, a
``shared.config.DockConfig``); with it ``site_from_map`` is the dock pose and every
conversion is one composition:

* a Cartographer pose (map frame) becomes a site-frame pose for zones, anchor
  selection, drift, status and recordings (``SiteFrames.pose_to_site``);
* a surveyed anchor becomes a map-frame landmark pose for the pbstream
  (``SiteFrames.point_to_map``);
* a LandmarkList translation is in the tracking frame, the same in both frames,
  provided the bearing is predicted from a site-frame anchor and a site-frame pose.

The tag lever arm (``robot.tag_offset_m``) also lives here: ``tag_position`` is where
the range is measured from, ``landmark_z`` the anchors' height in the tracking frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.config import AnchorConfig, RobotConfig, SiteConfig


@dataclass(frozen=True)
class Rigid2:
    """A 2D rigid transform ``b_from_a``: a point ``p`` of frame a is ``R(yaw) p + t`` in b.

    Attributes:
        x: Translation x (m).
        y: Translation y (m).
        yaw: Rotation (rad).
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def __mul__(self, other: Rigid2) -> Rigid2:
        """Composition ``self ∘ other`` (``c_from_b * b_from_a = c_from_a``)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Rigid2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap(self.yaw + other.yaw),
        )

    def inverse(self) -> Rigid2:
        """The inverse transform ``a_from_b``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Rigid2(-(c * self.x + s * self.y), s * self.x - c * self.y, wrap(-self.yaw))

    def apply(self, x: float, y: float) -> tuple[float, float]:
        """A point of frame a expressed in frame b."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * x - s * y, self.y + s * x + c * y

    @property
    def is_identity(self) -> bool:
        """Exactly the identity (no conversion needed)."""
        return self.x == 0.0 and self.y == 0.0 and self.yaw == 0.0


def wrap(a: float) -> float:
    """An angle wrapped to (-π, π]."""
    return math.atan2(math.sin(a), math.cos(a))


def site_from_map(site: SiteConfig) -> Rigid2:
    """The dock pose of the site file: the map frame's origin in the site frame.

    Identity when the site names no dock (the robot starts at the site origin facing +x).
    """
    d = site.frame.dock
    if d is None:
        return Rigid2()
    return Rigid2(d.x_m, d.y_m, wrap(math.radians(d.yaw_deg)))


class SiteFrames:
    """Conversions between the map frame and the site frame for one trajectory."""

    def __init__(self, site_from_map: Rigid2) -> None:
        """Create the conversions from ``site_from_map`` (the start pose in the site frame)."""
        self.site_from_map = site_from_map
        self.map_from_site = site_from_map.inverse()

    @classmethod
    def of(cls, site: SiteConfig) -> SiteFrames:
        """The conversions of a site file's ``[frame.dock]``."""
        return cls(site_from_map(site))

    def pose_to_site(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """A map-frame pose of the tracking frame in the site frame."""
        p = self.site_from_map * Rigid2(x, y, yaw)
        return p.x, p.y, p.yaw

    def pose_to_map(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """A site-frame pose in the map frame."""
        p = self.map_from_site * Rigid2(x, y, yaw)
        return p.x, p.y, p.yaw

    def point_to_map(self, x: float, y: float) -> tuple[float, float]:
        """A site-frame point (an anchor) in the map frame."""
        return self.map_from_site.apply(x, y)

    def point_to_site(self, x: float, y: float) -> tuple[float, float]:
        """A map-frame point in the site frame."""
        return self.site_from_map.apply(x, y)


def tag_position(robot: RobotConfig, x: float, y: float, yaw: float) -> tuple[float, float]:
    """Where the tag is horizontally, for a tracking-frame pose (any frame, same frame out)."""
    ox, oy, _ = robot.tag_offset_m
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * ox - s * oy, y + s * ox + c * oy


def landmark_z(anchor: AnchorConfig, robot: RobotConfig) -> float:
    """The anchor's height in the tracking frame (and in the map frame, on a flat floor).

    The tracking frame sits ``tag_height_m - tag_offset_m[2]`` above the floor, so this
    is ``anchor.z - tag_height_m + tag_offset_m[2]``. The landmark observations and the
    pbstream's landmark poses both use it, so a frozen landmark and its observations agree.
    """
    return anchor.z - robot.tag_height_m + robot.tag_offset_m[2]


def anchor_in_map(site: SiteConfig, anchor: AnchorConfig) -> tuple[float, float, float]:
    """A surveyed anchor as a map-frame landmark position (x, y, z)."""
    x, y = SiteFrames.of(site).point_to_map(anchor.x, anchor.y)
    return x, y, landmark_z(anchor, site.robot)
