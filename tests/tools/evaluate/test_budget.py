"""Error-budget ablations really remove the error source they name."""

from __future__ import annotations

import numpy as np

from tools.evaluate.budget import ABLATIONS
from tools.sim.lockstep import make_world
from tools.sim.scenario import load_scenario, with_overrides


def test_ablations_remove_their_error_source() -> None:
    base = with_overrides(load_scenario("heavy-nlos"), seed=3)
    r = make_world(ABLATIONS["perfect ranges"](base)).radio
    err = r.measured - r.true_range
    # no dropouts or outages; only the radio range (60 m) removes an anchor
    assert np.isfinite(r.measured).mean() > 0.8 and not r.nlos.any() and not r.spike.any()
    assert np.nanmax(np.abs(err)) < 0.01
    w = make_world(ABLATIONS["perfect odometry"](base))
    sx, sy, _ = w.odometry.local_in_site()
    assert np.abs(sx - w.truth.x).max() < 1e-3 and np.abs(sy - w.truth.y).max() < 0.01
    assert ABLATIONS["cadence 1"](base).scenario.cartographer.optimize_every_n_nodes == 1
    c0 = base.scenario.cartographer.between_sigma_along_m
    assert ABLATIONS["looser chain"](base).scenario.cartographer.between_sigma_along_m == 10 * c0
