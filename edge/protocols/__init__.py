"""Sans-I/O parsers for UWB tag serial output, one module per device family.

Registry (``get_parser(name)``; ``names()`` lists them):

==================  ==========================  =============================================
name                module                      device output
==================  ==========================  =============================================
``csv``             ``edge.protocols.csvline``  ``anchor_id,range_m[,rx_power_dbm]`` lines
``dw1000-ranging``  ``edge.protocols.dw1000``   arduino-dw1000 ``DW1000Ranging`` prints
``dwm1001-lec``     ``edge.protocols.dwm1001``  DWM1001 PANS shell ``lec`` (+ ``les``, ``lep``)
``dwm1001-tlv``     ``edge.protocols.dwm1001``  DWM1001 UART TLV answer to ``dwm_loc_get``
``linktrack``       ``edge.protocols.linktrack``  Nooploop NLink NodeFrame2/3, TagFrame0
==================  ==========================  =============================================

Every parser: ``feed(bytes)`` with any split returns ``Frame`` and
``ParseErrorEvent`` objects, never raises on bad input, and never buffers more
than ``max_buffer`` bytes (``buffered()``). ``flush()`` ends the stream.
Error reasons: ``garbage``, ``overflow``, ``bad_line``, ``bad_group``,
``bad_checksum``, ``device_error``, ``unsupported_frame`` (and ``internal``,
which would be a parser bug).
"""

from edge.protocols import csvline, dw1000, dwm1001, linktrack
from edge.protocols.base import (
    BinaryParser,
    Event,
    Frame,
    LineParser,
    ParseErrorEvent,
    Parser,
    Position,
    RawRange,
    get_parser,
    names,
    register,
)

__all__ = [
    "BinaryParser",
    "Event",
    "Frame",
    "LineParser",
    "ParseErrorEvent",
    "Parser",
    "Position",
    "RawRange",
    "csvline",
    "dw1000",
    "dwm1001",
    "get_parser",
    "linktrack",
    "names",
    "register",
]
