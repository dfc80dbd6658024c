"""``uwb-edge``: the edge daemon's command line (argparse: the Pi has no typer)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING

from edge.errors import EdgeError
from shared.errors import UwbCartoError

if TYPE_CHECKING:
    import logging

    from edge.protocols import Event
    from shared.config import SiteConfig

Handler = Callable[[argparse.Namespace], int]


def _check_config(args: argparse.Namespace) -> int:
    from shared.config import load_site

    site = load_site(args.site)  # every table (edge, fusion, robot...) is checked here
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


def _run(args: argparse.Namespace) -> int:
    import logging

    from edge.daemon import run_daemon
    from shared.config import load_site
    from shared.zenoh_session import options_from_env

    logging.basicConfig(
        level=getattr(logging, args.log_level.upper()),
        format="%(levelname)s %(name)s: %(message)s",
    )
    site = load_site(args.site)
    _warn_unprintable_ids(site, args.source, logging.getLogger("uwb-edge"))
    opts = options_from_env(
        config_file=args.zenoh,
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        mode=args.mode,
        scouting=False if args.no_scouting else None,
        insecure=args.insecure,
    )
    return run_daemon(
        site, args.source, args.robot, opts, ranges_congestion=args.ranges_congestion,
        send_buffer=args.send_buffer, health_period_s=args.health_period,
    )


def _warn_unprintable_ids(site: SiteConfig, source: str, log: logging.Logger) -> None:
    """Log the site anchors whose id the source's tag protocol can never print.

    Such an anchor gets no range at all; the daemon still runs (the source URL's own
    errors are the source's to report when it opens).
    """
    from edge.errors import EdgeError
    from edge.protocols.ids import id_problem
    from edge.sources.base import DEFAULT_PROTOCOL, parse_source_url

    try:
        protocol = parse_source_url(source).params.get("protocol", DEFAULT_PROTOCOL)
        for a in site.anchors:
            why = id_problem(protocol, a.device_id or a.id)
            if why is not None:
                log.warning("site anchor %s: %s: no range will match it; set device_id to "
                            "the id the tag prints (uwb-edge sniff shows them)", a.id, why)
    except EdgeError:
        return


def _sniff(args: argparse.Namespace) -> int:
    from edge.sniff import sniff

    return sniff(args.source, args.site, raw=args.raw, count=args.count)


def _sentence(text: str) -> str:
    return text[:1].upper() + text[1:]


class _Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default (``--help``), except the ``None`` of optional ones."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False, []):
            return action.help
        return super()._get_help_string(action)


def _add_daemon_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    import os

    text = "run the edge daemon (source -> pipeline -> Zenoh)"
    p = sub.add_parser(
        "run", help=text, formatter_class=_Formatter,
        description=f"{_sentence(text)}: reads the tag, validates, filters and scores "
        "every range, publishes range and health records and a liveliness token; a "
        "systemd Type=notify service (READY, WATCHDOG). Stops on Ctrl-C or SIGTERM.",
    )
    p.add_argument("--site", required=True, help="site TOML file")
    p.add_argument(
        "--source",
        required=True,
        help="source URL, e.g. serial:///dev/uwb0?baud=115200&protocol=dwm1001-lec "
        "or replay://capture.log?speed=1.0",
    )
    p.add_argument(
        "--robot",
        default=os.environ.get("UWBCARTO_ROBOT", "robot1"),
        help="robot id in the Zenoh keys ($UWBCARTO_ROBOT, else 'robot1' as in "
        "deploy/zenoh-*.json5)",
    )
    p.add_argument("--zenoh", help="Zenoh JSON5 config file (default: $UWBCARTO_ZENOH_CONFIG, "
                   "else loopback only)")
    p.add_argument("--connect", action="append", default=[],
                   help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", default=[],
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--mode", choices=("peer", "client", "router"),
                   help="Zenoh mode (default: the config's, else peer)")
    p.add_argument(
        "--no-scouting", action="store_true", help="disable multicast and gossip scouting"
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="without --zenoh: allow plain endpoints off loopback (no TLS, no ACL; "
        "default: loopback only, scouting off)",
    )
    p.add_argument("--health-period", type=float, default=1.0, help="health period (s)")
    p.add_argument(
        "--ranges-congestion", choices=("block", "drop"), default="block",
        help="range records on a congested link: block (wait, none dropped; the puts run "
        "on their own thread with a bounded buffer) or drop (Zenoh drops them)",
    )
    p.add_argument(
        "--send-buffer", type=int, default=3000, metavar="RECORDS",
        help="range records held while a blocked link drains (oldest dropped beyond it)",
    )
    p.add_argument(
        "--log-level", default="info", choices=("debug", "info", "warning", "error"),
        help="log level",
    )
    p.set_defaults(handler=_run)
    text = "print live parsed (and, with --site, processed) ranges"
    p = sub.add_parser(
        "sniff", help=text, formatter_class=_Formatter,
        description=f"{_sentence(text)} in the terminal, no Zenoh: for bringing up a tag. "
        "Stops on Ctrl-C or SIGTERM (or after --count frames).",
    )
    p.add_argument("--source", required=True, help="source URL (as for run)")
    p.add_argument("--site", help="site TOML: also run the pipeline and show filtered ranges")
    p.add_argument("--raw", action="store_true", help="also print the raw bytes received")
    p.add_argument("--count", type=int, default=0, help="stop after this many frames (0: never)")
    p.set_defaults(handler=_sniff)


def _capture_events(args: argparse.Namespace) -> Iterator[tuple[int, Event]]:
    from pathlib import Path

    from edge.capture import iter_capture, stamp_events
    from edge.protocols import get_parser

    if not args.rate_hz > 0:
        raise EdgeError(f"--rate-hz must be > 0, got {args.rate_hz}")
    parser = get_parser(args.protocol)
    return stamp_events(iter_capture(Path(args.file), mode=args.capture), parser, args.rate_hz)


def _write_line(text: str) -> bool:
    """Print one output line; False when stdout was closed (e.g. piped into head)."""
    try:
        sys.stdout.write(text + "\n")
    except BrokenPipeError:
        return False
    return True


def _parse_capture(args: argparse.Namespace) -> int:
    import msgspec

    from edge.protocols import Frame

    enc = msgspec.json.Encoder()
    frames = errors = 0
    for stamp, ev in _capture_events(args):
        if isinstance(ev, Frame):
            frames += 1
            obj: dict[str, object] = {"t": stamp / 1e9, **msgspec.to_builtins(ev)}
        else:
            errors += 1
            obj = {
                "t": stamp / 1e9,
                "error": ev.reason,
                "detail": ev.detail,
                "data": ev.data.decode("utf-8", "backslashreplace"),
            }
        if not _write_line(enc.encode(obj).decode()):
            return 0
    print(f"uwb-edge parse: {frames} frames, {errors} parse errors", file=sys.stderr)
    return _nothing_processed("parse", args.file, frames)


def _replay_capture(args: argparse.Namespace) -> int:
    from collections import Counter

    import msgspec

    from edge.pipeline import RangePipeline, flag_names
    from edge.protocols import Frame
    from shared.config import load_site

    pipeline = RangePipeline(load_site(args.site))
    enc = msgspec.json.Encoder()
    frames = errors = ranges = accepted = 0
    flag_counts: Counter[str] = Counter()
    last = 0
    if not args.json and not _write_line(
        f"{'t_s':>14} {'seq':>6} {'anchor':>8} {'raw_m':>9} {'filt_m':>9} {'conf':>5}  flags"
    ):
        return 0
    for stamp, ev in _capture_events(args):
        if not isinstance(ev, Frame):
            errors += 1
            continue
        frames += 1
        last = stamp
        update = pipeline.process(stamp, ev)
        for r in update.ranges:
            ranges += 1
            names = flag_names(r.flags)
            flag_counts.update(names)
            accepted += r.usable
            raw = None if r.raw_mm is None else r.raw_mm / 1000.0
            filt = None if r.filtered_mm is None else r.filtered_mm / 1000.0
            if args.json:
                line = enc.encode(
                    {
                        "t": stamp / 1e9,
                        "seq": update.seq,
                        "anchor": r.anchor,
                        "raw": raw,
                        "filtered": filt,
                        "confidence": r.confidence,
                        "flags": names,
                    }
                ).decode()
            else:
                line = (
                    f"{stamp / 1e9:14.3f} {update.seq:6d} {r.anchor:>8} "
                    f"{'-' if raw is None else f'{raw:.3f}':>9} "
                    f"{'-' if filt is None else f'{filt:.3f}':>9} "
                    f"{r.confidence:5.3f}  {','.join(names)}"
                )
            if not _write_line(line):
                return 0
    summary = ", ".join(f"{k} {v}" for k, v in sorted(flag_counts.items())) or "none"
    print(
        f"uwb-edge replay: {frames} frames, {ranges} ranges, {accepted} accepted, "
        f"{errors} parse errors; flags: {summary}",
        file=sys.stderr,
    )
    for h in pipeline.anchor_health(last):
        print(
            f"  anchor {h.anchor}: {h.state}, {h.rejected} rejected, "
            f"last confidence {h.confidence_pm / 1000:.3f}",
            file=sys.stderr,
        )
    return _nothing_processed("replay", args.file, frames)


def _nothing_processed(command: str, file: str, frames: int) -> int:
    """Exit code 1 (with a message) when a capture gave no frame: nothing was processed."""
    if frames:
        return 0
    print(
        f"uwb-edge {command}: error: {file}: no valid frame in the "
        f"capture (empty, or not in the --protocol given)",
        file=sys.stderr,
    )
    return 1


def _certs(args: argparse.Namespace) -> int:
    from shared.certs import main as certs_main

    return certs_main(args.options, prog="uwb-edge certs")


def _add_capture_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    stamps = (
        "Lines may carry a host-stamp prefix ([HH:MM:SS.fff], 'HH:MM:SS.fff -> ', UNIX "
        "seconds or ISO-8601; see edge/capture.py); unstamped frames are stamped at "
        "--rate-hz."
    )
    for name, handler, text in (
        ("parse", _parse_capture, "print the frames a capture file parses to, as JSON lines"),
        ("replay", _replay_capture, "run a capture through parser and pipeline, offline"),
    ):
        p = sub.add_parser(name, help=text, description=f"{_sentence(text)}. {stamps}",
                           formatter_class=_Formatter)
        if name == "replay":
            p.add_argument("--site", required=True, help="site TOML file")
            p.add_argument("--json", action="store_true", help="one JSON object per range")
        p.add_argument("--protocol", required=True, help="parser name, e.g. dwm1001-lec")
        p.add_argument(
            "--rate-hz", type=float, default=10.0, help="nominal rate of unstamped frames"
        )
        p.add_argument(
            "--capture", choices=("auto", "text", "binary"), default="auto",
            help="capture kind (default: detect)",
        )
        p.add_argument("file", help="capture file")
        p.set_defaults(handler=handler)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="uwb-edge", description="UWB tag edge daemon: parse, filter, score, publish."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    text = "validate a site config (every table) and print a summary"
    p = sub.add_parser("check-config", help=text, description=_sentence(text) + ".",
                       formatter_class=_Formatter)
    p.add_argument("site", help="site TOML file")
    p.set_defaults(handler=_check_config)
    _add_daemon_commands(sub)
    _add_capture_commands(sub)
    text = "make or check TLS certificates and Zenoh configs (uwb-edge certs --help)"
    p = sub.add_parser("certs", help=text, add_help=False,
                       description="The site's certificates; the same command as uwb-carto certs.")
    p.add_argument("options", nargs=argparse.REMAINDER, help="options of the certs command")
    p.set_defaults(handler=_certs)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``uwb-edge``; turns project errors into exit code 2 and a message."""
    parser = build_parser()
    # ``certs`` has its own parser (shared.certs): what follows it is handed on unparsed.
    args, rest = parser.parse_known_args(argv)
    if args.command == "certs":
        args.options = [*rest, *args.options]
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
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
