"""The bodies of ``uwb-carto-dev evaluate`` and ``evaluate-dataset`` (tools/cli.py stays thin)."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
DEFAULT_DATASETS = REPO.parent / "shared" / "datasets"


def _json_default(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(type(o).__name__)


def _clean(o: Any) -> Any:
    # JSON has no NaN: write null so every reader can parse the document.
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    return o


def dump_json(doc: dict[str, Any], path: Path) -> None:
    """Write ``doc`` as strict JSON (NaN → null)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(doc), indent=1, default=_json_default) + "\n")


def cmd_evaluate(
    scenarios: Sequence[str], seeds: int, out: Path, as_json: bool = False,
    frozen: bool = False, optimize_every: int | None = None, weight_scale: float = 1.0,
    jobs: int = 2, sweep: bool = False, sweep_seeds: int = 3,
    sweep_cadences: Sequence[int] = (90, 30, 10), sweep_weights: Sequence[float] = (0.5, 1.0, 2.0),
    sweep_mode: str = "ai", model: str | None = None, first_seed: int = 0,
    plots: bool = True, progress: bool = True, cartographer: str = "virtual",
    overrides: dict[str, float | int | bool | str] | None = None,
    family: str | None = None, count: int = 20,
    fusion: Sequence[tuple[str, Any]] = (),
    world: Sequence[tuple[str, Any]] = (),
    pace: float | None = None,
) -> int:
    """Run the Table I evaluation (and optionally the sweep); print, plot, write JSON.

    ``family``/``count``: also ``count`` generated members of a scenario family
    (``tools.sim.family``), indices ``first_seed ..``; without ``scenarios`` only those.
    ``fusion``: ``FusionConfig`` fields replaced in every site (``corridor.Settings``);
    ``world``: ``[world]`` fields replaced in every scenario (the same); ``pace``: the
    real library paced at that multiple of real time (``corridor.Settings``).
    """
    from tools.evaluate import corridor
    from tools.evaluate.plots import scenario_figures

    scenarios = list(scenarios) or ([] if family else ["paper-corridor"])
    # Without --frozen the scenario decides (all shipped scenarios: free landmarks).
    if cartographer == "real":
        from tools.sim.library_backend import require

        require()  # NotBuiltError (exit 2, "run `make cartographer`") before any work
    if pace and cartographer != "real":
        from shared.errors import ConfigError

        raise ConfigError("--pace needs --cartographer real")
    ov = tuple(sorted((overrides or {}).items()))
    settings = corridor.Settings(frozen=True if frozen else None, optimize_every=optimize_every,
                                 weight_scale=weight_scale, model=model,
                                 cartographer=cartographer, overrides=ov,
                                 fusion=tuple(fusion), world=tuple(world), pace=pace)
    command = "uwb-carto-dev " + " ".join(sys.argv[1:]) if sys.argv else ""
    text_out = sys.stderr if as_json else sys.stdout
    doc, results = corridor.evaluate(scenarios, seeds, settings, out, jobs, progress,
                                     first_seed, command, family=family, count=count)
    print(corridor.format_table(doc), file=text_out)
    said: set[str] = set()
    for r in results:
        for mode, run in r.runs.items():
            for w in run.summary.get("warnings", []):
                line = f"warning: {r.scenario_name} seed {r.seed} {mode}: {w}"
                if line not in said:
                    said.add(line)
                    print(line, file=sys.stderr)
    if plots:
        names: list[str] = []
        for r in results:
            if r.scenario_name not in names:
                names.append(r.scenario_name)
        figs: list[str] = []
        for name in names:
            figs += [str(p) for p in scenario_figures(
                [r for r in results if r.scenario_name == name], out)]
        doc["figures"] = figs
        print("figures: " + ", ".join(figs), file=text_out)
    if sweep:
        grid = corridor.sweep_settings(sweep_cadences, (False, True), sweep_weights, model,
                                       cartographer, ov)
        rows = corridor.sweep(scenarios, sweep_seeds, grid, sweep_mode, jobs, progress,
                              first_seed)
        doc["sweep"] = rows
        print(f"\nsweep ({sweep_mode}, {sweep_seeds} seeds, scenarios {', '.join(scenarios)}), "
              "best first:", file=text_out)
        print(corridor.format_sweep(rows), file=text_out)
    path = out / "evaluate.json"
    dump_json(doc, path)
    print(f"JSON: {path}", file=text_out)
    if as_json:
        print(json.dumps(_clean(doc), default=_json_default))
    return 0


DATASETS = ("plaza", "labyrinth", "trolley", "walker", "hanyang")


def cmd_evaluate_dataset(name: str, out: Path, datasets: Path | None = None,
                         held_out: bool = True) -> int:
    """Evaluate on one real recording set; exit 1 naming the folder when it is absent.

    Nothing evaluated is a failure, not a success: a script that runs this with a
    mistyped ``--datasets`` must not go on as if it had figures.
    """
    root = datasets or DEFAULT_DATASETS
    if name not in DATASETS:
        print(f"unknown dataset {name!r}; one of: {', '.join(DATASETS)}", file=sys.stderr)
        return 2
    if not root.is_dir():
        print(f"error: datasets folder {root} not found: nothing evaluated (the real "
              "recordings live in ../shared/datasets next to the repository; or pass "
              "--datasets DIR)", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    if name in ("trolley", "walker"):
        # tools.evaluate.edge_realdata evaluates both (range filtering, fault flags).
        from tools.evaluate import edge_realdata

        return int(edge_realdata.main(["--datasets", str(root), "--out", str(out)]))
    from tools.evaluate import realdata

    if name == "plaza":
        doc = realdata.evaluate_plaza(root, out, held_out=held_out)
    elif name == "labyrinth":
        doc = realdata.evaluate_labyrinth(root, out)
    else:
        doc = realdata.evaluate_hanyang(root, out, held_out=held_out)
    dump_json(doc, out / f"{name}.json")
    print(f"JSON: {out / f'{name}.json'}")
    return 0
