import asyncio
import time
from pathlib import Path

import pytest

from edge.errors import SourceError
from edge.sources import Chunk, SourceExhausted, create_source


def _capture(path: Path, gaps_s: list[float]) -> Path:
    t = 1_718_000_000.0
    lines = []
    for i, gap in enumerate(gaps_s):
        t += gap
        lines.append(f"{t:.3f} DIST,1,AN0,022E,0.00,0.00,0.00,{1 + i:.2f}\r\n".encode())
    path.write_bytes(b"".join(lines))
    return path


async def _all(url: str) -> tuple[list[Chunk], list[float]]:
    src = create_source(url)
    await src.open()
    chunks, arrivals = [], []
    async for c in src:
        chunks.append(c)
        arrivals.append(time.monotonic())
    await src.close()
    return chunks, arrivals


def test_recorded_timing_and_speed(tmp_path: Path) -> None:
    cap = _capture(tmp_path / "c.log", [0.0, 0.2, 0.2, 0.4])
    chunks, arr = asyncio.run(_all(f"replay://{cap}?speed=1"))
    assert [c.data.split(b",")[-1] for c in chunks] == [b"1.00\r\n", b"2.00\r\n", b"3.00\r\n",
                                                         b"4.00\r\n"]
    assert 0.78 <= arr[-1] - arr[0] <= 0.95  # never early; late only by scheduling
    # host stamps by default, spaced like the recording
    assert 0.78 <= (chunks[-1].stamp_ns - chunks[0].stamp_ns) / 1e9 <= 0.95
    _, arr4 = asyncio.run(_all(f"replay://{cap}?speed=4"))
    assert 0.19 <= arr4[-1] - arr4[0] <= 0.35


def test_capture_stamps_kept(tmp_path: Path) -> None:
    cap = _capture(tmp_path / "c.log", [0.0, 0.1, 0.1])
    chunks, _ = asyncio.run(_all(f"replay://{cap}?speed=0&stamp=capture"))
    assert [c.stamp_ns - chunks[0].stamp_ns for c in chunks] == [0, 100_000_000, 200_000_000]
    assert chunks[0].stamp_ns == 1_718_000_000_000_000_000


def test_unstamped_lines_use_rate(tmp_path: Path) -> None:
    cap = tmp_path / "raw.log"
    cap.write_bytes(b"DIST,1,AN0,022E,0,0,0,1.00\r\n" * 3)
    _, arr = asyncio.run(_all(f"replay://{cap}?rate_hz=20"))
    assert 0.095 <= arr[-1] - arr[0] <= 0.25


def test_end_and_missing_file(tmp_path: Path) -> None:
    async def main() -> None:
        src = create_source(f"replay://{_capture(tmp_path / 'c.log', [0.0])}?speed=0")
        await src.open()
        await src.read()
        with pytest.raises(SourceExhausted):
            await src.read()
        missing = create_source(f"replay://{tmp_path / 'nope.log'}")
        with pytest.raises(SourceError, match="not found"):
            await missing.open()

    asyncio.run(main())
