from edge.protocols import Frame, ParseErrorEvent, RawRange, get_parser
from tools.fuzz import corpus


def _feed(data: bytes) -> list[Frame | ParseErrorEvent]:
    p = get_parser("csv")
    return p.feed(data) + p.flush()


def test_lines_header_and_comments() -> None:
    data = corpus.CSV_HEADER + b"# site test\n" + b"".join(corpus.CSV_LINES)
    assert _feed(data) == [
        Frame("csv", (RawRange("B", 3.25, rx_power_dbm=-80.1),)),
        Frame("csv", (RawRange("2F2F", 2.20),)),
        Frame("csv", (RawRange("A", 12.5),)),
    ]


def test_spaces_and_empty_rx() -> None:
    assert _feed(b" B , 3.25 , \n") == [Frame("csv", (RawRange("B", 3.25),))]


def test_bad_lines() -> None:
    for line in [b"B\n", b"B,abc\n", b"B,1.0,x\n", b"B,1,2,3\n", b",1.0\n", b"\xff\xfe,1.0\n"]:
        (e,) = _feed(line)
        assert isinstance(e, ParseErrorEvent) and e.reason == "bad_line", line


def test_negative_range_passed_through() -> None:
    (f,) = _feed(b"C,-0.5\n")
    assert isinstance(f, Frame) and f.ranges[0].range_m == -0.5
