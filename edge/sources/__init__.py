"""Byte sources for the edge daemon, pluggable by URL scheme (``serial://``, ``replay://``)."""

from edge.sources.base import (
    DEFAULT_PROTOCOL,
    Chunk,
    Source,
    SourceExhausted,
    SourceFatal,
    SourceLost,
    SourceURL,
    create_source,
    parse_source_url,
    register_source,
    schemes,
)
from edge.sources.queue import DropOldestQueue, QueueClosed
from edge.sources.replay import ReplaySource
from edge.sources.serial import SerialSource

__all__ = [
    "DEFAULT_PROTOCOL",
    "Chunk",
    "DropOldestQueue",
    "QueueClosed",
    "ReplaySource",
    "SerialSource",
    "Source",
    "SourceExhausted",
    "SourceFatal",
    "SourceLost",
    "SourceURL",
    "create_source",
    "parse_source_url",
    "register_source",
    "schemes",
]
