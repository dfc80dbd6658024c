"""Site config: the example loads; typos and wrong types name the field and the file."""

from __future__ import annotations

from pathlib import Path

import pytest

from shared.config import default_site_path, load_site, parse_site
from shared.errors import ConfigError

from ..conftest import SITE_EXAMPLE


def test_example_site_is_the_paper_corridor() -> None:
    site = load_site(SITE_EXAMPLE)
    assert default_site_path() == SITE_EXAMPLE
    assert site.corridor.length_m == 72.0
    assert site.corridor.width_m == 2.54
    assert [a.id for a in site.anchors] == ["B", "A", "C", "D"]
    assert [(z.name, z.start_m, z.end_m) for z in site.zones] == [
        ("B", None, 18.0),
        ("A", 18.0, 36.0),
        ("C", 36.0, 54.0),
        ("D", 54.0, None),
    ]
    assert site.anchor("C") is not None
    assert site.anchor("nope") is None


def _text() -> str:
    return SITE_EXAMPLE.read_text()


def test_typo_names_field_and_file() -> None:
    with pytest.raises(ConfigError, match=r"my\.toml.*unknown field `max_sped`.*\$\.robot"):
        parse_site(_text().replace("max_speed_mps", "max_sped"), "my.toml")


def test_wrong_type_names_field() -> None:
    with pytest.raises(ConfigError, match=r"Expected `float`, got `str`.*anchors\[0\]\.x"):
        parse_site(_text().replace("x = 9.0", 'x = "nine"'), "s.toml")


def test_zone_with_unknown_anchor() -> None:
    with pytest.raises(ConfigError, match="unknown anchor 'Q'"):
        parse_site(_text().replace('anchor = "C"', 'anchor = "Q"'), "s.toml")


def test_gap_between_zones() -> None:
    with pytest.raises(ConfigError, match="contiguous"):
        parse_site(_text().replace("start_m = 36.0", "start_m = 37.0"), "s.toml")


def test_bad_range_limits() -> None:
    with pytest.raises(ConfigError, match="min_range_m < max_range_m"):
        parse_site(_text().replace("max_range_m = 40.0", "max_range_m = 0.1", 1), "s.toml")


def test_duplicate_anchor() -> None:
    with pytest.raises(ConfigError, match="duplicate"):
        parse_site(_text().replace('id = "A"', 'id = "B"'), "s.toml")


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_site(tmp_path / "absent.toml")


def test_not_toml() -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_site("[[[", "bad.toml")
