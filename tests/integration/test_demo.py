"""``make demo``'s live loop (tools/demo.py) in a short, fast configuration, and its Ctrl-C path."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is gone for our purposes; /proc says so.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _final(stdout: str) -> dict[str, Any]:
    for line in reversed(stdout.splitlines()):
        if line.startswith("{"):
            out: dict[str, Any] = json.loads(line)
            return out
    raise AssertionError(f"no JSON summary line in:\n{stdout[-2000:]}")


def _demo(tmp: Path, *extra: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "tools.demo", "--out", str(tmp / "out"), "--print-every", "1",
         *extra],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


def test_demo_live_loop_short(tmp_path: Path) -> None:
    t0 = time.monotonic()
    p = _demo(tmp_path, "--duration", "24", "--time-scale", "4")
    out, _ = p.communicate(timeout=50)
    s = _final(out)
    print(f"demo: {time.monotonic() - t0:.1f} s wall;", json.dumps(s)[:600])
    assert p.returncode == 0, out[-3000:]
    assert s["ok"] and not s["interrupted"]
    # Status records came over Zenoh from the real companion and carried landmarks.
    assert s["status_records"] > 60, out[-3000:]
    assert s["landmark_cycles"] > 20 and "B" in s["anchors_used"]
    assert s["drift_mean_m"] is not None and 0.0 <= s["drift_mean_m"] < 10.0
    vc = s["virtual_cartographer"]
    assert vc["landmark_factors"] > 20 and vc["bad"] == 0
    assert all(code == 0 for code in s["exit_codes"].values()), s["exit_codes"]
    assert not [pid for pid in s["pids"] if _alive(pid)]
    assert (tmp_path / "out" / "demo-drift.png").stat().st_size > 10_000
    assert "== demo summary ==" in out and "uwb-carto-dev evaluate" in out


def test_demo_ctrl_c_stops_every_process(tmp_path: Path) -> None:
    p = _demo(tmp_path, "--duration", "120", "--time-scale", "2")
    assert p.stdout is not None
    seen_progress = False
    end = time.monotonic() + 30
    lines: list[str] = []
    while time.monotonic() < end:
        line = p.stdout.readline()
        lines.append(line)
        if line.startswith("t ") and "zone" in line:
            seen_progress = True
            break
    assert seen_progress, "".join(lines)
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=30)
    s = _final(out)
    assert s["interrupted"] and p.returncode == 1
    assert len(s["pids"]) == 3 and not [pid for pid in s["pids"] if _alive(pid)], s
