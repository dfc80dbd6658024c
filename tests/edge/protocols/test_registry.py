import pytest

from edge.errors import ProtocolError
from edge.protocols import Frame, ParseErrorEvent, get_parser, names
from edge.protocols.base import LineParser, normalise_anchor_id, parse_number


def test_registry_names() -> None:
    assert names() == ["csv", "dw1000-ranging", "dwm1001-lec", "dwm1001-tlv", "linktrack"]
    for name in names():
        parser = get_parser(name)
        assert parser.name == name
        assert parser.buffered() == 0


def test_unknown_protocol_lists_known_names() -> None:
    with pytest.raises(ProtocolError, match=r"unknown protocol 'nope'.*dwm1001-lec"):
        get_parser("nope")


def test_max_buffer_kwarg() -> None:
    assert get_parser("csv", max_buffer=100).max_buffer == 100


@pytest.mark.parametrize(
    ("text", "value"),
    [("1.23", 1.23), ("-4500.00", -4500.0), ("+2", 2.0), (".5", 0.5), ("1e3", 1000.0)],
)
def test_parse_number(text: str, value: float) -> None:
    assert parse_number(text) == value


@pytest.mark.parametrize("text", ["", "1_0", "infinity", "1.2.3", "0x10", "abc", "1,2"])
def test_parse_number_rejects(text: str) -> None:
    assert parse_number(text) is None


def test_parse_number_special() -> None:
    nan = parse_number("nan")
    assert nan is not None and nan != nan
    ovf = parse_number("ovf")
    assert ovf is not None and ovf != ovf
    assert parse_number("-inf") == float("-inf")


def test_normalise_anchor_id() -> None:
    assert normalise_anchor_id("0x2f2f") == "2F2F"
    assert normalise_anchor_id(" dcae ") == "DCAE"
    assert normalise_anchor_id("anchor-1") == "anchor-1"


class _Echo(LineParser):
    name = "test-echo"

    def parse_line(self, text: str, raw: bytes) -> list[Frame | ParseErrorEvent]:
        return [ParseErrorEvent("bad_line", raw, text)]


def test_line_parser_overflow_is_split_independent() -> None:
    long_line = b"x" * 150 + b"\n"
    stream = b"a\r\n" + long_line + b"b\n"
    whole = _Echo(max_buffer=100).feed(stream)
    p = _Echo(max_buffer=100)
    split = [e for i in range(len(stream)) for e in p.feed(stream[i : i + 1])]
    assert whole == split
    assert [e.reason for e in whole if isinstance(e, ParseErrorEvent)] == [
        "bad_line",
        "overflow",
        "bad_line",
    ]
    assert whole[0].detail == "a" and whole[2].detail == "b"  # type: ignore[union-attr]
    assert p.buffered() == 0


def test_line_parser_exactly_max_buffer_is_kept() -> None:
    p = _Echo(max_buffer=10)
    ev = p.feed(b"0123456789\n")
    assert [e.detail for e in ev] == ["0123456789"]  # type: ignore[union-attr]


def test_line_parser_flush_parses_unterminated_line() -> None:
    p = _Echo()
    assert p.feed(b"tail") == []
    assert p.buffered() == 4
    assert [e.detail for e in p.flush()] == ["tail"]  # type: ignore[union-attr]
    assert p.buffered() == 0


def test_line_parser_cr_only_and_crlf_and_lf() -> None:
    for stream in (b"a\rb\r", b"a\r\nb\r\n", b"a\nb\n", b"a\n\r\nb\r"):
        p = _Echo()
        assert [e.detail for e in p.feed(stream)] == ["a", "b"]  # type: ignore[union-attr]
