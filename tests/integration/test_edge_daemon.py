"""The real ``uwb-edge run`` process against the pty virtual tag, received over Zenoh on loopback.

With ``UWB_TEST_SERIAL_PORT=/dev/ttyACM0`` (a real DWM1001 tag with anchors in
range; optionally ``UWB_TEST_SITE`` naming a site whose anchors carry the tag's
device ids) the tests that do not need to pull a cable run against the real tag
instead of the virtual one.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from shared import keys
from shared.records import EdgeHealth, RangeUpdate, decode
from shared.zenoh_session import ZenohOptions, open_session
from tools.faults.procs import Proc, edge_cmd
from tools.virtual_tag import VirtualTag, site_toml

zenoh = pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(30)]

REAL_PORT = os.environ.get("UWB_TEST_SERIAL_PORT")
ROBOT = "itest"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Received:
    """A Zenoh subscriber on the robot's edge keys; it listens, the daemon connects to it.

    (Listening here, before the daemon starts, means the daemon's first
    connect succeeds: no dependence on Zenoh's connect-retry backoff.)
    """

    def __init__(self, port: int) -> None:
        self.session = open_session(
            ZenohOptions(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), scouting=False)
        )
        self.lock = threading.Lock()
        self.ranges: list[tuple[float, RangeUpdate]] = []
        self.health: list[EdgeHealth] = []
        self._subs = [
            self.session.declare_subscriber(keys.ranges(ROBOT), self._on_range),
            self.session.declare_subscriber(keys.health(ROBOT), self._on_health),
        ]

    def _on_range(self, sample: Any) -> None:
        rec = decode(sample.payload.to_bytes())
        assert isinstance(rec, RangeUpdate)
        with self.lock:
            self.ranges.append((time.monotonic(), rec))

    def _on_health(self, sample: Any) -> None:
        rec = decode(sample.payload.to_bytes())
        assert isinstance(rec, EdgeHealth)
        with self.lock:
            self.health.append(rec)

    def wait_started(self, timeout: float = 15.0) -> None:
        """Wait for the first record: process start-up is slow on a loaded machine."""
        self.wait_ranges(1, timeout)

    def wait_ranges(self, n: int, timeout: float, after: float = 0.0) -> list[RangeUpdate]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                got = [r for t, r in self.ranges if t >= after]
            if len(got) >= n:
                return got
            time.sleep(0.01)
        raise AssertionError(f"only {len(got)} of {n} range records within {timeout} s")

    def alive(self) -> bool:
        replies = self.session.liveliness().get(keys.edge_alive(ROBOT), timeout=1.0)
        return any(r.ok is not None for r in replies)

    def close(self) -> None:
        self.session.close()


class Daemon(Proc):
    """``uwb-edge run`` as a subprocess (the console script's module, same venv)."""

    def __init__(self, tmp: Path, source: str, port: int, env: dict[str, str] | None = None):
        # A real tag's anchors are unknown to the virtual site unless UWB_TEST_SITE
        # names one that maps them: they are then published flagged UNKNOWN_ANCHOR.
        site = tmp / "site.toml"
        site.write_text(site_toml())
        if REAL_PORT and os.environ.get("UWB_TEST_SITE"):
            site = Path(os.environ["UWB_TEST_SITE"])
        cmd = edge_cmd(site, source, ROBOT, [f"tcp/127.0.0.1:{port}"])
        super().__init__("daemon", cmd, tmp, env)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 8.0) -> int:
        return super().stop(sig, timeout)


@pytest.fixture
def tag(tmp_path: Path) -> Iterator[VirtualTag | None]:
    if REAL_PORT:
        yield None
        return
    with VirtualTag(tmp_path / "uwb0", rate_hz=10, mode="tlv", max_range_m=100.0) as t:
        yield t


def source_url(tag: VirtualTag | None) -> str:
    port = REAL_PORT if tag is None else str(tag.link)
    return f"serial://{port}?baud=115200&protocol=dwm1001-lec&listen_s=0.3"


@pytest.fixture
def running(tmp_path: Path, tag: VirtualTag | None) -> Iterator[tuple[Daemon, Received]]:
    port = free_port()
    rx = Received(port)
    daemon = Daemon(tmp_path, source_url(tag), port)
    try:
        yield daemon, rx
    finally:
        daemon.kill()
        rx.close()


def test_records_flow_and_health(running: tuple[Daemon, Received], tag: VirtualTag | None) -> None:
    daemon, rx = running
    rx.wait_started()
    updates = rx.wait_ranges(15, timeout=10.0)
    seqs = [u.seq for u in updates]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "no gaps on loopback"
    if tag is not None:
        assert [r.anchor for r in updates[-1].ranges] == ["B", "A", "C", "D"]
        assert all(r.raw_mm is not None and r.raw_mm > 0 for r in updates[-1].ranges)
    stamps = [u.stamp_ns for u in updates]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time_ns()) < 5e9
    deadline = time.monotonic() + 3.0
    while not rx.health and time.monotonic() < deadline:
        time.sleep(0.05)
    h = rx.health[-1]
    assert h.source_state == "open" and h.frames > 0 and h.queue_drops == 0
    assert rx.alive()
    assert daemon.stop() == 0, daemon.output()


