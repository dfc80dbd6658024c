"""Zenoh link faults with the real processes: companion restarted, edge restarted, link cut.

The edge and the companion are peers on loopback (scouting off); the edge connects to
the companion's listening endpoint, so after a companion restart it is the edge's
Zenoh connect-retry that restores the link, without restarting the edge. Figures are
printed as ``FAULT {...}`` JSON lines.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from tools.faults.procs import final_counters
from tools.faults.rig import Rig

pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(45)]

# A hard kill is the harsher case (no orderly close, no undeclare); the SIGTERM variants
# (same recovery, see tools/faults/README.md) run with UWB_FAULTS_ALL_SIGNALS=1, to keep
# the suite short.
SIGNALS = [signal.SIGKILL] + ([signal.SIGTERM] if os.environ.get("UWB_FAULTS_ALL_SIGNALS")
                              else [])
SIGNAL_IDS = [signal.Signals(s).name.lower() for s in SIGNALS]


def report(name: str, **fig: Any) -> None:
    """Print the measured figures of one fault as a JSON line."""
    print("FAULT " + json.dumps({"fault": name, **fig}, sort_keys=True))


@pytest.mark.parametrize("sig", SIGNALS, ids=SIGNAL_IDS)
def test_companion_restart_edge_recovers_without_restart(tmp_path: Path, sig: int) -> None:
    with Rig(tmp_path, robot="zc") as rig:
        rig.start()
        time.sleep(0.5)
        assert rig.edge is not None and rig.companion is not None
        edge_pid = rig.edge.pid
        t_down = time.monotonic()
        code = rig.companion.stop(sig)
        assert code == (0 if sig == signal.SIGTERM else -signal.SIGKILL)
        time.sleep(1.0)
        lists_down = rig.carto.seen(t_down + 0.1)
        t_up = time.monotonic()
        comp = rig.start_companion()
        t_listen = time.monotonic()
        t_back = rig.carto.first(t_up, nonempty=True, timeout=12.0)
        assert t_back is not None, rig.logs()
        t_status = rig.first_status(t_up, lambda s: s.reason is None, 1.0)
        time.sleep(0.5)
        st = rig.last_status()
        assert st is not None and st.seq_gaps == 0 and st.edge_alive
        assert rig.edge.alive() and rig.edge.pid == edge_pid, "the edge was not restarted"
        assert rig.ranges.gaps == 0 and rig.ranges.restarts == 0, "edge unaffected"
        code, final = rig.stop_edge()
        assert code == 0 and final is not None
        assert comp.stop() == 0
        c = final_counters(comp.output())
        report(
            f"companion restarted ({signal.Signals(sig).name}), edge keeps running",
            companion_down_s=round(t_up - t_down, 3),
            companion_listening_s=round(t_listen - t_up, 3),
            landmarks_back_after_start_s=round(t_back - t_up, 3),
            landmarks_back_after_listen_s=round(t_back - t_listen, 3),
            first_status_ok_s=None if t_status is None else round(t_status - t_up, 3),
            lists_while_down=len(lists_down),
            edge_publish_errors=final.publish_errors,
            edge_observer_gaps=rig.ranges.gaps,
            companion_seq_gaps=c["seq_gaps"],
        )


@pytest.mark.parametrize("sig", SIGNALS, ids=SIGNAL_IDS)
def test_edge_restart_companion_recovers_without_restart(tmp_path: Path, sig: int) -> None:
    with Rig(tmp_path, robot="ze") as rig:
        rig.start()
        time.sleep(0.5)
        assert rig.edge is not None and rig.companion is not None
        comp_pid = rig.companion.pid
        t_down = time.monotonic()
        rig.edge.stop(sig)
        t_empty = rig.carto.first(t_down, nonempty=False, timeout=12.0)
        assert t_empty is not None
        t_reason = rig.first_status(t_down, lambda s: s.reason in ("edge_lost", "edge_stale"),
                                    12.0)
        assert t_reason is not None
        reason = next(s.reason for t, s in rig.statuses(t_down) if t >= t_reason)
        time.sleep(max(0.0, t_down + 1.0 - time.monotonic()))
        t_up = time.monotonic()
        rig.start_edge()
        t_back = rig.carto.first(t_up, nonempty=True, timeout=12.0)
        assert t_back is not None, rig.logs()
        time.sleep(0.5)
        st = rig.last_status()
        assert st is not None and st.edge_alive and st.seq_gaps == 0
        assert rig.companion.alive() and rig.companion.pid == comp_pid
        code, _ = rig.stop_edge()
        assert code == 0
        assert rig.companion.stop() == 0
        c = final_counters(rig.companion.output())
        assert c["edge_restarts"] == 1 and c["seq_gaps"] == 0
        report(
            f"edge restarted ({signal.Signals(sig).name}), companion keeps running",
            empty_lists_after_s=round(t_empty - t_down, 3),
            degraded_reason=reason,
            degraded_status_after_s=round(t_reason - t_down, 3),
            landmarks_back_after_start_s=round(t_back - t_up, 3),
            companion_edge_restarts=c["edge_restarts"],
            companion_seq_gaps=c["seq_gaps"],
        )


def test_link_cut_and_restored(tmp_path: Path) -> None:
    """The edge→companion TCP link dropped for 2 s (both processes keep running)."""
    with Rig(tmp_path, robot="zl", proxy=True) as rig:
        assert rig.proxy is not None
        rig.start()
        time.sleep(0.5)
        t_cut = time.monotonic()
        rig.proxy.cut()
        t_empty = rig.carto.first(t_cut, nonempty=False, timeout=12.0)
        assert t_empty is not None, "the companion notices the lost link"
        t_reason = rig.first_status(t_cut, lambda s: s.reason is not None, 2.0)
        time.sleep(max(0.0, t_cut + 2.0 - time.monotonic()))
        reasons = sorted({str(s.reason) for _, s in rig.statuses(t_cut + 0.5)})
        t_restore = time.monotonic()
        rig.proxy.restore()
        t_back = rig.carto.first(t_restore, nonempty=True, timeout=12.0)
        assert t_back is not None, rig.logs()
        time.sleep(0.5)
        st = rig.last_status()
        assert st is not None and st.edge_alive
        assert rig.edge is not None and rig.companion is not None
        assert rig.edge.alive() and rig.companion.alive()
        assert rig.ranges.gaps == 0, "the observer's own link was not cut"
        code, _ = rig.stop_edge()
        assert code == 0 and rig.companion.stop() == 0
        c = final_counters(rig.companion.output())
        report(
            "edge-companion TCP link cut for 2 s, then restored",
            empty_lists_after_s=round(t_empty - t_cut, 3),
            degraded_status_after_s=None if t_reason is None else round(t_reason - t_cut, 3),
            reasons_during=reasons,
            landmarks_back_after_restore_s=round(t_back - t_restore, 3),
            records_lost_at_companion=c["seq_gaps"],
            outage_s=round(t_back - t_cut, 3),
            proxy_connections=rig.proxy.connections,
        )
