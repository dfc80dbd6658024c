import os
import socket
from pathlib import Path

import pytest

from edge.sdnotify import Notifier, watchdog_period_s


def _recv_all(sock: socket.socket) -> list[str]:
    out = []
    sock.setblocking(False)
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def test_messages_arrive_in_order(tmp_path: Path) -> None:
    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(path)
        n = Notifier(path)
        assert n.enabled
        assert n.ready("up")
        assert n.status("open: serial:///dev/uwb0\nsecond line")
        assert n.watchdog()
        assert n.stopping()
        n.close()
        assert _recv_all(sock) == [
            "READY=1\nSTATUS=up",
            "STATUS=open: serial:///dev/uwb0 second line",
            "WATCHDOG=1",
            "STOPPING=1",
        ]


def test_abstract_socket() -> None:
    name = f"uwb-carto-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        n = Notifier("@" + name)
        assert n.ready()
        assert _recv_all(sock) == ["READY=1"]


def test_env_default_and_disabled(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = Notifier()
    assert not n.enabled
    assert n.ready() is False and n.sent == []


def test_missing_socket_never_raises(tmp_path: Path) -> None:
    n = Notifier(str(tmp_path / "nobody-listens"))
    assert n.watchdog() is False
    assert n.errors == 1


def test_watchdog_period() -> None:
    pid = str(os.getpid())
    assert watchdog_period_s({}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "2000000"}) == 2.0
    assert watchdog_period_s({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": pid}) == 0.5
    assert watchdog_period_s({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "junk"}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "0"}) is None
