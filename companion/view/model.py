"""Records in, Rerun entity data out: the pure half of ``uwb-carto view`` (no ``rerun`` import).

``ViewModel(site)`` takes what a robot's traffic carries (status records, range records,
``/tf`` transforms, LandmarkLists, the simulator's true pose, reference trajectories) and
returns ``Frame`` values: a timeline stamp and a tuple of entity items (``Points``,
``Lines``, ``Arrows``, ``Boxes``, ``Scalar``, ``Text``, ``Clear``) with their entity path.
``companion.view.rerun_sink`` turns them into ``rr.log`` calls; the tests read them directly.

Entity paths (``<robot>`` is the robot id of the keys):

================================ ==================================================
``world/site/outline``           corridor outline (static)
``world/site/zones``             one filled box per zone, labelled (static)
``world/site/turnarounds``       the turnaround areas (static)
``world/anchors``                anchors with their ids (static)
``world/robots/<robot>/pose``    Cartographer's pose (a point, labelled with the zone)
``world/robots/<robot>/heading`` its heading, an arrow (when ``/tf`` gives it)
``world/robots/<robot>/trail``   its trail
``world/robots/<robot>/active_anchor`` the anchor used (or considered), highlighted
``world/robots/<robot>/range``   the range circle around it (horizontal range)
``world/robots/<robot>/landmark`` the observation: robot → observed anchor, label = weight
``world/robots/<robot>/truth``   the simulator's true pose and trail (when published)
``world/reference/<name>``       a reference trajectory (e.g. the smoother's TUM file)
``plots/<robot>/drift``          drift (eq. 2), m
``plots/<robot>/drift_velocity`` drift velocity (eq. 3), m/s
``plots/<robot>/weight``         the landmark weight
``plots/<robot>/factors``        every weight factor, one series each (base, confidence,
                                 drift, distance, transition, ai_boost, geometry)
``plots/<robot>/ai_boost``       ai_boost (also a factor; its own plot for the paper)
``plots/<robot>/landmark``       1 when a landmark was sent, 0 when the list was empty
``plots/<robot>/reason``         text log: why the list was empty (on change), switches
``plots/<robot>/error``          true 2D error of the pose (when the true pose exists)
``plots/<robot>/ranges/<anchor>`` the edge's ranges, two series: raw, filtered (m)
``plots/<robot>/confidence/<anchor>``  the edge's confidence per anchor
================================ ==================================================
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from collections.abc import Iterable, Sequence
from typing import Final

import msgspec

from companion.core.frames import SiteFrames
from companion.errors import CompanionError
from companion.ros.messages import LandmarkList, Transform
from companion.ros.tf import TfBuffer
from companion.view.scene import (
    ACTIVE_COLOR,
    ANCHOR_COLOR,
    OUTLINE_COLOR,
    POSE_COLOR,
    RANGE_COLOR,
    RAY_COLOR,
    REFERENCE_COLOR,
    TRUTH_COLOR,
    CycleView,
    Entry,
    Point,
    Rgba,
    SiteLayout,
    circle,
    cycle_view,
    site_layout,
)
from shared.config import SiteConfig
from shared.errors import UwbCartoError
from shared.records import CompanionStatus, RangeUpdate

FACTOR_NAMES: Final = ("base", "confidence", "drift", "distance", "transition", "ai_boost",
                       "geometry")
"""Series of ``plots/<robot>/factors``, in order."""
RANGE_SERIES: Final = ("raw", "filtered")
"""Series of ``plots/<robot>/ranges/<anchor>``, in order."""


class ViewError(CompanionError):
    """The view cannot be built (bad trajectory file, unreadable recording, no viewer)."""


class Points(msgspec.Struct, frozen=True):
    """``rr.Points2D``."""

    path: str
    xy: tuple[Point, ...]
    colors: tuple[Rgba, ...] = ()
    radii: tuple[float, ...] = ()
    labels: tuple[str, ...] = ()


class Lines(msgspec.Struct, frozen=True):
    """``rr.LineStrips2D``."""

    path: str
    strips: tuple[tuple[Point, ...], ...]
    colors: tuple[Rgba, ...] = ()
    radii: tuple[float, ...] = ()
    labels: tuple[str, ...] = ()


class Arrows(msgspec.Struct, frozen=True):
    """``rr.Arrows2D``."""

    path: str
    origins: tuple[Point, ...]
    vectors: tuple[Point, ...]
    colors: tuple[Rgba, ...] = ()
    radii: tuple[float, ...] = ()
    labels: tuple[str, ...] = ()


class Boxes(msgspec.Struct, frozen=True):
    """``rr.Boxes2D`` (min corner + size), filled."""

    path: str
    mins: tuple[Point, ...]
    sizes: tuple[Point, ...]
    colors: tuple[Rgba, ...] = ()
    labels: tuple[str, ...] = ()


class Scalar(msgspec.Struct, frozen=True):
    """``rr.Scalars``: one value, or several series of one entity (named by ``SERIES``).

    NaN is logged as NaN (a gap in the plot).
    """

    path: str
    value: float | tuple[float, ...]


class Text(msgspec.Struct, frozen=True):
    """``rr.TextLog``."""

    path: str
    text: str
    level: str = "INFO"


class Clear(msgspec.Struct, frozen=True):
    """``rr.Clear``: the entity shows nothing from this time on."""

    path: str


Item = Points | Lines | Arrows | Boxes | Scalar | Text | Clear


class Frame(msgspec.Struct, frozen=True):
    """Items logged at one time.

    Attributes:
        stamp_ns: Timeline stamp (ns, the record's own clock); None = static.
        items: The entity items.
    """

    stamp_ns: int | None
    items: tuple[Item, ...]

    def paths(self) -> set[str]:
        """The entity paths of the items."""
        return {i.path for i in self.items}


class _Robot:
    def __init__(self, frames: SiteFrames, trail_points: int) -> None:
        self.tf = TfBuffer("map", "odom", "base_link")
        self.frames = frames
        self.trail: deque[Point] = deque(maxlen=trail_points)
        self.truth_trail: deque[Point] = deque(maxlen=trail_points)
        self.lists: deque[LandmarkList] = deque(maxlen=8)
        self.truth: tuple[int, float, float] | None = None
        self.reason: str | None = "start"
        self.anchor: str | None = None
        # The status and its list travel on different keys: whichever comes second draws
        # the exact ray. ``pending`` is a status still waiting for its list.
        self.pending: CompanionStatus | None = None
        self.lists_seen = False
        self.last_world = -(10**18)
        self.last_trail_log = -(10**18)


class ViewModel:
    """Turns one or several robots' records into entity frames (see the module docstring).

    Args:
        site: The site (layout and frames).
        trail_points: Points kept per trail (decimated by ``trail_step_m``).
        trail_step_m: A trail grows only when the robot moved this far.
        trail_period_s: The trail strip is re-logged at most this often (stamp time);
            re-logging a long strip every cycle costs the viewer more than it shows.
        map_frame: Cartographer's map frame in ``/tf``.
        odom_frame: The odom frame ("" when Cartographer publishes map→base directly).
        base_frame: The tracking frame; None = ``site.fusion.tracking_frame``.
        world_hz: The picture (pose, circle, ray...) is redrawn at most this often per
            robot (stamp time); the time series keep every cycle.
    """

    def __init__(
        self,
        site: SiteConfig,
        trail_points: int = 4000,
        trail_step_m: float = 0.05,
        trail_period_s: float = 0.5,
        map_frame: str = "map",
        odom_frame: str = "odom",
        base_frame: str | None = None,
        world_hz: float = 10.0,
    ) -> None:
        self.site = site
        self._world_period = round(1e9 / world_hz) if world_hz > 0 else 0
        self.layout: SiteLayout = site_layout(site)
        self._frames = SiteFrames.of(site)
        self._trail_points = trail_points
        self._step = trail_step_m
        self._trail_period = round(trail_period_s * 1e9)
        self._tf_frames = (map_frame, odom_frame or None, base_frame or site.fusion.tracking_frame)
        self._robots: dict[str, _Robot] = {}

    def _robot(self, robot: str) -> _Robot:
        r = self._robots.get(robot)
        if r is None:
            r = _Robot(self._frames, self._trail_points)
            m, o, b = self._tf_frames
            r.tf = TfBuffer(m, o, b)
            self._robots[robot] = r
        return r

    @property
    def robots(self) -> tuple[str, ...]:
        """The robots seen so far."""
        return tuple(self._robots)

    # -- static -----------------------------------------------------------------
    def layout_frame(self) -> Frame:
        """The site drawn once (static): outline, zones, turnarounds, anchors."""
        lay = self.layout
        zones = lay.zones
        items: list[Item] = [
            Lines("world/site/outline", (lay.outline,), (OUTLINE_COLOR,), (0.05,)),
            Boxes("world/site/zones", tuple((z.x0, z.y0) for z in zones),
                  tuple((z.x1 - z.x0, z.y1 - z.y0) for z in zones),
                  tuple(z.color for z in zones), tuple(f"zone {z.name}" for z in zones)),
            Points("world/anchors", tuple((a.x, a.y) for a in lay.anchors),
                   (ANCHOR_COLOR,) * len(lay.anchors), (0.35,) * len(lay.anchors),
                   tuple(a.id for a in lay.anchors)),
        ]
        if lay.turnarounds:
            t = lay.turnarounds
            items.append(Boxes("world/site/turnarounds", tuple((b.x0, b.y0) for b in t),
                               tuple((b.x1 - b.x0, b.y1 - b.y0) for b in t),
                               tuple(b.color for b in t), tuple(b.name for b in t)))
        return Frame(None, tuple(items))

    def reference(self, name: str, xy: Sequence[Point]) -> Frame:
        """A reference trajectory (static), e.g. the reference smoother's."""
        return Frame(None, (Lines(f"world/reference/{name}", (tuple(xy),), (REFERENCE_COLOR,),
                                  (0.04,), (name,)),))

    # -- streams ----------------------------------------------------------------
    def on_tf(self, robot: str, transforms: Iterable[Transform]) -> Frame | None:
        """Keep ``/tf`` for headings (nothing is drawn from it directly)."""
        # A non-finite transform raises after the good ones were kept.
        with contextlib.suppress(UwbCartoError):
            self._robot(robot).tf.add_all(transforms)
        return None

    def on_landmarks(self, robot: str, lst: LandmarkList) -> Frame | None:
        """Keep a published LandmarkList; draws the exact ray when its status came first."""
        r = self._robot(robot)
        r.lists.append(lst)
        r.lists_seen = True
        st = r.pending
        if st is None or st.stamp_ns != lst.stamp_ns:
            return None
        r.pending = None
        entries = tuple(Entry(e.id, e.x, e.y, e.translation_weight) for e in lst.landmarks)
        cv = cycle_view(self.layout, st, self._yaw(r, st.stamp_ns), entries)
        return Frame(st.stamp_ns, (self._ray(f"world/robots/{robot}", cv),))

    def _yaw(self, r: _Robot, stamp_ns: int) -> float | None:
        try:
            p = r.tf.lookup(stamp_ns)
        except UwbCartoError:
            return None
        return r.frames.pose_to_site(p.x, p.y, p.yaw)[2]

    def on_status(self, robot: str, st: CompanionStatus) -> Frame:
        """One cycle: the picture in ``world/robots/<robot>`` and the time series."""
        r = self._robot(robot)
        base = f"world/robots/{robot}"
        plots = f"plots/{robot}"
        lst = next((x for x in reversed(r.lists) if x.stamp_ns == st.stamp_ns), None)
        entries = None if lst is None else tuple(
            Entry(e.id, e.x, e.y, e.translation_weight) for e in lst.landmarks)
        cv = cycle_view(self.layout, st, self._yaw(r, st.stamp_ns), entries)
        items: list[Item] = []
        draw = (st.stamp_ns - r.last_world >= self._world_period
                or st.stamp_ns < r.last_world or st.reason != r.reason)
        if draw:
            r.last_world = st.stamp_ns
            # Lists are flowing but this cycle's has not arrived yet: it draws the ray.
            wait = lst is None and r.lists_seen and st.landmarks > 0
            r.pending = st if wait else None
            items += self._world(r, base, cv, st.stamp_ns, ray=not wait)
        for name, v in (("drift", st.drift_m), ("drift_velocity", st.drift_velocity_mps),
                        ("weight", st.weight), ("landmark", 1.0 if st.landmarks else 0.0)):
            items.append(Scalar(f"{plots}/{name}", v))
        if st.factors is not None:
            items.append(Scalar(f"{plots}/factors",
                                tuple(float(getattr(st.factors, n)) for n in FACTOR_NAMES)))
            items.append(Scalar(f"{plots}/ai_boost", st.factors.ai_boost))
        if st.reason != r.reason:
            text = f"no landmark: {st.reason}" if st.reason else f"landmarks from {st.anchor}"
            items.append(Text(f"{plots}/reason", text, "WARN" if st.reason else "INFO"))
            r.reason = st.reason
        if st.anchor is not None and st.anchor != r.anchor:
            items.append(Text(f"{plots}/reason", f"anchor {r.anchor or '-'} -> {st.anchor} "
                              f"(zone {st.zone})", "INFO"))
            r.anchor = st.anchor
        if r.truth is not None and math.isfinite(st.x) and abs(r.truth[0] - st.stamp_ns) < 5e8:
            items.append(Scalar(f"{plots}/error", math.hypot(st.x - r.truth[1],
                                                             st.y - r.truth[2])))
        return Frame(st.stamp_ns, tuple(items))

    def _world(self, r: _Robot, base: str, cv: CycleView, stamp: int, ray: bool = True
               ) -> list[Item]:
        items: list[Item] = []
        if not (math.isfinite(cv.x) and math.isfinite(cv.y)):
            return [Clear(f"{base}/pose"), Clear(f"{base}/range"), Clear(f"{base}/landmark")]
        label = f"zone {cv.zone or '-'}" + ("" if cv.used else f": no landmark ({cv.reason})")
        # Position and heading are separate entities: one entity switching between
        # Points2D and Arrows2D would keep drawing the other archetype's stale data.
        items.append(Points(f"{base}/pose", ((cv.x, cv.y),), (POSE_COLOR,), (0.2,), (label,)))
        if cv.yaw is not None:
            items.append(Arrows(f"{base}/heading", ((cv.x, cv.y),),
                                ((0.8 * math.cos(cv.yaw), 0.8 * math.sin(cv.yaw)),),
                                (POSE_COLOR,), (0.08,)))
        if not r.trail or math.dist(r.trail[-1], (cv.x, cv.y)) >= self._step:
            r.trail.append((cv.x, cv.y))
        if stamp - r.last_trail_log >= self._trail_period and len(r.trail) > 1:
            r.last_trail_log = stamp
            items.append(Lines(f"{base}/trail", (tuple(r.trail),), (POSE_COLOR,), (0.03,)))
        anc = self.layout.anchor(cv.anchor)
        if anc is not None:
            # Gold when its range was used, grey when it was only considered.
            items.append(Points(f"{base}/active_anchor", ((anc.x, anc.y),),
                                (ACTIVE_COLOR if cv.used else (160, 160, 160, 255),), (0.6,)))
        else:
            items.append(Clear(f"{base}/active_anchor"))
        if cv.range_circle is not None:
            cx, cy, rr = cv.range_circle
            items.append(Lines(f"{base}/range", (circle(cx, cy, rr),), (RANGE_COLOR,), (0.03,)))
        else:
            items.append(Clear(f"{base}/range"))
        if ray:
            items.append(self._ray(base, cv))
        return items

    @staticmethod
    def _ray(base: str, cv: CycleView) -> Item:
        ray = cv.ray
        if ray is None:
            return Clear(f"{base}/landmark")
        return Lines(
            f"{base}/landmark", (((ray.x0, ray.y0), (ray.x1, ray.y1)),), (RAY_COLOR,),
            (0.02 + min(ray.weight, 50.0) / 500.0,),
            (f"w {ray.weight:.1f}" + ("" if ray.exact else " (from status)"),))

    def on_ranges(self, robot: str, upd: RangeUpdate) -> Frame:
        """The edge's raw and filtered ranges and confidences, per anchor."""
        plots = f"plots/{robot}"
        items: list[Item] = []
        for a in upd.ranges:
            items.append(Scalar(f"{plots}/ranges/{a.anchor}", (a.raw_m, a.filtered_m)))
            items.append(Scalar(f"{plots}/confidence/{a.anchor}", a.confidence))
        return Frame(upd.stamp_ns, tuple(items))

    def on_truth(self, robot: str, stamp_ns: int, x: float, y: float) -> Frame:
        """The simulator's true pose (site frame) and its trail."""
        r = self._robot(robot)
        r.truth = (stamp_ns, x, y)
        base = f"world/robots/{robot}/truth"
        items: list[Item] = [Points(base, ((x, y),), (TRUTH_COLOR,), (0.12,), ("truth",))]
        if not r.truth_trail or math.dist(r.truth_trail[-1], (x, y)) >= self._step:
            r.truth_trail.append((x, y))
            if len(r.truth_trail) > 1 and len(r.truth_trail) % 10 == 0:
                items.append(Lines(f"{base}/trail", (tuple(r.truth_trail),), (TRUTH_COLOR,),
                                   (0.02,)))
        return Frame(stamp_ns, tuple(items))


def read_tum(text: str) -> list[tuple[float, float, float]]:
    """``(t, x, y)`` rows of a TUM trajectory (``t x y z qx qy qz qw``; ``#`` comments).

    Raises:
        ViewError: a line that is not 8 numbers.
    """
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        try:
            vals = [float(v) for v in parts]
        except ValueError as err:
            raise ViewError(f"TUM line {n}: not numbers: {s[:60]!r}") from err
        if len(vals) != 8:
            raise ViewError(f"TUM line {n}: expected 8 numbers, got {len(vals)}")
        rows.append((vals[0], vals[1], vals[2]))
    return rows

