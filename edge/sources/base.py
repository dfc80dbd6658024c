"""The source contract (a byte stream stamped on arrival), URL parsing and the scheme registry.

A source is named by a URL, in the manner of python-can interfaces::

    serial:///dev/uwb0?baud=115200&protocol=dwm1001-lec
    replay://capture.log?speed=1.0&protocol=dwm1001-lec

The scheme picks the class from the registry; the path names the device or
file (``serial:///dev/uwb0`` is absolute, ``replay://capture.log`` relative to
the working directory); query parameters are checked against what the class
accepts so a typo is an error naming the parameter. Every source carries the
``protocol`` its bytes are in (a parser registry name, default ``dwm1001-lec``).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping
from typing import ClassVar, NamedTuple, TypeVar
from urllib.parse import parse_qsl, urlsplit

from edge.errors import SourceError

DEFAULT_PROTOCOL = "dwm1001-lec"
"""Protocol assumed when the URL has no ``protocol`` parameter."""


class SourceLost(SourceError):
    """The device went away or failed while open (unplug, read error, silence): reopen it."""


class SourceFatal(SourceError):
    """The source cannot work and retrying will not help (a replay file that does not exist)."""


class SourceExhausted(SourceError):
    """A finite source (a replayed capture) has delivered everything."""


class Chunk(NamedTuple):
    """Bytes as they arrived, stamped by the host on arrival.

    Attributes:
        stamp_ns: Host clock (UNIX epoch ns) when the bytes were read.
        data: The bytes, split wherever the OS split them.
    """

    stamp_ns: int
    data: bytes


class SourceURL(NamedTuple):
    """A parsed source URL.

    Attributes:
        text: The URL as given.
        scheme: Lower-case scheme (``serial``, ``replay``).
        path: Device or file path (``netloc`` + ``path`` of the URL).
        params: Query parameters (each given at most once).
    """

    text: str
    scheme: str
    path: str
    params: Mapping[str, str]


def parse_source_url(text: str) -> SourceURL:
    """Split a source URL into scheme, path and parameters.

    Raises:
        SourceError: no scheme, no path, a fragment, or a repeated/blank parameter.
    """
    if "://" not in text:
        raise SourceError(
            f"source URL {text!r} has no scheme: expected e.g. "
            f"'serial:///dev/uwb0?baud=115200' or 'replay://capture.log'"
        )
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    if not scheme:
        raise SourceError(f"source URL {text!r} has an empty scheme")
    if parts.fragment:
        raise SourceError(f"source URL {text!r}: fragments ('#...') are not supported")
    path = parts.netloc + parts.path
    if not path:
        raise SourceError(f"source URL {text!r} names no device or file after '{scheme}://'")
    params: dict[str, str] = {}
    try:
        pairs = parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
    except ValueError as err:
        raise SourceError(f"source URL {text!r}: malformed query {parts.query!r}") from err
    for key, value in pairs:
        if key in params:
            raise SourceError(f"source URL {text!r}: parameter {key!r} given twice")
        if value == "":
            raise SourceError(f"source URL {text!r}: parameter {key!r} has no value")
        params[key] = value
    return SourceURL(text=text, scheme=scheme, path=path, params=params)


class Source(abc.ABC):
    """Base of every byte source.

    Lifecycle: ``await open()`` (may raise ``SourceError``), then ``await read()``
    repeatedly, then ``await close()`` (idempotent). A source may be opened
    again after a loss when ``reopenable`` is True. ``async for chunk in src``
    reads until the source is exhausted.

    Subclasses set ``scheme``, ``params`` (accepted query parameters besides
    ``protocol``) and ``reopenable``, and implement the abstract methods.
    """

    scheme: ClassVar[str]
    params: ClassVar[frozenset[str]] = frozenset()
    reopenable: ClassVar[bool] = True

    def __init__(self, url: SourceURL) -> None:
        allowed = self.params | {"protocol"}
        unknown = sorted(set(url.params) - allowed)
        if unknown:
            raise SourceError(
                f"source URL {url.text!r}: unknown parameter(s) {', '.join(unknown)} for "
                f"{self.scheme}://; allowed: {', '.join(sorted(allowed))}"
            )
        self.url = url
        self.protocol = url.params.get("protocol", DEFAULT_PROTOCOL)
        _check_protocol(url, self.protocol)
        self.state = "closed"
        """``closed``, ``opening``, ``open`` (also ``streaming``-specific detail in ``detail``)."""
        self.detail = ""
        """Human-readable detail of the last open (e.g. how the device was brought up)."""

    @property
    def drops(self) -> int:
        """Chunks the source discarded because its consumer fell behind."""
        return 0

    @abc.abstractmethod
    async def open(self) -> None:
        """Open the device or file and start delivering chunks.

        Raises:
            SourceError: it cannot be opened (the daemon retries with backoff).
        """

    def check(self) -> None:
        """Fail fast on what no retry can fix (called once before the daemon starts).

        Raises:
            SourceFatal: the source can never work (e.g. a replay file that does not exist).
        """
        return  # most sources can always be retried (a device may be plugged in later)

    @abc.abstractmethod
    async def read(self) -> Chunk:
        """The next chunk.

        Raises:
            SourceLost: the device went away; close and reopen.
            SourceExhausted: nothing more will come.
        """

    @abc.abstractmethod
    async def close(self) -> None:
        """Release the device or file; safe to call twice or when never opened."""

    def __aiter__(self) -> Source:
        return self

    async def __anext__(self) -> Chunk:
        try:
            return await self.read()
        except SourceExhausted:
            raise StopAsyncIteration from None

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.url.text!r} {self.state}>"

    # Helpers for subclasses to read typed parameters with errors naming them.
    def _float_param(
        self, name: str, default: float, lo: float = -math.inf, hi: float = math.inf
    ) -> float:
        raw = self.url.params.get(name)
        if raw is None:
            return default
        try:
            value = float(raw)
        except ValueError:
            raise SourceError(
                f"source URL {self.url.text!r}: parameter {name!r} must be a number, got {raw!r}"
            ) from None
        if not (math.isfinite(value) and lo <= value <= hi):
            raise SourceError(
                f"source URL {self.url.text!r}: parameter {name!r} must be in [{lo}, {hi}], "
                f"got {raw!r}"
            )
        return value

    def _int_param(self, name: str, default: int, lo: int = 1) -> int:
        raw = self.url.params.get(name)
        if raw is None:
            return default
        try:
            value = int(raw)
        except ValueError:
            raise SourceError(
                f"source URL {self.url.text!r}: parameter {name!r} must be an integer, "
                f"got {raw!r}"
            ) from None
        if value < lo:
            raise SourceError(
                f"source URL {self.url.text!r}: parameter {name!r} must be >= {lo}, got {raw!r}"
            )
        return value

    def _choice_param(self, name: str, default: str, choices: tuple[str, ...]) -> str:
        raw = self.url.params.get(name, default)
        if raw not in choices:
            raise SourceError(
                f"source URL {self.url.text!r}: parameter {name!r} must be one of "
                f"{', '.join(choices)}, got {raw!r}"
            )
        return raw


def _check_protocol(url: SourceURL, protocol: str) -> None:
    from edge.protocols import names

    known = names()
    if protocol not in known:
        raise SourceError(
            f"source URL {url.text!r}: unknown protocol {protocol!r}; "
            f"known: {', '.join(known) or '(none registered)'}"
        )


_REGISTRY: dict[str, type[Source]] = {}
_S = TypeVar("_S", bound=type[Source])


def register_source(cls: _S) -> _S:
    """Class decorator adding a source class to the registry under its ``scheme``."""
    existing = _REGISTRY.get(cls.scheme)
    if existing is not None and existing is not cls:
        raise SourceError(f"source scheme {cls.scheme!r} registered twice")
    _REGISTRY[cls.scheme] = cls
    return cls


def schemes() -> list[str]:
    """Registered URL schemes, sorted."""
    _load_builtin()
    return sorted(_REGISTRY)


def create_source(url: str) -> Source:
    """A new (unopened) source for this URL.

    Raises:
        SourceError: malformed URL, unknown scheme, unknown or invalid parameter,
            unknown protocol; the message names the problem.
    """
    parsed = parse_source_url(url)
    _load_builtin()
    try:
        cls = _REGISTRY[parsed.scheme]
    except KeyError:
        raise SourceError(
            f"source URL {url!r}: unknown scheme {parsed.scheme!r}; known: "
            f"{', '.join(sorted(_REGISTRY))}"
        ) from None
    return cls(parsed)


def _load_builtin() -> None:
    # Importing the package registers the built-in sources (lazily: no cycle).
    import edge.sources  # noqa: F401

