"""Generated scenario families, per-anchor radio parameters and one-way drives."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from shared.errors import ConfigError
from tools.sim.family import describe, generate, load_any, spec
from tools.sim.lockstep import make_world
from tools.sim.scenario import parse_scenario
from tools.sim.world import make_truth

SITE = Path(__file__).resolve().parents[3] / "deploy" / "site.example.toml"
BASE = f'name = "t"\ndescription = "d"\nsite_file = "{SITE.as_posix()}"\n'


def test_members_are_valid_varied_and_reproducible() -> None:
    lengths, counts, walls, starts = [], [], set(), []
    for i in range(40):
        m = generate("corridor", i)
        site, sc = m.site, m.scenario
        assert sc.seed == i and sc.name == "family-corridor"
        assert 40.0 <= site.corridor.length_m <= 200.0
        assert 2 <= len(site.anchors) <= 8
        xs = [a.x for a in site.anchors]
        assert xs == sorted(xs) and all(0.0 < x < site.corridor.length_m for x in xs)
        # one zone per anchor, contiguous, open at both ends
        zs = site.zones
        assert [z.anchor for z in zs] == [a.id for a in site.anchors]
        assert zs[0].start_m is None and zs[-1].end_m is None
        assert all(a.end_m == b.start_m for a, b in itertools.pairwise(zs))
        assert 0.0 <= sc.motion.start_x_m < sc.motion.far_x_m <= site.corridor.length_m
        lengths.append(site.corridor.length_m)
        counts.append(len(site.anchors))
        walls |= {a.y > site.corridor.width_m / 2 for a in site.anchors}
        starts.append(sc.motion.start_x_m)
    assert max(lengths) - min(lengths) > 80.0 and len(set(counts)) >= 4
    assert walls == {True, False} and max(starts) > 20.0
    assert generate("corridor", 7) == generate("corridor", 7)
    assert describe(generate("corridor", 7)) == describe(load_any(spec("corridor", 7)))


def test_bad_specs_are_errors() -> None:
    with pytest.raises(ConfigError, match="unknown scenario family"):
        generate("plaza", 0)
    with pytest.raises(ConfigError, match="family:NAME:INDEX"):
        load_any("family:corridor")
    with pytest.raises(ConfigError, match=">= 0"):
        generate("corridor", -1)


def test_per_anchor_radio_parameters_apply_to_that_anchor_only() -> None:
    text = BASE + (
        "[radio]\nnlos_fraction = 0.02\n"
        "[radio.anchors.C]\nnlos_fraction = 0.6\nnlos_bias_median_m = 2.0\n"
        "dropout_probability = 0.5\n"
    )
    loaded = parse_scenario(text)
    assert loaded.scenario.radio.for_anchor("C").nlos_fraction == 0.6
    assert loaded.scenario.radio.for_anchor("B").nlos_fraction == 0.02
    r = make_world(loaded).radio
    j = r.anchors.index("C")
    others = [k for k in range(len(r.anchors)) if k != j]
    assert r.nlos[:, j].mean() > 0.3 > r.nlos[:, others].mean()
    missing = np.isnan(r.measured)
    assert missing[:, j].mean() > 0.3 > missing[:, others].mean()


def test_per_anchor_radio_checks() -> None:
    with pytest.raises(ConfigError, match="unknown anchor 'Z'"):
        parse_scenario(BASE + "[radio.anchors.Z]\nnlos_fraction = 0.1\n")
    with pytest.raises(ConfigError, match=r"radio\.anchors\.C\.nlos_fraction"):
        parse_scenario(BASE + "[radio.anchors.C]\nnlos_fraction = 1.0\n")


def test_without_per_anchor_parameters_the_worlds_do_not_change() -> None:
    # The per-anchor code path must draw the same numbers as the shared model did.
    a = make_world(parse_scenario(BASE + "seed = 3\n")).radio
    b = make_world(parse_scenario(
        BASE + "seed = 3\n[radio.anchors.B]\nnlos_fraction = 0.05\n")).radio
    assert np.array_equal(np.nan_to_num(a.measured), np.nan_to_num(b.measured))


def test_one_way_drive_ends_at_the_far_end() -> None:
    loaded = parse_scenario(BASE + "[motion]\nfar_x_m = 30.0\none_way = true\n")
    tr = make_truth(loaded)
    assert tr.x[-1] == pytest.approx(30.0, abs=0.05) and tr.x.max() <= 30.0 + 1e-9
    assert (tr.turnaround_index < 0).all()
    with pytest.raises(ConfigError, match="one_way"):
        parse_scenario(BASE + "[motion]\none_way = true\nlaps = 2\n")
