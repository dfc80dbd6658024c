"""``TcpProxy``: a loopback TCP relay whose link can be cut and restored (Zenoh link faults).

``cut()`` closes every relayed connection (both peers see the TCP link drop, as when a
Wi-Fi link goes down and the socket errors out) and stops listening, so reconnects are
refused; ``restore()`` listens again on the same port. Plain threads, no asyncio.
"""

from __future__ import annotations

import contextlib
import socket
import threading


class TcpProxy:
    """Relay ``127.0.0.1:listen_port`` to ``127.0.0.1:target_port``.

    Args:
        listen_port: Port the client connects to.
        target_port: Port of the real server.
    """

    def __init__(self, listen_port: int, target_port: int) -> None:
        self.listen_port = listen_port
        self.target_port = target_port
        self._lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._listener: socket.socket | None = None
        self.connections = 0
        self.cuts = 0

    def start(self) -> TcpProxy:
        """Start listening (also used by ``restore``)."""
        ls = socket.socket()
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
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
                server = socket.create_connection(("127.0.0.1", self.target_port), timeout=2.0)
            except OSError:
                client.close()
                continue
            server.settimeout(None)
            with self._lock:
                self._socks += [client, server]
                self.connections += 1
            for a, b in ((client, server), (server, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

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
        """Cut and stay cut."""
        self.cut()
