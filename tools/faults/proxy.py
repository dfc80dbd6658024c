"""``TcpProxy``: a loopback TCP relay whose link can be cut, restored, capped and delayed.

``cut()`` closes every relayed connection (both peers see the TCP link drop, as when a
Wi-Fi link goes down and the socket errors out) and stops listening, so reconnects are
refused; ``restore()`` listens again on the same port.

With a ``LinkShape`` the relay is a congested link instead of a wire: every byte waits
``delay_s`` (one way) and leaves at no more than ``rate_bps`` bytes per second, the cap
being shared by all the relayed connections in that direction (one radio link carrying
several clients). The relay holds at most ``queue_bytes`` per direction and connection
and stops reading beyond that, and its receiving sockets have small kernel buffers, so
a link slower than what is offered pushes back on the sender's TCP within a fraction of
a second, as a full Wi-Fi queue does, instead of vanishing into megabytes of loopback
buffers. ``set_rate`` changes the cap while connections run (a squeeze). TLS passes
through untouched (the relay only moves bytes). Plain threads, no asyncio.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass

RCVBUF_BYTES = 4096
"""Kernel receive buffer of a shaped relay's sockets (small: back-pressure comes quickly)."""


@dataclass
class LinkShape:
    """What a shaped link does to the bytes it carries (both directions alike).

    Attributes:
        rate_bps: Cap in bytes per second per direction, shared by all connections
            (None: no cap).
        delay_s: Added one-way delay.
        queue_bytes: The relay's own queue per connection and direction.
    """

    rate_bps: float | None = None
    delay_s: float = 0.0
    queue_bytes: int = 8192


class _Bucket:
    """A token bucket in bytes, shared by the pumps of one direction."""

    def __init__(self, rate_bps: float | None, burst: float) -> None:
        self.lock = threading.Lock()
        self.rate = rate_bps
        self.burst = burst
        self.tokens = burst
        self.t = time.monotonic()
        self.sent = 0

    def set_rate(self, rate_bps: float | None) -> None:
        with self.lock:
            self._refill()
            self.rate = rate_bps
            if rate_bps is not None:
                # The new rate holds at once: no burst saved up at the old one (a squeeze
                # to 0 passes nothing), at most 20 ms of the new one.
                self.tokens = min(self.tokens, rate_bps * 0.02)

    def _refill(self) -> None:
        now = time.monotonic()
        if self.rate is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now

    def take(self, n: int, stop: threading.Event) -> int:
        """Wait until up to ``n`` bytes may leave; return how many (0 if stopped)."""
        while not stop.is_set():
            with self.lock:
                self._refill()
                if self.rate is None:
                    self.sent += n
                    return n
                if self.tokens >= 1.0:
                    k = min(n, int(self.tokens))
                    self.tokens -= k
                    self.sent += k
                    return k
                wait = (1.0 - self.tokens) / self.rate if self.rate > 0 else 0.05
            stop.wait(min(0.05, max(0.001, wait)))
        return 0


