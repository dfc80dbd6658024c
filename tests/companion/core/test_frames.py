import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.frames import Rigid2, SiteFrames, landmark_z, site_from_map, tag_position
from shared.config import (
    AnchorConfig,
    DockConfig,
    FrameConfig,
    RobotConfig,
    load_site,
    parse_site,
)
from shared.errors import ConfigError
from tests.conftest import SITE_EXAMPLE

_c = st.floats(-1e3, 1e3, allow_nan=False)
_a = st.floats(-10.0, 10.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(_c, _c, _a, _c, _c, _a)
def test_pose_round_trip(dx: float, dy: float, dyaw: float, x: float, y: float, yaw: float) -> None:
    f = SiteFrames(Rigid2(dx, dy, dyaw))
    sx, sy, syaw = f.pose_to_site(x, y, yaw)
    mx, my, myaw = f.pose_to_map(sx, sy, syaw)
    assert mx == pytest.approx(x, abs=1e-7) and my == pytest.approx(y, abs=1e-7)
    assert math.cos(myaw - yaw) == pytest.approx(1.0)
    px, py = f.point_to_map(*f.point_to_site(x, y))
    assert (px, py) == (pytest.approx(x, abs=1e-7), pytest.approx(y, abs=1e-7))


def test_map_origin_is_the_dock() -> None:
    site = load_site(SITE_EXAMPLE)
    site = msgspec.structs.replace(
        site, frame=FrameConfig(name="survey", dock=DockConfig(x_m=3.0, y_m=-2.0, yaw_deg=90.0))
    )
    f = SiteFrames.of(site)
    assert f.pose_to_site(0.0, 0.0, 0.0) == pytest.approx((3.0, -2.0, math.pi / 2))
    # One metre ahead of the start pose is one metre along +y in the site frame.
    assert f.pose_to_site(1.0, 0.0, 0.0)[:2] == pytest.approx((3.0, -1.0))
    assert f.point_to_map(3.0, -1.0) == pytest.approx((1.0, 0.0))
    assert site_from_map(load_site(SITE_EXAMPLE)).is_identity


def test_lever_arm() -> None:
    robot = RobotConfig(tag_height_m=0.4, tag_offset_m=(0.2, -0.1, 0.15))
    assert tag_position(robot, 1.0, 2.0, math.pi / 2) == pytest.approx((1.1, 2.2))
    a = AnchorConfig(id="A", x=0.0, y=0.0, z=2.0)
    assert landmark_z(a, robot) == pytest.approx(2.0 - 0.4 + 0.15)


SITE = """
name = "s"
[corridor]
length_m = 10.0
width_m = 2.0
[[anchors]]
id = "A"
x = 1.0
y = 1.0
[[zones]]
name = "A"
anchor = "A"
"""


def test_frame_table_is_validated() -> None:
    s = parse_site(SITE + '[frame]\nname = "survey"\n[frame.dock]\nx_m = 1.0\ny_m = 2.0\n'
                   'yaw_deg = 45.0\n[robot]\ntag_offset_m = [0.1, 0.0, 0.2]\n')
    assert s.frame.dock == DockConfig(1.0, 2.0, 45.0)
    assert s.robot.tag_offset_m == (0.1, 0.0, 0.2)
    for bad, field in (
        ("[frame.dock]\nx_m = 1.0\n", "y_m"),
        ("[frame.dock]\nx_m = nan\ny_m = 0.0\n", "x_m"),
        ("[frame.dock]\nx_m = 0.0\ny_m = 0.0\nyaw_deg = 400.0\n", "yaw_deg"),
        ("[frame]\nnmae = 'x'\n", "nmae"),
        ("[robot]\ntag_offset_m = [0.1, 0.2]\n", "tag_offset_m"),
    ):
        with pytest.raises(ConfigError, match=field):
            parse_site(SITE + bad, "site.toml")


def test_frame_check_flags_short_ranges_at_once_and_tolerates_one_nlos_anchor() -> None:
    from companion.core.frames import FrameCheck, drift_tolerant_residual

    assert drift_tolerant_residual(5.0, 5.0, 0.0, 0.5) == 0.0
    assert drift_tolerant_residual(4.0, 5.0, 0.0, 0.5) == pytest.approx(-0.5)
    assert drift_tolerant_residual(1.0, 0.0, 2.0, 3.0) == pytest.approx(-1.0)  # across
    fc = FrameCheck(min_samples=5)
    v = None
    for k in range(10):  # one anchor's ranges 0.6 m too long for 0.5 s: NLOS-like
        v = fc.update(k * 50_000_000, 0.0, 0.0, {"B": 0.6, "A": 0.0})
    assert v is not None and v.state == "ok"
    changed = []
    for k in range(10, 40):  # ranges shorter than any pose allows
        v = fc.update(k * 50_000_000, 0.0, 0.0, {"B": -0.8, "A": -0.1})
        changed.append(v.changed)
    assert v.state == "mismatch" and changed.count(True) == 1
    fc2 = FrameCheck(min_samples=5)
    for k in range(20):  # two anchors too long at once: a pose error, not NLOS
        v = fc2.update(k * 50_000_000, 0.0, 0.0, {"B": 0.7, "A": 0.6})
    assert fc2.state == "mismatch"
    fc3 = FrameCheck(min_samples=5, judge_m=1.0)
    for k in range(40):  # beyond judge_m nothing is judged any more
        v = fc3.update(k * 50_000_000, k * 0.5, 0.0, {"B": -2.0} if k > 5 else {})
    assert fc3.state == "pending" and not v.judging
    # ``judging`` says in advance what ``update`` will do: the fusion skips computing
    # residuals once it is False (a shortcut that must not change any verdict).
    assert not fc3.judging and fc.judging is False  # driven past judge_m; latched mismatch
    fc4 = FrameCheck(min_samples=5, judge_m=1.0)
    assert fc4.judging
    fc4.update(0, 0.0, 0.0, {})
    fc4.update(1, 0.9, 0.0, {})
    assert fc4.judging
    fc4.update(2, 1.2, 0.0, {})
    assert not fc4.judging


def test_landmark_entries_do_not_depend_on_the_frame() -> None:
    """The same robot seen through a rotated dock gives the same tracking-frame entries."""
    from companion.core.fusion import FusionCycle, Pose2D
    from tests.companion.helpers import stamp, true_range, update

    plain = load_site(SITE_EXAMPLE)
    robot = RobotConfig(tag_height_m=0.3, tag_offset_m=(0.25, -0.1, 0.1))
    plain = msgspec.structs.replace(plain, robot=robot)
    dock = Rigid2(4.0, 0.9, math.radians(-35.0))
    docked = msgspec.structs.replace(plain, frame=FrameConfig(
        dock=DockConfig(x_m=4.0, y_m=0.9, yaw_deg=-35.0)))
    a, b = FusionCycle(plain, "uwb"), FusionCycle(docked, "uwb")
    inv = dock.inverse()
    n_lm = 0
    for k in range(60):
        x, y, yaw = 5.0 + 0.05 * k, 1.2, 0.02
        tx, ty = tag_position(robot, x, y, yaw)
        u = update(stamp(k), {"B": true_range(plain, "B", tx, ty)})
        a.on_ranges(u)
        b.on_ranges(u)
        oa = a.step(Pose2D(stamp(k), x, y, yaw))
        m = inv * Rigid2(x, y, yaw)  # the same pose in the docked map frame
        ob = b.step(Pose2D(stamp(k), m.x, m.y, m.yaw))
        assert ob.status.x == pytest.approx(x) and ob.status.y == pytest.approx(y)
        assert ob.status.map_x == pytest.approx(m.x)
        assert len(oa.landmarks) == len(ob.landmarks)
        for la, lb in zip(oa.landmarks, ob.landmarks, strict=True):
            assert (la.x, la.y, la.z) == pytest.approx((lb.x, lb.y, lb.z))
            n_lm += 1
            # The entry minus the lever arm has the measured horizontal range from the tag.
            h = math.hypot(la.x - 0.25, la.y + 0.1)
            assert h == pytest.approx(oa.status.horizontal_range_m)
            assert la.z == pytest.approx(2.0 - 0.3 + 0.1)
        assert oa.status.drift_m == pytest.approx(0.0, abs=0.01)
    assert n_lm > 30
