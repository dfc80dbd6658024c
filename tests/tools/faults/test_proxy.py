"""``TcpProxy`` with a ``LinkShape``: the cap, the delay and a squeeze, measured on loopback."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from tools.faults.procs import free_port
from tools.faults.proxy import LinkShape, TcpProxy


class Sink:
    """A TCP server that counts the bytes it receives, with the arrival time of the first."""

    def __init__(self) -> None:
        self.ls = socket.socket()
        self.ls.bind(("127.0.0.1", 0))
        self.ls.listen(1)
        self.port = self.ls.getsockname()[1]
        self.got = 0
        self.first: float | None = None
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        conn, _ = self.ls.accept()
        while data := conn.recv(65536):
            if self.first is None:
                self.first = time.monotonic()
            self.got += len(data)


def _send(port: int, n: int) -> tuple[socket.socket, threading.Thread]:
    s = socket.create_connection(("127.0.0.1", port))
    th = threading.Thread(target=s.sendall, args=(b"x" * n,), daemon=True)
    th.start()
    return s, th


@pytest.mark.timeout(30)
def test_the_cap_and_the_delay_hold_and_a_squeeze_stops_the_flow() -> None:
    sink = Sink()
    proxy = TcpProxy(free_port(), sink.port, LinkShape(rate_bps=40_000, delay_s=0.2)).start()
    try:
        t0 = time.monotonic()
        s, _ = _send(proxy.listen_port, 100_000)
        while sink.got < 100_000 and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        took = time.monotonic() - t0
        assert sink.got == 100_000
        assert sink.first is not None and sink.first - t0 >= 0.2  # the one-way delay
        assert 2.0 <= took <= 5.0, took  # 100 kB at 40 kB/s (the bucket's 4 kB burst aside)
        # A squeeze to zero: nothing passes; the cap back: it all arrives.
        proxy.set_rate(0.0)
        time.sleep(0.3)  # what was already through the bucket drains
        before = sink.got
        threading.Thread(target=s.sendall, args=(b"y" * 20_000,), daemon=True).start()
        time.sleep(1.0)
        assert sink.got == before, "bytes passed a link squeezed to 0"
        proxy.set_rate(40_000)
        end = time.monotonic() + 5
        while sink.got < before + 20_000 and time.monotonic() < end:
            time.sleep(0.01)
        assert sink.got == before + 20_000
        s.close()
    finally:
        proxy.close()
    with pytest.raises(ValueError, match="shaped"):
        TcpProxy(free_port(), sink.port).set_rate(1.0)
