"""The daemon in-process: replay source, a list publisher, queue accounting."""

import asyncio
import itertools
import time
from pathlib import Path

from edge.daemon import EdgeDaemon
from edge.protocols import Frame, RawRange
from edge.sources import create_source
from shared.config import parse_site
from shared.records import decode_health, decode_range_update
from tools.virtual_tag import DEFAULT_ANCHORS, format_lec, site_toml

SITE = parse_site(site_toml())


class ListPublisher:
    def __init__(self) -> None:
        self.ranges: list[bytes] = []
        self.health: list[bytes] = []
        self.closed = False

    def put_range(self, data: bytes) -> None:
        self.ranges.append(data)

    def put_health(self, data: bytes) -> None:
        self.health.append(data)

    def close(self) -> None:
        self.closed = True

    def connected(self) -> bool:
        return True


def _capture(path: Path, n: int, garbage_every: int = 0) -> Path:
    t0 = 1_718_000_000.0
    lines = []
    for i in range(n):
        line = format_lec([(a, 5.0 + 0.01 * i + k) for k, a in enumerate(DEFAULT_ANCHORS)])
        lines.append(f"{t0 + 0.1 * i:.3f} ".encode() + line)
        if garbage_every and i % garbage_every == 0:
            lines.append(f"{t0 + 0.1 * i + 0.05:.3f} ".encode() + b"DIST,4,AN0,zz\xff\r\n")
    path.write_bytes(b"".join(lines))
    return path


def test_replay_end_to_end_exits_zero(tmp_path: Path) -> None:
    cap = _capture(tmp_path / "cap.log", 30, garbage_every=10)
    pub = ListPublisher()
    src = create_source(f"replay://{cap}?speed=0&stamp=capture")
    daemon = EdgeDaemon(SITE, src, lambda: pub, health_period_s=0.05)
    assert asyncio.run(daemon.run()) == 0
    assert pub.closed
    assert "source finished" in daemon.stop_reason
    updates = [decode_range_update(b) for b in pub.ranges]
    assert [u.seq for u in updates] == list(range(30))
    assert [r.anchor for r in updates[0].ranges] == ["B", "A", "C", "D"]
    # stamp=capture keeps the recorded time base
    assert updates[1].stamp_ns - updates[0].stamp_ns == 100_000_000
    assert daemon.parse_errors >= 3
    assert pub.health, "at least one health record"
    h = decode_health(pub.health[-1])
    assert h.frames == 33 and h.parse_errors == daemon.parse_errors  # 3 all-bad frames
    assert h.source_state == "closed" and h.last_range_seq == 29
    assert [a.anchor for a in h.anchors] == ["B", "A", "C", "D"]


def test_record_queue_drops_oldest_and_counts(tmp_path: Path) -> None:
    src = create_source(f"replay://{tmp_path / 'none.log'}")
    daemon = EdgeDaemon(SITE, src, ListPublisher, queue_size=2)
    frames = [
        Frame("dwm1001-lec", (RawRange("022E", 5.0 + 0.01 * i),)) for i in range(5)
    ]
    daemon._handle(1_000_000_000, frames)
    assert daemon.queue.drops == 3
    assert len(daemon.queue) == 2
    # the newest survive
    assert [daemon.queue.get_nowait().seq for _ in range(2)] == [3, 4]  # type: ignore[union-attr]
    assert daemon.health().queue_drops == 3


def test_missing_replay_file_is_an_error_not_retried(tmp_path: Path) -> None:
    pub = ListPublisher()
    src = create_source(f"replay://{tmp_path / 'missing.log'}")
    daemon = EdgeDaemon(SITE, src, lambda: pub, backoff_max_s=0.05)

    async def main() -> int:
        async with asyncio.timeout(5):
            return await daemon.run()

    assert asyncio.run(main()) == 1
    assert daemon.source_state == "error" and "not found" in daemon.last_error
    assert "source cannot work" in daemon.stop_reason
    assert pub.closed and pub.ranges == []


def test_garbage_on_the_wire_is_counted_not_fatal(tmp_path: Path) -> None:
    from tools.virtual_tag import VirtualTag

    pub = ListPublisher()

    async def main(tag: VirtualTag) -> None:
        src = create_source(f"serial://{tag.link}?listen_s=0.2")
        daemon = EdgeDaemon(SITE, src, lambda: pub, health_period_s=0.1)
        task = asyncio.create_task(daemon.run())
        while len(pub.ranges) < 3:
            await asyncio.sleep(0.02)
        for junk in (b"\x00\xff\xfe" * 50 + b"\r\n", b"DIST,4,AN0,\r\n", b"\xaa" * 5000):
            tag.write_raw(junk)
        n = len(pub.ranges)
        while len(pub.ranges) < n + 5:
            await asyncio.sleep(0.02)
        assert daemon.parse_errors >= 2
        assert daemon.source_state == "open"
        daemon.request_stop("test")
        assert await task == 0

    with VirtualTag(tmp_path / "uwb0", rate_hz=50, mode="streaming", max_range_m=100.0) as tag:
        asyncio.run(asyncio.wait_for(main(tag), 15))
    seqs = [decode_range_update(b).seq for b in pub.ranges]
    assert seqs == list(range(len(seqs)))


