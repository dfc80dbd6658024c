"""Managed subprocesses for fault tests: the real ``uwb-edge run`` and ``uwb-carto run``.

Each process writes its output to a log file; ``stop()`` sends SIGTERM and waits,
``kill()`` is the hard stop used in ``finally`` blocks. ``ProcStats`` samples RSS and
CPU time of a pid from ``/proc`` (Linux only).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
"""Repository root (the processes run with it as cwd and on PYTHONPATH)."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout: float) -> bool:
    """Wait until something listens on ``127.0.0.1:port``; False on timeout."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


def endpoint(port: int) -> str:
    """The loopback Zenoh TCP endpoint of ``port``."""
    return f"tcp/127.0.0.1:{port}"


class Proc:
    """A subprocess with stdout+stderr in ``<log_dir>/<name>.log``.

    Args:
        name: Short name (log file name).
        cmd: Command line.
        log_dir: Where the log goes.
        env: Extra environment variables (``NOTIFY_SOCKET`` is removed unless given).
        json_lines: Read stdout instead of logging it and collect every line that is a
            JSON object into ``lines`` (under ``lock``); stderr still goes to the log.
    """

    def __init__(
        self,
        name: str,
        cmd: Sequence[str],
        log_dir: Path,
        env: dict[str, str] | None = None,
        json_lines: bool = False,
    ) -> None:
        full_env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
        if "NOTIFY_SOCKET" not in (env or {}):
            full_env.pop("NOTIFY_SOCKET", None)  # never talk to a real systemd
        full_env.update(env or {})
        self.name = name
        self.cmd = list(cmd)
        self.log = log_dir / f"{name}.log"
        self._log = self.log.open("a")
        self.started = time.monotonic()
        self.lines: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        self.proc = subprocess.Popen(
            self.cmd,
            cwd=REPO,
            env=full_env,
            stdout=subprocess.PIPE if json_lines else self._log,
            stderr=self._log if json_lines else subprocess.STDOUT,
            text=True,
        )
        self._reader: threading.Thread | None = None
        if json_lines:
            self._reader = threading.Thread(target=self._read, daemon=True)
            self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if isinstance(obj, dict):
                with self.lock:
                    self.lines.append(obj)

    @property
    def pid(self) -> int:
        """The process id."""
        return self.proc.pid

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        """Send ``sig`` and wait; return the exit code (negative: killed by a signal)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        finally:
            if self._reader is not None:
                self._reader.join(2.0)
            self._log.close()

    def kill(self) -> None:
        """Hard stop (idempotent)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if not self._log.closed:
            self._log.close()

    def output(self) -> str:
        """The log so far."""
        return self.log.read_text(errors="replace")


def edge_cmd(site: Path, source: str, robot: str, connect: Sequence[str]) -> list[str]:
    """``uwb-edge run`` (the console script's module, same interpreter), peer, no scouting."""
    cmd = [sys.executable, "-m", "edge.cli", "run", "--site", str(site), "--source", source,
           "--robot", robot, "--mode", "peer", "--no-scouting"]  # fmt: skip
    for ep in connect:
        cmd += ["--connect", ep]
    return cmd


def companion_cmd(
    site: Path,
    robot: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: str = "uwb",
    extra: Sequence[str] = (),
) -> list[str]:
    """``uwb-carto run`` (same interpreter), ros2dds bridge, no scouting."""
    cmd = [sys.executable, "-m", "companion.cli", "run", "--site", str(site), "--mode", mode,
           "--bridge", "ros2dds", "--robot", robot, "--no-scouting"]  # fmt: skip
    for ep in listen:
        cmd += ["--listen", ep]
    for ep in connect:
        cmd += ["--connect", ep]
    return cmd + list(extra)


def final_counters(output: str, prefix: str = "uwb-carto run: ") -> dict[str, int]:
    """Parse the companion's last ``uwb-carto run: k=v ...`` line (empty if absent)."""
    for line in reversed(output.splitlines()):
        if line.startswith(prefix):
            out = {}
            for item in line[len(prefix):].split():
                k, _, v = item.partition("=")
                if v.lstrip("-").isdigit():
                    out[k] = int(v)
            return out
    return {}


_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


class ProcStats:
    """RSS and CPU of one pid, from ``/proc/<pid>/status`` and ``/proc/<pid>/stat``."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self._t0 = time.monotonic()
        self._cpu0 = self.cpu_s()

    def rss_mb(self) -> float:
        """Resident set size now (MB = 2**20 bytes); NaN once the process is gone."""
        try:
            for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
        except OSError:
            pass
        return float("nan")

    def cpu_s(self) -> float:
        """User + system CPU seconds used so far (NaN once the process is gone)."""
        try:
            stat = Path(f"/proc/{self.pid}/stat").read_text()
        except OSError:
            return float("nan")
        fields = stat.rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK

    def reset(self) -> None:
        """Start the CPU-share window now."""
        self._t0 = time.monotonic()
        self._cpu0 = self.cpu_s()

    def cpu_percent(self) -> float:
        """CPU share of one core since construction or ``reset`` (%)."""
        dt = time.monotonic() - self._t0
        return 100.0 * (self.cpu_s() - self._cpu0) / dt if dt > 0 else float("nan")
