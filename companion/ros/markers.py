"""RViz/Foxglove markers of the site and of the current cycle: ``visualization_msgs/MarkerArray``.

Pure: ``MarkerStream(site, codec, rate_hz)`` decides which cycles get an array and
returns its bytes (the companion's shell publishes them); ``site_markers(layout, ...)``
and ``cycle_markers(layout, view, ...)`` build
``Marker`` values from ``companion.view.scene`` (the same picture ``uwb-carto view`` draws);
``MarkerCodec(codec)`` turns a list of them into the CDR bytes of a MarkerArray with
rosbags' typestore (the message definitions of the codec's distro) and back.

What the array shows (namespaces, ids):

============== ===================================================================
``corridor``   0: the outline, LINE_STRIP
``zones``      i: one flat CUBE per zone in its colour; ``zone_labels`` i: TEXT
``turnarounds`` i: flat grey CUBEs at both ends
``anchors``    0: SPHERE_LIST of the anchors; ``anchor_labels`` i: TEXT with the ids
``active``     0: the anchor used (gold) or considered (grey), SPHERE; DELETE when none
``range``      0: the range circle around it (horizontal range), LINE_STRIP; DELETE
``observation`` 0: ARROW from the robot to the observed anchor position; DELETE when the
               list is empty; ``observation_label`` 0: TEXT with the weight or the reason
============== ===================================================================

Frames: markers are in the map frame (``frame_id``, default ``map``): the site
coordinates of the layout go through ``companion.core.frames.SiteFrames.point_to_map``, so
they line up with Cartographer's map in RViz. The dynamic markers carry a lifetime of a few
publishing periods, so they vanish when the companion stops.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

import msgspec

from companion.core.frames import Rigid2, SiteFrames
from companion.errors import RosMessageError
from companion.ros.messages import MARKER_ARRAY, RosCodec, stamp_from_ros
from companion.view.scene import (
    ACTIVE_COLOR,
    ANCHOR_COLOR,
    OUTLINE_COLOR,
    RANGE_COLOR,
    RAY_COLOR,
    CycleView,
    Rgba,
    SiteLayout,
    circle,
)

MARKER: Final = "visualization_msgs/msg/Marker"
# visualization_msgs/Marker type and action constants (same in Humble and Jazzy).
ARROW: Final = 0
CUBE: Final = 1
SPHERE: Final = 2
LINE_STRIP: Final = 4
SPHERE_LIST: Final = 7
TEXT_VIEW_FACING: Final = 9
ADD: Final = 0
DELETE: Final = 2
_GREY: Final[Rgba] = (160, 160, 160, 255)
_TEXT: Final[Rgba] = (20, 20, 20, 255)

Vec3 = tuple[float, float, float]


class Marker(msgspec.Struct, frozen=True):
    """One ``visualization_msgs/Marker`` (the fields the companion uses).

    Attributes:
        ns: Namespace.
        id: Id within the namespace.
        type: Marker type (``ARROW``, ``CUBE``...).
        action: ``ADD`` or ``DELETE``.
        position: Pose position (m).
        yaw: Pose heading about z (rad).
        scale: Scale (meaning depends on the type).
        color: RGBA in 0..255.
        points: Points (LINE_STRIP, SPHERE_LIST, ARROW start/end).
        text: Text (TEXT_VIEW_FACING).
        lifetime_s: 0 = forever.
    """

    ns: str
    id: int
    type: int
    action: int = ADD
    position: Vec3 = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    scale: Vec3 = (1.0, 1.0, 1.0)
    color: Rgba = (255, 255, 255, 255)
    points: tuple[Vec3, ...] = ()
    text: str = ""
    lifetime_s: float = 0.0


def _delete(ns: str) -> Marker:
    return Marker(ns=ns, id=0, type=ARROW, action=DELETE)


def site_markers(layout: SiteLayout, frames: SiteFrames | None = None,
                 floor_z: float = 0.0) -> list[Marker]:
    """The static picture: corridor, zones, turnarounds, anchors and their labels."""
    fr = frames or SiteFrames(Rigid2())
    yaw = fr.map_from_site.yaw

    def pt(x: float, y: float, z: float = floor_z) -> Vec3:
        mx, my = fr.point_to_map(x, y)
        return (mx, my, z)

    out = [Marker("corridor", 0, LINE_STRIP, scale=(0.05, 0.0, 0.0), color=OUTLINE_COLOR,
                  points=tuple(pt(x, y) for x, y in layout.outline))]
    for ns, boxes in (("zones", layout.zones), ("turnarounds", layout.turnarounds)):
        for i, z in enumerate(boxes):
            cx, cy = (z.x0 + z.x1) / 2, (z.y0 + z.y1) / 2
            out.append(Marker(ns, i, CUBE, position=pt(cx, cy, floor_z - 0.01), yaw=yaw,
                              scale=(z.x1 - z.x0, z.y1 - z.y0, 0.02), color=z.color))
            if ns == "zones":
                out.append(Marker("zone_labels", i, TEXT_VIEW_FACING,
                                  position=pt(cx, z.y0 - 0.6, floor_z + 0.1),
                                  scale=(0.0, 0.0, 0.5), color=_TEXT, text=f"zone {z.name}"))
    out.append(Marker("anchors", 0, SPHERE_LIST, scale=(0.35, 0.35, 0.35), color=ANCHOR_COLOR,
                      points=tuple(pt(a.x, a.y, a.z) for a in layout.anchors)))
    for i, a in enumerate(layout.anchors):
        out.append(Marker("anchor_labels", i, TEXT_VIEW_FACING, position=pt(a.x, a.y, a.z + 0.5),
                          scale=(0.0, 0.0, 0.5), color=_TEXT, text=a.id))
    return out


def cycle_markers(layout: SiteLayout, view: CycleView, frames: SiteFrames | None = None,
                  lifetime_s: float = 2.0, z: float = 0.0) -> list[Marker]:
    """The current cycle: active anchor, range circle, observation arrow and its label.

    Markers that have nothing to show this cycle are DELETEd, so RViz does not keep a
    stale circle or arrow.
    """
    fr = frames or SiteFrames(Rigid2())

    def pt(x: float, y: float, zz: float = z) -> Vec3:
        mx, my = fr.point_to_map(x, y)
        return (mx, my, zz)

    out: list[Marker] = []
    anc = layout.anchor(view.anchor)
    if anc is not None:
        out.append(Marker("active", 0, SPHERE, position=pt(anc.x, anc.y, anc.z),
                          scale=(0.6, 0.6, 0.6), color=ACTIVE_COLOR if view.used else _GREY,
                          lifetime_s=lifetime_s))
    else:
        out.append(_delete("active"))
    if view.range_circle is not None:
        cx, cy, r = view.range_circle
        out.append(Marker("range", 0, LINE_STRIP, scale=(0.04, 0.0, 0.0), color=RANGE_COLOR,
                          points=tuple(pt(x, y) for x, y in circle(cx, cy, r)),
                          lifetime_s=lifetime_s))
    else:
        out.append(_delete("range"))
    pose_ok = math.isfinite(view.x) and math.isfinite(view.y)
    if view.ray is not None:
        ray = view.ray
        out.append(Marker("observation", 0, ARROW, scale=(0.06, 0.15, 0.25), color=RAY_COLOR,
                          points=(pt(ray.x0, ray.y0), pt(ray.x1, ray.y1)),
                          lifetime_s=lifetime_s))
        text = f"{ray.anchor} w {ray.weight:.2f}"
        if view.entries > 1:  # fusion.anchors = "all": the arrow is one of several entries
            text += f" (+{view.entries - 1} anchors)"
    else:
        out.append(_delete("observation"))
        text = f"no landmark: {view.reason}" if view.reason else ""
    if pose_ok and text:
        out.append(Marker("observation_label", 0, TEXT_VIEW_FACING,
                          position=pt(view.x, view.y, z + 0.8), scale=(0.0, 0.0, 0.4),
                          color=_TEXT, text=text, lifetime_s=lifetime_s))
    else:
        out.append(_delete("observation_label"))
    return out


class MarkerCodec:
    """``Marker`` lists ⇄ CDR ``visualization_msgs/MarkerArray`` with a ``RosCodec``'s store.

    Args:
        codec: The CDR codec (its typestore has ``visualization_msgs`` built in).
    """

    def __init__(self, codec: RosCodec) -> None:
        self.codec = codec
        t = codec.typestore.types
        self._T = {name: t[name] for name in (
            MARKER_ARRAY, MARKER, "std_msgs/msg/Header", "builtin_interfaces/msg/Time",
            "builtin_interfaces/msg/Duration", "geometry_msgs/msg/Pose",
            "geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion",
            "geometry_msgs/msg/Vector3", "std_msgs/msg/ColorRGBA",
            "sensor_msgs/msg/CompressedImage", "visualization_msgs/msg/MeshFile")}

    def _color(self, c: Rgba) -> Any:
        return self._T["std_msgs/msg/ColorRGBA"](r=c[0] / 255, g=c[1] / 255, b=c[2] / 255,
                                                 a=c[3] / 255)

    def to_ros(self, stamp_ns: int, frame_id: str, markers: Sequence[Marker]) -> Any:
        """A rosbags ``MarkerArray`` object."""
        import numpy as np

        from companion.ros.messages import stamp_to_ros

        T = self._T
        sec, nsec = stamp_to_ros(stamp_ns)
        header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=sec, nanosec=nsec), frame_id=frame_id)
        Point, Quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
        out = []
        empty = np.zeros(0, dtype=np.uint8)
        for m in markers:
            coords = (c for p in m.points for c in p)
            for v in (*m.position, m.yaw, *m.scale, m.lifetime_s, *coords):
                if not math.isfinite(v):
                    raise RosMessageError(f"marker {m.ns}/{m.id} has a non-finite value")
            lsec, lnsec = divmod(round(m.lifetime_s * 1e9), 1_000_000_000)
            out.append(T[MARKER](
                header=header, ns=m.ns, id=m.id, type=m.type, action=m.action,
                pose=T["geometry_msgs/msg/Pose"](
                    position=Point(x=m.position[0], y=m.position[1], z=m.position[2]),
                    orientation=Quat(x=0.0, y=0.0, z=math.sin(m.yaw / 2),
                                     w=math.cos(m.yaw / 2))),
                scale=T["geometry_msgs/msg/Vector3"](x=m.scale[0], y=m.scale[1], z=m.scale[2]),
                color=self._color(m.color),
                lifetime=T["builtin_interfaces/msg/Duration"](sec=lsec, nanosec=lnsec),
                frame_locked=False,
                points=[Point(x=p[0], y=p[1], z=p[2]) for p in m.points],
                colors=[],
                texture_resource="",
                texture=T["sensor_msgs/msg/CompressedImage"](header=header, format="",
                                                             data=empty),
                uv_coordinates=[],
                text=m.text,
                mesh_resource="",
                mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=empty),
                mesh_use_embedded_materials=False,
            ))
        return T[MARKER_ARRAY](markers=out)

    def encode(self, stamp_ns: int, frame_id: str, markers: Sequence[Marker]) -> bytes:
        """CDR (with header) of a MarkerArray of these markers, all stamped ``stamp_ns``.

        Raises:
            RosMessageError: a non-finite coordinate, a bad stamp, a leading slash.
        """
        if frame_id.startswith("/"):
            raise RosMessageError(f"frame_id {frame_id!r} must not start with '/'")
        return self.codec.serialize(self.to_ros(stamp_ns, frame_id, markers), MARKER_ARRAY)

    def decode(self, data: bytes | memoryview) -> tuple[int, str, list[Marker]]:
        """``(stamp_ns, frame_id, markers)`` of a CDR MarkerArray (the stamp of the first)."""
        msg = self.codec.deserialize(data, MARKER_ARRAY)
        out = []
        stamp, frame = 0, ""
        for m in msg.markers:
            stamp, frame = stamp_from_ros(m.header.stamp), str(m.header.frame_id)
            q = m.pose.orientation
            c = m.color
            out.append(Marker(
                ns=str(m.ns), id=int(m.id), type=int(m.type), action=int(m.action),
                position=(float(m.pose.position.x), float(m.pose.position.y),
                          float(m.pose.position.z)),
                yaw=2 * math.atan2(float(q.z), float(q.w)),
                scale=(float(m.scale.x), float(m.scale.y), float(m.scale.z)),
                color=(round(c.r * 255), round(c.g * 255), round(c.b * 255), round(c.a * 255)),
                points=tuple((float(p.x), float(p.y), float(p.z)) for p in m.points),
                text=str(m.text),
                lifetime_s=int(m.lifetime.sec) + int(m.lifetime.nanosec) / 1e9,
            ))
        return stamp, frame, out




class MarkerStream:
    """Which cycles get a MarkerArray, and its bytes (pure; the shell publishes them).

    Stamp-driven: at most ``rate_hz`` arrays per second of pose stamps, each with the whole
    picture (the static site markers and the cycle's), so RViz or Foxglove joining late,
    or a bag opened at any point, shows everything within one period.

    Args:
        site: The site (layout; ``[frame.dock]`` for the map frame).
        codec: The CDR codec.
        rate_hz: Arrays per second (> 0).
        frame_id: Header frame (Cartographer's map frame).
    """

    def __init__(self, site: Any, codec: RosCodec, rate_hz: float = 2.0,
                 frame_id: str = "map") -> None:
        from companion.view.scene import site_layout

        if rate_hz <= 0:
            raise RosMessageError(f"marker rate must be > 0 Hz, got {rate_hz}")
        self.layout = site_layout(site)
        self.frames = SiteFrames.of(site)
        self.frame_id = frame_id.lstrip("/")
        self.codec = MarkerCodec(codec)
        self._period = round(1e9 / rate_hz)
        self._lifetime = 2.5 / rate_hz
        self._static = site_markers(self.layout, self.frames)
        self._next: int | None = None
        self.published = 0

    def due(self, stamp_ns: int) -> bool:
        """Whether a cycle at this stamp gets an array (a stamp far back restarts the grid)."""
        nxt = self._next
        if nxt is None or stamp_ns >= nxt or stamp_ns < nxt - 2 * self._period:
            self._next = stamp_ns + self._period
            return True
        return False

    def on_cycle(self, status: Any, landmarks: Sequence[Any] = (), yaw_map: float | None = None
                 ) -> bytes | None:
        """The MarkerArray CDR for this cycle, or None when not due.

        Args:
            status: The cycle's ``CompanionStatus`` (site frame).
            landmarks: The cycle's LandmarkList entries (``id``, ``x``, ``y``,
                ``translation_weight``: tracking frame).
            yaw_map: The heading in the map frame at the cycle's stamp, if known (makes the
                observation arrow the published entry exactly).
        """
        from companion.view.scene import Entry, cycle_view

        if not self.due(status.stamp_ns):
            return None
        yaw = None if yaw_map is None else self.frames.pose_to_site(0.0, 0.0, yaw_map)[2]
        entries = tuple(Entry(e.id, e.x, e.y, e.translation_weight) for e in landmarks)
        view = cycle_view(self.layout, status, yaw, entries or None)
        markers = self._static + cycle_markers(self.layout, view, self.frames, self._lifetime)
        self.published += 1
        return self.codec.encode(max(status.stamp_ns, 0), self.frame_id, markers)


__all__ = [
    "MARKER_ARRAY",
    "Marker",
    "MarkerCodec",
    "MarkerStream",
    "cycle_markers",
    "site_markers",
]
