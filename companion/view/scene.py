"""What a picture of the site and of one fusion cycle shows, as plain geometry (pure).

Both pictures of the project draw from here: the Rerun view (``companion.view``) and the
RViz/Foxglove markers (``companion.ros.markers``). Everything is in the site (survey)
frame, the frame of the anchors, zones and corridor and of the status record's ``x, y``.

* ``SiteLayout`` (``site_layout(site)``): the corridor outline, one box per zone with its
  colour, the turnaround areas, the anchors with their ids.
* ``CycleView`` (``cycle_view(layout, status, pose, landmarks)``): one cycle: the pose
  and heading, the zone and the anchor used (or considered), the range circle
  (the horizontal range around that anchor), the landmark observation as a ray from the
  robot to where the observation puts the anchor, with its weight, or the reason there
  was none.

The observation ray is exact when the cycle's LandmarkList and a heading are known
(the entry is in the tracking frame: ``p + R(yaw)·(x, y)``); from a status record alone
it is rebuilt the way the fusion builds it with the pose-side bearing (the point at the
horizontal range from the anchor on the line toward the pose), and says so (``exact``).
"""

from __future__ import annotations

import math
from typing import Final

import msgspec

from shared.config import SiteConfig
from shared.records import CompanionStatus

Rgba = tuple[int, int, int, int]
Point = tuple[float, float]

# Zone fills: pale, distinct, readable under dark anchor labels (tab10 lightened).
ZONE_COLORS: Final[tuple[Rgba, ...]] = (
    (174, 199, 232, 110), (255, 187, 120, 110), (152, 223, 138, 110), (255, 152, 150, 110),
    (197, 176, 213, 110), (196, 156, 148, 110), (247, 182, 210, 110), (219, 219, 141, 110),
)
ANCHOR_COLOR: Final[Rgba] = (255, 127, 14, 255)
ACTIVE_COLOR: Final[Rgba] = (255, 215, 0, 255)
POSE_COLOR: Final[Rgba] = (44, 160, 44, 255)
TRUTH_COLOR: Final[Rgba] = (20, 20, 20, 255)
RANGE_COLOR: Final[Rgba] = (31, 119, 180, 255)
RAY_COLOR: Final[Rgba] = (214, 39, 40, 255)
OUTLINE_COLOR: Final[Rgba] = (90, 90, 90, 255)
TURNAROUND_COLOR: Final[Rgba] = (128, 128, 128, 60)
REFERENCE_COLOR: Final[Rgba] = (148, 103, 189, 255)


class AnchorMark(msgspec.Struct, frozen=True):
    """A surveyed anchor as drawn.

    Attributes:
        id: Anchor id.
        x: Site x (m).
        y: Site y (m).
        z: Height (m).
    """

    id: str
    x: float
    y: float
    z: float


class ZoneBox(msgspec.Struct, frozen=True):
    """A zone as an axis-aligned box across the corridor.

    Attributes:
        name: Zone name.
        anchor: Anchor owning the zone.
        x0: Min x (m).
        y0: Min y (m).
        x1: Max x (m).
        y1: Max y (m).
        color: Fill colour (RGBA).
    """

    name: str
    anchor: str
    x0: float
    y0: float
    x1: float
    y1: float
    color: Rgba


class SiteLayout(msgspec.Struct, frozen=True):
    """The static picture of a site.

    Attributes:
        name: Site name.
        outline: Closed polygon of the corridor (first point repeated at the end).
        zones: One box per zone, in order.
        turnarounds: Boxes of the turnaround areas at both ends.
        anchors: The anchors.
        zone_anchor: Zone name → anchor id.
    """

    name: str
    outline: tuple[Point, ...]
    zones: tuple[ZoneBox, ...]
    turnarounds: tuple[ZoneBox, ...]
    anchors: tuple[AnchorMark, ...]
    zone_anchor: dict[str, str]

    def anchor(self, anchor_id: str | None) -> AnchorMark | None:
        """The anchor with this id, or None."""
        return next((a for a in self.anchors if a.id == anchor_id), None)


def _box(along0: float, along1: float, across0: float, across1: float, axis: str
         ) -> tuple[float, float, float, float]:
    if axis == "x":
        return along0, across0, along1, across1
    return across0, along0, across1, along1


def site_layout(site: SiteConfig) -> SiteLayout:
    """The corridor, zones, turnarounds and anchors of a site, in the site frame.

    The corridor spans ``origin_m .. origin_m + length_m`` along its axis and
    ``0 .. width_m`` across it (the convention of the site files and the simulator);
    an open-ended first or last zone is clipped to the corridor.
    """
    c = site.corridor
    lo, hi = c.origin_m, c.origin_m + c.length_m
    x0, y0, x1, y1 = _box(lo, hi, 0.0, c.width_m, c.axis)
    outline = ((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))
    zones = []
    for i, z in enumerate(site.zones):
        a = lo if z.start_m is None else max(lo, z.start_m)
        b = hi if z.end_m is None else min(hi, z.end_m)
        bx = _box(a, b, 0.0, c.width_m, c.axis)
        zones.append(ZoneBox(z.name, z.anchor, *bx, ZONE_COLORS[i % len(ZONE_COLORS)]))
    turn = []
    if c.turnaround_m > 0:
        for name, a, b in (("near", lo, lo + c.turnaround_m), ("far", hi - c.turnaround_m, hi)):
            turn.append(ZoneBox(f"turnaround {name}", "", *_box(a, b, 0.0, c.width_m, c.axis),
                                TURNAROUND_COLOR))
    return SiteLayout(
        name=site.name,
        outline=outline,
        zones=tuple(zones),
        turnarounds=tuple(turn),
        anchors=tuple(AnchorMark(a.id, a.x, a.y, a.z) for a in site.anchors),
        zone_anchor={z.name: z.anchor for z in site.zones},
    )


