"""Fault hook: step this process's wall clock by an offset read from a file (tests only).

Active only when ``UWB_FAULT_CLOCK_FILE`` names a file; put this directory first on
``PYTHONPATH`` of the process under test (``tools.faults.clock.ClockStep.env``). Then
``time.time_ns()`` and ``time.time()`` return the real wall clock plus the integer
nanoseconds in the file (re-read at most every 10 ms), as after an NTP step or a
manual ``date -s``; ``time.monotonic()`` is untouched, as in the kernel. The edge
daemon stamps every chunk with ``time.time_ns()`` at read time, so this steps the
stamps of its records, its health records and its log. Zenoh's own clock (Rust) is
not affected.
"""

import os

_PATH = os.environ.get("UWB_FAULT_CLOCK_FILE")

if _PATH:
    import time as _time

    _real_time_ns = _time.time_ns
    _mono = _time.monotonic
    _offset = [0]  # offset ns
    _last_read = [-1.0]  # monotonic time of the last read

    def _offset_ns() -> int:
        now = _mono()
        if now - _last_read[0] >= 0.01:
            _last_read[0] = now
            try:
                with open(_PATH) as f:  # type: ignore[arg-type]  # set: inside `if _PATH`
                    _offset[0] = int(f.read().strip() or 0)
            except (OSError, ValueError):
                pass  # keep the last offset while the file is being rewritten
        return _offset[0]

    def _time_ns() -> int:
        return _real_time_ns() + _offset_ns()

    def _time_s() -> float:
        return _time_ns() / 1e9

    _time.time_ns = _time_ns
    _time.time = _time_s
