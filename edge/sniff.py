"""``uwb-edge sniff``: print what a source delivers, parsed and (with a site) processed, live."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
import time
from typing import TextIO

from edge.errors import SourceError
from edge.protocols import Frame, ParseErrorEvent, get_parser
from edge.sources import Source, SourceExhausted, create_source
from shared.records import RangeFlag, RangeUpdate


def format_frame(stamp_ns: int, frame: Frame) -> str:
    """One line for a parsed frame: local time and every anchor's raw range."""
    t = time.strftime("%H:%M:%S", time.localtime(stamp_ns / 1e9))
    ms = (stamp_ns // 1_000_000) % 1000
    parts = [f"{a.anchor} {a.range_m:.3f} m" for a in frame.ranges]
    extra = f"  (+{frame.dropped_groups} bad groups)" if frame.dropped_groups else ""
    pos = ""
    if frame.position is not None:
        p = frame.position
        pos = f"  pos ({p.x:.2f}, {p.y:.2f}, {p.z:.2f})"
    return f"{t}.{ms:03d}  " + "  ".join(parts) + pos + extra


def format_update(update: RangeUpdate) -> str:
    """One line for a processed record: raw, filtered, confidence and flag names."""
    parts = []
    for r in update.ranges:
        flags = RangeFlag(r.flags)
        names = "|".join(f.name or "?" for f in RangeFlag if f and f in flags)
        parts.append(
            f"{r.anchor}: raw {r.raw_m:.3f} filt {r.filtered_m:.3f} m "
            f"c={r.confidence:.2f}" + (f" [{names}]" if names else "")
        )
    return f"    seq {update.seq}  " + "  ".join(parts)


async def sniff_async(
    source: Source,
    pipeline: object | None = None,
    raw: bool = False,
    count: int = 0,
    out: TextIO = sys.stdout,
    stop: asyncio.Event | None = None,
) -> int:
    """Print frames from ``source`` until it ends, ``count`` frames, or ``stop`` is set.

    Reopens the source after a loss (like the daemon, with a fixed 0.5 s delay).
    Returns the number of frames printed.
    """
    stop = stop or asyncio.Event()
    frames = 0
    last_error = ""
    while not stop.is_set():
        try:
            await source.open()
        except SourceError as err:
            if str(err) != last_error:
                last_error = str(err)
                print(f"-- cannot open: {err}; retrying", file=out, flush=True)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.5):
                    await stop.wait()
            continue
        last_error = ""
        print(f"-- open: {source.url.text} ({source.detail})", file=out, flush=True)
        parser = get_parser(source.protocol)
        reader: asyncio.Task[object] | None = None
        try:
            while not stop.is_set():
                reader = asyncio.ensure_future(source.read())
                waiter = asyncio.ensure_future(stop.wait())
                done, _ = await asyncio.wait({reader, waiter}, return_when=asyncio.FIRST_COMPLETED)
                waiter.cancel()
                if reader not in done:
                    reader.cancel()
                    break
                chunk = reader.result()
                assert isinstance(chunk, tuple)
                stamp_ns, data = chunk
                if raw:
                    print(f"   raw {data!r}", file=out)
                for ev in parser.feed(data):
                    if isinstance(ev, ParseErrorEvent):
                        print(f"!  {ev.reason}: {ev.detail} {ev.data[:40]!r}", file=out)
                        continue
                    print(format_frame(stamp_ns, ev), file=out)
                    if pipeline is not None:
                        print(format_update(pipeline.process(stamp_ns, ev)), file=out)  # type: ignore[attr-defined]
                    frames += 1
                    if count and frames >= count:
                        stop.set()
                        break
                out.flush()
        except SourceExhausted:
            print("-- end of source", file=out, flush=True)
            stop.set()
        except SourceError as err:
            print(f"-- lost: {err}; reopening", file=out, flush=True)
            await asyncio.sleep(0.5)
        finally:
            await source.close()
        if not source.reopenable:
            break
    return frames


def sniff(url: str, site_path: str | None = None, raw: bool = False, count: int = 0) -> int:
    """Run ``sniff_async`` on a URL until Ctrl-C/SIGTERM or ``count`` frames; exit code 0.

    Raises:
        SourceError: invalid source URL.
        ConfigError: invalid site file.
    """
    source = create_source(url)
    pipeline = None
    if site_path:
        from edge.pipeline import RangePipeline
        from shared.config import load_site

        pipeline = RangePipeline(load_site(site_path))

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await sniff_async(source, pipeline, raw=raw, count=count, stop=stop)

    asyncio.run(main())
    return 0
