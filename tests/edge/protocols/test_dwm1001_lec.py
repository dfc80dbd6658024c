from edge.protocols import Frame, ParseErrorEvent, Position, RawRange, get_parser
from tools.fuzz import corpus


def _feed(data: bytes) -> list[Frame | ParseErrorEvent]:
    p = get_parser("dwm1001-lec")
    return p.feed(data) + p.flush()


def _frames(data: bytes) -> list[Frame]:
    return [e for e in _feed(data) if isinstance(e, Frame)]


def test_real_lec_line_4_anchors_with_pos() -> None:
    (f,) = _frames(corpus.LEC_4)
    assert f.protocol == "dwm1001-lec"
    assert f.ranges == (
        RawRange("022E", 3.44),
        RawRange("9280", 5.68),
        RawRange("DCAE", 7.76),
        RawRange("5431", 8.73),
    )
    assert f.position == Position(6.95, 5.37, -1.97, 52)
    assert f.dropped_groups == 0


def test_real_lec_line_3_anchors() -> None:
    (f,) = _frames(corpus.LEC_3)
    assert [r.anchor for r in f.ranges] == ["2F2F", "2ED0", "2BA2"]
    assert [r.range_m for r in f.ranges] == [2.20, 2.23, 3.13]
    assert f.position == Position(1.76, 1.59, 0.51, 40)


def test_negative_coordinates_and_no_pos() -> None:
    (f,) = _frames(corpus.LEC_NEGATIVE)
    assert [r.anchor for r in f.ranges] == ["2F2F", "2C9D"]
    assert f.ranges[1].range_m == 2.23
    assert f.position is None


def test_lowercase_ids_upper_cased() -> None:
    (f,) = _frames(b"DIST,1,AN0,dcae,0.00,8.03,0.00,7.76\n")
    assert f.ranges == (RawRange("DCAE", 7.76),)


def test_corrupt_group_dropped_rest_survives() -> None:
    events = _feed(corpus.LEC_CORRUPT)
    (f,) = [e for e in events if isinstance(e, Frame)]
    errors = [e for e in events if isinstance(e, ParseErrorEvent)]
    assert [r.anchor for r in f.ranges] == ["022E", "9280", "15BA"]
    assert f.ranges[2].range_m == 0.0  # the whole duplicate group is kept; pipeline rejects 0 m
    assert f.dropped_groups == 1
    assert [e.reason for e in errors] == ["bad_group"]
    assert "AN3,15BA,0.00,0" in errors[0].detail


def test_corrupt_middle_group_binary_garbage() -> None:
    line = (
        b"DIST,3,AN0,2F2F,3.05,2.68,0.00,2.20,AN1,2E\xff\x00,3.02,0.00,0.00,2.23,"
        b"AN2,2BA2,0.00,0.00,0.00,3.13\n"
    )
    events = _feed(line)
    (f,) = [e for e in events if isinstance(e, Frame)]
    assert [r.anchor for r in f.ranges] == ["2F2F", "2BA2"]
    assert f.dropped_groups == 1
    assert sum(isinstance(e, ParseErrorEvent) and e.reason == "bad_group" for e in events) == 1


def test_truncated_line_counts_missing_groups() -> None:
    events = _feed(b"DIST,4,AN0,022E,7.94,8.03,0.00,3.44,AN1,9280,7.95,0.00,0.00,5.68\n")
    (f,) = [e for e in events if isinstance(e, Frame)]
    assert len(f.ranges) == 2 and f.dropped_groups == 2
    assert any(isinstance(e, ParseErrorEvent) and "announced 4" in e.detail for e in events)


def test_tag_stops_mid_line_flush() -> None:
    p = get_parser("dwm1001-lec")
    assert p.feed(corpus.LEC_4[:60]) == []
    events = p.flush()
    (f,) = [e for e in events if isinstance(e, Frame)]
    assert f.ranges == (RawRange("022E", 3.44),)
    assert f.dropped_groups == 3


