"""Shared helpers of the pipeline tests: a small site and sample feeders."""

from __future__ import annotations

from typing import Any

import msgspec

from edge.pipeline import RangePipeline
from shared.config import SiteConfig, parse_site
from shared.records import AnchorRange

SITE_TOML = """
name = "test"
[corridor]
length_m = 72.0
width_m = 2.5
[robot]
max_speed_mps = 1.5
[[anchors]]
id = "A"
x = 0.0
y = 0.0
min_range_m = 0.2
max_range_m = 40.0
device_id = "022E"
[[anchors]]
id = "B"
x = 30.0
y = 0.0
min_range_m = 0.2
max_range_m = 40.0
scale = 0.934
offset_m = 0.02
[[zones]]
name = "A"
anchor = "A"
end_m = 15.0
[[zones]]
name = "B"
anchor = "B"
start_m = 15.0
"""

NS = 1_000_000_000
DT_NS = 100_000_000  # 10 Hz


def make_site(**edge: Any) -> SiteConfig:
    site = parse_site(SITE_TOML, "test-site")
    if edge:
        site = msgspec.structs.replace(site, edge=msgspec.structs.replace(site.edge, **edge))
    return site


def make_pipeline(**edge: Any) -> RangePipeline:
    return RangePipeline(make_site(**edge))


def feed(
    p: RangePipeline, values: list[float], anchor: str = "A", t0: int = 0, dt: int = DT_NS
) -> list[AnchorRange]:
    return [p.process_range(t0 + i * dt, anchor, v) for i, v in enumerate(values)]