def circle(cx: float, cy: float, r: float, n: int = 72) -> tuple[Point, ...]:
    """A closed polyline of ``n`` segments approximating a circle."""
    return tuple(
        (cx + r * math.cos(2 * math.pi * k / n), cy + r * math.sin(2 * math.pi * k / n))
        for k in range(n + 1)
    )


class Ray(msgspec.Struct, frozen=True):
    """The landmark observation as drawn: from the robot to the observed anchor position.

    Attributes:
        anchor: Landmark (anchor) id.
        x0: Robot x (m).
        y0: Robot y (m).
        x1: Where the observation puts the anchor, x (m).
        y1: y (m).
        weight: translation_weight.
        exact: True when taken from the published LandmarkList entry and a known heading;
            False when rebuilt from the status record (pose-side bearing).
    """

    anchor: str
    x0: float
    y0: float
    x1: float
    y1: float
    weight: float
    exact: bool


class CycleView(msgspec.Struct, frozen=True):
    """One fusion cycle as drawn.

    Attributes:
        stamp_ns: Pose stamp of the cycle.
        x: Pose x (m), NaN when unknown.
        y: Pose y (m), NaN when unknown.
        yaw: Heading (rad), None when unknown (status records carry no heading).
        zone: Zone name ("" when unknown).
        anchor: Anchor used, or the zone's anchor considered when none was used, or None.
        used: Whether a landmark was sent this cycle.
        range_circle: ``(cx, cy, r)`` of the horizontal range around ``anchor``, or None.
        ray: The observation, or None when no landmark was sent.
        reason: Why no landmark was sent (None when one was).
        weight: The weight of the cycle (0 when none).
        entries: Entries in the cycle's LandmarkList (more than one with
            ``fusion.anchors = "all"``; ``ray`` draws the status record's anchor).
    """

    stamp_ns: int
    x: float
    y: float
    yaw: float | None
    zone: str
    anchor: str | None
    used: bool
    range_circle: tuple[float, float, float] | None
    ray: Ray | None
    reason: str | None
    weight: float
    entries: int = 0


class Entry(msgspec.Struct, frozen=True):
    """What ``cycle_view`` needs of a LandmarkList entry (``companion.ros.messages``).

    Attributes:
        id: Landmark id.
        x: Tracking-frame x (m).
        y: Tracking-frame y (m).
        translation_weight: The weight.
    """

    id: str
    x: float
    y: float
    translation_weight: float


def cycle_view(
    layout: SiteLayout,
    status: CompanionStatus,
    yaw: float | None = None,
    entries: tuple[Entry, ...] | None = None,
) -> CycleView:
    """The picture of one cycle from its status record (and its LandmarkList and heading).

    Args:
        layout: The site.
        status: The cycle's status record.
        yaw: The heading at the cycle's stamp (from ``/tf``), None if unknown.
        entries: The entries of the LandmarkList published for this cycle, None if
            not known (then the ray is rebuilt from the status record).
    """
    x, y = status.x, status.y
    anchor_id = status.anchor or layout.zone_anchor.get(status.zone)
    anc = layout.anchor(anchor_id)
    rh = status.horizontal_range_m
    circ = (anc.x, anc.y, rh) if anc is not None and math.isfinite(rh) and rh > 0 else None
    ray = None
    pose_ok = math.isfinite(x) and math.isfinite(y)
    if status.landmarks > 0 and pose_ok:
        entry = None
        if entries and yaw is not None:
            entry = next((e for e in entries if e.id == status.anchor), entries[0])
        if entry is not None and yaw is not None:
            c, s = math.cos(yaw), math.sin(yaw)
            ray = Ray(entry.id, x, y, x + c * entry.x - s * entry.y, y + s * entry.x + c * entry.y,
                      entry.translation_weight, True)
        elif anc is not None and circ is not None:
            dx, dy = x - anc.x, y - anc.y
            d = math.hypot(dx, dy)
            if d > 0:
                # The fusion's entry: the anchor at the measured horizontal range along
                # the bearing from the pose toward the surveyed anchor.
                ray = Ray(anc.id, x, y, x - rh * dx / d, y - rh * dy / d, status.weight, False)
    return CycleView(
        stamp_ns=status.stamp_ns,
        x=x,
        y=y,
        yaw=yaw,
        zone=status.zone,
        anchor=anchor_id,
        used=status.landmarks > 0,
        range_circle=circ,
        ray=ray,
        reason=status.reason,
        weight=status.weight,
        entries=status.landmarks,
    )


__all__ = [
    "ACTIVE_COLOR",
    "ANCHOR_COLOR",
    "AnchorMark",
    "CycleView",
    "Entry",
    "Ray",
    "SiteLayout",
    "ZoneBox",
    "circle",
    "cycle_view",
    "site_layout",
]
