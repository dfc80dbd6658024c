"""Read capture files of tag output, with optional host stamps, for replay and debugging.

A capture is either **text** (the device's lines, one per line, each optionally
prefixed by the host time it was received) or **binary** (TLV, LinkTrack; read
as raw chunks without stamps). The kind is detected from the first 4 KiB: NUL
bytes or more than 10 % non-text bytes mean binary.

Accepted host-stamp prefixes of a text line (the prefix is removed, the rest of
the line, newline included, is the device data):

=====================================  =========================================
form                                   example
=====================================  =========================================
``[HH:MM:SS(.f)] ``                    ``[21:48:26.677] a,134159,15.69,...``
                                       (walker ``streamlit.log``, CoolTerm)
``HH:MM:SS(.f) -> ``                   ``13:38:49.068 -> from: 1782 ...``
                                       (Arduino IDE serial monitor)
``<UNIX seconds(.f)> ``                ``1718000000.125 DIST,4,AN0,...``
                                       (9-11 integer digits; also in ``[...]``)
``<ISO-8601> ``                        ``2024-06-10T06:13:20.125Z DIST,...``
                                       (``T`` or one space between date and
                                       time; optional ``Z``/``±HH:MM``, naive is
                                       UTC; also in ``[...]``)
=====================================  =========================================

Lines end at LF, CRLF or a lone CR. Time-of-day stamps (the first two forms)
carry no date: they are taken as nanoseconds since 1970-01-01 00:00 UTC, and a
jump back by more than 12 h is a midnight rollover (one day is added), so a
capture across midnight stays monotonic. Smaller steps back are kept as they are
(the pipeline flags them ``TIME_BACKWARDS``). Lines without a prefix (blank
lines, banners) get no stamp.
"""

from __future__ import annotations

import datetime as _dt
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Final, Literal

import msgspec

from edge.errors import SourceError
from edge.protocols.base import Event, Frame, Parser

_SNIFF_BYTES: Final = 4096
_BINARY_CHUNK: Final = 4096
_MAX_LINE: Final = 65536
_DAY_NS: Final = 86_400 * 1_000_000_000
_HALF_DAY_NS: Final = _DAY_NS // 2

_TOD = r"(?P<h>\d{1,2}):(?P<m>\d{2}):(?P<s>\d{2})(?:[.,](?P<f>\d{1,9}))?"
_UNIX = r"(?P<us>\d{9,11})(?:\.(?P<uf>\d{1,9}))?"
_ISO = (
    r"(?P<iso>\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}:\d{2}(?:[.,]\d{1,9})?"
    r"(?:Z|[+-]\d{2}:?\d{2})?)"
)
_PREFIX: Final = re.compile(
    rb"(?:\[(?:" + _TOD.encode() + rb"|" + _UNIX.encode() + rb"|" + _ISO.encode() + rb")\][ \t]?"
    rb"|" + _TOD.replace("?P<", "?P<a").encode() + rb" -> "
    rb"|(?:" + _UNIX.replace("?P<", "?P<b").encode() + rb"|"
    + _ISO.replace("?P<", "?P<b").encode() + rb")[ \t])"
)


_LONE_CR: Final = re.compile(rb"(?<=\r)(?!\n)")


class CaptureChunk(msgspec.Struct, frozen=True):
    """One piece of a capture.

    Attributes:
        stamp_ns: Host stamp from the line's prefix (ns), or None.
        data: The device bytes: a text line without its prefix, newline included,
            or a binary chunk.
    """

    stamp_ns: int | None
    data: bytes


def _frac_ns(frac: bytes | None) -> int:
    if not frac:
        return 0
    return int(frac[:9].ljust(9, b"0"))


def _iso_ns(text: bytes) -> int:
    s = text.decode("ascii").replace(",", ".")
    frac_ns = 0
    m = re.search(r"\.(\d+)", s)
    if m:
        frac_ns = _frac_ns(m.group(1).encode())
        s = s[: m.start()] + s[m.end() :]
    when = _dt.datetime.fromisoformat(s.replace("Z", "+00:00"))
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    return round(when.timestamp()) * 1_000_000_000 + frac_ns


