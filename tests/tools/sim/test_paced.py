"""The real backend's paced mode: background threads run while simulated time advances."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import pytest

from shared.errors import ConfigError
from tests.conftest import needs_real_cartographer as needs_real
from tools.sim.lockstep import run_episode
from tools.sim.scenario import LoadedScenario, load_scenario, parse_scenario, with_overrides


def _short(duration: float) -> LoadedScenario:
    ls = load_scenario("paper-corridor")
    return msgspec.structs.replace(ls, scenario=msgspec.structs.replace(
        ls.scenario, duration_s=duration))


@needs_real
def test_a_paced_run_keeps_to_its_pace_and_still_localises() -> None:
    ls = _short(12.0)
    ep = run_episode(ls, "uwb", seed=1, cartographer="real", pace=4.0,
                     with_smoother=False)
    s = ep.summary()
    assert s.pace == 4.0 and s.cartographer == "real"
    # Simulated time never runs ahead of 4x real time (the loop sleeps until each cycle is due).
    assert s.realtime_factor <= 4.0 * 1.02
    assert s.sim_duration_s / s.wall_time_s > 1.0  # and it did not stall
    assert s.optimizations >= 1 and s.landmarks_sent > 0
    assert math.isfinite(s.error.mean) and s.error.mean < 1.0
    assert s.pace_max_lag_s >= 0.0


@needs_real
def test_instant_is_the_default_and_reproducible() -> None:
    ls = _short(6.0)
    a = run_episode(ls, "uwb", seed=2, cartographer="real", with_smoother=False)
    b = run_episode(ls, "uwb", seed=2, cartographer="real", with_smoother=False)
    assert a.summary().pace == 0.0
    assert [r.truth.est_x for r in a.records] == [r.truth.est_x for r in b.records]


def test_pace_is_validated_and_needs_the_real_backend() -> None:
    ls = load_scenario("paper-corridor")
    with pytest.raises(ConfigError, match="pace"):
        with_overrides(ls, pace=-1.0)
    path = Path(ls.source)
    with pytest.raises(ConfigError, match=r"cartographer\.pace"):
        parse_scenario(path.read_text(encoding="utf-8") + "\n[cartographer]\npace = -2.0\n",
                       "s.toml", path.parent)
    with pytest.raises(ValueError, match="real backend"):
        run_episode(_short(1.0), "baseline", pace=2.0, with_smoother=False)
