"""Parser for the serial prints of arduino-dw1000 `DW1000Ranging` tags (e.g. Makerfabs ESP32 UWB).

The ``newRange()`` callback of the library's examples prints one line per range::

    from: 1782	 Range: 1.23 m	 RX power: -78.45 dBm

(short address in hex without leading zeros, or decimal on one older example;
two decimals). The ``[TAG] A2 = 3.28 m`` form of a Makerfabs DW3000 fork is read
too, and an Arduino IDE monitor prefix ``13:38:49.068 -> `` is ignored. The
library's status lines (device added / deleted, boot banner) are recognised and
produce nothing. Implausible ranges (-4500 m, ``nan``, ``ovf``) are passed on as
frames: validation is the pipeline's job.
"""

from __future__ import annotations

import re

from edge.protocols.base import (
    NUMBER_RE,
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

_NUM = rf"({NUMBER_RE}|ovf)"
_FROM = re.compile(
    rf"from:\s*(?:0[xX])?([0-9A-Fa-f]+)\s+Range:\s*{_NUM}\s*m"
    rf"(?:\s+RX power:\s*{_NUM}\s*dBm)?",
    re.ASCII,
)
_TAG = re.compile(rf"\[TAG\]\s*([A-Za-z0-9_]+)\s*=\s*{_NUM}\s*m\b", re.ASCII)
# IDE serial monitor prefix "HH:MM:SS.mmm -> ".
_MONITOR = re.compile(r"^\d{1,2}:\d{2}:\d{2}(?:\.\d+)?\s*->\s?", re.ASCII)
_STATUS = (
    "device added",  # "ranging init; 1 device added ! ->  short:1782", "blink; ..."
    "delete inactive device",
    "### TAG ###",
    "### ANCHOR ###",
    "device address:",
    "DW1000-arduino",
    "configuration..",
    "Device ID:",
    "Unique ID:",
    "Network ID & Device Address:",
    "Device mode:",
)


@register
class Dw1000RangingParser(LineParser):
    """arduino-dw1000 ``DW1000Ranging`` example prints, one range per line."""

    name = "dw1000-ranging"

    def parse_line(self, text: str, raw: bytes) -> list[Event]:
        """Events for one printed line (see the module docstring)."""
        text = _MONITOR.sub("", text, count=1)
        m = _FROM.search(text)
        if m is not None:
            anchor, rng, power = m.groups()
            range_m = parse_number(rng)
            rx = parse_number(power) if power is not None else None
            if range_m is not None:
                return [Frame(self.name, (RawRange(normalise_anchor_id(anchor), range_m, rx),))]
        t = _TAG.search(text)
        if t is not None:
            range_m = parse_number(t.group(2))
            if range_m is not None:
                return [Frame(self.name, (RawRange(t.group(1).upper(), range_m),))]
        if any(s in text for s in _STATUS):
            return []
        return [ParseErrorEvent("bad_line", sample(raw), "not a DW1000Ranging range line")]