class _Stamper:
    """Parses line prefixes; keeps the day count for time-of-day rollover."""

    def __init__(self) -> None:
        self._day = 0
        self._last_tod: int | None = None

    def split(self, line: bytes) -> tuple[int | None, bytes]:
        m = _PREFIX.match(line)
        if m is None:
            return None, line
        g = m.groupdict()
        try:
            stamp = self._stamp(g)
        except (ValueError, OverflowError):
            # Looks like a stamp but is not a valid time (e.g. 25:61:00): keep the
            # whole line as data rather than guess.
            return None, line
        return stamp, line[m.end() :]

    def _stamp(self, g: dict[str, bytes | None]) -> int:
        for p in ("", "a"):
            h = g.get(p + "h")
            if h is not None:
                mi, se = g[p + "m"], g[p + "s"]
                assert mi is not None and se is not None
                hh, mm, ss = int(h), int(mi), int(se)
                if hh > 23 or mm > 59 or ss > 60:
                    raise ValueError("not a time of day")
                tod = ((hh * 60 + mm) * 60 + ss) * 1_000_000_000 + _frac_ns(g[p + "f"])
                if self._last_tod is not None and tod < self._last_tod - _HALF_DAY_NS:
                    self._day += 1
                self._last_tod = tod
                return self._day * _DAY_NS + tod
        for p in ("", "b"):
            us = g.get(p + "us")
            if us is not None:
                return int(us) * 1_000_000_000 + _frac_ns(g[p + "uf"])
            iso = g.get(p + "iso")
            if iso is not None:
                return _iso_ns(iso)
        raise ValueError("no stamp group matched")  # pragma: no cover - regex guarantees one


def is_binary(sample: bytes) -> bool:
    """Whether a capture's first bytes look binary (NUL, or > 10 % non-text bytes)."""
    if not sample:
        return False
    if b"\x00" in sample:
        return True
    text = sum(1 for b in sample if b in (9, 10, 13) or 32 <= b < 127)
    return (len(sample) - text) > 0.1 * len(sample)


def iter_capture(
    path: Path, mode: Literal["auto", "text", "binary"] = "auto"
) -> Iterator[CaptureChunk]:
    """The chunks of a capture file, in order.

    Args:
        path: The capture file.
        mode: ``auto`` detects text vs binary; ``text`` / ``binary`` force it.

    Yields:
        One ``CaptureChunk`` per text line (stamp from its prefix, if any), or
        4 KiB binary chunks without stamps.

    Raises:
        SourceError: the file cannot be opened or read.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(_SNIFF_BYTES)
            binary = is_binary(head) if mode == "auto" else mode == "binary"
            f.seek(0)
            if binary:
                while chunk := f.read(_BINARY_CHUNK):
                    yield CaptureChunk(None, chunk)
                return
            stamper = _Stamper()
            continuation = False
            while block := f.readline(_MAX_LINE):
                # A lone CR also ends a line (CR-only firmware and terminals), as in
                # the parsers; CRLF stays one line ending.
                lines = _LONE_CR.split(block) if b"\r" in block else [block]
                for line in lines:
                    if not line:
                        continue
                    if continuation:
                        # The rest of an over-long line: never a prefix to parse.
                        yield CaptureChunk(None, line)
                    else:
                        stamp, data = stamper.split(line)
                        yield CaptureChunk(stamp, data)
                    continuation = not line.endswith((b"\n", b"\r"))
    except OSError as err:
        raise SourceError(f"{path}: cannot read capture: {err.strerror or err}") from err


def stamp_events(
    chunks: Iterable[CaptureChunk], parser: Parser, rate_hz: float = 10.0
) -> Iterator[tuple[int, Event]]:
    """Feed chunks to a parser and stamp each event.

    A frame from a stamped chunk gets that chunk's stamp. A frame from an
    unstamped chunk gets the previous frame's stamp plus the nominal period
    ``1 / rate_hz`` (the first one 0), which is how captures without host stamps
    (and binary captures) replay at the device's rate. Parse errors carry the
    stamp of the last frame (0 before any). The parser is flushed at the end.

    Args:
        chunks: Capture chunks, e.g. from ``iter_capture``.
        parser: A fresh parser for the capture's protocol.
        rate_hz: Nominal device rate for unstamped frames (> 0).

    Yields:
        ``(stamp_ns, event)`` in order.
    """
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    period = round(1e9 / rate_hz)
    last: int | None = None

    def stamp(chunk_stamp: int | None) -> int:
        nonlocal last
        if chunk_stamp is None:
            chunk_stamp = 0 if last is None else last + period
        last = chunk_stamp
        return chunk_stamp

    for chunk in chunks:
        for ev in parser.feed(chunk.data):
            if isinstance(ev, Frame):
                yield stamp(chunk.stamp_ns), ev
            else:
                yield (0 if last is None else last), ev
    for ev in parser.flush():
        if isinstance(ev, Frame):
            yield stamp(None), ev
        else:
            yield (0 if last is None else last), ev
