"""``BlockingSender``: order, a bounded buffer while ``put`` blocks, a daemon that keeps reading."""

import asyncio
import threading
import time
from pathlib import Path

import pytest

from edge.daemon import EdgeDaemon
from edge.sender import BlockingSender
from edge.sources import create_source
from shared.config import parse_site
from shared.records import decode_range_update
from tools.virtual_tag import VirtualTag, site_toml

SITE = parse_site(site_toml())


class Link:
    """A ``put`` that blocks while the link is ``stalled`` (a congested Zenoh queue)."""

    def __init__(self) -> None:
        self.open = threading.Event()
        self.open.set()
        self.got: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.open.wait()
        self.got.append(data)


def _until(pred: object, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():  # type: ignore[operator]
            return True
        time.sleep(0.005)
    return False


def test_every_record_leaves_in_order() -> None:
    link = Link()
    s = BlockingSender(link.put, capacity=500)
    for i in range(500):
        s.submit(i.to_bytes(2, "big"))
    assert s.drain(5.0)
    assert [int.from_bytes(b, "big") for b in link.got] == list(range(500))
    assert (s.sent, s.dropped, s.errors) == (500, 0, 0)


def test_a_blocked_put_never_blocks_submit_and_the_buffer_keeps_the_newest() -> None:
    link = Link()
    s = BlockingSender(link.put, capacity=50)
    link.open.clear()  # the link stalls
    s.submit(b"first")  # taken by the thread, which now blocks in put
    assert _until(lambda: len(s) == 0)
    t0 = time.monotonic()
    for i in range(200):
        s.submit(i.to_bytes(2, "big"))
    assert time.monotonic() - t0 < 0.5, "submit waited for the blocked put"
    assert len(s) == 50 and s.dropped == 150 and s.backlog_max == 50
    time.sleep(0.1)
    link.open.set()  # the link drains
    assert s.drain(5.0)
    assert link.got[0] == b"first"
    assert [int.from_bytes(b, "big") for b in link.got[1:]] == list(range(150, 200))
    assert s.put_max_s >= 0.1


def test_drain_gives_up_on_a_dead_link_and_errors_are_counted() -> None:
    link = Link()
    link.open.clear()
    s = BlockingSender(link.put, capacity=10)
    s.submit(b"x")
    t0 = time.monotonic()
    assert not s.drain(0.2)
    assert time.monotonic() - t0 < 1.0
    s.submit(b"late")  # after drain: refused and counted, never queued
    assert s.dropped == 1

    def bad(data: bytes) -> None:
        raise RuntimeError("session closed")

    s2 = BlockingSender(bad, capacity=10)
    for _ in range(3):
        s2.submit(b"y")
    assert s2.drain(2.0)
    assert s2.errors == 3 and "session closed" in s2.last_error
    with pytest.raises(ValueError, match="capacity"):
        BlockingSender(bad, capacity=0)


class SenderPublisher:
    """The daemon's publisher contract with ranges through a ``BlockingSender`` (as Zenoh's)."""

    def __init__(self, link: Link, capacity: int) -> None:
        self.sender = BlockingSender(link.put, capacity)

    @property
    def drops(self) -> int:
        return self.sender.dropped

    def put_range(self, data: bytes) -> None:
        self.sender.submit(data)

    def put_health(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        self.sender.drain(2.0)

    def connected(self) -> bool:
        return True


@pytest.mark.timeout(30)
@pytest.mark.parametrize("capacity", [2000, 20])
def test_the_serial_read_goes_on_while_the_link_blocks(tmp_path: Path, capacity: int) -> None:
    """1 s of stalled link: the tag is still read; a big buffer loses nothing, a small counts."""
    link = Link()
    pub = SenderPublisher(link, capacity)

    async def main(tag: VirtualTag) -> tuple[EdgeDaemon, int, int]:
        src = create_source(f"serial://{tag.link}?listen_s=0.05")
        daemon = EdgeDaemon(SITE, src, lambda: pub)
        task = asyncio.create_task(daemon.run())
        while len(link.got) < 5:
            await asyncio.sleep(0.01)
        link.open.clear()
        await asyncio.sleep(0.1)
        frames0, progress0 = daemon.frames, daemon.progress
        await asyncio.sleep(1.0)
        read, ticks = daemon.frames - frames0, daemon.progress - progress0
        link.open.set()
        await asyncio.sleep(0.3)
        daemon.request_stop("test")
        assert await asyncio.wait_for(task, 6.0) == 0
        return daemon, read, ticks

    with VirtualTag(tmp_path / "uwb0", rate_hz=100, mode="streaming", max_range_m=100.0) as tag:
        daemon, read, ticks = asyncio.run(main(tag))
    assert read >= 50, f"only {read} frames read in 1 s of blocked link"
    assert ticks >= 50, "the event loop stalled"
    seqs = [decode_range_update(b).seq for b in link.got]
    assert seqs == sorted(seqs)
    if capacity == 2000:
        assert seqs == list(range(len(seqs))) and daemon.drops == 0
        assert len(seqs) == daemon.frames
    else:
        assert daemon.drops == pub.sender.dropped > 0
        assert len(seqs) + daemon.drops == daemon.frames
