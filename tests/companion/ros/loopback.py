"""Zenoh sessions on loopback for tests: explicit endpoints, no scouting, free ports."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from shared.zenoh_session import ZenohOptions, open_session


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def listen_opts(port: int) -> ZenohOptions:
    return ZenohOptions(mode="peer", listen=(f"tcp/127.0.0.1:{port}",), scouting=False)


def connect_opts(port: int) -> ZenohOptions:
    return ZenohOptions(mode="peer", connect=(f"tcp/127.0.0.1:{port}",), scouting=False)


def pair():  # type: ignore[no-untyped-def]
    """Two connected peer sessions (listener, connector)."""
    port = free_port()
    a = open_session(listen_opts(port))
    b = open_session(connect_opts(port))
    time.sleep(0.3)  # let the transport come up before declarations route
    return a, b, port


def wait_for(pred: Callable[[], bool], timeout: float = 3.0, step: float = 0.02) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()
