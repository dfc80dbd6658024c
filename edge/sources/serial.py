"""``serial://`` source: a UART/USB-CDC tag read with pyserial, never blocking the event loop.

URL: ``serial:///dev/uwb0?baud=115200&protocol=dwm1001-lec&init=auto&listen_s=0.5&idle_s=5``

How it reads: pyserial opens and configures the port (raw 8N1 at ``baud``),
the file descriptor is non-blocking, and the event loop watches it with
``loop.add_reader``. The callback does one ``os.read``, stamps the bytes with
``time.time_ns()`` right there (the host arrival stamp) and appends them to a
bounded drop-oldest queue, so a slow consumer can never stall the reader and
nothing is lost silently (``drops`` counts what was discarded). No thread.

Loss detection: a read error (``EIO`` after an unplug or pty hang-up), an end
of file, or silence longer than ``idle_s`` (0 disables) raises ``SourceLost``
from ``read``; the daemon then closes and reopens with backoff. The silence
timeout also heals a DWM1001 that reset itself into TLV mode while the USB
link stayed up: the reopen runs the bring-up again.

Parameters: ``baud`` (default 115200), ``protocol`` (parser name, default
``dwm1001-lec``), ``init`` (``auto``: run the protocol's bring-up, for
``dwm1001-lec`` see ``edge.sources.dwm1001``; ``none``: just read),
``listen_s`` (bring-up listening window), ``idle_s`` (silence timeout),
``queue`` (chunk queue capacity), ``poll_hz`` (``dwm1001-tlv``: poll rate).

Polling (``protocol=dwm1001-tlv``, ``init=auto``): in TLV API mode a DWM1001
sends nothing unsolicited; it answers ``dwm_loc_get`` (the request ``0C 00``)
with one location answer. The source then writes ``0C 00`` every
``1/poll_hz`` s (default 10 Hz, the tag's usual update rate) from a task
started at open and cancelled at close; an answer that stops coming trips the
silence timeout and the port is reopened as for any loss. A write that fails
is a loss too. Limitation: a module left in shell mode (by an earlier ``lec``
session) answers the poll with shell text; reset or power-cycle it (the
parser reports the text as garbage meanwhile).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import time
from typing import Any, ClassVar

from edge.errors import SourceError
from edge.sources.base import Chunk, Source, SourceLost, SourceURL, register_source
from edge.sources.dwm1001 import bring_up_lec
from edge.sources.queue import DropOldestQueue

_READ_SIZE = 4096


@register_source
class SerialSource(Source):
    """A serial port (or pty) read with ``loop.add_reader`` on a non-blocking fd."""

    scheme: ClassVar[str] = "serial"
    params: ClassVar[frozenset[str]] = frozenset(
        {"baud", "init", "listen_s", "idle_s", "queue", "poll_hz"}
    )
    reopenable: ClassVar[bool] = True

    def __init__(self, url: SourceURL) -> None:
        super().__init__(url)
        self.port = url.path
        self.baud = self._int_param("baud", 115200)
        self.init = self._choice_param("init", "auto", ("auto", "none"))
        self.listen_s = self._float_param("listen_s", 0.5, 0.0, 60.0)
        idle = self._float_param("idle_s", 5.0, 0.0, 3600.0)
        self.idle_timeout_s: float | None = idle or None
        self.queue_size = self._int_param("queue", 256)
        self.poll_hz = self._float_param("poll_hz", 10.0, 0.1, 1000.0)
        self.polls = 0
        self._poll_task: asyncio.Task[None] | None = None
        self._serial: Any = None
        self._fd: int | None = None
        self._queue: DropOldestQueue[Chunk] = DropOldestQueue(self.queue_size)
        self._dropped_before = 0
        self.bytes_read = 0

    @property
    def drops(self) -> int:
        """Chunks dropped by the reader queue over every open since creation."""
        return self._dropped_before + self._queue.drops

    async def open(self) -> None:
        """Open the port, start watching it, and run the protocol bring-up.

        Raises:
            SourceError: the port cannot be opened or the bring-up failed.
        """
        await self.close()
        self.state = "opening"
        self._serial = await asyncio.to_thread(self._open_port)
        self._dropped_before += self._queue.drops
        self._queue = DropOldestQueue(self.queue_size)
        try:
            fd: int = self._serial.fileno()
            os.set_blocking(fd, False)
            self._fd = fd
            asyncio.get_running_loop().add_reader(fd, self._on_readable)
        except (OSError, ValueError) as err:
            await self.close()
            raise SourceError(f"cannot watch serial port {self.port}: {err}") from err
        try:
            if self.init == "auto" and self.protocol == "dwm1001-lec":
                result = await bring_up_lec(_PortIO(self), listen_s=self.listen_s)
                self._queue.push_front(result.chunks)
                self.detail = f"dwm1001 {result.how}"
            elif self.init == "auto" and self.protocol == "dwm1001-tlv":
                self._poll_task = asyncio.get_running_loop().create_task(
                    self._poll_loop(), name=f"poll {self.port}"
                )
                self.detail = f"dwm1001 TLV, polled at {self.poll_hz:g} Hz"
            else:
                self.detail = "no bring-up"
        except BaseException:
            await self.close()
            raise
        self.state = "open"

    def _open_port(self) -> Any:
        import serial

        try:
            return serial.Serial(
                port=self.port, baudrate=self.baud, timeout=0, write_timeout=0, exclusive=True
            )
        except (serial.SerialException, OSError, ValueError) as err:
            code = getattr(err, "errno", None)
            why = os.strerror(code) if isinstance(code, int) else str(err)
            raise SourceError(f"cannot open serial port {self.port}: {why}") from err

    def _on_readable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        try:
            data = os.read(fd, _READ_SIZE)
        except BlockingIOError:
            return
        except OSError as err:
            self._lost(f"read error on {self.port}: {os.strerror(err.errno or errno.EIO)}")
            return
        if not data:
            self._lost(f"end of file on {self.port} (device gone)")
            return
        self.bytes_read += len(data)
        self._queue.put_nowait(Chunk(time.time_ns(), data))

    def _lost(self, why: str) -> None:
        self._stop_watching()
        self.state = "lost"
        self.detail = why
        self._queue.close(SourceLost(why))

    def _stop_watching(self) -> None:
        if self._fd is not None:
            # The loop may be closing or the fd already invalid: nothing to unwatch.
            with contextlib.suppress(RuntimeError, ValueError, OSError):
                asyncio.get_running_loop().remove_reader(self._fd)

    def write(self, data: bytes) -> None:
        """Send bytes to the device (small commands only; never blocks).

        Raises:
            SourceLost: the write failed or could not be completed at once.
        """
        if self._fd is None:
            raise SourceLost(f"{self.port} is not open")
        try:
            n = os.write(self._fd, data)
        except OSError as err:
            raise SourceLost(f"write error on {self.port}: {err}") from err
        if n != len(data):
            raise SourceLost(f"write to {self.port} incomplete ({n}/{len(data)} bytes)")

    async def read_timeout(self, timeout: float | None) -> Chunk | None:
        """The next chunk, or None after ``timeout`` s of silence (None = wait forever).

        Raises:
            SourceLost: the device went away.
        """
        item = self._queue.get_nowait()
        if item is not None:
            return item
        if timeout is None:
            return await self._queue.get()
        # asyncio.timeout, not wait_for: in 3.11 wait_for can swallow a
        # cancellation that races with the item arriving (the daemon's stop
        # would then hang); a timeout scope in this task cannot.
        try:
            async with asyncio.timeout(timeout):
                return await self._queue.get()
        except TimeoutError:
            return None

    async def read(self) -> Chunk:
        """The next chunk.

        Raises:
            SourceLost: read error, end of file, or silence longer than ``idle_s``.
        """
        if self._fd is None and not self._queue.closed:
            raise SourceLost(f"{self.port} is not open")
        chunk = await self.read_timeout(self.idle_timeout_s)
        if chunk is None:
            why = f"no data from {self.port} for {self.idle_timeout_s} s"
            self._lost(why)
            raise SourceLost(why)
        return chunk

    async def _poll_loop(self) -> None:
        period = 1.0 / self.poll_hz
        loop = asyncio.get_running_loop()
        due = loop.time()
        while self._fd is not None:
            try:
                self.write(b"\x0c\x00")  # dwm_loc_get
            except SourceLost as err:
                self._lost(str(err))
                return
            self.polls += 1
            due += period
            now = loop.time()
            if due < now - period:
                due = now  # fell far behind (a stalled loop): no burst of polls
            await asyncio.sleep(max(0.0, due - now))

    async def close(self) -> None:
        """Stop watching and close the port (idempotent)."""
        task, self._poll_task = self._poll_task, None
        if task is not None and task is not asyncio.current_task():
            task.cancel()
        self._stop_watching()
        ser, self._serial, self._fd = self._serial, None, None
        if ser is not None:
            # Closing a vanished device may fail; it is gone either way.
            with contextlib.suppress(Exception):
                ser.close()
        if not self._queue.closed:
            self._queue.close(SourceLost(f"{self.port} closed"))
        self.state = "closed"


class _PortIO:
    """Adapter giving the bring-up logic write + timed read on an open serial source."""

    def __init__(self, src: SerialSource) -> None:
        self._src = src

    def write(self, data: bytes) -> None:
        self._src.write(data)

    async def next_chunk(self, timeout: float) -> Chunk | None:
        return await self._src.read_timeout(timeout)
