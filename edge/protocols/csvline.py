"""Parser for plain ``anchor_id,range_m[,rx_power_dbm]`` lines printed by custom firmware.

One range per line. A header line (a non-numeric range column such as
``anchor_id,range_m``) and comment lines starting with ``#`` are skipped; blank
fields around commas are tolerated. Hex anchor ids are normalised upper-case.
"""

from __future__ import annotations

import re

from edge.protocols.base import (
    Event,
    Frame,
    LineParser,
    ParseErrorEvent,
    RawRange,
    normalise_anchor_id,
    parse_number,
    register,
    sample,
)

_ID = re.compile(r"[A-Za-z0-9_.:-]{1,32}", re.ASCII)
_HEADER_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_ ()\[\]/.-]*", re.ASCII)
_HEADER_HINT = re.compile(r"anchor|range|dist|rssi|power|\bid\b", re.IGNORECASE | re.ASCII)


@register
class CsvParser(LineParser):
    """``anchor_id,range_m[,rx_power_dbm]`` lines."""

    name = "csv"

    def parse_line(self, text: str, raw: bytes) -> list[Event]:
        """Events for one line: a one-range frame, nothing, or a ``bad_line`` event."""
        if text.startswith("#"):
            return []
        fields = [f.strip() for f in text.split(",")]
        if len(fields) in (2, 3):
            if (
                all(_HEADER_WORD.fullmatch(f) for f in fields)
                and _HEADER_HINT.search(fields[1])
                and parse_number(fields[1]) is None
            ):
                return []  # a header such as "anchor_id,range_m,rx_power_dbm"
            range_m = parse_number(fields[1])
            rx = parse_number(fields[2]) if len(fields) == 3 and fields[2] else None
            rx_ok = len(fields) == 2 or not fields[2] or rx is not None
            if _ID.fullmatch(fields[0]) and range_m is not None and rx_ok:
                anchor = normalise_anchor_id(fields[0])
                return [Frame(self.name, (RawRange(anchor, range_m, rx),))]
        return [
            ParseErrorEvent("bad_line", sample(raw), "expected anchor_id,range_m[,rx_power_dbm]")
        ]
