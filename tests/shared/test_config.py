"""Site config: the example loads; typos and wrong types name the field and the file."""

from __future__ import annotations

import math
import re
from pathlib import Path

import msgspec
import pytest

from shared.config import load_site, parse_site
from shared.errors import ConfigError

from ..conftest import SITE_EXAMPLE


def test_example_site_is_the_paper_corridor() -> None:
    site = load_site(SITE_EXAMPLE)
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


def _toml(value: object) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else "inf"
    return repr(value)


def _with(table: str, **fields: object) -> str:
    """The example site's text with ``[table]`` fields set (replacing the file's own)."""
    out: list[str] = []
    current = ""
    for line in _text().splitlines():
        if line.startswith("["):
            current = line.strip("[] ")
        key = line.split("=")[0].strip()
        if current == table and key in fields:
            continue
        out.append(line)
        if line.strip() == f"[{table}]":
            out += [f"{k} = {_toml(v)}" for k, v in fields.items()]
    if not any(line.strip() == f"[{table}]" for line in _text().splitlines()):
        out += [f"[{table}]", *(f"{k} = {_toml(v)}" for k, v in fields.items())]
    return "\n".join(out) + "\n"


@pytest.mark.parametrize(
    ("table", "field", "value", "needle"),
    [
        ("fusion", "across", "lidar", "Invalid enum value 'lidar'"),
        ("fusion.side", "source", "bogus", "Invalid enum value 'bogus'"),
        ("fusion.drift", "factor", "huber", "Invalid enum value 'huber'"),
        ("fusion.range", "max_age_s", 0.0, "Expected `float` > 0.0"),
        ("fusion.range", "min_confidence", 1.5, "Expected `float` <= 1.0"),
        ("fusion.ai", "refuse_above", 1.5, "Expected `float` <= 1.0"),
        ("fusion.ai", "refuse_above", -0.1, "Expected `float` >= 0.0"),
        ("fusion.drift", "velocity_window", 1, "Expected `int` >= 2"),
        ("fusion.weight", "base", math.nan, "Expected `float` >= 0.0"),
        ("fusion.weight", "max", math.inf, "Expected `float` <= 1000000000.0"),
        ("fusion.step_guard", "m", -0.1, "Expected `float` >= 0.0"),
        ("fusion.step_guard", "typo", 1.0, "unknown field `typo`"),
        ("edge", "smoothing_alpha", 0.0, "Expected `float` > 0.0"),
        ("edge", "kalman_impl", "numpy", "Invalid enum value 'numpy'"),
        ("edge", "dead_s", -1.0, "Expected `float` > 0.0"),
        ("robot", "max_speed_mps", 0.0, "Expected `float` > 0.0"),
        ("robot", "tag_height_m", -0.3, "Expected `float` >= 0.0"),
        ("corridor", "length_m", -72.0, "Expected `float` > 0.0"),
        ("companion", "mode", "fast", "Invalid enum value 'fast'"),
        ("companion", "max_rate_hz", 0, "Expected `float` > 0.0"),
        ("companion", "queue_size", 0, "Expected `int` >= 1"),
        ("companion", "typo_s", 1.0, "unknown field `typo_s`"),
    ],
)
def test_every_rule_is_in_the_structs_one_error_naming_file_and_field(
    table: str, field: str, value: object, needle: str
) -> None:
    with pytest.raises(ConfigError) as info:
        parse_site(_with(table, **{field: value}), "site.toml")
    text = str(info.value)
    assert text.startswith("site.toml: ") and needle in text, text
    assert f"$.{table}.{field}" in text or f"$.{table}" in text, text


