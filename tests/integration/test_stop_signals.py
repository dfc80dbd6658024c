"""Every long-running command stops cleanly on Ctrl-C (SIGINT) and SIGTERM within 1 s.

Each command runs as a real process on loopback with nothing else around it (no
companion for ``status``, no edge for ``run``: the cases where a wait without a timeout
would hang). The probe waits until the process has installed its SIGTERM handler
(``SigCgt`` in ``/proc/PID/status``), then signals it and times the exit.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import REPO, SITE_EXAMPLE
from tools.faults.procs import endpoint, free_port

pytestmark = [pytest.mark.integration]

LEC = b"DIST,1,AN0,1234,9.00,2.40,2.00,2.42,POS,10.00,1.27,0.30,80\r\n"


def _handles_sigterm(pid: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = int(next(x for x in text.splitlines() if x.startswith("SigCgt:")).split()[1], 16)
    return bool(mask & (1 << (signal.SIGTERM - 1)))


def _capture(tmp_path: Path) -> Path:
    # 60 s of a DWM1001 at 10 Hz, host-stamped: replay:// keeps the edge busy for a minute.
    lines = [f"{1_700_000_000 + k / 10:.3f} ".encode() + LEC for k in range(600)]
    p = tmp_path / "tag.log"
    p.write_bytes(b"".join(lines))
    return p


def _commands(tmp_path: Path) -> dict[str, list[str]]:
    listen = ["--listen", endpoint(free_port()), "--no-scouting"]
    carto = [sys.executable, "-m", "companion.cli"]
    edge = [sys.executable, "-m", "edge.cli"]
    source = f"replay://{_capture(tmp_path)}?speed=1.0&protocol=dwm1001-lec"
    return {
        "uwb-carto run": [*carto, "run", "--site", str(SITE_EXAMPLE), "--robot", "sig", *listen],
        "uwb-carto status": [*carto, "status", "--robot", "sig", *listen],
        "uwb-carto record": [*carto, "record", str(tmp_path / "r.mcap"), "--robot", "sig",
                             *listen],
        "uwb-edge run": [*edge, "run", "--site", str(SITE_EXAMPLE), "--source", source,
                         "--robot", "sig", *listen],
        "uwb-edge sniff": [*edge, "sniff", "--source", source],
    }


@pytest.mark.parametrize(
    "command", ["uwb-carto run", "uwb-carto status", "uwb-carto record", "uwb-edge run",
                "uwb-edge sniff"],
)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_long_running_command_stops_within_a_second(
    tmp_path: Path, command: str, sig: signal.Signals
) -> None:
    cmd = _commands(tmp_path)[command]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 30.0
        while not _handles_sigterm(proc.pid) and proc.poll() is None:
            assert time.monotonic() < end, "never installed its SIGTERM handler"
            time.sleep(0.02)
        time.sleep(0.5)  # well inside its wait
        assert proc.poll() is None, proc.communicate()[0]
        t0 = time.monotonic()
        proc.send_signal(sig)
        try:
            rc = proc.wait(5.0)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{command} ignored {sig.name} for 5 s")
        dt = time.monotonic() - t0
        out = proc.communicate()[0]
        assert dt < 1.0, (command, sig.name, dt, out)
        assert rc == 0, (command, sig.name, rc, out)
        assert "Traceback" not in out, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
