"""Error budget by ablation: which part of the chain the published pose's error comes from.

Each row removes one error source from the simulated world (or changes one setting) and
reruns the same seeds in lockstep; the drop of the mean true error against ``as is`` is
that term's share. Rows:

* ``as is``: the scenario at the chosen settings;
* ``perfect ranges``: no noise, offsets, NLOS, spikes or dropouts (1 mm σ, 1 mm print);
* ``perfect odometry``: no wheel-odometry error and a scan matcher without corridor
  shortening or lateral/heading error;
* ``cadence 1``: a global optimization after every node;
* ``looser chain``: the consecutive-node constraint 10× looser along the heading (the
  virtual model's stand-in for lowering Cartographer's own chain weights);
* ``optimised nodes``: the ``as is`` run scored on the optimised node poses instead of
  the published pose (virtual backend only): the part the published pose adds by
  extrapolating from the last optimization.

Usage: ``python -m tools.evaluate.budget [--scenario NAME] [--seeds N] [--first-seed K]
[--default-settings] [--mode uwb|ai]`` (recommended settings by default: frozen anchors,
optimize_every_n_nodes 10). Prints a table and, as its last line, one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np

from tools.sim.scenario import LoadedScenario
from tools.sim.world import to_site


def _perfect_ranges(ls: LoadedScenario) -> LoadedScenario:
    r = msgspec.structs.replace(
        ls.scenario.radio, los_sigma_m=1e-3, offset_sd_m=0.0, offsets_m={}, nlos_fraction=0.0,
        spike_probability=0.0, dropout_probability=0.0, quantum_m=1e-3, anchors={},
    )
    return msgspec.structs.replace(ls, scenario=msgspec.structs.replace(ls.scenario, radio=r))


def _perfect_odometry(ls: LoadedScenario) -> LoadedScenario:
    sc = ls.scenario
    o = msgspec.structs.replace(
        sc.odometry, scale_error=0.0, scale_error_sd=0.0, noise_m_per_sqrt_m=0.0,
        yaw_scale_error_sd=0.0, yaw_noise_rad_per_sqrt_m=0.0, yaw_noise_rad_per_sqrt_rad=0.0,
        slip_rate_per_100m=0.0, turnaround_slip_probability=0.0,
    )
    m = msgspec.structs.replace(
        sc.scan_matching, along_gain_mean=1.0, along_gain_sd=0.0, across_sigma_m=1e-4,
        yaw_sigma_rad=1e-5, along_noise_m_per_sqrt_m=0.0,
    )
    return msgspec.structs.replace(
        ls, scenario=msgspec.structs.replace(sc, odometry=o, scan_matching=m))


def _cadence_1(ls: LoadedScenario) -> LoadedScenario:
    c = msgspec.structs.replace(ls.scenario.cartographer, optimize_every_n_nodes=1)
    return msgspec.structs.replace(
        ls, scenario=msgspec.structs.replace(ls.scenario, cartographer=c))


def _looser_chain(ls: LoadedScenario) -> LoadedScenario:
    c = ls.scenario.cartographer
    c = msgspec.structs.replace(c, between_sigma_along_m=10.0 * c.between_sigma_along_m)
    return msgspec.structs.replace(
        ls, scenario=msgspec.structs.replace(ls.scenario, cartographer=c))


ABLATIONS: dict[str, Callable[[LoadedScenario], LoadedScenario]] = {
    "perfect ranges": _perfect_ranges,
    "perfect odometry": _perfect_odometry,
    "cadence 1": _cadence_1,
    "looser chain": _looser_chain,
}
"""Row name → the change it makes to the scenario."""


def _node_error(ep: Any) -> float:
    nodes = ep.cartographer.node_poses()
    a = ep.arrays()
    t = a["t"]
    tx = np.interp(nodes[:, 0], t, a["true_xy"][:, 0])
    ty = np.interp(nodes[:, 0], t, a["true_xy"][:, 1])
    # Node poses are in Cartographer's map frame; the truth in the run is in the site frame.
    sx, sy, _ = to_site(ep.world.odometry.site_from_map, nodes[:, 1], nodes[:, 2], nodes[:, 3])
    return float(np.mean(np.hypot(sx - tx, sy - ty)))


def budget(scenario: str, seeds: list[int], mode: str, recommended: bool) -> dict[str, Any]:
    """Mean true error per ablation row over ``seeds`` (see the module docstring)."""
    from tools.evaluate.corridor import _predictor
    from tools.sim.family import load_any
    from tools.sim.lockstep import run_episode
    from tools.sim.scenario import with_overrides

    rows: dict[str, list[float]] = {"as is": [], "optimised nodes": []}
    rows.update({k: [] for k in ABLATIONS})
    for seed in seeds:
        base = with_overrides(load_any(scenario), seed=seed,
                              frozen=True if recommended else None,
                              optimize_every=10 if recommended else None)
        variants = [("as is", base)] + [(k, f(base)) for k, f in ABLATIONS.items()]
        for name, ls in variants:
            pred = _predictor(ls.site, None) if mode == "ai" else None
            ep = run_episode(ls, mode, predictor=pred, with_smoother=False)  # type: ignore[arg-type]
            rows[name].append(ep.summary().error.mean)
            if name == "as is":
                rows["optimised nodes"].append(_node_error(ep))
    out = {k: float(np.mean(v)) if v else math.nan for k, v in rows.items()}
    return {"scenario": scenario, "seeds": seeds, "mode": mode,
            "settings": "recommended (frozen, every 10 nodes)" if recommended else "scenario's",
            "mean_true_error_m": out, "per_seed": rows}


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m tools.evaluate.budget", description=__doc__)
    p.add_argument("--scenario", default="paper-corridor")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--mode", choices=("uwb", "ai"), default="uwb")
    p.add_argument("--default-settings", action="store_true",
                   help="the scenario's own settings instead of the recommended ones")
    a = p.parse_args(argv)
    doc = budget(a.scenario, list(range(a.first_seed, a.first_seed + a.seeds)), a.mode,
                 not a.default_settings)
    e = doc["mean_true_error_m"]
    ref = e["as is"]
    print(f"error budget: {a.scenario}, {a.mode}, seeds {doc['seeds']}, {doc['settings']}")
    for k, v in e.items():
        print(f"  {k:18} {v:7.3f} m  ({100 * (v - ref) / ref:+6.1f} % vs as is)")
    print(json.dumps({"scenario": a.scenario, "mode": a.mode,
                      **{f"{k.replace(' ', '_')}_m": v for k, v in e.items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
