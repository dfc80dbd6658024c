"""The edge daemon: source -> parser -> pipeline -> Zenoh, with reconnects, health and sd_notify.

One asyncio ``TaskGroup`` runs:

* the **network task**: opens the Zenoh session (in a worker thread) and
  retries with capped exponential backoff while the router is absent,
  refuses the certificate or the TLS handshake fails; once open it watches
  the link (a router or peer connected) every second. Zenoh itself
  re-establishes a lost link (router restart); meanwhile the state is
  ``down``;
* the **source task**: opens the source (retrying with capped exponential
  backoff while the tag is absent), feeds each stamped chunk to the sans-I/O
  parser and each frame to ``RangePipeline``, and puts the ``RangeUpdate`` on a
  bounded drop-oldest queue; on a loss (unplug, read error, silence) it
  closes, reports ``reopening`` and reopens, with a fresh parser;
* the **publisher task**: encodes the records and hands them to the publisher;
  range records go out with Zenoh ``CongestionControl.BLOCK`` (and ``express``),
  so a congested link delays them instead of dropping them, from the thread of an
  ``edge.sender.BlockingSender``: the event loop only appends to its bounded
  buffer, so a blocked ``put`` never stalls the serial read (``--ranges-congestion
  drop`` publishes them with ``DROP`` from the loop instead: a slow network then
  drops records); health records are ``DROP`` (the next one says the same). With
  no session or no link it still takes every record off the queue and counts it
  as ``unsent``, so the tag keeps being read while the network is away;
* the **tick task** (4 Hz): advances the progress counter and publishes
  ``EdgeHealth`` every ``health_period_s`` and ``STATUS=`` when it changes;
* the **watchdog task**: sends ``WATCHDOG=1`` every third of ``WATCHDOG_USEC``
  only if the progress counter advanced since the last ping, so a wedged loop
  or a dead tick task gets the service restarted by systemd;
* the **stopper**: on SIGTERM/SIGINT (or the end of a replay) sends
  ``STOPPING=1``, stops reading (closes the source), drains the queue to
  Zenoh, then the session is closed, all within ``shutdown_timeout_s``.

The companion's resume state (``keys.resume_state(robot)``): the Zenoh publisher also
subscribes to it, keeps the latest valid one (``edge.resume.ResumeStore``) and answers
queries on that key with it (an error reply "no resume state yet" before one), so a
companion started again resumes where the last one stopped (``companion.app``); a bad or
foreign state is refused, counted and logged.

The liveliness token ``keys.edge_alive(robot)`` is held from the session's
opening to stop (also while the tag is unplugged: the edge is alive, its health
says the source is down).

systemd: ``READY=1`` is sent once the source is open AND the network is ``up``
(the daemon can publish). Before that the daemon is running, not failed: it
sends ``STATUS=`` with what it waits for (``network connecting: ... attempt 7``)
and ``EXTEND_TIMEOUT_USEC`` every few seconds, so ``TimeoutStartSec`` fires
only if the loop stops (a daemon wedged during start-up). The watchdog pings
whenever the loop makes progress, READY or not, so a daemon that only waits
for its router is never killed. Repeated failures (no tag, no router) are
logged when they start, every ``log_every_s`` while they last (with the
device path or endpoint), and when they clear. A source that can never work
(``replay://`` of a missing file) stops the daemon with exit code 1.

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
from edge.resume import ResumeStore
from edge.sdnotify import Notifier, watchdog_period_s
from edge.sources import DropOldestQueue, QueueClosed, Source, SourceExhausted, SourceFatal
from shared import keys
from shared.config import SiteConfig
from shared.errors import UwbCartoError
from shared.logs import Repeating
from shared.records import SCHEMA_VERSION, EdgeHealth, RangeUpdate, encode
from shared.zenoh_session import ZenohOptions

log = logging.getLogger("uwb-edge")

WEDGE_ENV = "UWB_EDGE_TEST_WEDGE_AFTER_S"
"""Test hook: block the event loop after this many seconds."""

TICK_S = 0.25
"""Period of the progress/health tick."""

LINK_CHECK_S = 1.0
"""Period of the network link check."""

LINK_GRACE_S = 3.0
"""How long the link may be down before it is logged (it takes a moment after opening)."""

EXTEND_EVERY_S = 5.0
"""Period of ``EXTEND_TIMEOUT_USEC`` while not READY (each extends by 3x this)."""


class Publisher(Protocol):
    """Where the daemon sends its records (Zenoh in production, a list in tests)."""

    def put_range(self, data: bytes) -> None:
        """Publish one encoded ``RangeUpdate``."""

    def put_health(self, data: bytes) -> None:
        """Publish one encoded ``EdgeHealth``."""

    def close(self) -> None:
        """Release everything (token, publishers, session)."""

    def connected(self) -> bool:
        """True while at least one router or peer is linked (records can leave)."""


RANGES_CONGESTION = ("block", "drop")
"""The congestion policies of the range records (``--ranges-congestion``)."""

SEND_BUFFER = 3000
"""Range records held while a ``block`` put waits (5 minutes at 10 Hz, 30 s at 10x)."""

CLOSE_DRAIN_S = 2.0
"""How long closing waits for the sender's buffer to leave."""


