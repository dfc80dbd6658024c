"""``uwb-edge``: the edge daemon's command line (argparse: the Pi has no typer)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from shared.errors import UwbCartoError

Handler = Callable[[argparse.Namespace], int]


def _check_config(args: argparse.Namespace) -> int:
    from shared.config import load_site

    site = load_site(args.site)
    print(f"site {site.name!r}: corridor {site.corridor.length_m} m x {site.corridor.width_m} m")
    for a in site.anchors:
        dev = f" (device {a.device_id})" if a.device_id else ""
        print(
            f"  anchor {a.id}{dev}: ({a.x:.2f}, {a.y:.2f}, {a.z:.2f}) m, "
            f"valid {a.min_range_m}-{a.max_range_m} m, cal {a.scale}*r{a.offset_m:+.3f}"
        )
    for z in site.zones:
        lo = "-inf" if z.start_m is None else f"{z.start_m}"
        hi = "+inf" if z.end_m is None else f"{z.end_m}"
        print(f"  zone {z.name}: [{lo}, {hi}) m -> anchor {z.anchor}")
    print("ok")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="uwb-edge", description="UWB tag edge daemon: parse, filter, score, publish."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("check-config", help="validate a site config and print a summary")
    p.add_argument("site", help="site TOML file")
    p.set_defaults(handler=_check_config)
    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


# Modules that add subcommands append a registration function here; keeps
# heavy imports out of ``--help``.
_EXTRA_COMMANDS: list[Callable[[argparse._SubParsersAction[argparse.ArgumentParser]], None]] = []


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``uwb-edge``; turns project errors into exit code 2 and a message."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except UwbCartoError as err:
        print(f"uwb-edge: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
