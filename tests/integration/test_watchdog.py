"""systemd restart/watchdog behaviour of ``systemd/uwb-edge.service``, emulated (no PID 1 systemd).

``tools.faults.supervisor.Supervisor`` applies the unit file's own values
(``Type=notify``, ``NotifyAccess=main``, ``WatchdogSec``, ``WatchdogSignal``,
``Restart=on-failure``, ``RestartSec``, start limits) to the real ``uwb-edge run``
process on a pty virtual tag, at ``TIME_SCALE`` (WatchdogSec=10 s runs as 1 s). Figures
are printed as ``FAULT {...}`` JSON lines.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO
from tools.faults.procs import edge_cmd, endpoint
from tools.faults.rig import Rig
from tools.faults.supervisor import (
    RESTART_ON,
    ServiceSemantics,
    Supervisor,
    parse_timespan,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(45)]

UNIT = REPO / "systemd" / "uwb-edge.service"
TIME_SCALE = 0.1


def report(name: str, **fig: Any) -> None:
    """Print the measured figures of one fault as a JSON line."""
    print("FAULT " + json.dumps({"fault": name, **fig}, sort_keys=True))


def test_unit_semantics_parsed() -> None:
    sem = ServiceSemantics.from_unit(UNIT)
    assert sem.type == "notify" and sem.notify_access == "main"
    assert sem.restart == "on-failure"
    assert sem.watchdog_sec > 0 and sem.watchdog_signal == signal.SIGABRT
    assert sem.restart_sec > 0 and sem.kill_signal == signal.SIGTERM
    assert sem.start_limit_burst >= 1 and sem.start_limit_interval_sec > 0
    # what on-failure means: restart after a crash, a failed exit and the watchdog, not
    # after a clean exit
    assert {"core-dump", "signal", "exit-code", "watchdog"} <= RESTART_ON[sem.restart]
    assert "success" not in RESTART_ON[sem.restart]
    assert parse_timespan("1min 30s") == 90.0 and parse_timespan("500ms") == 0.5
    with pytest.raises(ValueError):
        parse_timespan("ten")


def _pycmd(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_supervisor_restart_table_and_start_limit(tmp_path: Path) -> None:
    """The emulator itself: a failing service is restarted until the start limit."""
    sem = ServiceSemantics(type="simple", restart="on-failure", restart_sec=0.05,
                           start_limit_interval_sec=5.0, start_limit_burst=3)
    sup = Supervisor(sem, _pycmd("import sys; sys.exit(3)"), lambda n: {}, tmp_path / "a.log")
    sup.start()
    assert sup.wait_event("start-limit-hit", timeout=10.0) is not None
    sup.stop()
    assert sup.starts == 3 and sup.result == "exit-code"
    ok = Supervisor(sem, _pycmd("pass"), lambda n: {}, tmp_path / "b.log").start()
    assert ok.wait_event("stopped", timeout=10.0) is not None
    ok.stop()
    assert ok.starts == 1 and ok.result == "success", "no restart after a clean exit"


def test_supervisor_notify_access_main_and_start_timeout(tmp_path: Path) -> None:
    """READY from a child process is refused (NotifyAccess=main): the start times out."""
    child_ready = (
        "import os, socket, subprocess, sys, time\n"
        "code = 'import os, socket; s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM); "
        "s.sendto(b\"READY=1\", os.environ[\"NOTIFY_SOCKET\"])'\n"
        "subprocess.run([sys.executable, '-c', code])\n"
        "time.sleep(30)\n"
    )
    sem = ServiceSemantics(type="notify", restart="no", notify_access="main",
                           timeout_start_sec=1.5, timeout_stop_sec=1.0)
    sup = Supervisor(sem, _pycmd(child_ready), lambda n: {}, tmp_path / "c.log").start()
    try:
        assert sup.wait_event("start-timeout", timeout=10.0) is not None, sup.events
        assert sup.wait_event("stopped", timeout=5.0) is not None
    finally:
        sup.stop()
    rejected = sup.events_of("rejected-notify")
    assert rejected and rejected[0].detail == "READY=1" and not sup.events_of("ready")
    assert sup.result == "timeout" and sup.starts == 1


def _edge_supervisor(rig: Rig, env_fn: Any, sem: ServiceSemantics) -> Supervisor:
    # ExecStart of the unit with the test's site, tag and loopback endpoint.
    cmd = edge_cmd(rig.site, rig.tag.source_url(), rig.robot, [endpoint(rig.q_port)])

    def env(n: int) -> dict[str, str]:
        return {"PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1", **env_fn(n)}

    return Supervisor(sem, cmd, env, rig.tmp / "service.log", time_scale=TIME_SCALE)


def test_wedged_loop_is_killed_by_the_watchdog_and_restarted(tmp_path: Path) -> None:
    sem = ServiceSemantics.from_unit(UNIT)
    wd = sem.watchdog_sec * TIME_SCALE
    with Rig(tmp_path, robot="wd") as rig:
        rig.tag.start()
        # only the first instance wedges (the hook is D's UWB_EDGE_TEST_WEDGE_AFTER_S)
        sup = _edge_supervisor(
            rig, lambda n: {"UWB_EDGE_TEST_WEDGE_AFTER_S": "2.0"} if n == 1 else {}, sem)
        os.environ.pop("NOTIFY_SOCKET", None)
        sup.start()
        try:
            assert sup.wait_event("ready", 1, timeout=15.0), (tmp_path / "service.log").read_text()
            t_kill = sup.wait_event("watchdog-timeout", timeout=10.0)
            assert t_kill is not None, (tmp_path / "service.log").read_text()
            exit1 = sup.wait_event("exit", timeout=5.0)
            ready2 = sup.wait_event("ready", 2, timeout=15.0)
            assert exit1 is not None and ready2 is not None
            t_rec = rig.wait(lambda: next((t for t, s, _ in rig.ranges.since(ready2.t)), None),
                             5.0)
            assert t_rec is not None, "records flow from the restarted daemon"
            pings = [e.t for e in sup.events_of("watchdog") if e.pid == t_kill.pid]
            log = (tmp_path / "service.log").read_text()
            assert "blocking the event loop now" in log
            assert pings, "the first instance pinged while it made progress"
            last_ping = pings[-1]
            assert t_kill.t - last_ping == pytest.approx(wd, abs=0.15)
            assert exit1.detail == f"watchdog (returncode {-signal.SIGABRT})"
            assert sup.starts == 2
            assert rig.ranges.restarts >= 1  # the sequence restarted with the new process
        finally:
            sup.stop()
        assert sup.events[-1].kind == "stopped" and sup.result == "success"
        report(
            "wedged event loop (watchdog, emulated systemd, time x0.1)",
            watchdog_sec_scaled=wd,
            last_ping_to_kill_s=round(t_kill.t - last_ping, 3),
            pings_before_wedge=len(pings),
            kill_to_exit_s=round(exit1.t - t_kill.t, 3),
            exit_to_ready_s=round(ready2.t - exit1.t, 3),
            restart_sec_scaled=sem.restart_sec * TIME_SCALE,
            ready_to_first_record_s=round(t_rec - ready2.t, 3),
        )


def test_crash_restarts_and_clean_stop_does_not(tmp_path: Path) -> None:
    sem = ServiceSemantics.from_unit(UNIT)
    with Rig(tmp_path, robot="crash") as rig:
        rig.tag.start()
        sup = _edge_supervisor(rig, lambda n: {}, sem)
        sup.start()
        try:
            assert sup.wait_event("ready", 1, timeout=15.0), (tmp_path / "service.log").read_text()
            time.sleep(0.5)
            pid = sup.pid
            assert pid is not None
            t_crash = time.monotonic()
            os.kill(pid, signal.SIGSEGV)  # a crash (as a fault in a C extension would be)
            exit1 = sup.wait_event("exit", timeout=5.0)
            ready2 = sup.wait_event("ready", 2, timeout=15.0)
            assert exit1 is not None and ready2 is not None, sup.events
            t_rec = rig.wait(lambda: next((t for t, s, _ in rig.ranges.since(ready2.t)), None),
                             5.0)
            assert t_rec is not None
            assert "core-dump" in exit1.detail
        finally:
            sup.stop()
        # SIGTERM from stop(): the daemon exits 0 and is not restarted
        assert sup.result == "success" and sup.starts == 2
        assert sup.events[-1].kind == "stopped"
        report(
            "daemon crash (SIGSEGV) under emulated systemd (time x0.1)",
            crash_to_exit_s=round(exit1.t - t_crash, 3),
            exit_to_ready_s=round(ready2.t - exit1.t, 3),
            crash_to_first_record_s=round(t_rec - t_crash, 3),
            restart_sec_scaled=sem.restart_sec * TIME_SCALE,
            starts=sup.starts,
        )
