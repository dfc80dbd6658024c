import pytest

from edge.protocols import Frame, ParseErrorEvent, Position, RawRange, get_parser
from edge.protocols.linktrack import checksum
from tools.fuzz import corpus


def _feed(data: bytes) -> list[Frame | ParseErrorEvent]:
    p = get_parser("linktrack")
    return p.feed(data) + p.flush()


def test_real_nodeframe1_checksum_and_length() -> None:
    frame = corpus.NODEFRAME1_FIXTURE
    assert len(frame) == frame[2] | frame[3] << 8 == 68
    assert checksum(frame[:-1]) == frame[-1] == 0x8E
    (e,) = _feed(frame)
    assert isinstance(e, ParseErrorEvent) and e.reason == "unsupported_frame"
    assert "NodeFrame1" in e.detail


def test_nodeframe2() -> None:
    (f,) = _feed(corpus.NODE_FRAME2_4)
    assert isinstance(f, Frame)
    assert f.ranges == (
        RawRange("A0", 3.44, rx_power_dbm=-75.0, fp_power_dbm=-80.0),
        RawRange("A1", 5.68, rx_power_dbm=-79.0, fp_power_dbm=-85.0),
        RawRange("A2", 7.76, rx_power_dbm=-82.0, fp_power_dbm=-90.0),
        RawRange("A3", -0.025, rx_power_dbm=-85.0, fp_power_dbm=-95.0),
    )
    assert f.position == Position(6.95, 5.37, -1.97)


def test_nodeframe2_layout_offsets() -> None:
    frame = corpus.NODE_FRAME2_4
    assert len(frame) == 119 + 4 * 13 + 1
    assert frame[118] == 4  # valid_node_count ends the fixed part
    assert int.from_bytes(frame[119 + 2 : 119 + 5], "little", signed=True) == 3440


def test_nodeframe3() -> None:
    (f,) = _feed(corpus.NODE_FRAME3_2)
    assert isinstance(f, Frame)
    assert [(r.anchor, r.range_m) for r in f.ranges] == [("A0", 12.345), ("A7", 0.8)]
    assert f.position is None


def test_tagframe0_skips_zero_distances() -> None:
    (f,) = _feed(corpus.TAG_FRAME0)
    assert isinstance(f, Frame)
    assert f.ranges == (RawRange("A0", 3.44), RawRange("A1", 5.68), RawRange("A3", 8.73))
    assert f.position == Position(1.59, 1.65, 1.27)


def test_tag_role_node_ids() -> None:
    frame = corpus.node_frame2(0, [(2, 5, 1000, 0, 0), (3, 1, 2000, 0, 0)])
    (f,) = _feed(frame)
    assert isinstance(f, Frame) and [r.anchor for r in f.ranges] == ["T5", "R3-1"]


@pytest.mark.parametrize("index", [5, 60, 130, -2])
def test_bad_checksum_then_resync(index: int) -> None:
    bad = bytearray(corpus.NODE_FRAME2_4)
    bad[index] ^= 0x01
    events = _feed(bytes(bad) + corpus.TAG_FRAME0)
    assert next(e.reason for e in events if isinstance(e, ParseErrorEvent)) == "bad_checksum"
    assert [e for e in events if isinstance(e, Frame)] == _feed(corpus.TAG_FRAME0)


def test_truncated_frame_then_full_frame() -> None:
    for cut in range(1, len(corpus.NODE_FRAME2_4)):
        events = _feed(corpus.NODE_FRAME2_4[:cut] + corpus.NODE_FRAME3_2)
        assert [e for e in events if isinstance(e, Frame)] == _feed(corpus.NODE_FRAME3_2), cut


def test_oversized_length_field_is_not_waited_for() -> None:
    # 0xffff cannot fit in max_buffer: the header is garbage at once, not awaited.
    p = get_parser("linktrack")
    events = p.feed(b"\x55\x04\xff\xff" + corpus.TAG_FRAME0)
    assert [e for e in events if isinstance(e, Frame)] == _feed(corpus.TAG_FRAME0)
    assert [e.reason for e in events if isinstance(e, ParseErrorEvent)] == ["garbage"]
    assert p.buffered() == 0


def test_frame_larger_than_max_buffer_is_skipped() -> None:
    p = get_parser("linktrack", max_buffer=150)
    events = p.feed(corpus.NODE_FRAME2_4) + p.flush()
    assert not [e for e in events if isinstance(e, Frame)]
    assert p.buffered() == 0
