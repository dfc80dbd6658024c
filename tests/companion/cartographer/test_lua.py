"""The Cartographer configuration as data, its Lua, and what the simulator runs with."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from companion.cartographer import (
    CORRIDOR,
    DEFAULTS,
    DEPLOYMENT,
    MAIN_FILE,
    SHIPPED,
    LuaRenderError,
    lua_literal,
    options_of,
    profile_of,
    render_files,
    ros_options,
)
from shared.config import CartographerSettings, ConfigError, SiteConfig, load_site, parse_site
from tests.conftest import needs_real_cartographer as needs_real

REPO = Path(__file__).resolve().parents[3]
SITE = REPO / "deploy" / "site.example.toml"


def _site(**carto: object) -> SiteConfig:
    s = load_site(SITE)
    return msgspec.structs.replace(s, cartographer=CartographerSettings(**carto))  # type: ignore[arg-type]


def test_lua_literals_keep_the_type_cartographer_checks() -> None:
    assert lua_literal(True) == "true" and lua_literal(False) == "false"
    assert lua_literal(5) == "5"  # an int option refuses a float
    assert lua_literal(1e3) == "1000.0" and lua_literal(5e-3) == "0.005"
    assert lua_literal("map") == '"map"' and lua_literal('a"b\n') == '"a\\"b\\n"'
    for bad in (float("nan"), float("inf"), None, [1]):
        with pytest.raises(LuaRenderError):
            lua_literal(bad)  # type: ignore[arg-type]


def test_auto_profile_follows_the_layout_and_site_options_win() -> None:
    s = load_site(SITE)
    assert s.layout == "corridor" and profile_of(s) is CORRIDOR
    corridor_only = msgspec.structs.replace(s.fusion, across="pose", odometry_scale="off")
    assert profile_of(msgspec.structs.replace(s, layout="open", fusion=corridor_only, zones=[
        msgspec.structs.replace(z, start_m=None, end_m=None) for z in s.zones])) is DEFAULTS
    assert profile_of(_site(profile="defaults")) is DEFAULTS
    opts = options_of(_site(options={"POSE_GRAPH.optimize_every_n_nodes": 7}))
    assert opts["POSE_GRAPH.optimize_every_n_nodes"] == 7
    assert opts["TRAJECTORY_BUILDER_2D.use_imu_data"] is False
    assert list(opts)[: len(DEPLOYMENT)] == [o.key for o in DEPLOYMENT]


def test_the_rendered_lua_sets_every_option_once_with_its_reason() -> None:
    text = render_files(load_site(SITE))[MAIN_FILE]
    for o in (*DEPLOYMENT, *CORRIDOR.options):
        line = f"{o.key} = {lua_literal(o.value)}"
        assert text.count(f"\n{o.key} = ") == 1, o.key
        assert line in text
        assert o.why.split()[0] in text
    for k, v in msgspec.structs.asdict(ros_options(load_site(SITE))).items():
        assert f"  {k} = {lua_literal(v)}," in text
    assert 'include "map_builder.lua"' in text and text.rstrip().endswith("return options")


def test_site_options_are_checked_when_the_site_loads() -> None:
    base = SITE.read_text()
    for snippet, words in (
        ('[cartographer]\noptions = { "optimize" = 5 }', "dotted Lua option path"),
        ('[cartographer]\noptions = { "TRAJECTORY_BUILDER_2D.use_imu_data" = true }', "IMU"),
        ('[cartographer]\nprofile = "fast"', "profile"),
    ):
        text = base.replace("[cartographer]\n", "[cartographer_was]\n").split(
            "[cartographer_was]")[0] + snippet + "\n"
        with pytest.raises(ConfigError, match=words):
            parse_site(text, "site.toml")


def test_the_shipped_lua_is_what_the_example_site_renders() -> None:
    # deploy/cartographer/ is generated; a site or profile change must regenerate it.
    shipped = REPO / "deploy" / "cartographer" / MAIN_FILE
    assert shipped.read_text() == render_files(load_site(SITE))[MAIN_FILE], (
        "run: uwb-carto cartographer-config --site deploy/site.example.toml "
        "--out deploy/cartographer")


def test_cartographer_config_writes_the_files(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-m", "companion.cli", "cartographer-config", "--site",
                        str(SITE), "--out", str(tmp_path / "lua")], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "lua" / MAIN_FILE).read_text() == render_files(load_site(SITE))[MAIN_FILE]
    assert "profile corridor" in p.stdout
    bad = subprocess.run([sys.executable, "-m", "companion.cli", "cartographer-config",
                          "--site", str(tmp_path / "missing.toml"), "--out", str(tmp_path)],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "missing.toml" in bad.stderr


# --- against the real library (its own Lua dictionary) -------------------------------------





@needs_real
def test_the_library_reads_the_lua_as_the_simulator_runs_it() -> None:
    # The rendered file read by Cartographer's LuaParameterDictionary (as cartographer_node
    # reads it) configures exactly the option protos the simulator's real backend runs.
    import tools.cartographer as api
    from tools.sim.library_backend import RealBackend
    from tools.sim.lockstep import make_world
    from tools.sim.scenario import parse_scenario

    scn = parse_scenario(f'name = "s"\ndescription = "4 m"\nsite_file = "{SITE.as_posix()}"\n'
                         '[motion]\nfar_x_m = 4.0\n', "s.toml")
    site = scn.site
    for profile in ("corridor", "defaults"):
        loaded = msgspec.structs.replace(
            scn, site=msgspec.structs.replace(
                site, cartographer=CartographerSettings(profile=profile)))  # type: ignore[arg-type]
        world = make_world(loaded)
        rb = RealBackend(loaded, world.truth, world.odometry)
        parsed = api.parse_ros_configuration(render_files(loaded.site)[MAIN_FILE])
        mb, tb = rb._carto.options_text()
        assert parsed["map_builder"] == mb, profile
        assert parsed["trajectory_builder"] == tb, profile
        ros = ros_options(loaded.site)
        assert parsed["tracking_frame"] == ros.tracking_frame == site.fusion.tracking_frame
        assert parsed["use_odometry"] is True and parsed["use_landmarks"] is True
        assert parsed["published_frame"] == "odom" and parsed["provide_odom_frame"] is False
        assert loaded.cartographer.frozen_landmarks == profile_of(loaded.site).frozen_landmarks
        rb.finish()


@needs_real
def test_shipped_values_are_cartographers_own() -> None:
    # Setting every SHIPPED value changes nothing: they are the library's defaults.
    import tools.cartographer as api

    a = api.RealCartographer({})
    b = api.RealCartographer(dict(SHIPPED))
    assert a.options_text() == b.options_text()
    c = api.RealCartographer(CORRIDOR.as_dict())
    assert c.options_text() != a.options_text()


@needs_real
def test_a_broken_lua_is_a_named_error_not_an_abort() -> None:
    import tools.cartographer as api

    good = render_files(load_site(SITE))[MAIN_FILE]
    for text, words in (
        (good.replace("  use_odometry = true,\n", ""), "use_odometry"),
        (good.replace("  num_laser_scans = 1,", "  num_laser_scans = 1.5,"), "integer"),
        (good.replace("  map_frame", "  mapframe"), "'map_frame' is missing"),
        (good.replace("  map_frame", "  extra_key = 1,\n  map_frame"), "extra_key"),
        (good.replace('include "map_builder.lua"', 'include "nope.lua"'), "nope.lua"),
        ("return 3", "table"),
    ):
        with pytest.raises(api.CartographerInputError, match=words):
            api.parse_ros_configuration(text)
