"""Parser for Nooploop LinkTrack NLink binary frames: NodeFrame2 and TagFrame0 ranges.

Every NLink frame starts with ``0x55`` and a function mark and ends with a
checksum byte, the sum of all earlier bytes mod 256. Layouts (offsets from the
frame start, little-endian, int24 signed; established from the public
nooploop-dev/nlink_unpack structure definitions):

NodeFrame2 (mark ``0x04``, variable): u16 frame length at 2, role 4, id 5,
system time u32 at 6, pos 3 x int24 at 13 (mm), valid node count at 118 (119-byte
fixed part), then per node 13 bytes ``role, id, dis int24 (mm), fp_rssi,
rx_rssi, system time u32, 2 reserved`` (RSSI byte / -2 = dBm), then the checksum.
The frame length must equal 119 + 13 n + 1. NodeFrame3 (mark ``0x05``) is the
same with a 21-byte fixed part (count at 20) and 7-byte nodes (no system time).

TagFrame0 (mark ``0x01``, fixed 128 B): id 2, role 3, pos 3 x int24 at 4,
vel at 13, dis_arr 8 x int24 at 22 (mm, to anchors A0..A7), checksum at 127.
A zero distance is taken as "no range to that anchor" and not reported.

Other frames with a length field (NodeFrame0/1/4/5/6, AoA NodeFrame0: marks 0x02,
0x03, 0x06..0x09)
and AnchorFrame0 (0x00, fixed 896 B, tail byte 0xEE) are verified and reported as
``unsupported_frame``: they carry no ranges we use. A bad checksum gives a
``bad_checksum`` event and the parser resynchronises at the next ``0x55``.

Anchor ids are ``A<id>`` for anchors and ``T<id>`` for tags (Nooploop's own
naming); other roles are ``R<role>-<id>``.
"""

from __future__ import annotations

from edge.protocols.base import (
    BinaryParser,
    Event,
    Frame,
    ParseErrorEvent,
    Position,
    RawRange,
    register,
    sample,
)

HEADER = 0x55
MARK_ANCHOR_FRAME0 = 0x00
MARK_TAG_FRAME0 = 0x01
MARK_NODE_FRAME2 = 0x04
MARK_NODE_FRAME3 = 0x05
# Ranging frames with a length field: mark -> (name, fixed part size, node size).
# The valid node count is the last byte of the fixed part; every node starts
# with role, id, dis int24, fp_rssi, rx_rssi.
_RANGING = {
    MARK_NODE_FRAME2: ("NodeFrame2", 119, 13),
    MARK_NODE_FRAME3: ("NodeFrame3", 21, 7),
}
# Other frames with a length field: mark -> (name, fixed part size). Verified and skipped.
_VARIABLE_MARKS = {
    0x02: ("NodeFrame0", 11),
    0x03: ("NodeFrame1", 27),
    0x06: ("NodeFrame4", 21),
    0x07: ("AoA NodeFrame0", 21),
    0x08: ("NodeFrame5", 24),
    0x09: ("NodeFrame6", 14),
}
TAG_FRAME0_SIZE = 128
ANCHOR_FRAME0_SIZE = 896
_ROLE_PREFIX = {1: "A", 2: "T"}
MAX_ROLE = 6  # node, anchor, tag, console, dt master, dt slave, monitor
# Offset of the frame's own role byte, checked as a plausibility test on top of
# the checksum so that random bytes are even less likely to pass as a frame.
_ROLE_OFFSET = {
    MARK_TAG_FRAME0: 3,
    MARK_NODE_FRAME2: 4,
    MARK_NODE_FRAME3: 4,
    MARK_ANCHOR_FRAME0: ANCHOR_FRAME0_SIZE - 2,
}


def checksum(data: bytes | bytearray) -> int:
    """NLink checksum: the sum of ``data`` mod 256 (of all bytes before the checksum)."""
    return sum(data) & 0xFF


def _int24(buf: bytes | bytearray, off: int) -> int:
    return int.from_bytes(buf[off : off + 3], "little", signed=True)


def _node_id(role: int, node_id: int) -> str:
    prefix = _ROLE_PREFIX.get(role)
    return f"{prefix}{node_id}" if prefix else f"R{role}-{node_id}"


def _position(buf: bytes | bytearray, off: int) -> Position | None:
    x, y, z = (_int24(buf, off + 3 * i) for i in range(3))
    if x == y == z == 0:
        return None  # no fix (e.g. distance-only mode)
    return Position(x / 1000.0, y / 1000.0, z / 1000.0)


