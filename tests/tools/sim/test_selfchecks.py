"""The corridor options' self-checks in simulated worlds that are, and are not, the site."""

from __future__ import annotations

from typing import Any

import msgspec
import pytest

from tools.sim.lockstep import CycleRecord, run_episode, run_warnings
from tools.sim.scenario import load_scenario, with_overrides, with_world


def _run(seconds: float | None, **world: Any) -> list[CycleRecord]:
    """The paper corridor's first ``seconds`` (None: all of it) in uwb mode, as the example
    site ships it (both options on)."""
    ls = with_overrides(load_scenario("paper-corridor"), seed=7)
    if seconds is not None:
        ls = msgspec.structs.replace(ls, scenario=msgspec.structs.replace(
            ls.scenario, duration_s=seconds))
    if world:
        ls = with_world(ls, **world)
    return run_episode(ls, "uwb", with_smoother=False).records


@pytest.fixture(scope="module")
def site_world() -> list[CycleRecord]:
    # Out and back with a realistic slow drift of the odometry scale (1 % per 100 m).
    return _run(None, odometry_scale_drift_per_100m=0.01)


def test_walls_where_the_site_says_stay_on(site_world: list[CycleRecord]) -> None:
    states = {r.status.walls_check for r in site_world}
    assert "corrected" not in states and "ok" in states
    assert not any("across = walls" in r.status.option_warning for r in site_world)


def test_a_bent_corridor_has_its_walls_corrected_after_the_knee() -> None:
    records = _run(60.0, bend_deg=3.0, bend_at_m=18.0)
    first = next(r for r in records if r.status.walls_check == "corrected")
    assert first.truth.x > 18.0  # after the knee, not before
    assert "across = walls: the walls are " in first.status.option_warning
    assert abs(first.status.walls_offset_m) > 0.25
    assert any("across = walls" in w for w in run_warnings("uwb", records))


def test_a_scale_that_fits_is_followed_and_one_that_does_not_is_held(
        site_world: list[CycleRecord]) -> None:
    assert site_world[-1].status.scale_check == "ok"
    assert {r.status.scale_check for r in site_world} <= {"pending", "ok"}
    assert site_world[-1].status.odometry_scale > 1.05  # the corridor's -13 % odometry
    # A scale that changes by 35 % per 100 m: the segments of one window disagree.
    records = _run(None, odometry_scale_drift_per_100m=0.35)
    held = [r for r in records if r.status.scale_check == "hold"]
    assert held, "segments several per cent apart must not be followed as one scale"
    # The last agreed scale is held while they disagree (not followed, not dropped to 1).
    assert len({r.status.odometry_scale for r in held}) == 1
    assert held[0].status.odometry_scale != 1.0
    assert ("odometry_scale = estimate: the latest segments disagree"
            in held[0].status.option_warning)
