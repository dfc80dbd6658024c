"""``uwb-edge run`` waits for its network: no router at start, a router restart, no fatal exit.

The real daemon (client mode, as on the Pi) reads the pty virtual tag while the
router it connects to is absent; a Zenoh router session in this process plays
the robot's router and is started late, then stopped and started again. The
notify socket shows what systemd would see.
"""

from __future__ import annotations

import contextlib
import json
import socket
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from shared import keys
from shared.records import EdgeHealth, RangeUpdate, decode
from shared.zenoh_session import ZenohOptions, open_session
from tools.faults.procs import Proc, free_port
from tools.virtual_tag import VirtualTag, site_toml

zenoh = pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

ROBOT = "netw"


class Router:
    """A Zenoh router on a loopback port, subscribed to the robot's edge keys."""

    def __init__(self, port: int) -> None:
        self.session = open_session(
            ZenohOptions(mode="router", listen=(f"tcp/127.0.0.1:{port}",), scouting=False)
        )
        self.lock = threading.Lock()
        self.ranges: list[tuple[float, RangeUpdate]] = []
        self.health: list[EdgeHealth] = []
        self.session.declare_subscriber(keys.ranges(ROBOT), self._on)
        self.session.declare_subscriber(keys.health(ROBOT), self._on)

    def _on(self, sample: Any) -> None:
        rec = decode(sample.payload.to_bytes())
        with self.lock:
            if isinstance(rec, RangeUpdate):
                self.ranges.append((time.monotonic(), rec))
            elif isinstance(rec, EdgeHealth):
                self.health.append(rec)

    def first_range_after(self, t: float, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                got = [ts for ts, _ in self.ranges if ts >= t]
            if got:
                return got[0]
            time.sleep(0.02)
        raise AssertionError(f"no range record within {timeout} s")

    def close(self) -> None:
        self.session.close()


class Notify:
    """The notify socket a supervisor would read, drained by a thread."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.path = path
        self.messages: list[tuple[float, str]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            with contextlib.suppress(TimeoutError, OSError):
                self.messages.append((time.monotonic(), self.sock.recv(4096).decode()))

    def since(self, t: float, key: str) -> list[tuple[float, str]]:
        return [(ts, m) for ts, m in list(self.messages) if ts >= t and f"{key}=" in m]

    def close(self) -> None:
        self._stop = True
        self._thread.join(1.0)
        self.sock.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[VirtualTag, Notify, Path]]:
    (tmp_path / "site.toml").write_text(site_toml())
    with VirtualTag(tmp_path / "uwb0", rate_hz=10, mode="tlv", max_range_m=100.0) as tag:
        notify = Notify(tmp_path / "notify.sock")
        try:
            yield tag, notify, tmp_path
        finally:
            notify.close()


def test_edge_waits_for_a_late_router_and_survives_its_restart(
    rig: tuple[VirtualTag, Notify, Path],
) -> None:
    tag, notify, tmp = rig
    port = free_port()
    cmd = [
        sys.executable, "-m", "edge.cli", "run", "--site", str(tmp / "site.toml"),
        "--source", f"serial://{tag.link}?protocol=dwm1001-lec&listen_s=0.3",
        "--robot", ROBOT, "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}",
    ]  # fmt: skip
    env = {"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "1500000"}
    daemon = Proc("edge", cmd, tmp, env)
    router: Router | None = None
    try:
        t0 = time.monotonic()
        time.sleep(4.0)  # no router: the daemon must stay up, reading the tag
        assert daemon.proc.poll() is None, daemon.output()
        assert not notify.since(t0, "READY"), "READY only once it can publish"
        assert notify.since(t0, "WATCHDOG"), "the watchdog pings while waiting"
        assert notify.since(t0, "EXTEND_TIMEOUT_USEC"), "the start timeout is extended"
        statuses = [m for _, m in notify.since(t0, "STATUS")]
        assert any("network connecting" in m and "unsent" in m for m in statuses), statuses
        assert any("open: serial://" in m for m in statuses), "the tag is read meanwhile"
        assert "Zenoh: cannot open Zenoh session" in daemon.output()

        t_up = time.monotonic()
        router = Router(port)
        first = router.first_range_after(t_up, timeout=10.0)
        ready = notify.since(t_up, "READY")
        assert ready, notify.messages[-5:]
        late_s = first - t_up
        assert late_s < 6.0, f"reached the late router {late_s:.2f} s after it was up"
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not router.health:
            time.sleep(0.05)
        h = router.health[-1]
        assert h.network == "up" and h.unsent > 0 and h.source_state == "open"

        # Router restart: down for 2 s.
        router.close()
        t_down = time.monotonic()
        time.sleep(2.0)
        assert daemon.proc.poll() is None, daemon.output()
        router = Router(port)
        t_back = time.monotonic()
        again = router.first_range_after(t_back, timeout=15.0)
        down = [m for _, m in notify.since(t_down, "STATUS") if "network down" in m]
        assert down, "the lost link is reported in STATUS"
        print(
            f"\nlate router: first record {late_s:.2f} s after it was up; "
            f"restart (down 2 s): records again {again - t_back:.2f} s after it was back"
        )
        assert daemon.stop() == 0, daemon.output()
    finally:
        daemon.kill()
        if router is not None:
            router.close()


def test_companion_waits_for_a_late_router(tmp_path: Path) -> None:
    """``uwb-carto run`` in client mode with no router: it stays up, says so, and joins later."""
    (tmp_path / "site.toml").write_text(site_toml())
    port = free_port()
    cmd = [
        sys.executable, "-m", "companion.cli", "run", "--site", str(tmp_path / "site.toml"),
        "--robot", ROBOT, "--zenoh-mode", "client", "--connect", f"tcp/127.0.0.1:{port}",
    ]  # fmt: skip
    comp = Proc("companion", cmd, tmp_path)
    router: Any = None
    try:
        deadline = time.monotonic() + 30.0
        while "Zenoh: cannot open session" not in comp.output():
            assert comp.alive() and time.monotonic() < deadline, comp.output()
            time.sleep(0.1)
        time.sleep(2.0)
        assert comp.alive(), "the companion must wait for its router, not exit"
        conf = zenoh.Config()
        conf.insert_json5("mode", '"router"')
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        t_up = time.monotonic()
        router = zenoh.open(conf)
        # The companion subscribes to the edge's ranges once its session is open.
        pub = router.declare_publisher(keys.ranges(ROBOT))
        while not pub.matching_status.matching:
            assert time.monotonic() - t_up < 15.0, comp.output()
            time.sleep(0.05)
        print(f"\ncompanion subscribed {time.monotonic() - t_up:.2f} s after the late router")
        logged = comp.output().count("Zenoh: cannot open session")
        assert logged <= 2, "the retries are rate-limited, not one line per attempt"
        assert "Zenoh: session open after" in comp.output()
        assert comp.stop() == 0, comp.output()
    finally:
        comp.kill()
        if router is not None:
            router.close()
