"""The sans-I/O parser contract shared by every device family, and its registry.

A parser is fed bytes exactly as they arrive (any split) and returns events:
``Frame`` for a decoded device update and ``ParseErrorEvent`` for input it had
to discard. It never raises on bad input and never holds more than
``max_buffer`` bytes. The devices do not stamp their output; the caller stamps
each frame on arrival.
"""

from __future__ import annotations

import abc
from typing import ClassVar, TypeVar

import msgspec

from edge.errors import ProtocolError

DEFAULT_MAX_BUFFER = 4096
"""Default bound of a parser's internal buffer (bytes)."""


class RawRange(msgspec.Struct, frozen=True):
    """One anchor's distance as the device reported it.

    Attributes:
        anchor: Anchor id as the device prints it, normalised (hex ids upper-case,
            no leading ``0x``).
        range_m: Distance in metres as reported (may be negative, NaN or huge:
            validation is the pipeline's job, not the parser's).
        rx_power_dbm: Received power where reported.
        fp_power_dbm: First-path power where reported.
        quality: Device quality indicator (0-100) where reported.
    """

    anchor: str
    range_m: float
    rx_power_dbm: float | None = None
    fp_power_dbm: float | None = None
    quality: int | None = None


class Position(msgspec.Struct, frozen=True):
    """A position the device computed itself (DWM1001 ``POS``), in metres."""

    x: float
    y: float
    z: float
    quality: int | None = None


class Frame(msgspec.Struct, frozen=True):
    """One device update: the anchors it carried and, optionally, its own position.

    Attributes:
        protocol: Registry name of the parser that produced it.
        ranges: Ranges in the order the device printed them.
        position: Device-computed position, if any.
        dropped_groups: Per-anchor groups in this frame that were corrupt and dropped.
    """

    protocol: str
    ranges: tuple[RawRange, ...]
    position: Position | None = None
    dropped_groups: int = 0


class ParseErrorEvent(msgspec.Struct, frozen=True):
    """Input the parser had to discard.

    Attributes:
        reason: Short machine-friendly reason (``bad_checksum``, ``garbage``,
            ``bad_group``, ``overflow``, ``bad_line``...).
        data: The discarded bytes, truncated to at most 64.
        detail: Human-readable detail.
    """

    reason: str
    data: bytes = b""
    detail: str = ""


Event = Frame | ParseErrorEvent
"""What ``Parser.feed`` returns."""


class Parser(abc.ABC):
    """Base of every sans-I/O device parser.

    Subclasses set ``name`` and implement ``feed``.
    """

    name: ClassVar[str]

    def __init__(self, max_buffer: int = DEFAULT_MAX_BUFFER) -> None:
        self.max_buffer = max_buffer

    @abc.abstractmethod
    def feed(self, data: bytes) -> list[Event]:
        """Consume bytes and return the events they complete, in order.

        Never raises on any input; the internal buffer stays within ``max_buffer``.
        """

    @abc.abstractmethod
    def buffered(self) -> int:
        """Bytes currently held waiting for the rest of a frame."""

    def flush(self) -> list[Event]:
        """Return events for whatever is buffered (end of stream); default: discard it."""
        return []


_REGISTRY: dict[str, type[Parser]] = {}
_P = TypeVar("_P", bound=type[Parser])


def register(cls: _P) -> _P:
    """Class decorator adding a parser to the registry under its ``name``."""
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ProtocolError(f"protocol {cls.name!r} registered twice")
    _REGISTRY[cls.name] = cls
    return cls


def names() -> list[str]:
    """Registered protocol names, sorted."""
    _load_builtin()
    return sorted(_REGISTRY)


def get_parser(name: str, **kwargs: int) -> Parser:
    """A new parser for the named protocol.

    Raises:
        ProtocolError: the name is not registered (the message lists valid names).
    """
    _load_builtin()
    try:
        cls = _REGISTRY[name]
    except KeyError:
        raise ProtocolError(
            f"unknown protocol {name!r}; known: {', '.join(sorted(_REGISTRY))}"
        ) from None
    return cls(**kwargs)



def _load_builtin() -> None:
    # Importing the package registers the built-in parsers; done lazily so
    # base.py has no import cycle with the modules that subclass Parser.
    import edge.protocols  # noqa: F401
