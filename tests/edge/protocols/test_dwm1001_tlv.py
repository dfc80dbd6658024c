from edge.protocols import Frame, ParseErrorEvent, Position, RawRange, get_parser
from tools.fuzz import corpus


def _feed(data: bytes) -> list[Frame | ParseErrorEvent]:
    p = get_parser("dwm1001-tlv")
    return p.feed(data) + p.flush()


def test_spec_vector() -> None:
    assert _feed(corpus.TLV_SPEC_VECTOR) == [
        Frame(
            "dwm1001-tlv",
            (RawRange("2F2F", 2.210, quality=100), RawRange("2C9D", 2.390, quality=100)),
            Position(1.590, 1.650, 1.270, 44),
        )
    ]


def test_negative_fields_signed() -> None:
    (f,) = _feed(corpus.TLV_NEGATIVE)
    assert isinstance(f, Frame)
    assert f.position == Position(-1.5, 2.3, -0.02, 61)
    assert f.ranges == (RawRange("022E", 3.44, quality=100), RawRange("DCAE", -0.12, quality=5))


def test_anchor_list_form() -> None:
    (f,) = _feed(corpus.TLV_ANCHOR)
    assert isinstance(f, Frame)
    assert f.ranges == (RawRange("DECA0000000A2F2F", 5.12, quality=100),)
    assert f.position == Position(7.94, 8.03, 0.0, 100)


def test_empty_anchor_list() -> None:
    (f,) = _feed(corpus.TLV_NO_ANCHORS)
    assert isinstance(f, Frame) and f.ranges == () and f.position == Position(0.1, 0.2, 0.3, 10)


def test_device_error_code() -> None:
    events = _feed(b"\x40\x01\x04" + corpus.TLV_SPEC_VECTOR)
    assert isinstance(events[0], ParseErrorEvent) and events[0].reason == "device_error"
    assert "busy" in events[0].detail
    assert isinstance(events[1], Frame) and len(events) == 2


def test_ack_skipped() -> None:
    assert _feed(b"\x40\x01\x00" + corpus.TLV_SPEC_VECTOR)[0] == _feed(corpus.TLV_SPEC_VECTOR)[0]


def test_position_only_answer_followed_by_next() -> None:
    pos_only = corpus.TLV_SPEC_VECTOR[:18]
    events = _feed(pos_only + corpus.TLV_SPEC_VECTOR)
    assert [type(e) for e in events] == [Frame, Frame]
    assert events[0] == Frame("dwm1001-tlv", (), Position(1.59, 1.65, 1.27, 44))


def test_resync_after_garbage() -> None:
    events = _feed(b"\x00\x40\xff\x40\x01\x09garbage" + corpus.TLV_SPEC_VECTOR + b"\x12\x34")
    frames = [e for e in events if isinstance(e, Frame)]
    assert frames == [e for e in _feed(corpus.TLV_SPEC_VECTOR) if isinstance(e, Frame)]
    assert all(e.reason == "garbage" for e in events if isinstance(e, ParseErrorEvent))


def test_truncated_answer_then_full_answer() -> None:
    # A tag that stopped mid-answer: the next answer must not be swallowed. The one
    # cut that is truly ambiguous (the truncated answer's last byte would be the
    # next answer's 0x40, a valid qf) is documented and excluded.
    for cut in range(3, len(corpus.TLV_SPEC_VECTOR) - 1):
        events = _feed(corpus.TLV_SPEC_VECTOR[:cut] + corpus.TLV_NEGATIVE)
        frames = [e for e in events if isinstance(e, Frame)]
        assert frames[-1] == _feed(corpus.TLV_NEGATIVE)[0], cut


def test_inconsistent_list_length_rejected() -> None:
    bad = bytearray(corpus.TLV_SPEC_VECTOR)
    bad[19] = 0x28  # len no longer 1 + 2 * 20
    assert not [e for e in _feed(bytes(bad)) if isinstance(e, Frame) and e.ranges]


def test_buffer_bounded_on_garbage() -> None:
    p = get_parser("dwm1001-tlv")
    for _ in range(100):
        p.feed(b"\x40" * 97 + b"\x01")
        assert p.buffered() <= p.max_buffer
