import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.frames import Rigid2, SiteFrames, landmark_z, site_from_map, tag_position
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
