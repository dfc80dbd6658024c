"""Rate-limited logging of a condition that repeats (a missing device, an unreachable router).

A daemon retrying every 0.5 s must neither flood the log nor fall silent after
the first warning: ``Repeating`` logs a condition when it starts or changes,
then again every ``every_s`` while it lasts (with how long and how often),
and once when it clears.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable


class Repeating:
    """One repeating condition, logged at most once per ``every_s`` while it lasts.

    Args:
        logger: Where to log.
        what: What the condition is about, e.g. ``source serial:///dev/uwb0``.
        every_s: Repeat period of the message while the condition lasts.
        level: Log level of the failure messages.
        clock: Monotonic clock (tests pass a fake one).
    """

    def __init__(
        self,
        logger: logging.Logger,
        what: str,
        every_s: float = 10.0,
        level: int = logging.WARNING,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.what = what
        self.every_s = every_s
        self.level = level
        self._clock = clock
        self.since: float | None = None
        """Monotonic time the condition began, None while it is clear."""
        self.count = 0
        """Occurrences since it began."""
        self.logged = 0
        """Messages logged for this condition (for tests)."""
        self._last_msg = ""
        self._last_log = 0.0

    @property
    def active(self) -> bool:
        """True while the condition lasts."""
        return self.since is not None

    def failed(self, why: str) -> bool:
        """Record one occurrence; True if it was logged now."""
        now = self._clock()
        if self.since is None:
            self.since = now
            self.count = 0
        self.count += 1
        if why != self._last_msg or now - self._last_log >= self.every_s:
            lasting = now - self.since
            tail = (
                f" (for {lasting:.0f} s, {self.count} attempts; next report in "
                f"{self.every_s:g} s)"
                if self.count > 1
                else ""
            )
            self.logger.log(self.level, "%s: %s%s", self.what, why, tail)
            self._last_msg, self._last_log = why, now
            self.logged += 1
            return True
        return False

    def cleared(self, how: str = "ok") -> None:
        """The condition is over: log it once if it had been reported."""
        if self.since is None:
            return
        lasting = self._clock() - self.since
        self.logger.info(
            "%s: %s after %.1f s and %d failed attempts", self.what, how, lasting, self.count
        )
        self.since = None
        self.count = 0
        self._last_msg = ""
