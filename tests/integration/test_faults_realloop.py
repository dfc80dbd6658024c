"""Faults on the loop with the real Cartographer library: the stand-in's robot stops its
odometry, swaps scans and steps its clock, with the real ``uwb-edge run`` and ``uwb-carto
run`` between it and the library (``tools.faults.realloop``).

One run carries the three faults one after the other (each in its own seconds, the figures
say which is which), so the library's start-up is paid once. The figures are printed as
one ``FAULT_REAL {...}`` line; the error each fault adds, against a run without faults, is
the evaluation command's (``python -m tools.faults.realloop``).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import needs_real_cartographer as needs_real

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]






@needs_real
def test_odometry_stop_scans_out_of_order_and_a_clock_step_are_named_counted_survived(
    tmp_path: Path,
) -> None:
    from tools.faults.realloop import FAULT_SIM_S, FAULTS, fault_figures, run_loop

    run = run_loop(tmp_path, FAULT_SIM_S, seed=1, sim_args=FAULTS)
    fig = fault_figures(run)
    print("\nFAULT_REAL " + json.dumps(fig, sort_keys=True))
    assert [w for _, _, w in run.faults] == [
        "odometry stopped", "odometry resumed", "scans swapped", "scans swapped",
        "clock step +3 s", "clock step -3 s"], run.faults
    c = run.counters
    # (d) The odometry stopping is named within 1 s, and the landmarks come back after it.
    od = fig["odometry_stop"]
    assert od["detect_s"] is not None and od["detect_s"] <= 1.0, (od, run.companion_log[-3000:])
    assert od["recover_s"] is not None and od["recover_s"] <= 1.0, od
    assert od["odom_stale_cycles"] > 0, c
    # (c) Both scans that arrived after a newer one were refused, and counted...
    sc = fig["scans_out_of_order"]
    assert sc["swapped"] == 2 and sc["refused"] == 2, sc
    # ...both steps of the robot's clock were seen (on the odometry and the scans)...
    assert fig["clock_step"]["counted"] >= 2, fig["clock_step"]
    # ...and the loop survived all of it: landmarks again after the last step, nothing
    # thrown, no record lost, the library took landmarks after the faults.
    assert fig["clock_step"]["landmark_again_after_last_s"] is not None, fig
    assert c["cycle_errors"] == 0 and c["seq_gaps"] == 0 and c["odom_errors"] == 0, c
    last = run.fault_wall_ns("clock step -3 s")
    assert sum(1 for t, s in run.statuses if t > last and s.landmarks > 0) > 10
    assert run.final["landmark_factors"] > 20, run.final
