r"""The robustness table: each ``[world]`` perturbation alone, realistic and twice it, and all.

For every world (the site as it is, each perturbation of ``tools.sim.scenario.PERTURBATIONS``
alone at ``REALISTIC`` and at twice it, and every perturbation at its realistic magnitude
together) it runs the paired evaluation (``tools.evaluate.paired.run``: the same seeds' worlds
for every row) with four rows:

* ``baseline``: Cartographer alone;
* ``uwb``: the fusion with both corridor options off (``odometry_scale = "off"``,
  ``across = "pose"``);
* ``uwb+options``: the fusion as the site ships it (the example corridor site turns both on);
* ``ai+options``: the same in ``ai`` mode with the shipped model.

It prints one markdown table (mean true error per world and row, the change against
baseline, ``!`` where a seed's mean or max error is worse than baseline) and, as its last
line, one JSON object with every figure. The options were tuned on seeds 100-108 of the
paper corridor: the default seeds (20-24) are not among them.

Usage::

    python -m tools.evaluate.robustness [--scenario paper-corridor] [--first-seed 20] \
        [--seeds 5] [--cartographer virtual|real] [--only KEY ...] [--jobs N] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

ROWS: tuple[tuple[str, str, str], ...] = (
    ("uwb", "uwb", "odometry_scale=off,across=pose"),
    ("uwb+options", "uwb", ""),
    ("ai+options", "ai", ""),
)
"""The fusion rows beside baseline: (name, mode, FusionConfig fields replaced)."""


def worlds(only: list[str] | None = None) -> list[tuple[str, dict[str, Any]]]:
    """The worlds of the table: ``(label, [world] fields)``, the site's own first."""
    from tools.sim.scenario import PERTURBATIONS, REALISTIC

    keys = [k for k in PERTURBATIONS if not only or k in only]
    unknown = sorted(set(only or ()) - set(PERTURBATIONS))
    if unknown:
        raise SystemExit(f"--only: unknown [world] keys {unknown}; known: {list(PERTURBATIONS)}")
    out: list[tuple[str, dict[str, Any]]] = [("site (no perturbation)", {})]
    for k in keys:
        v = REALISTIC[k]
        out.append((f"{k} = {v:g}", {k: v}))
        out.append((f"{k} = {2 * v:g} (2x)", {k: type(v)(2 * v)}))
    if not only:
        out.append(("all realistic", {"realistic": True}))
    return out


def _variants() -> list[tuple[str, str, dict[str, Any]]]:
    from tools.sim.cli import parse_overrides

    return [(name, mode, parse_overrides([f for f in fields.split(",") if f]))
            for name, mode, fields in ROWS]


def table(docs: list[tuple[str, dict[str, Any]]]) -> str:
    """The markdown table of the paired documents, one line per world."""
    names = [r[0] for r in ROWS]
    head = "| world | baseline | " + " | ".join(names) + " |"
    lines = [head, "|" + "---|" * (2 + len(names))]
    for label, doc in docs:
        base = doc["baseline_mean_error_m"]
        cells = []
        for n in names:
            v = doc["variants"][n]
            flag = " !" if v["worse_seeds"] else ""
            cells.append(f"{v['mean_error_m']:.3f} ({100 * (v['mean_error_m'] / base - 1):+.0f} %)"
                         f"{flag}")
        lines.append(f"| {label} | {base:.2f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    from tools.evaluate.paired import run

    p = argparse.ArgumentParser(prog="python -m tools.evaluate.robustness",
                                description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper-corridor")
    p.add_argument("--first-seed", type=int, default=20)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--cartographer", choices=("virtual", "real"), default="virtual")
    p.add_argument("--only", action="append", default=None,
                   help="only this [world] key (repeatable); default every one and all together")
    p.add_argument("--jobs", type=int, default=1, help="seeds run in parallel processes")
    p.add_argument("--json", type=Path, default=None, help="also write every document here")
    a = p.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    docs: list[tuple[str, dict[str, Any]]] = []
    for label, fields in worlds(a.only):
        print(f"## {label}", flush=True)
        doc = run(a.scenario, seeds, _variants(), False, a.cartographer, None, a.jobs,
                  world=fields)
        docs.append((label, doc))
    print()
    print(f"{a.scenario}, seeds {seeds[0]}-{seeds[-1]}, {a.cartographer} Cartographer: mean "
          "true error (m) and its change against baseline; ! = a seed worse than baseline")
    print()
    print(table(docs))
    worse = {label: {n: doc["variants"][n]["worse_seeds"] for n, _, _ in ROWS
                     if doc["variants"][n]["worse_seeds"]} for label, doc in docs}
    summary = {
        "scenario": a.scenario, "seeds": seeds, "cartographer": a.cartographer,
        "mean_error_m": {label: {"baseline": doc["baseline_mean_error_m"],
                                 **{n: doc["variants"][n]["mean_error_m"] for n, _, _ in ROWS}}
                         for label, doc in docs},
        "worse_than_baseline": {k: v for k, v in worse.items() if v},
    }
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"summary": summary, "documents": dict(docs)}, indent=1)
                          + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    from tools.boundary import run_main

    raise SystemExit(run_main("python -m tools.evaluate.robustness", main))
