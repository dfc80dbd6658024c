"""``replay://`` source: plays a recorded capture at its recorded timing, or faster.

URL: ``replay://capture.log?speed=1.0&protocol=dwm1001-lec&rate_hz=10&stamp=host``

The file is read with ``edge.capture.iter_capture`` (host-stamped line captures
or raw device output). Chunks are released on the recorded schedule divided by
``speed`` (``speed=0``: as fast as possible). Lines without a recorded stamp
are spaced ``1/rate_hz`` apart. Each chunk is stamped like a live one, with the
host clock when it is released (``stamp=host``, the default, so the daemon sees
exactly what it would see live), or with its recorded stamp
(``stamp=capture``: reproduces a field run's time base for the pipeline even
when played faster). At the end ``read`` raises ``SourceExhausted``; a replay
is not reopened.

The capture is read line by line from a local file inside the event loop;
each read is a few hundred bytes from the page cache, so it does not stall
the loop in practice.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

from edge.errors import SourceError
from edge.sources.base import (
    Chunk,
    Source,
    SourceExhausted,
    SourceFatal,
    SourceURL,
    register_source,
)


@register_source
class ReplaySource(Source):
    """A capture file played back on its recorded schedule."""

    scheme: ClassVar[str] = "replay"
    params: ClassVar[frozenset[str]] = frozenset({"speed", "rate_hz", "stamp"})
    reopenable: ClassVar[bool] = False

    def __init__(self, url: SourceURL) -> None:
        super().__init__(url)
        self.path = Path(url.path)
        self.speed = self._float_param("speed", 1.0, 0.0, 1e6)
        self.rate_hz = self._float_param("rate_hz", 10.0, 1e-3, 1e6)
        self.stamp_mode = self._choice_param("stamp", "host", ("host", "capture"))
        self.idle_timeout_s: float | None = None
        self._it: Iterator[Any] | None = None
        self._t0_rec: int | None = None
        self._t0_wall = 0
        self._index = 0
        self.chunks_played = 0

    def check(self) -> None:
        """The capture file must exist: a replay of nothing is an error, not retried.

        Raises:
            SourceFatal: the file does not exist.
        """
        if not self.path.is_file():
            raise SourceFatal(f"replay: capture file {self.path} not found")

    async def open(self) -> None:
        """Open the capture file.

        Raises:
            SourceFatal: the file does not exist (a replay is not retried).
            SourceError: unreadable file, or no capture reader available.
        """
        self.check()
        try:
            from edge.capture import iter_capture  # type: ignore[import-untyped,unused-ignore]
        except ImportError as err:
            raise SourceError(f"replay: capture reader unavailable: {err}") from err
        self.state = "opening"
        self._it = iter(iter_capture(self.path))
        self._t0_rec = None
        self._index = 0
        self.detail = f"speed {self.speed:g}, {self.stamp_mode} stamps"
        self.state = "open"

    async def read(self) -> Chunk:
        """The next chunk, released on its recorded schedule.

        Raises:
            SourceExhausted: the capture has ended (or the source is closed).
            SourceError: the capture file is malformed.
        """
        if self._it is None:
            raise SourceExhausted(f"replay of {self.path} is not open")
        try:
            item = next(self._it)
        except StopIteration:
            self.state = "closed"
            self.detail = f"end of {self.path} after {self.chunks_played} chunks"
            self._it = None
            raise SourceExhausted(self.detail) from None
        except OSError as err:
            raise SourceError(f"replay: cannot read {self.path}: {err}") from err
        rec = item.stamp_ns
        if rec is None:
            # Unstamped line: synthesise the schedule from rate_hz.
            rec = round(self._index * 1e9 / self.rate_hz)
        self._index += 1
        now = time.time_ns()
        if self._t0_rec is None:
            self._t0_rec, self._t0_wall = rec, now
        if self.speed > 0:
            due = self._t0_wall + (rec - self._t0_rec) / self.speed
            wait_s = (due - now) / 1e9
            if wait_s > 0:
                await asyncio.sleep(wait_s)
        else:
            await asyncio.sleep(0)  # let the rest of the loop run between chunks
        self.chunks_played += 1
        stamp = rec if self.stamp_mode == "capture" and item.stamp_ns is not None else None
        return Chunk(stamp if stamp is not None else time.time_ns(), bytes(item.data))

    async def close(self) -> None:
        """Stop the replay (idempotent)."""
        it, self._it = self._it, None
        close = getattr(it, "close", None)
        if callable(close):
            close()
        self.state = "closed"