@pytest.mark.parametrize(
    ("table", "fields", "needle"),
    [
        ("edge", {"consistency_sigma": 3.0, "inconsistent_sigma": 2.0}, "inconsistent_sigma"),
        ("edge", {"stable_std_x": 3.0, "unstable_std_x": 2.0}, "unstable_std_x"),
        ("fusion.ai", {"boost_min": 2.0, "boost_max": 1.0},
         r"boost_min <= boost_max.*\$\.fusion\.ai"),
    ],
)
def test_cross_field_rules(table: str, fields: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        parse_site(_with(table, **fields), "site.toml")


def test_every_companion_knob_is_settable_from_the_file() -> None:
    from shared.config import CompanionConfig

    knobs = {"mode": "ai", "pose_source": "tracked_pose", "map_frame": "m", "odom_frame": "",
             "base_frame": "base_footprint", "max_rate_hz": 10.0, "edge_timeout_s": 0.5,
             "pose_timeout_s": 1.0, "odom_timeout_s": 0.8, "clock_tolerance_ms": 50.0,
             "clock_window": 10,
             "discover_timeout_s": 2.0, "queue_size": 100, "markers_hz": 1.0,
             "odom_in_topic": "wheel/odom", "odom_out_topic": "/odom_fixed",
             "scan_topic": "front/scan", "resume_timeout_s": 2.0, "resume_max_age_s": 10.0}
    assert set(knobs) == set(CompanionConfig.__struct_fields__)
    site = parse_site(_with("companion", **knobs), "site.toml")
    assert msgspec.structs.asdict(site.companion) == knobs


def test_cli_overrides_are_checked_like_the_file() -> None:
    from shared.config import with_companion

    site = load_site(SITE_EXAMPLE)
    assert with_companion(site, mode="baseline").companion.mode == "baseline"
    with pytest.raises(ConfigError, match=r"options: .*'fast'.*\$\.companion\.mode"):
        with_companion(site, mode="fast")


def test_the_example_shows_the_knobs_a_user_tunes() -> None:
    text = SITE_EXAMPLE.read_text()
    for knob in ("base", "min_confidence", "max_age_s", "source", "mode", "max_rate_hz",
                 "edge_timeout_s", "range_sigma_m", "tag_height_m", "[fusion.step_guard]"):
        assert knob in text, knob
    # commented lines still decode: uncomment all of them (tables too) and it must still
    # be valid
    uncommented = "\n".join(line[2:] if re.match(r"# ([a-z_]+ = |\[[a-z_.]+\]$)", line)
                            else line for line in text.splitlines())
    parse_site(uncommented, "uncommented.toml")


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("step_guard_m", 0.3, "fusion.step_guard_m moved: use [fusion.step_guard] m"),
        ("w_base", 10.0, "fusion.w_base moved: use [fusion.weight] base"),
        ("side", "pose", "fusion.side moved: use [fusion.side] source"),
        ("ai_window", 10, "fusion.ai_window moved: use [fusion.ai] window"),
    ],
)
def test_an_old_flat_fusion_key_names_its_new_place_in_one_line(
    key: str, value: object, says: str
) -> None:
    with pytest.raises(ConfigError) as info:
        parse_site(_with("fusion", **{key: value}), "old.toml")
    assert str(info.value) == f"old.toml: {says}"


def test_every_moved_key_lands_on_a_field_that_exists() -> None:
    from shared.config import MOVED_FUSION_KEYS, FusionConfig

    cfg = FusionConfig()
    for old, new in MOVED_FUSION_KEYS.items():
        table, field = new.split(".")
        assert field in getattr(cfg, table).__struct_fields__, old
        assert old not in FusionConfig.__struct_fields__ or old == "side", old


def test_replace_fusion_takes_dotted_keys_and_tables_and_refuses_old_ones() -> None:
    from shared.config import FusionConfig, replace_fusion

    base = FusionConfig()
    got = replace_fusion(base, {"step_guard.m": 0.3, "side": {"source": "pose"},
                                "anchors": "all"})
    assert (got.step_guard.m, got.step_guard.hold_s, got.side.source, got.anchors) == (
        0.3, base.step_guard.hold_s, "pose", "all")
    with pytest.raises(ConfigError, match=r"^--fusion: fusion.step_guard_m moved: use "
                                          r"\[fusion.step_guard\] m \(step_guard.m=\.\.\.\)$"):
        replace_fusion(base, {"step_guard_m": 0.3})
    with pytest.raises(ConfigError, match="side moved"):
        replace_fusion(base, {"side": "pose"})
    with pytest.raises(ConfigError, match=r"no field 'step_guard\.typo'"):
        replace_fusion(base, {"step_guard.typo": 1})
    with pytest.raises(ConfigError, match="no field 'bogus'"):
        replace_fusion(base, {"bogus": 1})
    with pytest.raises(ConfigError, match=r"\$\.fusion\.step_guard\.m"):
        replace_fusion(base, {"step_guard.m": -1.0})
