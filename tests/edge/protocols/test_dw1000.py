import math

from edge.protocols import Frame, ParseErrorEvent, RawRange, get_parser
from tools.fuzz import corpus


def _feed(data: bytes) -> list[Frame | ParseErrorEvent]:
    p = get_parser("dw1000-ranging")
    return p.feed(data) + p.flush()


def test_range_line() -> None:
    assert _feed(corpus.DW1000_RANGE) == [
        Frame("dw1000-ranging", (RawRange("1782", 1.23, rx_power_dbm=-78.45),))
    ]


def test_status_lines_are_not_errors() -> None:
    assert _feed(corpus.DW1000_ADDED + corpus.DW1000_DELETED + corpus.DW1000_BANNER) == []
    assert _feed(b"blink; 1 device added ! ->  short:7D00\r\nDW1000-arduino\r\n") == []


def test_tag_form_with_ide_monitor_prefix() -> None:
    assert _feed(corpus.DW1000_TAG_MONITOR) == [Frame("dw1000-ranging", (RawRange("A2", 3.28),))]


def test_monitor_prefix_on_range_line() -> None:
    (f,) = _feed(b"13:38:49.068 -> " + corpus.DW1000_RANGE)
    assert isinstance(f, Frame) and f.ranges[0] == RawRange("1782", 1.23, rx_power_dbm=-78.45)


def test_garbage_range_passed_through() -> None:
    (f,) = _feed(corpus.DW1000_GARBAGE_RANGE)
    assert isinstance(f, Frame) and f.ranges[0].range_m == -4500.0
    (g,) = _feed(b"from: 1782\t Range: 300.00 m\t RX power: -90.00 dBm\n")
    assert isinstance(g, Frame) and g.ranges[0].range_m == 300.0


def test_nan_and_ovf_passed_through() -> None:
    (f,) = _feed(b"from: 1782\t Range: nan m\t RX power: ovf dBm\n")
    assert isinstance(f, Frame)
    assert math.isnan(f.ranges[0].range_m)
    assert f.ranges[0].rx_power_dbm is not None and math.isnan(f.ranges[0].rx_power_dbm)


def test_decimal_address_and_no_rx_power() -> None:
    (f,) = _feed(b"from: 6018\t Range: 0.87 m\n")
    assert isinstance(f, Frame) and f.ranges == (RawRange("6018", 0.87),)


def test_lowercase_hex_address() -> None:
    (f,) = _feed(b"from: 7d00\t Range: 2.50 m\t RX power: -80.00 dBm\n")
    assert isinstance(f, Frame) and f.ranges[0].anchor == "7D00"


def test_merged_truncated_line() -> None:
    (f,) = _feed(b"from: 17from: 1782\t Range: 1.23 m\t RX power: -78.45 dBm\n")
    assert isinstance(f, Frame) and f.ranges[0].range_m == 1.23


def test_unknown_line_is_bad_line() -> None:
    (e,) = _feed(b"Range: m\n")
    assert isinstance(e, ParseErrorEvent) and e.reason == "bad_line"


def test_unicode_digits_rejected() -> None:
    (e,) = _feed("from: 1782\t Range: ٣.٢٣ m\n".encode())
    assert isinstance(e, ParseErrorEvent) and e.reason == "bad_line"
