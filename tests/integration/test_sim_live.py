"""The live stand-ins on loopback: simulated tag on a pty → real uwb-edge run → real uwb-carto run
→ the virtual Cartographer on Zenoh, time-scaled; ends with landmarks in its pose graph."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO, SITE_EXAMPLE
from tools.faults.procs import free_port, wait_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

ROBOT = "simlive"
SCALE = 3.0
SIM_S = 30.0


class Proc:
    def __init__(self, name: str, cmd: list[str], tmp: Path, lines: bool = False) -> None:
        env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
        env.pop("NOTIFY_SOCKET", None)
        self.log = tmp / f"{name}.log"
        self._log = self.log.open("w")
        self.lines: list[dict[str, Any]] = []
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdout=subprocess.PIPE if lines else self._log,
            stderr=self._log if lines else subprocess.STDOUT, text=True,
        )
        self._reader = None
        if lines:
            self._reader = threading.Thread(target=self._read, daemon=True)
            self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                self.lines.append(json.loads(line))
            except ValueError:
                continue

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        finally:
            if self._reader is not None:
                self._reader.join(2.0)
            self._log.close()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if not self._log.closed:
            self._log.close()

    def output(self) -> str:
        return self.log.read_text()


def test_live_loop_landmarks_reach_the_virtual_cartographer(tmp_path: Path) -> None:
    # Time runs SCALE x faster, so range rates look SCALE x faster to the edge's
    # rate check: scale the robot's top speed in the site the real programs read.
    site = tmp_path / "site.toml"
    text = SITE_EXAMPLE.read_text()
    assert "max_speed_mps = 1.5" in text
    site.write_text(text.replace("max_speed_mps = 1.5", f"max_speed_mps = {1.5 * SCALE}"))
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    link = tmp_path / "uwb0"
    procs: list[Proc] = []
    try:
        comp = Proc("companion", [
            sys.executable, "-m", "companion.cli", "run", "--site", str(site), "--mode", "uwb",
            "--bridge", "ros2dds", "--robot", ROBOT, "--listen", ep, "--no-scouting",
        ], tmp_path)  # fmt: skip
        procs.append(comp)
        assert wait_port(port, 20.0), comp.output()
        sim = Proc("sim", [
            sys.executable, "-m", "tools.sim.virtual_cartographer", "--scenario", "paper-corridor",
            "--seed", "1", "--connect", ep, "--tag", str(link), "--time-scale", str(SCALE),
            "--duration", str(SIM_S), "--optimize-every", "30",
        ], tmp_path, lines=True)  # fmt: skip
        procs.append(sim)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not link.exists():
            time.sleep(0.05)
        assert link.exists(), sim.output()
        edge = Proc("edge", [
            sys.executable, "-m", "edge.cli", "run", "--site", str(site),
            "--source", f"serial://{link}?baud=115200&protocol=dwm1001-lec&listen_s=0.3",
            "--robot", ROBOT, "--connect", ep, "--mode", "peer", "--no-scouting",
        ], tmp_path)  # fmt: skip
        procs.append(edge)
        assert sim.proc.wait(SIM_S / SCALE + 40.0) == 0, sim.output()
        final = next((o for o in sim.lines if o.get("kind") == "final"), None)
        assert final is not None, sim.lines[-3:]
        print("virtual cartographer:", json.dumps(final))
        progress = [o for o in sim.lines if o.get("kind") == "progress"]
        # The companion sent a list every cycle; non-empty ones reached the pose graph.
        assert final["lists"] > 100, (final, comp.output()[-2000:], edge.output()[-2000:])
        assert final["nonempty"] > 50, (final, comp.output()[-2000:], edge.output()[-2000:])
        assert final["landmark_factors"] > 50 and final["optimizations"] >= 1, final
        assert final["bad"] == 0 and final["tag_lines"] > 0.5 * SIM_S * 10
        assert set(final["landmarks"]) <= {"B", "A", "C", "D"} and "B" in final["landmarks"]
        assert progress and progress[-1]["t"] >= SIM_S - 1.0
        assert edge.stop() == 0, edge.output()
        assert comp.stop() == 0, comp.output()
    finally:
        for p in procs:
            p.kill()