def test_prompt_echo_and_empty_lines_skipped() -> None:
    assert _feed(b"dwm> lec\r\n\r\ndwm> \r\nlec\r\nles\n\n") == []


def test_prompt_mixed_into_first_line() -> None:
    events = _feed(b"dwm> lec" + corpus.LEC_3)
    assert len(events) == 1 and isinstance(events[0], Frame)


def test_truncated_previous_line_before_dist_reported() -> None:
    events = _feed(b"DIST,4,AN0,022E,7." + corpus.LEC_3)
    frames = [e for e in events if isinstance(e, Frame)]
    assert len(frames) == 1 and len(frames[0].ranges) == 3
    assert [e.reason for e in events if isinstance(e, ParseErrorEvent)] == ["garbage"]


def test_crlf_and_lf_same_frames() -> None:
    assert _frames(corpus.LEC_4) == _frames(corpus.LEC_4.replace(b"\r\n", b"\n"))


def test_les_line() -> None:
    (f,) = _frames(corpus.LES)
    assert [(r.anchor, r.range_m) for r in f.ranges] == [
        ("022E", 3.38),
        ("9280", 5.49),
        ("DCAE", 7.73),
        ("5431", 9.01),
    ]
    assert f.position == Position(6.97, 5.17, -1.77, 53)


def test_les_bad_group() -> None:
    events = _feed(b"022E[7.94,8.03,0.00]=3.38 9280[7.95,0.0 DCAE[0.00,8.03,0.00]=7.73\n")
    (f,) = [e for e in events if isinstance(e, Frame)]
    assert [r.anchor for r in f.ranges] == ["022E", "DCAE"]
    assert f.dropped_groups >= 1


def test_lep_lines() -> None:
    (f,) = _frames(corpus.LEP)
    assert f.ranges == () and f.position == Position(7.10, 5.24, -2.03, 53)
    (g,) = _frames(corpus.LEP_LISTENER)
    assert g.position == Position(1.23, 4.56, 7.89, 20)


def test_other_text_is_bad_line() -> None:
    events = _feed(b"DWM1001 TWR Real Time Location System\r\n")
    assert [e.reason for e in events if isinstance(e, ParseErrorEvent)] == ["bad_line"]


def test_dist_zero_anchors() -> None:
    (f,) = _frames(b"DIST,0\n")
    assert f.ranges == () and f.dropped_groups == 0


def test_unicode_digits_are_not_numbers() -> None:
    events = _feed("DIST,²,AN0,022E,٣.٠٠,8.03,0.00,3.44,AN1,9280,7.95,0.00,0.00,5.68\n".encode())
    (f,) = [e for e in events if isinstance(e, Frame)]
    assert f.ranges == (RawRange("9280", 5.68),) and f.dropped_groups == 1


def test_odd_unicode_whitespace_line() -> None:
    assert _feed("\x1c\x1d\u2028\n".encode()) == []
    assert _feed(b"dwm>\x0b\n") == []


def test_integer_mm_variant() -> None:
    (f,) = _feed(corpus.LEC_MM)
    assert isinstance(f, Frame)
    assert f.ranges[0] == RawRange("C584", 1.176, quality=100)
    assert [r.anchor for r in f.ranges] == ["C584", "9280", "DCAE", "5431"]
    assert f.position == Position(0.502, 0.827, 0.803, 58)
    assert f.dropped_groups == 0


def test_integer_mm_variant_bad_group() -> None:
    events = _feed(
        b"DIST,2;[AN0,C584,160,0,-1510]=[1176,100];[AN1,92\xff0,0,0]=[5;POS=[1,2,3,4];\n"
    )
    (f,) = [e for e in events if isinstance(e, Frame)]
    assert f.ranges == (RawRange("C584", 1.176, quality=100),) and f.dropped_groups == 1