@pytest.mark.skipif(bool(REAL_PORT), reason="needs the virtual tag to pull the cable")
def test_unplug_replug_recovers_within_2s(
    running: tuple[Daemon, Received], tag: VirtualTag | None
) -> None:
    assert tag is not None
    daemon, rx = running
    rx.wait_started()
    rx.wait_ranges(5, timeout=10.0)
    tag.unplug()
    time.sleep(1.0)
    assert daemon.proc.poll() is None, "daemon must survive the unplug"
    with rx.lock:
        lost_health = list(rx.health)
    t_replug = time.monotonic()
    tag.replug()  # comes back in TLV mode, like a power-cycled module
    after = rx.wait_ranges(3, timeout=2.0, after=t_replug)
    with rx.lock:
        first = min(t for t, _ in rx.ranges if t >= t_replug)
    assert first - t_replug < 2.0
    assert after[0].seq > 0
    assert any(h.source_state == "reopening" for h in lost_health), "loss reported in health"
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not (rx.health and rx.health[-1].reopen_count >= 1):
        time.sleep(0.05)
    assert rx.health[-1].reopen_count >= 1
    assert tag.commands.count("lec") == 2  # started once per power-up, never toggled off
    assert daemon.stop() == 0, daemon.output()


@pytest.mark.skipif(bool(REAL_PORT), reason="virtual tag boot state")
def test_already_streaming_tag_is_not_toggled(tmp_path: Path) -> None:
    port = free_port()
    with VirtualTag(tmp_path / "uwb0", rate_hz=10, mode="streaming") as vt:
        rx = Received(port)
        daemon = Daemon(tmp_path, source_url(vt), port)
        try:
            rx.wait_started()
            rx.wait_ranges(5, timeout=10.0)
            assert vt.commands == [] and vt.streaming
            assert daemon.stop() == 0
            assert "dwm1001 already-streaming" in daemon.output()
        finally:
            daemon.kill()
            rx.close()


def test_sigterm_exits_zero_and_notify_order(tmp_path: Path, tag: VirtualTag | None) -> None:
    sock_path = tmp_path / "notify.sock"
    port = free_port()
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(sock_path))
        sock.settimeout(0.2)
        rx = Received(port)
        daemon = Daemon(
            tmp_path,
            source_url(tag),
            port,
            env={"NOTIFY_SOCKET": str(sock_path), "WATCHDOG_USEC": "600000"},
        )
        messages: list[str] = []

        def drain(until: float) -> None:
            while time.monotonic() < until:
                with contextlib.suppress(TimeoutError):
                    messages.append(sock.recv(4096).decode())

        try:
            rx.wait_started()
            rx.wait_ranges(5, timeout=10.0)
            drain(time.monotonic() + 1.0)
            assert rx.alive()
            t0 = time.monotonic()
            rc = daemon.stop(signal.SIGTERM)
            assert time.monotonic() - t0 < 5.0
            assert rc == 0, daemon.output()
            drain(time.monotonic() + 0.3)
            time.sleep(0.5)
            assert not rx.alive(), "liveliness token released"
        finally:
            daemon.kill()
            rx.close()
    kinds = [m.splitlines()[0].split("=")[0] for m in messages]
    assert kinds[0] == "STATUS" and "READY" in kinds, messages
    ready = kinds.index("READY")
    # Before READY: status text and (the loop already making progress) pings.
    assert set(kinds[:ready]) <= {"STATUS", "WATCHDOG", "EXTEND_TIMEOUT_USEC"}, messages
    assert "WATCHDOG" in kinds[ready:], "watchdog pinged while streaming"
    assert kinds[-1] == "STOPPING" and kinds.count("STOPPING") == 1, messages
    assert "stopping: SIGTERM" in messages[-1]


