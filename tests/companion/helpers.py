"""Shared helpers for the fusion-core tests: sites, poses and range updates."""

from __future__ import annotations

import math

import msgspec

from companion.core.fusion import Pose2D
from shared.config import SiteConfig, load_site
from shared.records import SCHEMA_VERSION, AnchorRange, RangeUpdate
from tests.conftest import SITE_EXAMPLE

T0 = 1_700_000_000_000_000_000
DT = 50_000_000  # 20 Hz


def site(**fusion: object) -> SiteConfig:
    """The example site with some fusion fields replaced."""
    s = load_site(SITE_EXAMPLE)
    if fusion:
        s = msgspec.structs.replace(s, fusion=msgspec.structs.replace(s.fusion, **fusion))
    return s


def with_corridor(s: SiteConfig, **corridor: object) -> SiteConfig:
    return msgspec.structs.replace(s, corridor=msgspec.structs.replace(s.corridor, **corridor))


def stamp(k: int) -> int:
    return T0 + k * DT


def pose(k: int, x: float, y: float = 1.27, yaw: float = 0.0) -> Pose2D:
    return Pose2D(stamp(k), x, y, yaw)


def true_range(s: SiteConfig, anchor_id: str, x: float, y: float) -> float:
    a = s.anchor(anchor_id)
    assert a is not None
    return math.sqrt((a.x - x) ** 2 + (a.y - y) ** 2 + (a.z - s.robot.tag_height_m) ** 2)


def update(
    stamp_ns: int,
    ranges: dict[str, float | None],
    seq: int = 0,
    confidence_pm: int = 950,
    flags: int = 0,
) -> RangeUpdate:
    rs = []
    for aid, r in ranges.items():
        mm = None if r is None else round(r * 1000)
        rs.append(AnchorRange(aid, mm, mm, confidence_pm, flags))
    return RangeUpdate(SCHEMA_VERSION, stamp_ns, seq, tuple(rs))
