r"""Before/after on the same worlds: baseline and fusion variants, per seed, never-worse check.

Each seed generates one world; Cartographer alone (``baseline``) and every variant (a
fusion mode plus ``FusionConfig`` fields replaced) run on it, so a difference is the
variant's and not the world's. A variant is ``NAME=MODE`` or ``NAME=MODE:key=value,...``
(e.g. ``before=uwb:side.source=pose after=uwb``); in an ``ai`` variant the key ``model=FILE`` picks
the drift predictor (default the shipped one). ``--scenario family:corridor`` runs members
``first-seed ..`` of that family, each with its index as the seed. Rows flagged ``!``
are worse than baseline in mean or max true error.

Usage::

    python -m tools.evaluate.paired --scenario paper-corridor --first-seed 10 --seeds 20 \\
        before=uwb:side.source=pose after=uwb [--recommended] [--cartographer real --set K=V ...] \\
        [--pace X] [--set world.KEY=VALUE ...] [--jobs N] [--json OUT.json]

``--set world.KEY=VALUE`` sets a field of the scenario's ``[world]`` table (what the truth
does that the site file does not say; ``world.realistic=true`` for every perturbation at its
realistic magnitude); ``--pace X`` runs the real library paced at X times real time
(``tools.sim.library_backend``; default instant).

The last line printed is one JSON object: per variant the worst per-seed ratio to
baseline (mean and max) and how many seeds were worse.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any


def _variant(text: str) -> tuple[str, str, dict[str, Any]]:
    from tools.sim.cli import parse_overrides

    name, sep, rest = text.partition("=")
    if not sep or not name:
        raise SystemExit(f"variant {text!r}: expected NAME=MODE[:key=value,...]")
    mode, _, fields = rest.partition(":")
    if mode not in ("uwb", "ai"):
        raise SystemExit(f"variant {text!r}: mode must be uwb or ai")
    return name, mode, parse_overrides([f for f in fields.split(",") if f])


def _seed_row(args: tuple[str, int, list[tuple[str, str, dict[str, Any]]], bool, str,
                          dict[str, Any], str, float | None, dict[str, Any]]
              ) -> tuple[dict[str, Any], str]:
    """Baseline and every variant on one seed's world: the row and its printed line."""
    from tools.evaluate.corridor import _predictor
    from tools.sim.family import load_any
    from tools.sim.lockstep import make_world, run_episode
    from tools.sim.scenario import with_fusion, with_overrides, with_profile, with_world

    scenario, seed, variants, recommended, cartographer, overrides, profile, pace, world_set = args
    member = scenario.startswith("family:") and scenario.count(":") == 1
    ls = with_overrides(load_any(f"{scenario}:{seed}" if member else scenario), seed=seed,
                        pace=pace)
    if world_set:
        ls = with_world(ls, **world_set)
    if profile != "site":
        ls = with_profile(ls, profile)  # type: ignore[arg-type]
    ov = dict(overrides)
    if recommended and cartographer == "real":
        # The real library's recommended settings (pose graph, submaps, weights).
        from tools.sim.library_backend import recommended as real_recommended

        ls, rec = real_recommended(ls)
        ov = {**rec, **ov}
    elif recommended:
        ls = with_overrides(ls, frozen=True, optimize_every=10)
    world = make_world(ls)
    kw: dict[str, Any] = {"world": world, "with_smoother": False,
                          "cartographer": cartographer, "overrides": ov}
    bs = run_episode(ls, "baseline", **kw).summary()
    b = bs.error
    row: dict[str, Any] = {"seed": seed, "baseline": [b.mean, b.max]}
    if ls.cartographer.pace > 0:
        # Paced runs: how far behind its schedule each run fell (machine load).
        row["pace_max_lag_s"] = {"baseline": bs.pace_max_lag_s}
    line = f"{scenario[:24]:24} {seed:5d} baseline {b.mean:6.2f} {b.max:6.2f} |"
    for name, mode, fields in variants:
        fields = dict(fields)
        model = fields.pop("model", None)  # a drift predictor file, not a FusionConfig field
        lv = with_fusion(ls, tuple(fields.items()))
        pred = _predictor(lv.site, None if model is None else str(model)) if mode == "ai" \
            else None
        es = run_episode(lv, mode, predictor=pred, **kw).summary()  # type: ignore[arg-type]
        e = es.error
        row[name] = [e.mean, e.max]
        if "pace_max_lag_s" in row:
            row["pace_max_lag_s"][name] = es.pace_max_lag_s
        flag = "!" if e.mean > b.mean or e.max > b.max else " "
        line += f" {name} {e.mean:6.2f} {e.max:6.2f}{flag}"
    return row, line


