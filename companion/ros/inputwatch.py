"""``StampWatch``: order, clock steps and silence of one robot input stream (odometry, scans).

Pure (no I/O, no clock of its own; ``header_stamp_ns`` reads the stamp of a CDR message
without decoding it): the shell (``companion.app.CompanionApp``) hands over
each message's header stamp with the companion's arrival time and asks ``stale(now)``.

* **Out of order**: a stamp at or before the last accepted one while the stream's clock
  did not move (``arrival − stamp`` within ``jump_ns`` of the last message's) is a message
  overtaken on the way (a reordered scan, a duplicate): it is refused and counted. The
  odometry relay would integrate it as a step back and forth, the wall fit would fit a
  scan at a pose it is not from.
* **Clock step**: ``arrival − stamp`` changing by more than ``jump_ns`` from one message
  to the next means the robot's clock stepped (NTP, a reboot), not that one message was
  late: the message is accepted, the step counted, and order is judged on the new clock
  from then on, so a step back does not refuse every message until the old time returns.
* **Silence**: ``stale(now)`` is True once a message was seen and none has arrived for
  ``timeout_ns`` (the topic stopped).
"""

from __future__ import annotations

from typing import Literal

from companion.errors import RosMessageError

Verdict = Literal["ok", "out_of_order", "clock_step"]
"""What ``StampWatch.on_message`` made of one message (``out_of_order``: refuse it)."""


class StampWatch:
    """Per-stream stamp order, clock-step and silence accounting.

    Args:
        timeout_ns: Silence after which the stream is stale.
        jump_ns: Change of ``arrival − stamp`` that counts as a clock step.

    Attributes:
        received: Messages accepted.
        out_of_order: Messages refused (overtaken on the way).
        clock_steps: Clock steps seen.
        stale_episodes: Times the stream went stale (counted by ``stale``).
    """

    def __init__(self, timeout_ns: int, jump_ns: int = 1_000_000_000) -> None:
        if timeout_ns <= 0 or jump_ns <= 0:
            raise ValueError("timeout_ns and jump_ns must be > 0")
        self.timeout_ns = timeout_ns
        self.jump_ns = jump_ns
        self.received = 0
        self.out_of_order = 0
        self.clock_steps = 0
        self.stale_episodes = 0
        self._last_stamp: int | None = None
        self._last_offset = 0
        self._last_arrival: int | None = None
        self._stale = False

    def on_message(self, stamp_ns: int, now_ns: int) -> Verdict:
        """Account one message (header stamp, arrival); ``out_of_order``: refuse it."""
        offset = now_ns - stamp_ns
        verdict: Verdict = "ok"
        if self._last_stamp is not None:
            if abs(offset - self._last_offset) > self.jump_ns:
                self.clock_steps += 1
                verdict = "clock_step"
            elif stamp_ns <= self._last_stamp:
                self.out_of_order += 1
                self._last_arrival = now_ns  # the stream is alive, only this one is late
                self._stale = False
                return "out_of_order"
        self._last_stamp = stamp_ns
        self._last_offset = offset
        self._last_arrival = now_ns
        self._stale = False
        self.received += 1
        return verdict

    def stale(self, now_ns: int) -> bool:
        """True once a message was seen and none arrived for ``timeout_ns``."""
        if self._last_arrival is None:
            return False
        stale = now_ns - self._last_arrival > self.timeout_ns
        if stale and not self._stale:
            self.stale_episodes += 1
        self._stale = stale
        return stale

    def age_ns(self, now_ns: int) -> int:
        """Time since the last message arrived (-1 before the first)."""
        return -1 if self._last_arrival is None else now_ns - self._last_arrival


def header_stamp_ns(cdr: bytes | memoryview) -> int:
    """The header stamp (ns) of a CDR message whose first field is a ``std_msgs/Header``.

    ``nav_msgs/Odometry`` and ``sensor_msgs/LaserScan`` start with one: after the 4-byte
    encapsulation header come ``int32 sec`` and ``uint32 nanosec``, in the byte order the
    encapsulation names. Read without decoding the rest (a scan is kilobytes).

    Raises:
        RosMessageError: fewer than 12 bytes, or an encapsulation that is not plain CDR.
    """
    b = bytes(cdr[:12])
    if len(b) < 12:
        raise RosMessageError(f"{len(b)} bytes: too short for a header stamp")
    if b[0] != 0 or b[1] not in (0, 1):
        raise RosMessageError(f"encapsulation {b[:2].hex()}: not CDR")
    order: Literal["little", "big"] = "little" if b[1] == 1 else "big"
    sec = int.from_bytes(b[4:8], order, signed=True)
    nsec = int.from_bytes(b[8:12], order)
    return sec * 1_000_000_000 + nsec
