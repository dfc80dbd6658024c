"""``BlockingSender``: a thread owns the blocking ``put``; a congested link never stalls the loop.

Range records must not gap, so they are published with Zenoh ``CongestionControl.BLOCK``:
when the link is congested, ``put`` waits for room in the transmit queue instead of
dropping the record. A wait on the event loop would stop the serial read (the tag's
bytes would pile up in the pty and the watchdog would starve), so the event loop only
appends to this sender's bounded buffer, which never blocks; one thread takes records
off it in order and calls ``put``. The buffer is the bounded replay of a congestion:
``capacity`` records (at 10 Hz, 3000 records is 5 minutes) wait there while ``put``
blocks and leave in order once the link drains. Beyond ``capacity`` the OLDEST record
is dropped and counted in ``dropped``: memory stays bounded on a link that never
recovers. A ``put`` itself blocks for at most Zenoh's ``block.wait_before_close``
(after that Zenoh closes the link and ``put`` returns).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable


class BlockingSender:
    """Calls ``put`` from its own thread, in submission order, with a bounded buffer.

    Args:
        put: The (possibly blocking) publish call.
        capacity: Records the buffer holds while ``put`` blocks (>= 1).
        name: Thread name.
    """

    def __init__(self, put: Callable[[bytes], None], capacity: int, name: str = "sender") -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._put = put
        self.capacity = capacity
        self._items: collections.deque[bytes] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False
        self._busy = False
        self.sent = 0
        """Records ``put`` returned for."""
        self.dropped = 0
        """Oldest records discarded because the buffer was full."""
        self.errors = 0
        """Records whose ``put`` raised."""
        self.backlog_max = 0
        """Most records ever waiting at once."""
        self.put_max_s = 0.0
        """Longest single ``put`` (how long the link blocked it)."""
        self.last_error = ""
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def submit(self, data: bytes) -> None:
        """Queue one record (never blocks; drops the oldest when full)."""
        with self._cond:
            if self._closed:
                self.dropped += 1
                return
            if len(self._items) >= self.capacity:
                self._items.popleft()
                self.dropped += 1
            self._items.append(data)
            n = len(self._items)
            if n > self.backlog_max:
                self.backlog_max = n
            if not self._busy:
                self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._items and not self._closed:
                    self._busy = False
                    self._cond.wait()
                if not self._items:
                    return  # closed and drained
                self._busy = True
                data = self._items.popleft()
            t0 = time.monotonic()
            try:
                self._put(data)
            except Exception as err:  # a closing session: count, keep the thread alive
                self.errors += 1
                self.last_error = repr(err)
            else:
                self.sent += 1
            dt = time.monotonic() - t0
            if dt > self.put_max_s:
                self.put_max_s = dt

    def drain(self, timeout_s: float) -> bool:
        """Stop accepting, wait until every queued record was put; False on timeout.

        What is still queued after ``timeout_s`` stays unsent (the thread is a daemon
        thread: a ``put`` blocked on a dead link cannot hold the process).
        """
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(max(0.0, timeout_s))
        return not self._thread.is_alive()