class ZenohPublisher:
    """Zenoh publishers for ranges and health, plus the liveliness token.

    Args:
        opts: Session options (config file, endpoints, scouting).
        robot: Robot id (one key chunk).
        ranges_congestion: ``block`` (default: no record dropped on a congested
            link; puts happen on a ``BlockingSender`` thread) or ``drop`` (puts from
            the caller, records dropped when the link's queue is full).
        send_buffer: Capacity of the ``block`` sender's buffer.

    Raises:
        ConfigError: the session cannot be opened.
        EdgeError: the publishers cannot be declared, or a bad policy.
    """

    def __init__(
        self,
        opts: ZenohOptions,
        robot: str,
        ranges_congestion: str = "block",
        send_buffer: int = SEND_BUFFER,
    ) -> None:
        import zenoh

        from edge.sender import BlockingSender
        from shared.zenoh_session import open_session

        if ranges_congestion not in RANGES_CONGESTION:
            raise EdgeError(
                f"ranges congestion {ranges_congestion!r}: expected one of {RANGES_CONGESTION}"
            )
        self.session: Any = open_session(opts)
        try:
            drop = zenoh.CongestionControl.DROP
            cc = zenoh.CongestionControl.BLOCK if ranges_congestion == "block" else drop
            self._ranges = self.session.declare_publisher(
                keys.ranges(robot), congestion_control=cc, express=True
            )
            self._health = self.session.declare_publisher(
                keys.health(robot), congestion_control=drop
            )
            self._token = self.session.liveliness().declare_token(keys.edge_alive(robot))
            # The companion's resume state: kept here, answered to a companion started again.
            self.resume = ResumeStore(robot)
            self._resume_key = keys.resume_state(robot)
            self._resume_log = Repeating(log, "companion resume state", 60.0)
            self._resume_sub = self.session.declare_subscriber(
                self._resume_key, self._on_resume_state)
            self._resume_q = self.session.declare_queryable(
                self._resume_key, self._on_resume_query)
        except Exception as err:
            self.session.close()  # type: ignore[no-untyped-call,unused-ignore]
            raise EdgeError(f"cannot declare Zenoh publishers: {err}") from err
        self.sender: BlockingSender | None = (
            BlockingSender(self._ranges.put, send_buffer, name="uwb-edge-ranges")
            if ranges_congestion == "block" else None
        )

    def _on_resume_state(self, sample: Any) -> None:
        # A Zenoh thread: never raise (bad bytes are the store's to refuse and count).
        try:
            why = self.resume.offer(sample.payload.to_bytes())
        except Exception as err:
            why = f"cannot read it: {err}"
        if why is None:
            if self.resume.accepted == 1:
                log.info("companion resume state: the first kept (%s)", self._resume_key)
            self._resume_log.cleared("states valid again")
        else:
            self._resume_log.failed(f"refused: {why}")

    def _on_resume_query(self, query: Any) -> None:
        try:
            data = self.resume.answer()
            if data is not None:
                query.reply(self._resume_key, data)
            else:  # the companion stops waiting: the edge is there, with nothing to give
                query.reply_err(b"no resume state yet")
        except Exception as err:  # a query gone or a closing session: the next one retries
            log.warning("companion resume state: reply failed: %s", err)

    @property
    def drops(self) -> int:
        """Range records the sender's buffer discarded (full while the link blocked)."""
        return self.sender.dropped if self.sender is not None else 0

    def put_range(self, data: bytes) -> None:
        """Publish one encoded range record; never blocks the caller.

        ``block``: queued to the sender thread. ``drop``: put here, which waits at most
        the config's ``drop.wait_before_drop`` and then drops.
        """
        if self.sender is not None:
            self.sender.submit(data)
        else:
            self._ranges.put(data)

    def put_health(self, data: bytes) -> None:
        """Publish one encoded health record."""
        self._health.put(data)

    def connected(self) -> bool:
        """True while a router or a peer is linked to the session."""
        info = self.session.info
        return bool(info.routers_zid()) or bool(info.peers_zid())

    def close(self) -> None:
        """Let the sender's buffer leave (bounded wait), undeclare, close the session."""
        if self.sender is not None and not self.sender.drain(CLOSE_DRAIN_S):
            log.warning("closing: %d range records not sent (link blocked)", len(self.sender))
        for what in (self._resume_q, self._resume_sub, self._token, self._ranges, self._health):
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
        net_backoff_initial_s: First retry delay of the Zenoh session.
        net_backoff_max_s: Cap of that delay (a router that boots late is
            reached at most this long after it is up).
        log_every_s: Period of the repeated log message of a lasting failure.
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
        net_backoff_initial_s: float = 0.5,
        net_backoff_max_s: float = 5.0,
        log_every_s: float = 10.0,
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
        self.net_backoff_initial_s = net_backoff_initial_s
        self.net_backoff_max_s = net_backoff_max_s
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
        self.unsent = 0
        self.network = "connecting"
        self.network_error = ""
        self.network_attempts = 0
        self.failed = False
        self.reopen_count = 0
        self.last_range_seq = -1
        self.health_seq = 0
        self.progress = 0
        self.stop_reason = ""
        self.ready = False
        self._stop = asyncio.Event()
        self._last_status = ""
        self._clock_offset_ns = 0
        self._closed_pub_drops = 0
        self._stopping = False
        self._session_open = asyncio.Event()
        self._first_try = asyncio.Event()
        self._source_log = Repeating(log, f"source {source.url.text}", log_every_s)
        self._net_log = Repeating(log, "Zenoh", log_every_s)
        self._link_log = Repeating(log, "Zenoh link", log_every_s)

    # -- control -----------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        """Begin the orderly shutdown (idempotent; safe from a signal handler)."""
        if not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()

    @property
    def drops(self) -> int:
        """Chunks and records dropped by full queues since start (the sender's too)."""
        # A publisher with its own buffer (ZenohPublisher's sender) counts its drops.
        pub_drops = int(getattr(self.publisher, "drops", 0)) + self._closed_pub_drops
        return self.queue.drops + self.source.drops + pub_drops

    async def run(self) -> int:
        """Run until stopped; return the process exit code (0 after an orderly stop).

        Exit code 1 when a task failed or the source can never work (e.g. a
        missing replay file); Zenoh being unreachable is waited out, not an error.
        """
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.request_stop, signal.Signals(sig).name)
        self._set_status(f"starting: opening Zenoh and {self.source.url.text}")
        code = 0
        try:
            async with asyncio.TaskGroup() as tg:
                source_task = tg.create_task(self._source_loop(), name="source")
                publish_task = tg.create_task(self._publish_loop(), name="publish")
                # The watchdog is first in line to be cancelled: no ping after STOPPING.
                others = [
                    tg.create_task(self._watchdog_loop(), name="watchdog"),
                    tg.create_task(self._tick_loop(), name="tick"),
                    tg.create_task(self._network_loop(), name="network"),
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
        if self.failed:
            code = 1
            for sig in (signal.SIGTERM, signal.SIGINT):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(sig)
        log.info("edge daemon stopped (%s), exit %d", self.stop_reason or "error", code)
        return code

    async def _close_publisher(self) -> None:
        pub = self.publisher
        if pub is None:
            return
        try:
            async with asyncio.timeout(self.shutdown_timeout_s):
                await asyncio.to_thread(pub.close)
        except TimeoutError:
            log.error("closing Zenoh took longer than %.1f s; leaving", self.shutdown_timeout_s)
        self._closed_pub_drops += int(getattr(pub, "drops", 0))  # final, after its drain
        self.publisher = None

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
        # Start reading once the first Zenoh attempt is over, so that with the
        # network there nothing is lost to the session's start-up (and the
        # first record published is seq 0: how a companion tells a restart).
        # A finite source (a replay) has no live device to keep up with: it
        # waits for the session itself, so its beginning is not lost.
        await self._wait_or_stop(self._session_open if not src.reopenable else self._first_try)
        while not self._stop.is_set():
            self.source_state = "reopening" if opened_before or self.last_error else "opening"
            try:
                await src.open()
            except SourceFatal as err:
                log.error("source %s cannot work: %s", src.url.text, err)
                self.last_error = str(err)
                self.source_state = "error"
                self.failed = True
                self.request_stop(f"source cannot work: {err}")
                return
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
            self._source_log.cleared("open")
            log.info("source open: %s (%s)", src.url.text, src.detail)
            self._maybe_ready()
            self._set_status(self._status_text())
            self._publish_health()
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
        self._source_log.failed(why)
        self.last_error = why
        changed = self.source_state != "reopening"
        self.source_state = "reopening"
        self._set_status(self._status_text())
        if changed:
            # A state change is published at once, not at the next 1 Hz tick: a
            # reopen often takes less than a second and would go unseen.
            self._publish_health()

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
            if not self.queue and self.publisher is not None and not self.queue.closed:
                # Fast path: nothing waiting, so send now from this task instead of
                # waking the publisher task (one event-loop hop less per record;
                # put_range never blocks: a BLOCK put runs on the sender's thread).
                self._send(update)
            else:
                self.queue.put_nowait(update)
            self.progress += 1

    async def _publish_loop(self) -> None:
        while True:
            try:
                update = await self.queue.get()
            except QueueClosed:
                return
            self._send(update)

    def _send(self, update: RangeUpdate) -> None:
        pub = self.publisher
        if pub is None:
            # No session: the record cannot leave. Counted, and the queue keeps
            # moving so the tag is still read.
            self.unsent += 1
            return
        try:
            pub.put_range(encode(update))
        except Exception as err:
            self.publish_errors += 1
            log.debug("publish failed: %r", err)
            return
        if self.network != "up" and not self._link_up(pub):
            self.unsent += 1  # put, but with no link it went nowhere
            return
        self.published += 1
        self.last_range_seq = update.seq

    async def _tick_loop(self) -> None:
        next_health = next_extend = time.monotonic()
        while True:
            self.progress += 1
            now = time.monotonic()
            if now >= next_health:
                next_health = now + self.health_period_s
                self._publish_health()
                self._set_status(self._status_text())
            if not self.ready and not self._stopping and now >= next_extend:
                # Still starting (no tag or no network yet) but alive: keep
                # systemd's start timeout from firing while the loop runs.
                next_extend = now + EXTEND_EVERY_S
                self.notifier.extend_timeout(3 * EXTEND_EVERY_S)
            await asyncio.sleep(TICK_S)

    async def _network_loop(self) -> None:
        backoff = self.net_backoff_initial_s
        while self.publisher is None:
            self.network_attempts += 1
            opening = asyncio.ensure_future(asyncio.to_thread(self._publisher_factory))
            try:
                pub = await asyncio.shield(opening)
            except asyncio.CancelledError:
                # Stopped while the session was opening: close it once it is open.
                opening.add_done_callback(_close_when_opened)
                raise
            except UwbCartoError as err:
                self._first_try.set()
                self.network = "connecting"
                self.network_error = str(err)
                # Same text every attempt (a changing one would defeat the rate limit).
                self._net_log.failed(
                    f"{err} (retrying, at least every {self.net_backoff_max_s:g} s)"
                )
                self._set_status(self._status_text())
                await self._sleep_unless_stopped(backoff)
                backoff = min(2 * backoff, self.net_backoff_max_s)
                if self._stop.is_set():
                    return
                continue
            if self._stop.is_set():
                await asyncio.to_thread(pub.close)
                return
            self.publisher = pub
            self._link_up(pub)
            self._session_open.set()
            self._first_try.set()
            self._net_log.cleared("session open")
            log.info("Zenoh session open (attempt %d)", self.network_attempts)
            # Everything imported so far (numpy, filterpy, zenoh) lives for the
            # whole run: move it out of the collector's reach so a full
            # collection costs microseconds instead of tens of ms of latency.
            gc.collect()
            gc.freeze()
        down_since: float | None = None
        while True:
            up = self.publisher is not None and self._link_up(self.publisher)
            if up:
                self._link_log.cleared("a router/peer is linked")  # no-op unless it was down
                self.network_error = ""
                self.network = "up"
                self._maybe_ready()
            else:
                self.network = "down"
                self.network_error = "no router or peer linked (check the connect endpoints)"
                now = time.monotonic()
                down_since = now if down_since is None else down_since
                # A link takes a moment after the session opens: warn only when it
                # stays down (then every log_every_s, with the endpoints to check).
                if now - down_since >= LINK_GRACE_S:
                    self._link_log.failed(self.network_error)
            if up:
                down_since = None
            self._set_status(self._status_text())
            await asyncio.sleep(LINK_CHECK_S)

    def _link_up(self, pub: Publisher) -> bool:
        try:
            up = pub.connected()
        except Exception as err:  # a closing session: report, never die
            self.network_error = repr(err)
            return False
        if up:
            self.network = "up"
        return up

    def _maybe_ready(self) -> None:
        if (
            not self.ready
            and not self._stopping
            and self.source_state == "open"
            and self.network == "up"
        ):
            self.ready = True
            self.notifier.ready(self._status_text())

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
            network=self.network,
            unsent=self.unsent,
        )
        return rec

    def _publish_health(self) -> None:
        pub = self.publisher
        if pub is None:
            return  # no session yet: the state is in STATUS= and the log
        try:
            rec = self.health()
            pub.put_health(encode(rec))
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
    async def _wait_or_stop(self, event: asyncio.Event) -> None:
        waits = [asyncio.ensure_future(event.wait()), asyncio.ensure_future(self._stop.wait())]
        try:
            await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in waits:
                w.cancel()

    async def _sleep_unless_stopped(self, seconds: float) -> None:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(seconds):
                await self._stop.wait()

    def _status_text(self) -> str:
        if self.source_state == "open":
            src = (
                f"{self.source_state}: {self.source.url.text} ({self.source.detail}); "
                f"{self.frames} frames, {self.published} published, "
                f"{self.parse_errors} parse errors, {self.drops} drops"
            )
        else:
            src = f"{self.source_state}: {self.source.url.text}: {self.last_error or 'waiting'}"
        if self.network == "up":
            return src
        net = f"network {self.network}"
        if self.network == "connecting":
            net += f" (attempt {self.network_attempts})"
        if self.network_error:
            net += f": {self.network_error}"
        return f"{net}; {self.unsent} unsent; {src}"

    def _set_status(self, text: str) -> None:
        # Frame counts change every tick; only send STATUS when the state part
        # changed or once per health period (the tick loop calls this at 1 Hz).
        if text != self._last_status and not self._stopping:
            self._last_status = text
            self.notifier.status(text)