@pytest.mark.skipif(bool(REAL_PORT), reason="virtual tag is enough")
def test_wedged_loop_stops_watchdog_pings(tmp_path: Path, tag: VirtualTag | None) -> None:
    sock_path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(sock_path))
        sock.settimeout(0.05)
        daemon = Daemon(
            tmp_path,
            source_url(tag),
            free_port(),
            env={
                "NOTIFY_SOCKET": str(sock_path),
                "WATCHDOG_USEC": "300000",
                "UWB_EDGE_TEST_WEDGE_AFTER_S": "1.5",
            },
        )
        pings: list[float] = []
        wedged_seen: float | None = None
        t_end = time.monotonic() + 15.0
        try:
            while time.monotonic() < t_end:
                try:
                    if sock.recv(4096) == b"WATCHDOG=1":
                        pings.append(time.monotonic())
                except TimeoutError:
                    pass
                if wedged_seen is None and "blocking the event loop" in daemon.output():
                    wedged_seen = time.monotonic()
                    t_end = wedged_seen + 1.5  # five watchdog periods
            assert daemon.proc.poll() is None  # alive but stuck: only the watchdog can tell
        finally:
            daemon.kill()
    assert wedged_seen is not None, "wedge hook did not fire"
    before = [t for t in pings if t < wedged_seen]
    after = [t for t in pings if t > wedged_seen + 0.05]
    assert len(before) >= 2, "pinged while making progress"
    assert after == [], "no ping once the loop is blocked"


def test_replay_source_through_the_real_process(tmp_path: Path) -> None:
    """``replay://`` reproduces a recorded run over Zenoh, then the process exits 0."""
    from tools.virtual_tag import DEFAULT_ANCHORS, format_lec

    cap = tmp_path / "field.log"
    # A 1 s lead-in after the first line gives the subscription time to reach
    # the freshly connected daemon; then 29 lines 20 ms apart.
    t = [0.0] + [1.0 + 0.02 * i for i in range(1, 30)]
    cap.write_bytes(
        b"".join(
            f"{1_718_000_000 + t[i]:.3f} ".encode()
            + format_lec([(a, 5.0 + 0.01 * i + k) for k, a in enumerate(DEFAULT_ANCHORS)])
            for i in range(30)
        )
    )
    port = free_port()
    rx = Received(port)
    daemon = Daemon(tmp_path, f"replay://{cap}?speed=1&stamp=capture", port)
    try:
        assert daemon.proc.wait(15) == 0, daemon.output()
        got = rx.wait_ranges(29, timeout=2.0)
    finally:
        daemon.kill()
        rx.close()
    seqs = [u.seq for u in got]
    assert seqs == list(range(seqs[0], 30)) and seqs[0] <= 1
    assert got[-1].stamp_ns == 1_718_000_001_580_000_000  # the recorded time base
    assert got[-1].ranges[0].raw_mm == 5290


@pytest.mark.skipif(bool(REAL_PORT), reason="the virtual tag speaks TLV")
def test_daemon_polls_a_tag_in_tlv_mode(tmp_path: Path) -> None:
    """``protocol=dwm1001-tlv``: the daemon polls the (silent) TLV-mode tag and publishes."""
    port = free_port()
    rx = Received(port)
    with VirtualTag(tmp_path / "uwb0", rate_hz=10, mode="tlv", max_range_m=100.0) as tag:
        daemon = Daemon(tmp_path, f"serial://{tag.link}?protocol=dwm1001-tlv", port)
        try:
            updates = rx.wait_ranges(15, timeout=15.0)
            assert sorted(r.anchor for r in updates[-1].ranges) == ["A", "B", "C", "D"]
            seqs = [u.seq for u in updates]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
            assert tag.polls >= 15 and tag.mode == "tlv"
            assert daemon.stop() == 0, daemon.output()
        finally:
            daemon.kill()
            rx.close()
