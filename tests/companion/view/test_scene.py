import math

import msgspec

from companion.view.scene import Entry, circle, cycle_view, site_layout
from shared.records import SCHEMA_VERSION, CompanionStatus
from tests.companion.helpers import site, with_corridor


def status(**kw: object) -> CompanionStatus:
    base = CompanionStatus(
        v=SCHEMA_VERSION, stamp_ns=1, seq=1, mode="uwb", zone="A", anchor="A", reason=None,
        x=20.0, y=1.27, drift_m=0.1, drift_velocity_mps=0.0, weight=8.0, factors=None,
        ai_source="off", landmarks=1, horizontal_range_m=7.1,
    )
    return msgspec.structs.replace(base, **kw)


def test_layout_outline_zones_clipped_and_anchors() -> None:
    lay = site_layout(site())
    assert lay.outline[0] == lay.outline[-1] == (0.0, 0.0)
    assert lay.outline[2] == (72.0, 2.54)
    assert [(z.name, z.x0, z.x1) for z in lay.zones] == [
        ("B", 0.0, 18.0), ("A", 18.0, 36.0), ("C", 36.0, 54.0), ("D", 54.0, 72.0)]
    assert len({z.color for z in lay.zones}) == 4
    assert [a.id for a in lay.anchors] == ["B", "A", "C", "D"]
    assert [(t.x0, t.x1) for t in lay.turnarounds] == [(0.0, 4.0), (68.0, 72.0)]


def test_layout_of_a_corridor_along_y_swaps_the_axes() -> None:
    lay = site_layout(with_corridor(site(), axis="y"))
    z = lay.zones[1]
    assert (z.x0, z.x1, z.y0, z.y1) == (0.0, 2.54, 18.0, 36.0)


def test_circle_is_closed_and_has_the_radius() -> None:
    pts = circle(1.0, 2.0, 3.0, 36)
    assert pts[0] == pts[-1] or math.dist(pts[0], pts[-1]) < 1e-9
    assert all(abs(math.dist(p, (1.0, 2.0)) - 3.0) < 1e-9 for p in pts)


def test_ray_from_status_is_the_range_along_the_pose_side_bearing() -> None:
    lay = site_layout(site())
    cv = cycle_view(lay, status())
    assert cv.range_circle == (27.0, 2.4, 7.1) and cv.used
    ray = cv.ray
    assert ray is not None and not ray.exact and ray.weight == 8.0
    # From the pose toward the anchor, 7.1 m long.
    assert math.isclose(math.dist((ray.x0, ray.y0), (ray.x1, ray.y1)), 7.1)
    assert ray.x1 > ray.x0


def test_ray_from_the_landmark_entry_uses_the_heading() -> None:
    lay = site_layout(site())
    # Robot facing -x (yaw pi): an entry 7 m ahead in the tracking frame lies at x - 7.
    cv = cycle_view(lay, status(), yaw=math.pi, entries=(Entry("A", 7.0, 0.0, 5.5),))
    ray = cv.ray
    assert ray is not None and ray.exact and ray.weight == 5.5
    assert math.isclose(ray.x1, 13.0) and math.isclose(ray.y1, 1.27, abs_tol=1e-9)


def test_empty_list_has_no_ray_but_the_considered_anchor_and_the_reason() -> None:
    lay = site_layout(site())
    cv = cycle_view(lay, status(anchor=None, landmarks=0, reason="stale", weight=0.0))
    assert cv.ray is None and not cv.used and cv.reason == "stale"
    assert cv.anchor == "A" and cv.range_circle is not None
    cv = cycle_view(lay, status(anchor=None, landmarks=0, reason="no_pose", x=math.nan,
                                horizontal_range_m=math.nan))
    assert cv.ray is None and cv.range_circle is None
