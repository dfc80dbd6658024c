"""Reference smoother: with every range and the true models it is the floor."""

from __future__ import annotations

import msgspec
import numpy as np

from tools.sim.lockstep import make_world, run_episode
from tools.sim.metrics import position_errors
from tools.sim.scenario import load_scenario
from tools.sim.smoother import smooth


def _short(name: str, duration: float = 40.0):  # type: ignore[no-untyped-def]
    base = load_scenario(name)
    return msgspec.structs.replace(
        base, scenario=msgspec.structs.replace(base.scenario, duration_s=duration)
    )


def test_smoother_is_far_below_the_causal_estimates() -> None:
    loaded = _short("paper-corridor")
    world = make_world(loaded)
    sm = smooth(loaded, world.truth, world.odometry, world.radio)
    truth = np.stack([world.truth.x, world.truth.y], axis=1)
    err = position_errors(sm.at(world.truth.t), truth)
    assert err.mean() < 0.1 and err.max() < 0.5
    local = np.stack([world.odometry.local_x, world.odometry.local_y], axis=1)
    assert err.mean() < 0.2 * position_errors(local, truth).mean()
    uwb = run_episode(loaded, "uwb", world=world, with_smoother=False).summary()
    assert err.mean() < uwb.error.mean


def test_smoother_survives_heavy_nlos_and_spikes() -> None:
    loaded = _short("heavy-nlos")
    world = make_world(loaded)
    sm = smooth(loaded, world.truth, world.odometry, world.radio)
    err = position_errors(sm.at(world.truth.t), np.stack([world.truth.x, world.truth.y], axis=1))
    assert err.mean() < 0.4
    assert sm.range_factors > 0.8 * np.isfinite(world.radio.measured).sum()
