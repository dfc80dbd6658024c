"""Capture files: host-stamp prefixes, binary detection, stamping of parsed events."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge.capture import CaptureChunk, is_binary, iter_capture, stamp_events
from edge.errors import SourceError
from edge.protocols import Frame, ParseErrorEvent, get_parser

NS = 1_000_000_000


def _write(tmp_path: Path, data: bytes, name: str = "cap.log") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_raw_lines_have_no_stamps_and_keep_their_bytes(tmp_path: Path) -> None:
    data = b"A,1.25\r\nB,2.50\n\nC,3.75"
    chunks = list(iter_capture(_write(tmp_path, data)))
    assert chunks == [
        CaptureChunk(None, b"A,1.25\r\n"),
        CaptureChunk(None, b"B,2.50\n"),
        CaptureChunk(None, b"\n"),
        CaptureChunk(None, b"C,3.75"),
    ]
    assert b"".join(c.data for c in chunks) == data


@pytest.mark.parametrize(
    ("line", "stamp", "data"),
    [
        (b"[21:48:26.677] a,1,2\r\n", (21 * 3600 + 48 * 60 + 26) * NS + 677_000_000, b"a,1,2\r\n"),
        (b"[00:00:01] x\n", 1 * NS, b"x\n"),
        (b"13:38:49.068 -> [TAG] A2 = 3.28 m\n", (13 * 3600 + 38 * 60 + 49) * NS + 68_000_000,
         b"[TAG] A2 = 3.28 m\n"),
        (b"1718000000.125 DIST,4\n", 1718000000 * NS + 125_000_000, b"DIST,4\n"),
        (b"[1718000000.5]\tA,1\n", 1718000000 * NS + 500_000_000, b"A,1\n"),
        (b"2024-06-10T06:13:20.125Z DIST\n", 1718000000 * NS + 125_000_000, b"DIST\n"),
        (b"2024-06-10 08:13:20.000123+02:00 A,1\n", 1718000000 * NS + 123_000, b"A,1\n"),
        (b"[2024-06-10T06:13:20] A,1\n", 1718000000 * NS, b"A,1\n"),
    ],
)
def test_accepted_prefixes(tmp_path: Path, line: bytes, stamp: int, data: bytes) -> None:
    (chunk,) = iter_capture(_write(tmp_path, line))
    assert chunk == CaptureChunk(stamp, data)


@pytest.mark.parametrize(
    "line",
    [b"DIST,4,AN0,022E,7.94\n", b"1782,1.23\n", b"[25:61:00.1] x\n", b"12:00:00 x\n",
     b"from: 1782\t Range: 1.23 m\n"],
)
def test_lines_that_are_not_prefixed_stay_whole(tmp_path: Path, line: bytes) -> None:
    (chunk,) = iter_capture(_write(tmp_path, line))
    assert chunk == CaptureChunk(None, line)


def test_lone_cr_ends_a_line(tmp_path: Path) -> None:
    data = b"[00:00:01] A,1\r[00:00:02] A,2\r\n[00:00:03] A,3\r"
    chunks = list(iter_capture(_write(tmp_path, data)))
    assert chunks == [
        CaptureChunk(NS, b"A,1\r"), CaptureChunk(2 * NS, b"A,2\r\n"), CaptureChunk(3 * NS, b"A,3\r")
    ]


def test_time_of_day_rolls_over_midnight(tmp_path: Path) -> None:
    data = b"[23:59:59.900] A,1\n[23:59:59.800] A,1\n[00:00:00.100] A,1\n"
    stamps = [c.stamp_ns for c in iter_capture(_write(tmp_path, data))]
    day = 86_400 * NS
    # A small step back stays a step back (the pipeline flags it); midnight adds a day.
    assert stamps == [day - 100_000_000, day - 200_000_000, day + 100_000_000]


def test_binary_capture_is_read_in_raw_chunks(tmp_path: Path) -> None:
    blob = bytes(range(256)) * 40
    chunks = list(iter_capture(_write(tmp_path, blob, "cap.bin")))
    assert all(c.stamp_ns is None for c in chunks)
    assert b"".join(c.data for c in chunks) == blob
    assert len(chunks) == 3
    assert is_binary(b"\x40\x01\x00\x41") and not is_binary(b"DIST,4\r\n") and not is_binary(b"")


def test_forced_mode(tmp_path: Path) -> None:
    p = _write(tmp_path, b"[00:00:01] A,1\n")
    (c,) = iter_capture(p, mode="binary")
    assert c == CaptureChunk(None, b"[00:00:01] A,1\n")


def test_very_long_line_is_split_and_continuation_is_not_a_prefix(tmp_path: Path) -> None:
    data = b"x" * 70000 + b"[00:00:01] A,1\n"
    chunks = list(iter_capture(_write(tmp_path, data)))
    assert len(chunks) == 2 and all(c.stamp_ns is None for c in chunks)
    assert b"".join(c.data for c in chunks) == data


def test_missing_file_is_a_source_error(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="cannot read capture"):
        list(iter_capture(tmp_path / "nope.log"))


def test_stamp_events_uses_prefix_stamps_else_the_nominal_rate() -> None:
    chunks = [
        CaptureChunk(None, b"A,1.0\n"),
        CaptureChunk(None, b"A,1.1\n"),
        CaptureChunk(None, b"not a range line at all\n"),
        CaptureChunk(5 * NS, b"A,1.2\n"),
        CaptureChunk(None, b"A,1.3\n"),
        CaptureChunk(None, b"A,1.4"),  # unterminated: comes out of flush()
    ]
    events = list(stamp_events(chunks, get_parser("csv"), rate_hz=20.0))
    frames = [(t, ev.ranges[0].range_m) for t, ev in events if isinstance(ev, Frame)]
    assert frames == [
        (0, 1.0), (50_000_000, 1.1), (5 * NS, 1.2), (5 * NS + 50_000_000, 1.3),
        (5 * NS + 100_000_000, 1.4),
    ]
    errors = [(t, ev) for t, ev in events if isinstance(ev, ParseErrorEvent)]
    assert len(errors) == 1 and errors[0][0] == 50_000_000
    with pytest.raises(ValueError, match="rate_hz"):
        list(stamp_events(chunks, get_parser("csv"), rate_hz=0.0))


def test_walker_streamlit_log(datasets: Path) -> None:
    chunks = list(iter_capture(datasets / "walker" / "streamlit.log"))
    stamped = [c for c in chunks if c.stamp_ns is not None]
    assert len(stamped) > 2000
    assert stamped[1].data.startswith(b"a,134159,15.69")
    stamps = [c.stamp_ns for c in stamped]
    assert stamps[0] == (21 * 3600 + 48 * 60 + 26) * NS + 677_000_000
    assert all(b >= a for a, b in itertools.pairwise(stamps))


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.binary(max_size=3000))
def test_any_bytes_read_without_raising(tmp_path: Path, data: bytes) -> None:
    p = _write(tmp_path, data, "fuzz.log")
    text = list(iter_capture(p, mode="text"))
    lines = [x for x in re.split(rb"(?<=\n)|(?<=\r)(?!\n)", data) if x]
    assert len(text) == len(lines)
    for chunk, line in zip(text, lines, strict=True):
        assert line.endswith(chunk.data)  # only a recognised prefix is ever removed
        assert (chunk.stamp_ns is None) == (chunk.data == line)
    binary = list(iter_capture(p, mode="binary"))
    assert b"".join(c.data for c in binary) == data
