"""Sans-I/O parsers for UWB tag serial output, one module per device family."""

from edge.protocols.base import (
    Event,
    Frame,
    ParseErrorEvent,
    Parser,
    Position,
    RawRange,
    get_parser,
    names,
    register,
)

__all__ = [
    "Event",
    "Frame",
    "ParseErrorEvent",
    "Parser",
    "Position",
    "RawRange",
    "get_parser",
    "names",
    "register",
]
