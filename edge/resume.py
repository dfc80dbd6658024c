"""The robot's latest companion ``ResumeState``, kept by the edge so a restarted companion finds it.

Why the edge. The edge daemon runs on the robot for as long as the robot does; the
companion (a laptop process) can crash, be restarted or move to another laptop. Kept
here, the state the last companion published (``shared.records.ResumeState``: the odometry
relay's poses and scale estimate, zone, side, range bias) lives in the stream, not in a file
of one machine.

Sans-I/O: ``ResumeStore.offer(data)`` takes the bytes of one published state and says why
it refused them, ``answer()`` gives the bytes to reply with. The shell
(``edge.daemon.ZenohPublisher``) calls them from its Zenoh subscriber and queryable
(``shared.keys.resume_state``). A state is kept only if it decodes and passes its content
checks (``shared.records.decode_resume_state``), is for this edge's robot and is at most
``max_bytes``: bad or foreign bytes are counted and refused, never kept, never fatal. The
latest one accepted replaces the one before (by arrival: the companion's stamps may step
with its clock); its age is for the companion to judge, on its own clock.
"""

from __future__ import annotations

import threading
from typing import Final

from shared import keys
from shared.errors import RecordError
from shared.records import decode_resume_state

MAX_BYTES: Final = 512 * 1024
"""Largest state kept (the record's own bounds allow a few hundred kB)."""


class ResumeStore:
    """The latest valid ``ResumeState`` of one robot (module docstring); thread-safe.

    Args:
        robot: The edge's robot id; a state of another robot is refused.
        max_bytes: Largest state accepted.

    Attributes:
        accepted: States kept so far.
        refused: States refused so far.
        last_refusal: Why the last refused one was (empty when none was).
    """

    def __init__(self, robot: str, max_bytes: int = MAX_BYTES) -> None:
        self.robot = keys.check_robot(robot)
        self.max_bytes = max_bytes
        self.accepted = 0
        self.refused = 0
        self.last_refusal = ""
        self._data: bytes | None = None
        self._stamp_ns = 0
        self._lock = threading.Lock()

    def offer(self, data: bytes) -> str | None:
        """One published state; None when kept, else why it was refused (and counted)."""
        why: str | None = None
        stamp = 0
        if len(data) > self.max_bytes:
            why = f"{len(data)} bytes, more than the {self.max_bytes} kept"
        else:
            try:
                state = decode_resume_state(data)
            except RecordError as err:
                why = str(err)
            else:
                stamp = state.stamp_ns
                if state.robot != self.robot:
                    why = f"a state of robot {state.robot!r} on robot {self.robot!r}'s key"
        with self._lock:
            if why is not None:
                self.refused += 1
                self.last_refusal = why
                return why
            self._data = bytes(data)
            self._stamp_ns = stamp
            self.accepted += 1
        return None

    def answer(self) -> bytes | None:
        """The bytes of the latest state kept, None before one."""
        with self._lock:
            return self._data

    @property
    def stamp_ns(self) -> int:
        """Stamp (the companion's clock) of the state kept, 0 before one."""
        with self._lock:
            return self._stamp_ns


__all__ = ["MAX_BYTES", "ResumeStore"]