def run(scenario: str, seeds: list[int], variants: list[tuple[str, str, dict[str, Any]]],
        recommended: bool, cartographer: str = "virtual",
        overrides: dict[str, Any] | None = None, jobs: int = 1,
        profile: str = "site", pace: float | None = None,
        world: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run baseline and every variant on each seed's world; per-seed errors and worst ratios.

    ``jobs`` > 1 runs seeds in that many worker processes (each seed's runs stay in one
    worker, on one world); the rows come back in seed order. ``profile`` other than
    ``site`` runs the site with that Cartographer profile (``corridor``, ``defaults``).
    ``pace`` runs the real library paced (``with_overrides``); ``world`` sets fields of
    the scenario's ``[world]`` table (``tools.sim.scenario.with_world``).
    """
    todo = [(scenario, s, variants, recommended, cartographer, dict(overrides or {}), profile,
             pace, dict(world or {})) for s in seeds]
    rows: list[dict[str, Any]] = []
    if jobs > 1 and len(todo) > 1:
        from tools.evaluate.paired import _seed_row as worker  # by module path, also from __main__
        from tools.parallel import pool

        with pool(min(jobs, len(todo)), maxtasksperchild=1) as workers:
            for row, line in workers.imap(worker, todo):
                print(line, flush=True)
                rows.append(row)
    else:
        for t in todo:
            row, line = _seed_row(t)
            print(line, flush=True)
            rows.append(row)
    summary: dict[str, Any] = {}
    for name, _, _ in variants:
        rm = [(r[name][0] / r["baseline"][0], r["seed"]) for r in rows if r["baseline"][0] > 0]
        rx = [(r[name][1] / r["baseline"][1], r["seed"]) for r in rows if r["baseline"][1] > 0]
        worse = [r["seed"] for r in rows
                 if r[name][0] > r["baseline"][0] or r[name][1] > r["baseline"][1]]
        summary[name] = {
            "worst_mean_ratio": max(rm)[0] if rm else math.nan,
            "worst_mean_seed": max(rm)[1] if rm else None,
            "worst_max_ratio": max(rx)[0] if rx else math.nan,
            "worst_max_seed": max(rx)[1] if rx else None,
            "mean_error_m": sum(r[name][0] for r in rows) / len(rows),
            "worse_seeds": worse,
        }
    return {"scenario": scenario, "seeds": seeds, "recommended": recommended, "profile": profile,
            "cartographer": cartographer, "pace": pace or 0.0, "world": dict(world or {}),
            "baseline_mean_error_m": sum(r["baseline"][0] for r in rows) / len(rows),
            "variants": summary, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    from tools.sim.cli import parse_overrides, split_world

    p = argparse.ArgumentParser(prog="python -m tools.evaluate.paired", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("variants", nargs="+", help="NAME=MODE[:key=value,...]")
    p.add_argument("--scenario", default="paper-corridor",
                   help="scenario name/file or family:NAME:INDEX")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--recommended", action="store_true",
                   help="frozen anchors, optimize_every_n_nodes 10 (real: "
                        "tools.sim.library_backend.recommended)")
    p.add_argument("--cartographer", choices=("virtual", "real"), default="virtual")
    p.add_argument("--profile", choices=("site", "corridor", "defaults"), default="site",
                   help="the Cartographer profile the site deploys (default: the site's own)")
    p.add_argument("--set", action="append", default=[],
                   help="real: Lua option KEY=VALUE; world.KEY=VALUE: a [world] field")
    p.add_argument("--pace", type=float, default=None,
                   help="real: simulated time at this multiple of real time, background "
                        "threads running (default: instant, reproducible)")
    p.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    p.add_argument("--json", type=Path, default=None,
                   help="also write the whole document, per-seed rows included, here")
    a = p.parse_args(argv)
    lua, world = split_world(parse_overrides(a.set))
    doc = run(a.scenario, list(range(a.first_seed, a.first_seed + a.seeds)),
              [_variant(v) for v in a.variants], a.recommended, a.cartographer,
              lua, a.jobs, a.profile, a.pace, world)
    for name, s in doc["variants"].items():
        print(f"{name}: mean {s['mean_error_m']:.2f} m (baseline "
              f"{doc['baseline_mean_error_m']:.2f}); worst per-seed ratio to baseline: mean "
              f"{s['worst_mean_ratio']:.2f} (seed {s['worst_mean_seed']}), max "
              f"{s['worst_max_ratio']:.2f} (seed {s['worst_max_seed']}); worse in "
              f"{len(s['worse_seeds'])}/{len(doc['seeds'])} {s['worse_seeds']}")
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps({k: v for k, v in doc.items() if k != "rows"}))
    return 0


if __name__ == "__main__":
    from tools.boundary import run_main

    raise SystemExit(run_main("python -m tools.evaluate.paired", main))
