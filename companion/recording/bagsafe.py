"""Crash-safe rosbag2 MCAP recording: chunks flushed on a timer, and recovery of a killed bag.

rosbags' MCAP writer keeps messages in an in-memory chunk until it reaches
1 MB, and writes the summary, the footer and ``metadata.yaml`` only at
``close``. A recorder killed (SIGKILL, power loss) before that leaves a file
with no footer and no ``metadata.yaml`` that no reader opens, and loses up to
1 MB of messages. Two parts fix that:

* ``ChunkFlusher`` closes the pending chunk every ``period_s`` (default 0.5 s),
  from a timer thread under the lock the recorder writes with, then flushes
  and fsyncs the file. Every chunk is a complete, self-describing MCAP
  record (the first one also carries the schemas and channels), so what is
  on disk is always a readable prefix up to at most one period (plus the
  time of one write) before the kill.
* ``recover_bag`` rebuilds a killed bag: it keeps the file's complete records
  (scanning the MCAP record framing: opcode, 64-bit length, body) and drops
  the torn tail, closes the prefix with an MCAP ``DataEnd`` and a footer
  without summary, reads the messages back with rosbags' own MCAP reader, and
  writes them again with rosbags' ``Writer``, which produces an indexed MCAP
  and ``metadata.yaml`` as for a bag closed normally. The torn bytes are
  counted, never silently dropped.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import struct
import threading
from pathlib import Path
from typing import Any, Final

import msgspec

from companion.errors import CompanionError

MCAP_MAGIC: Final = b"\x89MCAP0\r\n"
OP_HEADER: Final = 0x01
OP_FOOTER: Final = 0x02
OP_DATA_END: Final = 0x0F
_MAX_OP: Final = 0x10


class BagRecoveryError(CompanionError):
    """A bag cannot be recovered (no MCAP, not an MCAP, nothing complete in it)."""


class ChunkFlusher:
    """Closes and fsyncs rosbags' pending MCAP chunk every ``period_s``.

    Args:
        writer: An open ``rosbags.rosbag2.Writer`` with MCAP storage.
        lock: The lock every write to ``writer`` holds (the timer takes it too).
        period_s: Flush period: the most recent data a kill can lose.
    """

    def __init__(self, writer: Any, lock: threading.Lock, period_s: float = 0.5) -> None:
        self._writer = writer
        self._lock = lock
        self.period_s = period_s
        self.flushes = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bag-flush", daemon=True)

    def start(self) -> ChunkFlusher:
        """Start the timer thread."""
        self._thread.start()
        return self

    def flush(self) -> None:
        """Write the pending chunk (if any) and fsync, now (takes the lock)."""
        with self._lock:
            storage = self._writer.storage
            if storage is None:
                return
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
            fd = storage.bio.fileno()
        # fsync outside the lock: writes may continue into the next chunk meanwhile.
        with contextlib.suppress(OSError, ValueError):
            os.fsync(fd)
        self.flushes += 1

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            with contextlib.suppress(Exception):  # a closing writer: the next close flushes
                self.flush()

    def stop(self) -> None:
        """Stop the timer (idempotent; the writer's own close writes the rest)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(2.0)


class RecoveryReport(msgspec.Struct, frozen=True):
    """What ``recover_bag`` did.

    Attributes:
        bag: The bag directory.
        recovered: False when the bag was already complete (nothing done).
        messages: Messages in the recovered bag.
        topics: Topic → message count.
        kept_bytes: Bytes of complete MCAP records kept from the killed file.
        torn_bytes: Bytes of the torn tail dropped (an incomplete last record).
        first_ns: Log time of the first message (0 if none).
        last_ns: Log time of the last message (0 if none).
    """

    bag: str
    recovered: bool
    messages: int
    topics: dict[str, int]
    kept_bytes: int
    torn_bytes: int
    first_ns: int
    last_ns: int


def complete_prefix(data: bytes) -> int:
    """Length of the prefix of an MCAP file made of complete records (before DataEnd).

    Raises:
        BagRecoveryError: not an MCAP file (bad magic or no header record).
    """
    if not data.startswith(MCAP_MAGIC):
        raise BagRecoveryError("not an MCAP file (bad magic)")
    pos = len(MCAP_MAGIC)
    if len(data) < pos + 9 or data[pos] != OP_HEADER:
        raise BagRecoveryError("the MCAP header record is missing or torn")
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if op in (OP_DATA_END, OP_FOOTER) or op == 0 or op >= _MAX_OP or end > len(data):
            break  # end of data section, zero fill after a crash, or a torn record
        pos = end
    return pos


def _closing_records() -> bytes:
    data_end = bytes([OP_DATA_END]) + struct.pack("<QI", 4, 0)  # data section CRC: not computed
    footer = bytes([OP_FOOTER]) + struct.pack("<QQQI", 20, 0, 0, 0)  # no summary
    return data_end + footer + MCAP_MAGIC


def bag_is_complete(bag: Path) -> bool:
    """True when the bag has ``metadata.yaml`` and rosbags opens it."""
    from rosbags.rosbag2 import Reader

    if not (bag / "metadata.yaml").is_file():
        return False
    try:
        with Reader(bag):
            return True
    except Exception:
        return False


def recover_bag(path: Path | str) -> RecoveryReport:
    """Rebuild a killed recording in place: a readable indexed MCAP and ``metadata.yaml``.

    Args:
        path: The bag directory, or the ``OUT.mcap`` name given to ``record``.

    Raises:
        BagRecoveryError: no MCAP file in the bag, not an MCAP, or nothing complete.
    """
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.rosbag2.storage_mcap import McapReader

    from companion.recording.bag import bag_dir_for

    p = Path(path)
    bag = p if p.is_dir() else bag_dir_for(p)
    mcap = bag / f"{bag.name}.mcap"
    if not mcap.is_file():
        found = sorted(bag.glob("*.mcap")) if bag.is_dir() else []
        if len(found) != 1:
            raise BagRecoveryError(f"{bag}: no recording ({bag.name}.mcap) to recover")
        mcap = found[0]
    if bag_is_complete(bag):
        with Reader(bag) as reader:
            topics = {c.topic: c.msgcount for c in reader.connections}
            return RecoveryReport(
                str(bag), False, reader.message_count, topics, mcap.stat().st_size, 0,
                reader.start_time if reader.message_count else 0,
                reader.end_time if reader.message_count else 0,
            )  # fmt: skip
    data = mcap.read_bytes()
    try:
        keep = complete_prefix(data)
    except BagRecoveryError:
        if data and not MCAP_MAGIC.startswith(data[: len(MCAP_MAGIC)]):
            raise BagRecoveryError(f"{mcap}: not an MCAP file (bad magic)") from None
        keep = 0  # killed between creating the file and its first flush: nothing recorded
    salvage = bag / f".{mcap.stem}.salvage.mcap"
    work = bag.parent / f".{bag.name}.recovering"
    shutil.rmtree(work, ignore_errors=True)
    try:
        conns: list[Any] = []
        msgs: list[tuple[Any, int, bytes]] = []
        if keep:
            salvage.write_bytes(data[:keep] + _closing_records())
            scan = McapReader(salvage)
            scan.open()
            try:
                conns = list(scan.connections)
                msgs = sorted(scan.messages_scan(conns), key=lambda m: m[1])
            finally:
                scan.close()
        work.mkdir()
        out_bag = work / bag.name
        writer = Writer(out_bag, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        new = {}
        for c in conns:
            new[c.id] = writer.add_connection(
                c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest or "RIHS01_unknown"
            )
        if not conns:
            # Killed before the first flush (schemas and channels): nothing was
            # recorded; an empty bag with the recorder's topics says exactly that.
            from companion.recording.bag import TOPICS
            from companion.ros.messages import get_codec

            typestore = get_codec("jazzy").typestore
            for topic, typ in TOPICS.items():
                writer.add_connection(topic, typ, typestore=typestore)
        counts: dict[str, int] = {c.topic: 0 for c in conns}
        for conn, t, raw in msgs:
            writer.write(new[conn.id], t, raw)
            counts[conn.topic] += 1
        writer.close()
        os.replace(out_bag / f"{bag.name}.mcap", bag / f"{bag.name}.mcap")
        if mcap != bag / f"{bag.name}.mcap":
            mcap.unlink()
        os.replace(out_bag / "metadata.yaml", bag / "metadata.yaml")
    except BagRecoveryError:
        raise
    except Exception as err:
        raise BagRecoveryError(f"{mcap}: cannot recover: {err}") from err
    finally:
        salvage.unlink(missing_ok=True)
        shutil.rmtree(work, ignore_errors=True)
    return RecoveryReport(
        str(bag), True, len(msgs), counts, keep, len(data) - keep,
        msgs[0][1] if msgs else 0, msgs[-1][1] if msgs else 0,
    )  # fmt: skip
