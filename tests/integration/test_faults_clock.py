"""Steps of the edge's wall clock (forward and backward) with the real processes.

The edge daemon stamps each chunk with ``time.time_ns()`` when it is read; the step is
injected into the real ``uwb-edge run`` process through the ``sitecustomize`` hook of
``tools.faults.clock`` (its wall clock jumps, its monotonic clock does not, as after an
NTP step). The companion's and Cartographer's clocks stay right. Figures are printed
as ``FAULT {...}`` JSON lines.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest

from tools.faults.clock import ClockStep
from tools.faults.rig import Rig

pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(45)]

STEP_S = 3.0


def report(name: str, **fig: Any) -> None:
    """Print the measured figures of one fault as a JSON line."""
    print("FAULT " + json.dumps({"fault": name, **fig}, sort_keys=True))


def run_step(tmp: Path, step_s: float, hold_s: float) -> dict[str, Any]:
    clock = ClockStep(tmp / "clock_offset")
    with Rig(tmp, robot="clock") as rig:
        rig.start(edge_env=clock.env())
        time.sleep(1.0)
        st0 = rig.last_status()
        assert st0 is not None and st0.clock_ok and st0.landmarks == 1
        t_step = time.monotonic()
        clock.set(step_s)
        time.sleep(hold_s)
        t_fix = time.monotonic()
        clock.set(0.0)
        t_back = rig.carto.first(t_fix, nonempty=True, timeout=abs(step_s) + 4.0)
        t_ok = rig.first_status(t_fix, lambda s: s.clock_ok, 8.0)
        # what happened while the clock was off, from the records kept meanwhile
        t_stamp = next((t for t, _seq, stamp in rig.ranges.since(t_step)
                        if t < t_fix and abs(stamp - time.time_ns() + 1e9 * (
                            time.monotonic() - t) - step_s * 1e9) < 0.5e9), None)
        assert t_stamp is not None, "the hook steps the edge's stamps: " + rig.logs()
        t_empty = next((s.t for s in rig.carto.seen(t_step) if not s.ids and s.t < t_fix), None)
        held = [(t, s) for t, s in rig.statuses(t_step) if t < t_fix]
        t_flag = next((t for t, s in held if not s.clock_ok), None)
        reasons = sorted({str(s.reason) for t, s in held if t > t_step + 0.6})
        assert rig.edge is not None and rig.edge.alive(), "the edge survives the step"
        assert rig.companion is not None and rig.companion.alive()
        lists = rig.carto.seen(t_step)
        code, final = rig.stop_edge()
        assert code == 0 and final is not None
        return {
            "stamps_stepped_s": round(t_stamp - t_step, 3),
            "landmarks_stop_s": None if t_empty is None else round(t_empty - t_step, 3),
            "clock_flagged_s": None if t_flag is None else round(t_flag - t_step, 3),
            "reasons_during": reasons,
            "landmarks_back_after_fix_s": None if t_back is None else round(t_back - t_fix, 3),
            "clock_ok_after_fix_s": None if t_ok is None else round(t_ok - t_fix, 3),
            "empty_lists": sum(1 for s in lists if not s.ids),
            "wire_gaps": rig.ranges.gaps,
            "edge_parse_errors": final.parse_errors,
            "edge_rejected": sum(a.rejected for a in final.anchors),
            "range_flags": dict(rig.ranges.flags),
        }


def test_edge_clock_steps_forward(tmp_path: Path) -> None:
    fig = run_step(tmp_path, +STEP_S, hold_s=2.0)
    report(f"edge clock steps forward {STEP_S:+.0f} s for 2 s, then back", **fig)
    assert fig["landmarks_stop_s"] is not None and fig["landmarks_stop_s"] < 1.0
    assert fig["clock_flagged_s"] is not None, "a future stamp is flagged at once"
    assert fig["wire_gaps"] == 0
    assert fig["landmarks_back_after_fix_s"] is not None


def test_edge_clock_steps_backward(tmp_path: Path) -> None:
    # held 6 s: the companion's clock-offset window (50 records) needs 5 s to see it
    fig = run_step(tmp_path, -STEP_S, hold_s=6.0)
    report(f"edge clock steps backward {-STEP_S:+.0f} s for 6 s, then back", **fig)
    assert fig["landmarks_stop_s"] is not None and fig["landmarks_stop_s"] < 1.0
    assert fig["clock_flagged_s"] is not None, "an old stamp is flagged once the window fills"
    assert fig["wire_gaps"] == 0
    assert fig["landmarks_back_after_fix_s"] is not None and fig["landmarks_back_after_fix_s"] < 1.0


def test_clock_hook_steps_wall_clock_only(tmp_path: Path) -> None:
    """The hook itself: wall clock + offset from the file, monotonic untouched, re-read live."""
    import os
    import subprocess
    import sys

    clock = ClockStep(tmp_path / "off")
    clock.set(-3600.0)
    code = (
        "import time, pathlib, sys\n"
        "a = time.time_ns(); m = time.monotonic(); print(a, time.time(), m, flush=True)\n"
        "pathlib.Path(sys.argv[1]).write_text('0'); time.sleep(0.05)\n"
        "print(time.time_ns(), flush=True)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(clock.path)], env={**os.environ, **clock.env()},
        capture_output=True, text=True, timeout=20, check=True,
    ).stdout.split()
    now = time.time_ns()
    assert abs(int(out[0]) - (now - 3600 * 10**9)) < 5 * 10**9
    assert abs(float(out[1]) * 1e9 - int(out[0])) < 1e8
    assert abs(float(out[2]) - time.monotonic()) < 5.0, "monotonic is not stepped"
    assert abs(int(out[3]) - now) < 5 * 10**9, "a new offset is read while running"