def _close_when_opened(fut: asyncio.Future[Publisher]) -> None:
    if not fut.cancelled() and fut.exception() is None:
        with contextlib.suppress(Exception):
            fut.result().close()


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
    site: SiteConfig,
    source_url: str,
    robot: str,
    zenoh: ZenohOptions,
    ranges_congestion: str = "block",
    send_buffer: int = SEND_BUFFER,
    **kwargs: Any,
) -> int:
    """Build and run the daemon with a Zenoh publisher; return the exit code.

    ``ranges_congestion`` and ``send_buffer`` go to ``ZenohPublisher``.

    Raises:
        SourceError: the source URL is invalid.
        EdgeError: a bad congestion policy or buffer size.
        ConfigError: Zenoh cannot be opened.
    """
    if ranges_congestion not in RANGES_CONGESTION:
        raise EdgeError(
            f"ranges congestion {ranges_congestion!r}: expected one of {RANGES_CONGESTION}"
        )
    if send_buffer < 1:
        raise EdgeError(f"send buffer must be >= 1 record, got {send_buffer}")
    from edge.sources import create_source
    from shared.zenoh_session import build_config

    keys.check_robot(robot)
    source = create_source(source_url)
    source.check()
    build_config(zenoh)  # config mistakes (file, TLS paths, open endpoints) fail here, at once
    daemon = EdgeDaemon(
        site,
        source,
        lambda: ZenohPublisher(zenoh, robot, ranges_congestion, send_buffer),
        wedge_after_s=wedge_from_env(),
        **kwargs,
    )
    return asyncio.run(daemon.run())