class TcpProxy:
    """Relay ``127.0.0.1:listen_port`` to ``127.0.0.1:target_port``.

    Args:
        listen_port: Port the client connects to.
        target_port: Port of the real server.
        shape: Make the relay a congested link (None: a plain wire).
    """

    def __init__(self, listen_port: int, target_port: int, shape: LinkShape | None = None) -> None:
        self.listen_port = listen_port
        self.target_port = target_port
        self.shape = shape
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._listener: socket.socket | None = None
        self._stop = threading.Event()
        self.connections = 0
        self.cuts = 0
        burst = 4096.0
        rate = shape.rate_bps if shape else None
        self.up = _Bucket(rate, burst)
        """Client -> server direction."""
        self.down = _Bucket(rate, burst)
        """Server -> client direction."""

    def set_rate(self, rate_bps: float | None) -> None:
        """Change the cap of both directions now (a shaped relay only)."""
        if self.shape is None:
            raise ValueError("set_rate needs a shaped relay (LinkShape)")
        self.up.set_rate(rate_bps)
        self.down.set_rate(rate_bps)

    def start(self) -> TcpProxy:
        """Start listening (also used by ``restore``)."""
        ls = socket.socket()
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if self.shape is not None:  # inherited by the accepted sockets
            ls.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        ls.bind(("127.0.0.1", self.listen_port))
        ls.listen(8)
        with self._lock:
            self._listener = ls
        threading.Thread(target=self._accept, args=(ls,), daemon=True).start()
        return self

    def _accept(self, ls: socket.socket) -> None:
        while True:
            try:
                client, _ = ls.accept()
            except OSError:
                return  # listener closed by cut()/close()
            with self._lock:
                current = self._listener is ls
            if not current:  # accepted while being cut: refuse
                client.close()
                return
            try:
                server = socket.socket()
                if self.shape is not None:
                    server.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
                server.settimeout(2.0)
                server.connect(("127.0.0.1", self.target_port))
            except OSError:
                server.close()
                client.close()
                continue
            server.settimeout(None)
            with self._lock:
                self._socks += [client, server]
                self.connections += 1
            for a, b, bucket in ((client, server, self.up), (server, client, self.down)):
                if self.shape is None:
                    threading.Thread(target=self._pump, args=(a, b), daemon=True).start()
                else:
                    _ShapedPump(a, b, bucket, self.shape, self._stop).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)

    def cut(self) -> None:
        """Drop every relayed connection and refuse new ones."""
        with self._lock:
            ls, self._listener = self._listener, None
            socks, self._socks = self._socks, []
            self.cuts += 1
        if ls is not None:
            # shutdown wakes a thread blocked in accept(); close alone does not on Linux
            with contextlib.suppress(OSError):
                ls.shutdown(socket.SHUT_RDWR)
            ls.close()
        for s in socks:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()

    def restore(self) -> None:
        """Accept connections again."""
        self.start()

    def close(self) -> None:
        """Cut and stay cut (the shaped pumps end too)."""
        self._stop.set()
        self.cut()


class _ShapedPump:
    """One direction of one shaped connection: a reader and a delayed, capped writer."""

    def __init__(
        self,
        src: socket.socket,
        dst: socket.socket,
        bucket: _Bucket,
        shape: LinkShape,
        stop: threading.Event,
    ) -> None:
        self.src, self.dst, self.bucket, self.shape = src, dst, bucket, shape
        self.stop = stop
        self.cond = threading.Condition()
        self.q: deque[tuple[float, bytes]] = deque()
        self.held = 0
        self.eof = False

    def start(self) -> None:
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._write, daemon=True).start()

    def _read(self) -> None:
        try:
            while not self.stop.is_set():
                with self.cond:
                    while self.held >= self.shape.queue_bytes and not self.eof:
                        self.cond.wait(0.1)  # full: stop reading, TCP pushes back
                    if self.eof:
                        return
                data = self.src.recv(min(16384, self.shape.queue_bytes))
                if not data:
                    break
                with self.cond:
                    self.q.append((time.monotonic() + self.shape.delay_s, data))
                    self.held += len(data)
                    self.cond.notify_all()
        except OSError:
            pass
        with self.cond:
            self.eof = True
            self.cond.notify_all()

    def _write(self) -> None:
        try:
            while not self.stop.is_set():
                with self.cond:
                    while not self.q and not self.eof:
                        self.cond.wait(0.1)
                    if not self.q:
                        break  # eof and nothing left
                    due, data = self.q[0]
                wait = due - time.monotonic()
                if wait > 0:
                    self.stop.wait(wait)
                sent = 0
                while sent < len(data):
                    k = self.bucket.take(len(data) - sent, self.stop)
                    if k == 0:
                        return
                    self.dst.sendall(data[sent:sent + k])
                    sent += k
                with self.cond:
                    self.q.popleft()
                    self.held -= len(data)
                    self.cond.notify_all()
        except OSError:
            pass
        finally:
            with self.cond:
                self.eof = True
                self.cond.notify_all()
            for s in (self.src, self.dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
