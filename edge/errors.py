"""Error root of the edge package."""

from shared.errors import UwbCartoError


class EdgeError(UwbCartoError):
    """Root of the errors raised by the ``edge`` package."""


class ProtocolError(EdgeError):
    """An unknown protocol name or a misuse of a parser (never raised for bad bytes)."""


class SourceError(EdgeError):
    """A source URL is invalid or its device cannot be opened or read."""
