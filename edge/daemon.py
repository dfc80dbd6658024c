"""The edge daemon: source -> parser -> pipeline -> Zenoh, with reconnects, health and sd_notify.

One asyncio ``TaskGroup`` runs:

* the **source task**: opens the source (retrying with capped exponential
  backoff while the tag is absent), feeds each stamped chunk to the sans-I/O
  parser and each frame to ``RangePipeline``, and puts the ``RangeUpdate`` on a
  bounded drop-oldest queue; on a loss (unplug, read error, silence) it
  closes, reports ``reopening`` and reopens, with a fresh parser;
* the **publisher task**: encodes and publishes records with Zenoh
  ``CongestionControl.DROP`` (and ``express``), so a slow network drops
  records instead of stalling the loop;
* the **tick task** (4 Hz): advances the progress counter and publishes
  ``EdgeHealth`` every ``health_period_s`` and ``STATUS=`` when it changes;
* the **watchdog task**: sends ``WATCHDOG=1`` every third of ``WATCHDOG_USEC``
  only if the progress counter advanced since the last ping, so a wedged loop
  or a dead tick task gets the service restarted by systemd;
* the **stopper**: on SIGTERM/SIGINT (or the end of a replay) sends
  ``STOPPING=1``, stops reading (closes the source), drains the queue to
  Zenoh, then the session is closed, all within ``shutdown_timeout_s``.

The liveliness token ``keys.edge_alive(robot)`` is held from start to stop
(also while the tag is unplugged: the edge is alive, its health says the
source is down). ``READY=1`` is sent once Zenoh is up and the source is open.

Test hook: ``UWB_EDGE_TEST_WEDGE_AFTER_S=<s>`` makes the daemon block its own
event loop after that many seconds (to demonstrate the systemd watchdog).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import os
import signal
import time
from collections.abc import Callable
from typing import Any, Protocol

from edge.errors import EdgeError, SourceError
from edge.sdnotify import Notifier, watchdog_period_s
from edge.sources import DropOldestQueue, QueueClosed, Source, SourceExhausted
from shared import keys
from shared.config import SiteConfig
from shared.records import SCHEMA_VERSION, EdgeHealth, RangeUpdate, encode
from shared.zenoh_session import ZenohOptions

log = logging.getLogger("uwb-edge")

WEDGE_ENV = "UWB_EDGE_TEST_WEDGE_AFTER_S"
"""Test hook: block the event loop after this many seconds."""

TICK_S = 0.25
"""Period of the progress/health tick."""


class Publisher(Protocol):
    """Where the daemon sends its records (Zenoh in production, a list in tests)."""

    def put_range(self, data: bytes) -> None:
        """Publish one encoded ``RangeUpdate``."""

    def put_health(self, data: bytes) -> None:
        """Publish one encoded ``EdgeHealth``."""

    def close(self) -> None:
        """Release everything (token, publishers, session)."""


class ZenohPublisher:
    """Zenoh publishers for ranges and health, plus the liveliness token.

    Args:
        opts: Session options (config file, endpoints, scouting).
        robot: Robot id (one key chunk).

    Raises:
        ConfigError: the session cannot be opened.
    """

    def __init__(self, opts: ZenohOptions, robot: str) -> None:
        import zenoh

        from shared.zenoh_session import open_session

        self.session: Any = open_session(opts)
        try:
            drop = zenoh.CongestionControl.DROP
            self._ranges = self.session.declare_publisher(
                keys.ranges(robot), congestion_control=drop, express=True
            )
            self._health = self.session.declare_publisher(
                keys.health(robot), congestion_control=drop
            )
            self._token = self.session.liveliness().declare_token(keys.edge_alive(robot))
        except Exception as err:
            self.session.close()  # type: ignore[no-untyped-call,unused-ignore]
            raise EdgeError(f"cannot declare Zenoh publishers: {err}") from err

    def put_range(self, data: bytes) -> None:
        """Publish one encoded range record (never blocks: DROP congestion control)."""
        self._ranges.put(data)

    def put_health(self, data: bytes) -> None:
        """Publish one encoded health record."""
        self._health.put(data)

    def close(self) -> None:
        """Undeclare the token and publishers, then close the session."""
        for what in (self._token, self._ranges, self._health):
            with contextlib.suppress(Exception):
                what.undeclare()  # type: ignore[no-untyped-call,unused-ignore]
        self.session.close()  # type: ignore[no-untyped-call,unused-ignore]


class EdgeDaemon:
    """The edge service: one source, one pipeline, one publisher.

    Args:
        site: Site configuration (anchors, filter tuning).
        source: The (unopened) byte source.
        publisher_factory: Opens the publisher (called in a worker thread, since
            opening a Zenoh session blocks); ``ZenohPublisher`` in production.
        notifier: sd_notify sender (a no-op outside systemd).
        health_period_s: Period of the health record.
        queue_size: Capacity of the record queue (oldest dropped when full).
        backoff_initial_s: First reopen delay after a loss.
        backoff_max_s: Cap of the reopen delay (keeps replug recovery < 2 s).
        shutdown_timeout_s: Budget for the orderly shutdown.
        wedge_after_s: Test hook: block the loop after this many seconds.
    """

    def __init__(
        self,
        site: SiteConfig,
        source: Source,
        publisher_factory: Callable[[], Publisher],
        notifier: Notifier | None = None,
        health_period_s: float = 1.0,
        queue_size: int = 256,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 0.5,
        shutdown_timeout_s: float = 5.0,
        wedge_after_s: float | None = None,
    ) -> None:
        from edge.pipeline import RangePipeline

        self.site = site
        self.source = source
        self._publisher_factory = publisher_factory
        self.notifier = notifier or Notifier()
        self.health_period_s = health_period_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.shutdown_timeout_s = shutdown_timeout_s
        self.wedge_after_s = wedge_after_s
        self.pipeline = RangePipeline(site)
        self.queue: DropOldestQueue[RangeUpdate] = DropOldestQueue(queue_size)
        self.publisher: Publisher | None = None
        self.source_state = "closed"
        self.last_error = ""
        self.frames = 0
        self.parse_errors = 0
        self.pipeline_errors = 0
        self.publish_errors = 0
        self.published = 0
        self.reopen_count = 0
        self.last_range_seq = -1
        self.health_seq = 0
        self.progress = 0
        self.stop_reason = ""
        self.ready = False
        self._stop = asyncio.Event()
        self._last_status = ""
        self._clock_offset_ns = 0
        self._stopping = False

    # -- control -----------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        """Begin the orderly shutdown (idempotent; safe from a signal handler)."""
        if not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()

    @property
    def drops(self) -> int:
        """Chunks and records dropped by full queues since start."""
        return self.queue.drops + self.source.drops

    async def run(self) -> int:
        """Run until stopped; return the process exit code (0 after an orderly stop).

        Raises:
            ConfigError: Zenoh cannot be opened (before anything else starts).
        """
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.request_stop, signal.Signals(sig).name)
        self._set_status(f"starting: opening Zenoh, then {self.source.url.text}")
        self.publisher = await asyncio.to_thread(self._publisher_factory)
        # Everything imported so far (numpy, scipy via filterpy, zenoh) lives for
        # the whole run: move it out of the collector's reach so a full
        # collection costs microseconds instead of tens of ms of added latency.
        gc.collect()
        gc.freeze()
        code = 0
        try:
            async with asyncio.TaskGroup() as tg:
                source_task = tg.create_task(self._source_loop(), name="source")
                publish_task = tg.create_task(self._publish_loop(), name="publish")
                # The watchdog is first in line to be cancelled: no ping after STOPPING.
                others = [
                    tg.create_task(self._watchdog_loop(), name="watchdog"),
                    tg.create_task(self._tick_loop(), name="tick"),
                ]
                if self.wedge_after_s is not None:
                    others.append(tg.create_task(self._wedge(self.wedge_after_s), name="wedge"))
                tg.create_task(self._stopper(source_task, publish_task, others), name="stopper")
        except* Exception as group:
            for err in group.exceptions:
                log.error("edge daemon task failed: %r", err, exc_info=err)
            self.notifier.stopping(f"failed: {group.exceptions[0]!r}")
            code = 1
        finally:
            await self._close_publisher()
            for sig in (signal.SIGTERM, signal.SIGINT):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(sig)
        log.info("edge daemon stopped (%s), exit %d", self.stop_reason or "error", code)
        return code

    async def _close_publisher(self) -> None:
        pub, self.publisher = self.publisher, None
        if pub is None:
            return
        try:
            async with asyncio.timeout(self.shutdown_timeout_s):
                await asyncio.to_thread(pub.close)
        except TimeoutError:
            log.error("closing Zenoh took longer than %.1f s; leaving", self.shutdown_timeout_s)

    async def _stopper(
        self,
        source_task: asyncio.Task[None],
        publish_task: asyncio.Task[None],
        others: list[asyncio.Task[None]],
    ) -> None:
        await self._stop.wait()
        log.info("stopping: %s", self.stop_reason)
        others[0].cancel()  # the watchdog: systemd's stop timeout applies from here
        self._stopping = True  # STOPPING is the last message systemd gets from us
        self.notifier.stopping(f"stopping: {self.stop_reason}")
        deadline = time.monotonic() + self.shutdown_timeout_s
        # 1. Stop reading: cancelling the source task closes the port (the loop
        # also checks the stop flag after every chunk, so it ends either way).
        source_task.cancel()
        try:
            async with asyncio.timeout(max(0.1, deadline - time.monotonic())):
                with contextlib.suppress(asyncio.CancelledError):
                    await source_task
        except TimeoutError:
            log.error("source did not stop within the shutdown budget; closing it")
            await self.source.close()
        # 2. Drain what was read to the publisher, within the budget.
        self.queue.close()
        try:
            async with asyncio.timeout(max(0.1, deadline - time.monotonic())):
                await publish_task
        except TimeoutError:
            log.warning("drain timed out: %d records not published", len(self.queue))
            publish_task.cancel()
        # 3. A last health record (source closed, final counters), then the
        # rest; Zenoh is closed by run() once the group has exited.
        if self.source_state == "open":
            self.source_state = "closed"
        self._publish_health()
        for task in others:
            task.cancel()

    # -- tasks ---------------------------------------------------------------
    async def _source_loop(self) -> None:
        from edge.protocols import get_parser

        backoff = self.backoff_initial_s
        opened_before = False
        src = self.source
        while not self._stop.is_set():
            self.source_state = "reopening" if opened_before or self.last_error else "opening"
            try:
                await src.open()
            except SourceError as err:
                self._source_failed(f"open failed: {err}")
                await self._sleep_unless_stopped(backoff)
                backoff = min(2 * backoff, self.backoff_max_s)
                continue
            if opened_before:
                self.reopen_count += 1
            opened_before = True
            backoff = self.backoff_initial_s
            self.source_state = "open"
            self.last_error = ""
            log.info("source open: %s (%s)", src.url.text, src.detail)
            if not self.ready and not self._stopping:
                self.ready = True
                self.notifier.ready(self._status_text())
            self._set_status(self._status_text())
            parser = get_parser(src.protocol)
            try:
                while not self._stop.is_set():
                    chunk = await src.read()
                    # Health is stamped on the clock of the range stamps (a
                    # replay may keep its recorded time base).
                    self._clock_offset_ns = chunk.stamp_ns - time.time_ns()
                    self._handle(chunk.stamp_ns, parser.feed(chunk.data))
            except SourceExhausted as err:
                self._handle(time.time_ns() + self._clock_offset_ns, parser.flush())
                await src.close()
                self.source_state = "closed"
                self.request_stop(f"source finished: {err}")
                return
            except SourceError as err:
                await src.close()
                self._source_failed(f"lost: {err}")
            except BaseException:
                await src.close()
                raise
            else:  # stop requested between chunks
                await src.close()
                return
            if not src.reopenable:
                self.request_stop("source lost and cannot be reopened")
                return
            await self._sleep_unless_stopped(self.backoff_initial_s)

    def _source_failed(self, why: str) -> None:
        if why != self.last_error:
            log.warning("source %s: %s", self.source.url.text, why)
        self.last_error = why
        self.source_state = "reopening"
        self._set_status(self._status_text())

    def _handle(self, stamp_ns: int, events: list[Any]) -> None:
        from edge.protocols import Frame

        for ev in events:
            if not isinstance(ev, Frame):
                self.parse_errors += 1
                continue
            self.frames += 1
            if not ev.ranges:
                # Every group was corrupt (already counted as parse errors):
                # nothing to publish, and no sequence number is spent on it.
                continue
            try:
                update = self.pipeline.process(stamp_ns, ev)
            except Exception as err:  # a daemon never dies on bad input
                self.pipeline_errors += 1
                log.error("pipeline rejected a frame: %r", err)
                continue
            self.queue.put_nowait(update)
            self.progress += 1

    async def _publish_loop(self) -> None:
        while True:
            try:
                update = await self.queue.get()
            except QueueClosed:
                return
            try:
                assert self.publisher is not None
                self.publisher.put_range(encode(update))
            except Exception as err:
                self.publish_errors += 1
                log.debug("publish failed: %r", err)
                continue
            self.published += 1
            self.last_range_seq = update.seq

    async def _tick_loop(self) -> None:
        next_health = time.monotonic()
        while True:
            self.progress += 1
            now = time.monotonic()
            if now >= next_health:
                next_health = now + self.health_period_s
                self._publish_health()
                self._set_status(self._status_text())
            await asyncio.sleep(TICK_S)

    def health(self) -> EdgeHealth:
        """The current health record (also published every ``health_period_s``)."""
        now = time.time_ns() + self._clock_offset_ns
        rec = EdgeHealth(
            v=SCHEMA_VERSION,
            stamp_ns=now,
            seq=self.health_seq,
            source_state=self.source_state,
            source=self.source.url.text,
            frames=self.frames,
            parse_errors=self.parse_errors,
            queue_drops=self.drops,
            publish_errors=self.publish_errors,
            reopen_count=self.reopen_count,
            anchors=self.pipeline.anchor_health(now, self.health_period_s),
            last_range_seq=self.last_range_seq,
        )
        return rec

    def _publish_health(self) -> None:
        try:
            rec = self.health()
            assert self.publisher is not None
            self.publisher.put_health(encode(rec))
        except Exception as err:
            self.publish_errors += 1
            log.debug("health publish failed: %r", err)
            return
        self.health_seq += 1

    async def _watchdog_loop(self) -> None:
        period = watchdog_period_s()
        if period is None or not self.notifier.enabled:
            return
        interval = period / 3.0
        seen = self.progress
        while True:
            await asyncio.sleep(interval)
            if self.progress != seen and not self._stopping:
                seen = self.progress
                self.notifier.watchdog()
            else:
                log.warning("no progress in %.2f s: withholding the watchdog ping", interval)

    async def _wedge(self, after_s: float) -> None:
        await asyncio.sleep(after_s)
        log.warning("%s: blocking the event loop now (test hook)", WEDGE_ENV)
        time.sleep(3600)  # deliberately blocks the loop: the watchdog must fire

    # -- helpers -------------------------------------------------------------
    async def _sleep_unless_stopped(self, seconds: float) -> None:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(seconds):
                await self._stop.wait()

    def _status_text(self) -> str:
        if self.source_state == "open":
            return (
                f"{self.source_state}: {self.source.url.text} ({self.source.detail}); "
                f"{self.frames} frames, {self.published} published, "
                f"{self.parse_errors} parse errors, {self.drops} drops"
            )
        return f"{self.source_state}: {self.source.url.text}: {self.last_error or 'waiting'}"

    def _set_status(self, text: str) -> None:
        # Frame counts change every tick; only send STATUS when the state part
        # changed or once per health period (the tick loop calls this at 1 Hz).
        if text != self._last_status and not self._stopping:
            self._last_status = text
            self.notifier.status(text)


def wedge_from_env() -> float | None:
    """The ``UWB_EDGE_TEST_WEDGE_AFTER_S`` test hook value, or None."""
    raw = os.environ.get(WEDGE_ENV)
    if not raw:
        return None
    try:
        return max(0.0, float(raw))
    except ValueError:
        raise EdgeError(f"{WEDGE_ENV}={raw!r} is not a number of seconds") from None


def run_daemon(
    site: SiteConfig, source_url: str, robot: str, zenoh: ZenohOptions, **kwargs: Any
) -> int:
    """Build and run the daemon with a Zenoh publisher; return the exit code.

    Raises:
        SourceError: the source URL is invalid.
        ConfigError: Zenoh cannot be opened.
    """
    from edge.sources import create_source
    from shared.zenoh_session import build_config

    keys.check_robot(robot)
    source = create_source(source_url)
    build_config(zenoh)  # config mistakes (file, TLS paths, open endpoints) fail here, at once
    daemon = EdgeDaemon(
        site,
        source,
        lambda: ZenohPublisher(zenoh, robot),
        wedge_after_s=wedge_from_env(),
        **kwargs,
    )
    return asyncio.run(daemon.run())
