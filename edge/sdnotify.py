"""systemd's sd_notify protocol in a few lines, without a dependency.

A message is one datagram of ``KEY=value`` lines sent to the ``AF_UNIX``
socket named by ``$NOTIFY_SOCKET`` (a leading ``@`` means the Linux abstract
namespace). Outside systemd the variable is unset and every call is a no-op.
The watchdog period comes from ``$WATCHDOG_USEC`` (honoured only when
``$WATCHDOG_PID`` is unset or names this process, as sd_watchdog_enabled does).
"""

from __future__ import annotations

import os
import socket


def watchdog_period_s(env: dict[str, str] | None = None) -> float | None:
    """The watchdog timeout systemd expects pings within, in seconds; None if disabled."""
    env = dict(os.environ) if env is None else env
    usec = env.get("WATCHDOG_USEC")
    if not usec:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        return None
    return value / 1e6 if value > 0 else None


class Notifier:
    """Sends sd_notify messages; silently does nothing when not under systemd.

    Args:
        address: Socket path (``@name`` for abstract); default ``$NOTIFY_SOCKET``.
    """

    def __init__(self, address: str | None = None) -> None:
        addr = os.environ.get("NOTIFY_SOCKET") if address is None else address
        self.address = addr or None
        self.sent: list[str] = []
        """Every message sent (kept for logs and tests)."""
        self.errors = 0
        self._sock: socket.socket | None = None
        if self.address:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    @property
    def enabled(self) -> bool:
        """True when a notify socket is configured."""
        return self._sock is not None

    def notify(self, message: str) -> bool:
        """Send one message (``KEY=value`` lines); True if it was delivered.

        Never raises: a missing or full notify socket must not kill the daemon.
        """
        if self._sock is None or self.address is None:
            return False
        target = self.address
        if target.startswith("@"):
            target = "\0" + target[1:]
        try:
            self._sock.sendto(message.encode(), target)
        except OSError:
            self.errors += 1
            return False
        self.sent.append(message)
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (with an optional ``STATUS=``)."""
        msg = "READY=1" if status is None else f"READY=1\nSTATUS={_one_line(status)}"
        return self.notify(msg)

    def status(self, text: str) -> bool:
        """``STATUS=<text>`` (shown by ``systemctl status``)."""
        return self.notify(f"STATUS={_one_line(text)}")

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the service is alive and making progress."""
        return self.notify("WATCHDOG=1")

    def extend_timeout(self, seconds: float) -> bool:
        """``EXTEND_TIMEOUT_USEC``: the start is still progressing; allow ``seconds`` more.

        Sent while waiting for the tag or the network before ``READY=1``, so that
        ``TimeoutStartSec`` only fires when the daemon stops sending it (a wedged loop).
        """
        return self.notify(f"EXTEND_TIMEOUT_USEC={round(seconds * 1e6)}")

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1`` at the start of an orderly shutdown."""
        msg = "STOPPING=1" if status is None else f"STOPPING=1\nSTATUS={_one_line(status)}"
        return self.notify(msg)

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    # A newline would start a new KEY=value assignment in the datagram.
    return text.replace("\n", " ").strip()
