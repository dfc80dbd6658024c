"""``uwb-carto-dev``: the one command line of the lab (simulator, evaluation, training, rigs).

Every lab command is a subcommand here and runs through one error boundary
(``tools.boundary``): a project error (``shared.errors.UwbCartoError`` and the roots derived
from it) becomes one line on stderr and exit code 2, in ``main`` alone. ``python -m tools.X``
stays as an alias of the same ``main`` through the same boundary.

Three ways a command gets here:

* a typer sub-app of a package (``SUB_APPS``, one line each);
* a module with its own argument parser (``FORWARDED``: its ``main(argv)`` gets every
  option unchanged, so ``uwb-carto-dev NAME --help`` is that module's help);
* a typer command written below (``evaluate``, ``evaluate-dataset``, ``check-config``).
"""

from __future__ import annotations

import importlib
import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from companion.cli import check_config
from shared.errors import UwbCartoError
from tools.boundary import report
from tools.sim.cli import (
    CartographerKind,
    CartographerOption,
    PaceOption,
    SetOption,
    parse_overrides,
    split_world,
)

app = typer.Typer(
    name="uwb-carto-dev",
    help="Development tools of uwb-carto: simulator, evaluation, training, benchmarks, rigs.",
    no_args_is_help=True,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

# ---------------------------------------------------------------------------------------
# Sub-apps. A package with its own typer app registers it here in ONE line,
#     "NAME": "package.module:attribute",
# and its commands become ``uwb-carto-dev NAME ...``. The module is imported when this CLI
# starts, so keep it thin (heavy imports inside its commands); its errors reach ``main``.
SUB_APPS: dict[str, str] = {
    "sim": "tools.sim.cli:app",
    "carmen": "tools.carmen.cli:app",
}

# Groups of forwarded commands that belong to no package's own sub-app.
GROUPS: dict[str, str] = {
    "bench": "Benchmarks; each prints its figures and ends with one JSON line (make bench).",
    "faults": "Fault-injection rig pieces run as processes.",
}

# Lab commands with their own argument parser: (GROUP, NAME) -> (MODULE, one-line help);
# GROUP "" is the top level, otherwise a SUB_APPS or GROUPS name. MODULE's ``main(argv)``
# runs with every option as given; ``python -m MODULE`` (a package: its ``__main__``) is
# its alias.
FORWARDED: dict[tuple[str, str], tuple[str, str]] = {
    ("", "demo"): ("tools.demo", "The live closed loop on the simulated corridor over "
                   "loopback (make demo)."),
    ("", "train"): ("tools.train.__main__", "Regenerate companion/models/drift_predictor.onnx and "
                    "its card (needs the train extra)."),
    ("", "paired"): ("tools.evaluate.paired", "Before/after on the same worlds: baseline and "
                     "fusion variants per seed, never-worse check."),
    ("", "budget"): ("tools.evaluate.budget", "Error budget by ablation: where the published "
                     "pose's error comes from."),
    ("", "realtable"): ("tools.evaluate.realtable", "Table I on the real Cartographer beside the "
                        "virtual one, on the same worlds; maps and timing."),
    ("", "fusion-sweep"): ("tools.evaluate.fusion_sweep", "Closed-loop sweep of the fusion's "
                           "weight rules over the simulator scenarios."),
    ("", "results"): ("tools.evaluate.results", "Rerun the tables of tools/evaluate/RESULTS.md "
                      "and rewrite their sections in place."),
    ("", "robustness"): ("tools.evaluate.robustness", "Each [world] perturbation alone "
                         "(realistic and twice it) and all together: baseline, uwb, options."),
    ("", "framecheck"): ("tools.evaluate.framecheck", "Start-pose check figures: how soon a "
                         "wrong dock is flagged."),
    ("", "calibration"): ("tools.evaluate.calibration", "Range calibration figures of "
                          "`uwb-carto calibrate` on synthetic captures and a recording."),
    ("", "edge-realdata"): ("tools.evaluate.edge_realdata", "Real UWB recordings through the "
                            "edge pipeline, scored against ground truth."),
    ("", "fleet"): ("tools.fleet", "A fleet of N robots on one Zenoh router, mTLS + ACL."),
    ("", "soak"): ("tools.soak", "Soak: real uwb-edge run + uwb-carto run on loopback at N x "
                   "nominal rate."),
    ("", "virtual-tag"): ("tools.virtual_tag", "A pty virtual DWM1001 tag writing lec lines."),
    ("", "fuzz"): ("tools.fuzz.fuzz_parsers", "Fuzz every registered edge parser."),
    ("sim", "calibrate"): ("tools.sim.calibrate", "Calibration check: baseline drift over N "
                           "seeds against the paper, plus uwb and the smoother."),
    ("sim", "synthetic-corridor"): ("tools.sim.synthetic_corridor", "Landmark-weight sweep on "
                                    "the synthetic corridor (real Cartographer)."),
    ("bench", "carto-real"): ("tools.bench.carto_real", "The real Cartographer fed one "
                              "paper-corridor run."),
    ("bench", "companion-cycle"): ("tools.bench.companion_cycle", "The companion's fusion cycle "
                                   "with the ONNX model in the loop."),
    ("bench", "companion-inputs"): ("tools.bench.companion_inputs", "Wall fit per scan, "
                                    "odometry relay per pose."),
    ("bench", "edge-chain"): ("tools.bench.edge_chain", "Edge parser + pipeline throughput, "
                              "wire size of a record."),
    ("bench", "edge-latency"): ("tools.bench.edge_latency", "Tag line on the pty -> RangeUpdate "
                                "at a Zenoh subscriber."),
    ("bench", "sim-lockstep"): ("tools.bench.sim_lockstep", "One lockstep run of the paper "
                                "corridor."),
    ("bench", "view-live"): ("tools.bench.view_live", "`uwb-carto view` following the live "
                             "demo: CPU and memory."),
    ("faults", "realloop"): ("tools.faults.realloop", "Faults on the real-library loop: "
                             "odometry stop, scans out of order, clock step, restart."),
    ("faults", "supervisor"): ("tools.faults.supervisor", "Emulated systemd restart and watchdog "
                               "of the real edge daemon."),
    ("faults", "fake-cartographer"): ("tools.faults.fake_cartographer", "A fake Cartographer: "
                                      "/tf out, landmark lists in."),
}


def _attribute(target: str) -> typer.Typer:
    module, _, name = target.partition(":")
    sub: typer.Typer = getattr(importlib.import_module(module), name)
    return sub


def _forward(group: typer.Typer, name: str, module: str, summary: str) -> None:
    """Register ``NAME`` in ``group``: every argument goes to ``module.main(argv)``."""

    def command(ctx: typer.Context) -> None:
        main = importlib.import_module(module).main
        raise typer.Exit(int(main(list(ctx.args)) or 0))

    group.command(
        name, help=f"{summary} Alias: python -m {module.removesuffix('.__main__')}.",
        add_help_option=False,
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
    )(command)


def _build() -> None:
    groups = {name: _attribute(target) for name, target in SUB_APPS.items()}
    groups |= {name: typer.Typer(help=text, no_args_is_help=True) for name, text in GROUPS.items()}
    for (group, name), (module, summary) in FORWARDED.items():
        _forward(app if group == "" else groups[group], name, module, summary)
    for name, sub in groups.items():
        app.add_typer(sub, name=name)


class SweepMode(StrEnum):
    """Fusion modes the sweep can run."""

    uwb = "uwb"
    ai = "ai"


@app.callback()
def _root() -> None:
    """Development tools of uwb-carto: simulator, evaluation, training."""


# The product's own check (one implementation for both CLIs).
app.command("check-config")(check_config)


@app.command("evaluate")
def evaluate_cmd(
    out: Annotated[Path, typer.Option("--out", help="output directory (plots, JSON, TUM)")],
    scenario: Annotated[
        list[str] | None,
        typer.Option("--scenario",
                     help="scenario file or name (repeatable; default paper-corridor)"),
    ] = None,
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="seeds 0..N-1 per scenario")] = 10,
    as_json: Annotated[bool, typer.Option("--json", help="print the JSON document")] = False,
    frozen: Annotated[
        bool, typer.Option("--frozen", help="landmarks frozen at the surveyed anchor poses")
    ] = False,
    optimize_every: Annotated[
        int | None,
        typer.Option("--optimize-every", min=1,
                     help="Cartographer's optimize_every_n_nodes (default: the scenario's)"),
    ] = None,
    weight_scale: Annotated[
        float, typer.Option("--weight-scale", help="multiply every landmark weight")
    ] = 1.0,
    jobs: Annotated[int, typer.Option("--jobs", min=1, help="worker processes")] = 2,
    sweep: Annotated[bool, typer.Option("--sweep", help="also sweep cadence x frozen x w")] = False,
    sweep_seeds: Annotated[
        int, typer.Option("--sweep-seeds", min=1, help="seeds per sweep cell")
    ] = 3,
    sweep_cadences: Annotated[
        str, typer.Option("--sweep-cadences", help="comma-separated optimize_every_n_nodes")
    ] = "90,30,10",
    sweep_weights: Annotated[
        str, typer.Option("--sweep-weights", help="comma-separated weight scales")
    ] = "0.5,1,2",
    sweep_mode: Annotated[
        SweepMode, typer.Option("--sweep-mode", help="fusion mode of the sweep")
    ] = SweepMode.ai,
    model: Annotated[
        Path | None, typer.Option("--model", help="drift predictor ONNX for ai (default: shipped)")
    ] = None,
    no_plots: Annotated[bool, typer.Option("--no-plots", help="skip the figures")] = False,
    cartographer: CartographerOption = CartographerKind.virtual,
    set_: SetOption = None,
    pace: PaceOption = None,
    family: Annotated[
        str | None,
        typer.Option("--family", help="also COUNT generated scenarios of this family "
                     "(tools/sim/family.py: corridor)"),
    ] = None,
    count: Annotated[int, typer.Option("--count", min=1, help="members of --family")] = 20,
    first_seed: Annotated[
        int, typer.Option("--first-seed", min=0, help="first seed (and first family index)")
    ] = 0,
    fusion: Annotated[
        list[str] | None,
        typer.Option("--fusion", help="FusionConfig field KEY=VALUE in every site, repeatable "
                     "(e.g. side.source=pose: the paper's bearing side, for a before/after)"),
    ] = None,
) -> None:
    """Table I on simulated scenarios: baseline, uwb, ai and the reference smoother."""
    from shared.errors import ConfigError
    from tools.evaluate.commands import cmd_evaluate

    try:
        cadences = [int(v) for v in sweep_cadences.split(",") if v.strip()]
        weights = [float(v) for v in sweep_weights.split(",") if v.strip()]
    except ValueError as err:
        raise ConfigError(f"--sweep-cadences/--sweep-weights: {err}") from err
    if model is not None and not model.is_file():
        raise ConfigError(f"--model {model}: no such file")
    lua, world = split_world(parse_overrides(set_))
    rc = cmd_evaluate(
        scenario or [], seeds, out, as_json=as_json, frozen=frozen,
        optimize_every=optimize_every, weight_scale=weight_scale, jobs=jobs, sweep=sweep,
        sweep_seeds=sweep_seeds, sweep_cadences=cadences, sweep_weights=weights,
        sweep_mode=sweep_mode.value, model=None if model is None else str(model),
        plots=not no_plots, cartographer=cartographer.value,
        overrides=lua, family=family, count=count, first_seed=first_seed,
        fusion=tuple(parse_overrides(fusion).items()), world=tuple(world.items()),
        pace=pace,
    )
    raise typer.Exit(int(rc))


@app.command("evaluate-dataset")
def evaluate_dataset_cmd(
    name: Annotated[str, typer.Argument(help="plaza|labyrinth|trolley|walker|hanyang")],
    out: Annotated[Path, typer.Option("--out", help="output directory")] = Path("out/datasets"),
    datasets: Annotated[
        Path | None,
        typer.Option("--datasets", help="recordings folder (default ../shared/datasets)"),
    ] = None,
) -> None:
    """Real recordings: pose graph vs dead reckoning, edge filter, flags."""
    from tools.evaluate.commands import cmd_evaluate_dataset

    raise typer.Exit(int(cmd_evaluate_dataset(name, out, datasets)))


_build()


def main() -> None:
    """Entry point of ``uwb-carto-dev``: the lab's one error boundary (``tools.boundary``)."""
    try:
        app()
    except UwbCartoError as err:
        sys.exit(report("uwb-carto-dev", err))


if __name__ == "__main__":
    main()