def test_device_reset_without_unplug_heals_via_silence_timeout(tmp_path: Path) -> None:
    """A DWM1001 that resets (TLV mode, silent) while USB stays up is brought up again."""
    from tools.virtual_tag import VirtualTag

    pub = ListPublisher()

    async def wait_for_records(n: int, daemon: EdgeDaemon, tag: VirtualTag) -> None:
        deadline = time.monotonic() + 8.0
        while len(pub.ranges) < n:
            assert time.monotonic() < deadline, (
                f"{len(pub.ranges)}/{n} records; daemon {daemon.source_state} "
                f"{daemon.last_error!r}; tag {tag.mode} {tag.commands}"
            )
            await asyncio.sleep(0.02)

    async def main(tag: VirtualTag) -> EdgeDaemon:
        src = create_source(f"serial://{tag.link}?listen_s=0.2&idle_s=0.5")
        daemon = EdgeDaemon(SITE, src, lambda: pub, backoff_initial_s=0.05)
        task = asyncio.create_task(daemon.run())
        try:
            await wait_for_records(3, daemon, tag)
            tag.reset()
            await wait_for_records(len(pub.ranges) + 3, daemon, tag)  # streaming again
        finally:
            daemon.request_stop("test")
            assert await asyncio.wait_for(task, 6.0) == 0
        return daemon

    with VirtualTag(tmp_path / "uwb0", rate_hz=50, mode="tlv", max_range_m=100.0) as tag:
        daemon = asyncio.run(main(tag))
        assert tag.commands.count("lec") == 2 and tag.plug_count == 1
    assert daemon.reopen_count == 1


def test_stop_while_data_streams_never_hangs(tmp_path: Path) -> None:
    """Regression: a stop racing with arriving data must not be lost (wait_for in 3.11)."""
    from tools.virtual_tag import VirtualTag

    async def once(tag: VirtualTag) -> float:
        pub = ListPublisher()
        src = create_source(f"serial://{tag.link}?listen_s=0.05")
        daemon = EdgeDaemon(SITE, src, lambda: pub)
        task = asyncio.create_task(daemon.run())
        while len(pub.ranges) < 2:
            await asyncio.sleep(0.005)
        t0 = time.monotonic()
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 5.0) == 0
        return time.monotonic() - t0

    with VirtualTag(tmp_path / "uwb0", rate_hz=200, mode="streaming", max_range_m=100.0) as tag:
        for _ in range(5):
            assert asyncio.run(once(tag)) < 2.0


def test_missing_serial_device_is_reported_every_period(tmp_path: Path, caplog: object) -> None:
    import logging

    import pytest

    assert isinstance(caplog, pytest.LogCaptureFixture)
    caplog.set_level(logging.WARNING, logger="uwb-edge")
    dev = tmp_path / "ttyNOPE"
    src = create_source(f"serial://{dev}?protocol=dwm1001-lec")
    daemon = EdgeDaemon(SITE, src, ListPublisher, backoff_max_s=0.1, log_every_s=0.5)

    async def main() -> int:
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(1.8)
        daemon.request_stop("test")
        return await task

    assert asyncio.run(main()) == 0
    msgs = [r.getMessage() for r in caplog.records if str(dev) in r.getMessage()]
    assert len(msgs) >= 3, msgs  # at start, then every 0.5 s: never silent
    assert "No such file or directory" in msgs[0]
    assert "attempts" in msgs[-1]


def test_unreachable_network_is_waited_out_and_counted(tmp_path: Path) -> None:
    from shared.errors import ConfigError

    src = create_source(f"serial://{tmp_path / 'none'}")  # never opens; only the network matters
    attempts: list[float] = []
    pub = ListPublisher()

    def factory() -> ListPublisher:
        attempts.append(time.monotonic())
        if len(attempts) < 4:
            raise ConfigError("cannot open Zenoh session: Unable to connect")
        return pub

    daemon = EdgeDaemon(SITE, src, factory, net_backoff_initial_s=0.05, net_backoff_max_s=0.2)
    frames = [Frame("dwm1001-lec", (RawRange("022E", 5.0),))]

    async def main() -> int:
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(0.02)
        daemon._handle(1_000_000_000, frames)  # read while no session: unsent
        await asyncio.sleep(0.6)
        daemon.request_stop("test")
        return await task

    assert asyncio.run(main()) == 0
    gaps = [b - a for a, b in itertools.pairwise(attempts)]
    assert len(attempts) == 4 and gaps[-1] >= 0.19  # 0.05, 0.1, 0.2 (capped)
    assert daemon.unsent == 1 and daemon.network == "up" and pub.closed


def test_a_dead_peer_link_warns_and_counts_unsent(
    tmp_path: Path, caplog: object, monkeypatch: object
) -> None:
    import logging

    import pytest

    import edge.daemon as daemon_mod

    assert isinstance(caplog, pytest.LogCaptureFixture)
    assert isinstance(monkeypatch, pytest.MonkeyPatch)
    monkeypatch.setattr(daemon_mod, "LINK_GRACE_S", 0.2)
    monkeypatch.setattr(daemon_mod, "LINK_CHECK_S", 0.1)
    caplog.set_level(logging.WARNING, logger="uwb-edge")

    class DeadLink(ListPublisher):
        def connected(self) -> bool:
            return False  # the session opened, but no peer ever linked

    pub = DeadLink()
    src = create_source(f"serial://{tmp_path / 'none'}")
    daemon = EdgeDaemon(SITE, src, lambda: pub)
    frames = [Frame("dwm1001-lec", (RawRange("022E", 5.0),))]

    async def main() -> int:
        task = asyncio.create_task(daemon.run())
        await asyncio.sleep(0.6)
        daemon._handle(1_000_000_000, frames)
        daemon.request_stop("test")
        return await task

    assert asyncio.run(main()) == 0
    assert daemon.network == "down" and not daemon.ready
    assert daemon.unsent == 1 and daemon.published == 0
    assert any("no router or peer linked" in r.getMessage() for r in caplog.records)