def _plausible(frame: bytes) -> bool:
    mark = frame[1]
    off = _ROLE_OFFSET.get(mark)
    if off is not None and frame[off] > MAX_ROLE:
        return False
    if mark in _RANGING:
        _, fixed, node = _RANGING[mark]
        return all(frame[fixed + i * node] <= MAX_ROLE for i in range(frame[fixed - 1]))
    return True


@register
class LinkTrackParser(BinaryParser):
    """Nooploop LinkTrack NLink frames (NodeFrame2 and TagFrame0 carry ranges)."""

    name = "linktrack"
    garbage_detail = "bytes skipped looking for 0x55"

    def _drain(self, events: list[Event], final: bool) -> None:
        buf = self._buf
        while buf:
            if buf[0] != HEADER:
                nxt = buf.find(HEADER, 1)
                self._skip(len(buf) if nxt < 0 else nxt, events)
                continue
            length = self._frame_length(final)
            if length is None:
                return  # wait for more bytes
            if length == 0:
                self._skip(1, events)
                continue
            frame = bytes(buf[:length])
            mark = frame[1]
            tail_ok = (
                frame[-1] == 0xEE
                if mark == MARK_ANCHOR_FRAME0
                else checksum(frame[:-1]) == frame[-1]
            )
            if tail_ok and not _plausible(frame):
                self._skip(1, events)  # checksum matched by chance: not a frame
                continue
            if not tail_ok:
                self._end_garbage(events)
                events.append(
                    ParseErrorEvent(
                        "bad_checksum", sample(frame), f"mark 0x{mark:02x}, {length} bytes"
                    )
                )
                self._skip(1, events)
                continue
            self._end_garbage(events)
            del buf[:length]
            events.append(self._decode(frame))

    def _frame_length(self, final: bool) -> int | None:
        """Length of the candidate frame at the buffer start; 0: not a frame; None: wait."""
        buf = self._buf
        wait = 0 if final else None
        if len(buf) < 2:
            return wait
        mark = buf[1]
        if mark == MARK_TAG_FRAME0:
            need = TAG_FRAME0_SIZE
        elif mark == MARK_ANCHOR_FRAME0:
            need = ANCHOR_FRAME0_SIZE
        elif mark in _RANGING or mark in _VARIABLE_MARKS:
            if len(buf) < 4:
                return wait
            need = buf[2] | buf[3] << 8
            fixed = _RANGING[mark][1] if mark in _RANGING else _VARIABLE_MARKS[mark][1]
            if need < fixed + 1:
                return 0
        else:
            return 0
        if need > self.max_buffer:
            return 0  # could never be held, so it is not a frame we can take
        if mark in _RANGING:
            _, fixed, node = _RANGING[mark]
            if len(buf) < fixed:
                return wait
            if need != fixed + node * buf[fixed - 1] + 1:
                return 0
        if len(buf) < need:
            return wait
        return need

    def _decode(self, frame: bytes) -> Event:
        mark = frame[1]
        if mark in _RANGING:
            _, fixed, node = _RANGING[mark]
            ranges = []
            for i in range(frame[fixed - 1]):
                off = fixed + i * node
                role, node_id = frame[off], frame[off + 1]
                ranges.append(
                    RawRange(
                        _node_id(role, node_id),
                        _int24(frame, off + 2) / 1000.0,
                        rx_power_dbm=frame[off + 6] / -2.0,
                        fp_power_dbm=frame[off + 5] / -2.0,
                    )
                )
            # Only NodeFrame2 carries the tag's own position (pos_3d at 13).
            pos = _position(frame, 13) if mark == MARK_NODE_FRAME2 else None
            return Frame(self.name, tuple(ranges), pos)
        if mark == MARK_TAG_FRAME0:
            ranges = []
            for i in range(8):
                dis = _int24(frame, 22 + 3 * i)
                if dis != 0:
                    ranges.append(RawRange(f"A{i}", dis / 1000.0))
            return Frame(self.name, tuple(ranges), _position(frame, 4))
        kind = "AnchorFrame0" if mark == MARK_ANCHOR_FRAME0 else _VARIABLE_MARKS[mark][0]
        return ParseErrorEvent(
            "unsupported_frame",
            sample(frame),
            f"{kind} (mark 0x{mark:02x}, {len(frame)} B) verified but carries no ranges",
        )
