"""A bounded asyncio queue that drops the oldest item when full and counts the drops."""

from __future__ import annotations

import asyncio
import collections
from collections.abc import Iterable
from typing import Generic, TypeVar

_T = TypeVar("_T")


class QueueClosed(Exception):
    """Raised by ``DropOldestQueue.get`` once the queue is closed and empty."""


class DropOldestQueue(Generic[_T]):
    """Bounded FIFO between a producer that must never block and an async consumer.

    ``put_nowait`` always succeeds: when the queue is full it discards the OLDEST
    item (stale data is worth less than fresh data for a robot) and counts it in
    ``drops``. ``close`` lets the consumer drain what is left and then raises the
    given exception (or ``QueueClosed``) from ``get``. Not thread-safe: use from
    the event loop thread only.

    Args:
        maxsize: Capacity (>= 1).
    """

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._items: collections.deque[_T] = collections.deque()
        self._waiter: asyncio.Future[None] | None = None
        self._closed: BaseException | None = None
        self.drops = 0
        """Items discarded because the queue was full."""
        self.puts = 0
        """Items accepted since creation."""

    def __len__(self) -> int:
        return len(self._items)

    @property
    def closed(self) -> bool:
        """True once ``close`` was called."""
        return self._closed is not None

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def put_nowait(self, item: _T) -> bool:
        """Append ``item``; return True if an old item had to be dropped for it.

        Items put after ``close`` are discarded and counted as drops.
        """
        if self._closed is not None:
            self.drops += 1
            return True
        dropped = False
        if len(self._items) >= self.maxsize:
            self._items.popleft()
            self.drops += 1
            dropped = True
        self._items.append(item)
        self.puts += 1
        self._wake()
        return dropped

    def push_front(self, items: Iterable[_T]) -> None:
        """Put ``items`` back at the head, in order (used to return peeked data)."""
        for item in reversed(list(items)):
            if len(self._items) >= self.maxsize:
                # The newest is dropped here: the returned items are older but
                # must keep their order relative to what follows.
                self._items.pop()
                self.drops += 1
            self._items.appendleft(item)
        self._wake()

    def get_nowait(self) -> _T | None:
        """The oldest item, or None when empty (raises if closed and empty)."""
        if self._items:
            return self._items.popleft()
        if self._closed is not None:
            raise self._closed
        return None

    async def get(self) -> _T:
        """Wait for and return the oldest item.

        Raises:
            QueueClosed: (or the exception given to ``close``) when closed and empty.
        """
        while True:
            if self._items:
                return self._items.popleft()
            if self._closed is not None:
                raise self._closed
            loop = asyncio.get_running_loop()
            self._waiter = loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None

    def close(self, exc: BaseException | None = None) -> None:
        """Stop accepting items; ``get`` drains the rest, then raises ``exc``."""
        if self._closed is None:
            self._closed = exc if exc is not None else QueueClosed("queue closed")
        self._wake()

    def clear(self) -> int:
        """Discard every queued item (not counted as drops); return how many."""
        n = len(self._items)
        self._items.clear()
        return n
