"""The serial source on the pty virtual tag (and on a real tag when UWB_TEST_SERIAL_PORT is set)."""

import asyncio
import os
import time
from pathlib import Path

import pytest

from edge.errors import SourceError
from edge.sources import SourceLost, create_source
from tools.virtual_tag import VirtualTag

REAL_PORT = os.environ.get("UWB_TEST_SERIAL_PORT")


def test_reads_stamped_lines(tmp_path: Path) -> None:
    async def main(link: Path) -> None:
        src = create_source(f"serial://{link}")
        await src.open()
        try:
            before = time.time_ns()
            data = b""
            stamps = []
            while data.count(b"\r\n") < 3:
                chunk = await src.read()
                stamps.append(chunk.stamp_ns)
                data += chunk.data
            assert all(abs(s - before) < 2e9 for s in stamps)
            assert stamps == sorted(stamps)
            assert data.startswith(b"DIST,")
        finally:
            await src.close()

    with VirtualTag(tmp_path / "uwb0", rate_hz=50, mode="streaming"):
        asyncio.run(main(tmp_path / "uwb0"))


def test_unplug_raises_lost_and_replug_reopens(tmp_path: Path) -> None:
    async def main(tag: VirtualTag) -> None:
        src = create_source(f"serial://{tag.link}?listen_s=0.2")
        await src.open()
        await src.read()
        tag.unplug()
        with pytest.raises(SourceLost):
            while True:
                await asyncio.wait_for(src.read(), 2.0)
        await src.close()
        with pytest.raises(SourceError, match="cannot open serial port"):
            await src.open()
        tag.replug()
        await src.open()
        assert (await src.read()).data.startswith(b"DIST,")
        await src.close()

    with VirtualTag(tmp_path / "uwb0", rate_hz=20, mode="tlv") as tag:
        asyncio.run(main(tag))
        assert tag.plug_count == 2


def test_silence_is_a_loss(tmp_path: Path) -> None:
    async def main(link: Path) -> None:
        src = create_source(f"serial://{link}?init=none&idle_s=0.2")
        await src.open()
        with pytest.raises(SourceLost, match="no data"):
            await src.read()
        await src.close()

    with VirtualTag(tmp_path / "uwb0", rate_hz=0, mode="tlv"):
        asyncio.run(main(tmp_path / "uwb0"))


def test_slow_consumer_drops_oldest(tmp_path: Path) -> None:
    async def main(link: Path) -> int:
        src = create_source(f"serial://{link}?init=none&queue=2")
        await src.open()
        await asyncio.sleep(0.5)  # the reader keeps reading; nobody consumes
        first = await src.read()
        await src.close()
        assert first.data
        return src.drops

    with VirtualTag(tmp_path / "uwb0", rate_hz=100, mode="streaming"):
        assert asyncio.run(main(tmp_path / "uwb0")) > 0


@pytest.mark.skipif(not REAL_PORT, reason="set UWB_TEST_SERIAL_PORT to a real DWM1001 tag port")
def test_real_tag_streams() -> None:
    async def main() -> None:
        src = create_source(f"serial://{REAL_PORT}?baud=115200&listen_s=1.0")
        await src.open()
        try:
            data = b""
            while data.count(b"\n") < 3:
                data += (await asyncio.wait_for(src.read(), 5.0)).data
            assert b"DIST," in data
        finally:
            await src.close()

    asyncio.run(main())
