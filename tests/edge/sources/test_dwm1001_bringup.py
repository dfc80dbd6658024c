"""Bring-up logic against a scripted fake device and against the pty virtual tag."""

import asyncio
import collections
import time
from pathlib import Path

import pytest

from edge.errors import SourceError
from edge.sources import Chunk, create_source
from edge.sources.dwm1001 import bring_up_lec, from_marker
from edge.sources.serial import SerialSource
from tools.virtual_tag import VirtualTag

LINE = b"DIST,1,AN0,022E,1.00,2.00,0.00,3.44\r\n"


class FakeDevice:
    """Answers writes with scripted replies; optionally streams from the start."""

    def __init__(self, streaming: bool, replies: dict[bytes, bytes]) -> None:
        self.streaming = streaming
        self.replies = replies
        self.sent: list[bytes] = []
        self.pending: collections.deque[bytes] = collections.deque()

    def write(self, data: bytes) -> None:
        self.sent.append(data)
        reply = self.replies.get(data)
        if reply:
            self.pending.append(reply)
        if data == b"lec\r":
            self.streaming = not self.streaming

    async def next_chunk(self, timeout: float) -> Chunk | None:
        if self.pending:
            return Chunk(time.time_ns(), self.pending.popleft())
        if self.streaming:
            await asyncio.sleep(min(timeout, 0.02))
            return Chunk(time.time_ns(), LINE)
        await asyncio.sleep(timeout)
        return None


def test_streaming_device_gets_nothing_sent() -> None:
    dev = FakeDevice(streaming=True, replies={})
    res = asyncio.run(bring_up_lec(dev, listen_s=0.2))
    assert res.how == "already-streaming"
    assert dev.sent == [] and res.sent == []
    assert res.chunks[0].data.startswith(b"DIST,")


def test_silent_device_gets_enter_enter_then_lec() -> None:
    dev = FakeDevice(
        streaming=False,
        replies={b"\r": b"\r\ndwm> ", b"lec\r": b"lec\r\n" + LINE},
    )
    res = asyncio.run(bring_up_lec(dev, listen_s=0.05, enter_gap_s=0.01))
    assert res.how == "started-from-prompt"
    assert dev.sent == [b"\r", b"\r", b"lec\r"]
    # The echo and prompt before the first DIST are not handed on.
    assert res.chunks[0].data == LINE


def test_no_prompt_is_a_clear_error() -> None:
    dev = FakeDevice(streaming=False, replies={b"\r": b"\x40\x01\x01"})
    with pytest.raises(SourceError, match="no b'dwm> ' prompt"):
        asyncio.run(bring_up_lec(dev, listen_s=0.05, prompt_s=0.1, enter_gap_s=0.01))
    assert b"lec\r" not in dev.sent


def test_lec_without_lines_is_a_clear_error() -> None:
    class Mute(FakeDevice):  # answers the prompt, echoes lec, never streams
        def write(self, data: bytes) -> None:
            self.sent.append(data)
            self.pending.append(self.replies[data])

    dev = Mute(streaming=False, replies={b"\r": b"\r\ndwm> ", b"lec\r": b"lec\r\n"})
    with pytest.raises(SourceError, match="no DIST line"):
        asyncio.run(bring_up_lec(dev, listen_s=0.05, start_s=0.1, enter_gap_s=0.01))


def test_from_marker_across_chunks() -> None:
    chunks = [Chunk(1, b"xxDI"), Chunk(2, b"ST,1,"), Chunk(3, b"rest")]
    assert from_marker(chunks, b"DIST,") == [Chunk(1, b"DI"), Chunk(2, b"ST,1,"), Chunk(3, b"rest")]
    assert from_marker(chunks[2:], b"DIST,") is None


@pytest.mark.parametrize(
    ("mode", "how", "commands"),
    [
        ("tlv", "started-from-prompt", ["lec"]),
        ("shell", "started-from-prompt", ["", "", "lec"]),
        ("streaming", "already-streaming", []),
    ],
)
def test_virtual_tag_every_boot_state(
    tmp_path: Path, mode: str, how: str, commands: list[str]
) -> None:
    async def main(tag: VirtualTag) -> None:
        src = create_source(f"serial://{tag.link}?listen_s=0.3")
        assert isinstance(src, SerialSource)
        await src.open()
        try:
            assert src.detail == f"dwm1001 {how}"
            chunk = await src.read()
            assert chunk.data.startswith(b"DIST,")
        finally:
            await src.close()

    with VirtualTag(tmp_path / "uwb0", rate_hz=20, mode=mode) as tag:
        asyncio.run(main(tag))
        assert tag.commands == commands
        assert tag.streaming  # never toggled off
