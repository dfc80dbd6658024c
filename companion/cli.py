"""``uwb-carto``: the companion's command line (thin typer commands, lazy imports)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from shared.errors import UwbCartoError

app = typer.Typer(
    name="uwb-carto",
    help="UWB landmarks for Cartographer: fusion companion, simulator and evaluation.",
    no_args_is_help=True,
    add_completion=False,
)


@app.callback()
def _root() -> None:
    """UWB landmarks for Cartographer: fusion companion, simulator and evaluation."""


@app.command("check-config")
def check_config(
    site: Annotated[Path, typer.Argument(help="site TOML file")],
) -> None:
    """Validate a site config and print its anchors and zones."""
    from shared.config import load_site

    s = load_site(site)
    typer.echo(f"site {s.name!r}: {len(s.anchors)} anchors, {len(s.zones)} zones: ok")


def main() -> None:
    """Entry point of ``uwb-carto``; project errors become exit code 2 and a message."""
    try:
        app()
    except UwbCartoError as err:
        typer.echo(f"uwb-carto: error: {err}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
