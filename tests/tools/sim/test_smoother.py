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


def test_long_one_wall_corridor_stays_on_the_right_side_of_the_anchors() -> None:
    # Generated member 5: 195 m, two anchors 180 m apart on one wall. Without the lateral
    # prior the solution crossed the wall line to the mirror image (|Δy| 6 m).
    from tools.sim.family import generate

    loaded = generate("corridor", 5)
    w = make_world(loaded)
    r = smooth(loaded, w.truth, w.odometry, w.radio)
    y = np.interp(w.truth.t, r.t, r.y)
    assert np.abs(y - w.truth.y).max() < 1.5
    assert (y < loaded.site.corridor.width_m).all()
