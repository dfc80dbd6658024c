"""``uwb-carto-dev sim ...``: the simulator's typer sub-app (heavy imports inside the commands)."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from companion.cli import Mode

app = typer.Typer(
    name="sim",
    help="Simulated corridor: lockstep runs of the real pipeline and fusion on a virtual robot.",
    no_args_is_help=True,
    add_completion=False,
)


class CartographerKind(StrEnum):
    """Which Cartographer runs in the loop."""

    virtual = "virtual"
    real = "real"


# The two options every command that can run the real Cartographer shares (sim run,
# evaluate): one declaration, so their names and help cannot drift apart.
CartographerOption = Annotated[
    CartographerKind,
    typer.Option("--cartographer", help="virtual (fast model) or real (the library, "
                 "driven with simulated LiDAR; needs `make cartographer`)"),
]
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="real only: Cartographer option KEY=VALUE (Lua path), "
                 "repeatable; world.KEY=VALUE sets a field of the scenario's [world] table "
                 "(world.realistic=true: every perturbation at its realistic magnitude)"),
]
PaceOption = Annotated[
    float | None,
    typer.Option("--pace", help="real only: simulated time at this multiple of real time "
                 "while the library's background threads run (optimizations land late, as on "
                 "a robot; not reproducible). Default: instant, each datum waits until the "
                 "pose graph is idle"),
]

WORLD_PREFIX = "world."
"""``--set`` keys with this prefix are ``[world]`` fields, not Cartographer options."""


def split_world(overrides: dict[str, float | int | bool | str]
                ) -> tuple[dict[str, float | int | bool | str], dict[str, object]]:
    """Split ``--set`` items into Cartographer options and ``[world]`` fields.

    A ``world.KEY`` value that is a bracketed list (``world.lidar_pose=[0.1,0,0]``) is read
    as a JSON array; every other value as ``parse_overrides`` typed it.

    Raises:
        shared.errors.ConfigError: an empty world key or a list that is not valid JSON.
    """
    from shared.errors import ConfigError

    lua: dict[str, float | int | bool | str] = {}
    world: dict[str, object] = {}
    for key, value in overrides.items():
        if not key.startswith(WORLD_PREFIX):
            lua[key] = value
            continue
        name = key[len(WORLD_PREFIX):]
        if not name:
            raise ConfigError(f"--set {key}: name a [world] field, e.g. world.bend_deg=1")
        if isinstance(value, str) and value.startswith("["):
            try:
                world[name] = json.loads(value)
            except ValueError as err:
                raise ConfigError(f"--set {key}={value}: not a list of numbers") from err
        else:
            world[name] = value
    return lua, world


def parse_overrides(items: list[str] | None) -> dict[str, float | int | bool | str]:
    """``KEY=VALUE`` Cartographer option overrides (Lua paths), values typed as Lua would.

    Raises:
        shared.errors.ConfigError: an item without ``=``.
    """
    from shared.errors import ConfigError

    out: dict[str, float | int | bool | str] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. "
                              "POSE_GRAPH.optimize_every_n_nodes=10")
        v = raw.strip()
        value: float | int | bool | str
        if v in ("true", "false"):
            value = v == "true"
        else:
            try:
                value = int(v)
            except ValueError:
                try:
                    value = float(v)
                except ValueError:
                    value = v
        out[key.strip()] = value
    return out


@app.command("run")
def run(
    scenario: Annotated[
        Path, typer.Option("--scenario", help="scenario TOML file, or a shipped scenario's name")
    ] = Path("paper-corridor"),
    mode: Annotated[Mode, typer.Option("--mode", help="fusion mode")] = Mode.uwb,
    seed: Annotated[int | None, typer.Option("--seed", help="override the scenario's seed")] = None,
    out: Annotated[Path, typer.Option("--out", help="output directory")] = Path("sim-out"),
    frozen: Annotated[
        bool, typer.Option("--frozen", help="landmarks frozen at the surveyed anchor positions")
    ] = False,
    optimize_every: Annotated[
        int | None,
        typer.Option("--optimize-every", help="Cartographer's optimize_every_n_nodes"),
    ] = None,
    model: Annotated[
        Path | None, typer.Option("--model", help="drift predictor ONNX for --mode ai")
    ] = None,
    smoother: Annotated[
        bool, typer.Option("--smoother/--no-smoother", help="run the reference smoother")
    ] = True,
    cartographer: CartographerOption = CartographerKind.virtual,
    set_: SetOption = None,
    pace: PaceOption = None,
    map_: Annotated[
        bool, typer.Option("--map", help="real only: final optimization, then write the "
                           "occupancy grid (map.png) and its map quality (map.json)")
    ] = False,
) -> None:
    """Run one lockstep episode and write estimate.tum, truth.tum, status.jsonl, summary.json."""
    from tools.sim.family import load_any
    from tools.sim.lockstep import run_episode
    from tools.sim.scenario import with_world

    overrides, world = split_world(parse_overrides(set_))
    if cartographer is CartographerKind.real:
        from tools.sim.library_backend import require

        require()  # exit 2 with "run `make cartographer`" before any work
    elif overrides or map_ or pace:
        typer.echo("--set (other than world.*), --pace and --map need --cartographer real",
                   err=True)
        raise typer.Exit(2)

    loaded = load_any(scenario)
    if world:
        loaded = with_world(loaded, **world)
    predictor = None
    if mode is Mode.ai:
        from companion.predictor import load_predictor

        predictor = load_predictor(loaded.site.fusion, model)
    ep = run_episode(
        loaded,
        mode.value,  # type: ignore[arg-type]
        seed=seed,
        frozen=frozen or None,
        optimize_every=optimize_every,
        predictor=predictor,
        with_smoother=smoother,
        cartographer=cartographer.value,  # type: ignore[arg-type]
        overrides=overrides or None,
        want_map=map_,
        pace=pace,
    )
    s = ep.write(out)
    if map_:
        from tools.sim.real_run import write_map

        write_map(ep, out)
    real = f" upstream {s.upstream_commit}" if s.cartographer == "real" else ""
    typer.echo(
        f"{s.scenario} mode={s.mode} seed={s.seed} cartographer={s.cartographer}{real} "
        f"frozen={s.frozen_landmarks} "
        f"optimize_every={s.optimize_every_n_nodes}: {s.cycles} cycles, "
        f"{s.sim_duration_s:.1f} s simulated in {s.wall_time_s:.2f} s "
        f"({s.realtime_factor:.0f}x real time)"
    )
    typer.echo(
        f"drift (eq. 2) mean {s.drift.mean:.2f} std {s.drift.std:.2f} max {s.drift.max:.2f} "
        f"rmse {s.drift.rmse:.2f} m | true error mean {s.error.mean:.2f} max {s.error.max:.2f} "
        f"rmse {s.error.rmse:.2f} m"
    )
    if s.smoother is not None:
        typer.echo(
            f"reference smoother: true error mean {s.smoother.mean:.2f} max {s.smoother.max:.2f} "
            f"rmse {s.smoother.rmse:.2f} m"
        )
    for w in s.warnings:
        typer.echo(f"warning: {w}", err=True)
    typer.echo(f"wrote {out}/estimate.tum truth.tum status.jsonl summary.json"
               + (" map.png map.json" if map_ else ""))


@app.command(
    "live",
    context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
)
def live(ctx: typer.Context) -> None:
    """Live stand-ins: virtual Cartographer on Zenoh + virtual tag on a pty, time-scaled.

    Every option is passed on to ``python -m tools.sim.zenoh_cartographer`` (see its
    ``--help``: --scenario, --seed, --connect, --tag, --time-scale, --duration, --frozen,
    --optimize-every, --bridge, --namespace, --distro).
    """
    from tools.sim.zenoh_cartographer import main

    raise typer.Exit(main(ctx.args))


@app.command("scenarios")
def scenarios() -> None:
    """List the shipped scenarios and what each stresses."""
    from tools.sim.scenario import SCENARIO_DIR, load_scenario

    for p in sorted(SCENARIO_DIR.glob("*.toml")):
        s = load_scenario(p).scenario
        typer.echo(f"{p.stem:20s} {s.description}")


@app.command("check")
def check(
    scenario: Annotated[Path, typer.Argument(help="scenario TOML file")],
) -> None:
    """Validate a scenario file and print its resolved site."""
    from tools.sim.scenario import load_scenario

    loaded = load_scenario(scenario)
    typer.echo(
        json.dumps(
            {
                "scenario": loaded.scenario.name,
                "site": loaded.site.name,
                "anchors": [a.id for a in loaded.site.anchors],
            }
        )
    )
