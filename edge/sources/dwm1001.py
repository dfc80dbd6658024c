r"""Bring a DWM1001 (PANS firmware) to ``lec`` CSV streaming without ever toggling it off.

The module boots in binary TLV API mode, where it sends nothing unsolicited.
Two Enters (``\r\r``) switch it to the text shell, which answers with the
``dwm> `` prompt; ``lec`` then starts one ``DIST,...`` CSV line per update. In
the shell ``lec`` is a *toggle*: sending it to a device that is already
streaming (left in shell mode by a previous run, or streaming since a daemon
restart without a device reset) switches the stream OFF.

How an already-streaming device is detected: before sending a single byte,
the source LISTENS for ``listen_s`` (default 0.5 s, i.e. five updates at the
normal 10 Hz). If the marker ``DIST,`` appears in what arrives, the device is
streaming and nothing is sent at all. Only if the window passes without a
``DIST,`` (silence: TLV mode or an idle shell; or other bytes: a prompt, a
banner, TLV responses to someone else's request) does it send ``\r``, pause
0.1 s, ``\r``, wait for ``dwm> `` (a ``DIST,`` seen meanwhile also ends the
bring-up without sending ``lec``), and only then send ``lec\r`` and wait for
the first ``DIST,`` line. Bytes before that first ``DIST,`` (echo, prompt,
banner) are not handed to the parser.

Limitation: a tag whose stationary detection has slowed it to ~0.1 Hz looks
silent for the window and gets ``lec`` sent, which stops it. The daemon's
silence timeout (``idle_s``) then reopens and this logic starts it again, so
the fault heals; disable stationary detection on robot tags anyway (the
device notes say so) or raise ``listen_s``.

This module is I/O-agnostic: it drives a ``BringUpIO`` (write bytes, await
the next stamped chunk with a timeout), so it is tested with a fake device
as well as with the pty virtual tag.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from typing import NamedTuple, Protocol

from edge.errors import SourceError
from edge.sources.base import Chunk

DIST_MARKER = b"DIST,"
PROMPT = b"dwm> "


class BringUpIO(Protocol):
    """What the bring-up needs from an open port."""

    def write(self, data: bytes) -> None:
        """Send bytes to the device."""

    async def next_chunk(self, timeout: float) -> Chunk | None:
        """The next chunk read, or None if none arrived within ``timeout`` s."""


class BringUpResult(NamedTuple):
    r"""Outcome of a bring-up.

    Attributes:
        how: ``already-streaming`` (nothing sent), ``started-from-prompt``
            (``\r\r`` then ``lec``), ``streaming-after-enter`` (a ``DIST,`` arrived
            after ``\r\r``, ``lec`` not sent).
        chunks: Chunks to hand to the parser, starting at the first ``DIST,``.
        sent: Everything written to the device, in order.
    """

    how: str
    chunks: list[Chunk]
    sent: list[bytes]


def from_marker(chunks: Sequence[Chunk], marker: bytes) -> list[Chunk] | None:
    """The chunks from the first occurrence of ``marker`` on (first one trimmed), or None.

    The marker may straddle chunk boundaries.
    """
    idx = b"".join(c.data for c in chunks).find(marker)
    return None if idx < 0 else _after(chunks, idx)


async def _collect_until(
    io: BringUpIO, chunks: list[Chunk], markers: tuple[bytes, ...], window_s: float, since: int
) -> bytes | None:
    """Read into ``chunks`` until a marker appears at/after byte ``since`` or time runs out."""
    deadline = time.monotonic() + window_s
    while True:
        joined = b"".join(c.data for c in chunks)[since:]
        for m in markers:
            if m in joined:
                return m
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        chunk = await io.next_chunk(left)
        if chunk is not None:
            chunks.append(chunk)


async def bring_up_lec(
    io: BringUpIO,
    listen_s: float = 0.5,
    prompt_s: float = 1.5,
    start_s: float = 2.0,
    enter_gap_s: float = 0.1,
) -> BringUpResult:
    r"""Get a DWM1001 streaming ``lec`` lines, sending nothing if it already streams.

    Args:
        io: The open port.
        listen_s: Silent listening window before anything is sent.
        prompt_s: How long to wait for ``dwm> `` after ``\r\r``.
        start_s: How long to wait for the first ``DIST,`` after ``lec``.
        enter_gap_s: Pause between the two Enters.

    Raises:
        SourceError: no prompt (not a DWM1001, wrong baud) or no lines after ``lec``.
    """
    chunks: list[Chunk] = []
    sent: list[bytes] = []

    def send(data: bytes) -> None:
        io.write(data)
        sent.append(data)

    if await _collect_until(io, chunks, (DIST_MARKER,), listen_s, 0) is not None:
        out = from_marker(chunks, DIST_MARKER)
        assert out is not None
        return BringUpResult("already-streaming", out, sent)

    mark = sum(len(c.data) for c in chunks)
    send(b"\r")
    await asyncio.sleep(enter_gap_s)
    send(b"\r")
    found = await _collect_until(io, chunks, (DIST_MARKER, PROMPT), prompt_s, mark)
    if found == DIST_MARKER:
        out = from_marker(chunks, DIST_MARKER)
        assert out is not None
        return BringUpResult("streaming-after-enter", out, sent)
    if found is None:
        got = b"".join(c.data for c in chunks)[mark:]
        raise SourceError(
            f"DWM1001 bring-up: no {PROMPT!r} prompt within {prompt_s} s after \\r\\r "
            f"(got {got[-40:]!r}): not a DWM1001 PANS device, wrong baud, or busy"
        )

    mark = sum(len(c.data) for c in chunks)
    send(b"lec\r")
    if await _collect_until(io, chunks, (DIST_MARKER,), start_s, mark) is None:
        got = b"".join(c.data for c in chunks)[mark:]
        raise SourceError(
            f"DWM1001 bring-up: 'lec' sent but no DIST line within {start_s} s "
            f"(got {got[-40:]!r}): is this node a tag with anchors in range?"
        )
    # Only the part after the lec command: the earlier bytes are prompt/echo.
    tail = from_marker(_after(chunks, mark), DIST_MARKER)
    assert tail is not None
    return BringUpResult("started-from-prompt", tail, sent)


def _after(chunks: Sequence[Chunk], offset: int) -> list[Chunk]:
    """The chunks with the first ``offset`` bytes removed."""
    out: list[Chunk] = []
    pos = 0
    for c in chunks:
        end = pos + len(c.data)
        if end > offset:
            start = max(0, offset - pos)
            out.append(Chunk(c.stamp_ns, c.data[start:]) if start else c)
        pos = end
    return out
