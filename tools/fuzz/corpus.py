"""Valid device output for every registered parser: real sample lines and spec-built binary frames.

Text samples are lines real devices printed, as quoted in public repositories
(see the project's device notes). No binary capture of a DWM1001 TLV answer or
a LinkTrack NodeFrame2/TagFrame0 was available, so those frames are built here
from the published layouts by small encoders; the one real NLink capture, the
NodeFrame1 of nooploop-dev/nlink_unpack ``example.c``, checks the checksum and
length framing. Each ``VALID[name]`` item decodes, on its own, to exactly one
``Frame`` (the parser tests assert the decoded values).
"""

from __future__ import annotations

import struct

# --- DWM1001 shell (lec / les / lep) -----------------------------------------------

LEC_4 = (
    b"DIST,4,AN0,022E,7.94,8.03,0.00,3.44,AN1,9280,7.95,0.00,0.00,5.68,AN2,DCAE,0.00,8.03,"
    b"0.00,7.76,AN3,5431,0.00,0.00,0.00,8.73,POS,6.95,5.37,-1.97,52\r\n"
)
LEC_3 = (
    b"DIST,3,AN0,2F2F,3.05,2.68,0.00,2.20,AN1,2ED0,3.02,0.00,0.00,2.23,AN2,2BA2,0.00,0.00,"
    b"0.00,3.13,POS,1.76,1.59,0.51,40\r\n"
)
# Negative anchor coordinate (the "AN1,2C9D,-0.04,2.91,..." fragment), no POS (no fix).
LEC_NEGATIVE = b"DIST,2,AN0,2F2F,3.05,2.68,0.00,2.20,AN1,2C9D,-0.04,2.91,0.00,2.23\r\n"
# The corrupted line Rutgers logged: a truncated AN3 group followed by a whole one.
LEC_CORRUPT = (
    b"DIST,4,AN0,022E,7.94,8.03,0.00,3.44,AN1,9280,7.95,0.00,0.00,5.68,"
    b"AN3,15BA,0.00,0,AN3,15BA,0.00,0.00,0.00,0.00\r\n"
)
LES = (
    b"022E[7.94,8.03,0.00]=3.38 9280[7.95,0.00,0.00]=5.49 DCAE[0.00,8.03,0.00]=7.73 "
    b"5431[0.00,0.00,0.00]=9.01 le_us=3082 est[6.97,5.17,-1.77,53]\r\n"
)
LEP = b"POS,7.10,5.24,-2.03,53\r\n"
# Custom-firmware integer-mm variant (Rutgers); groups beyond AN0 reconstructed in the same form.
LEC_MM = (
    b"DIST,4;[AN0,C584,160,0,-1510]=[1176,100];[AN1,9280,7950,0,0]=[5680,98];"
    b"[AN2,DCAE,0,8030,0]=[7760,100];[AN3,5431,0,0,0]=[8730,97];POS=[502,827,803,58];"
    b"ACC=[-512,768,9449];UWBLOCALTIME,38439537;\r\n"
)
LEP_LISTENER = b"POS,1,TEST1,1.23,4.56,7.89,20,86\r\n"
LEC_PROMPT = b"dwm> lec\r\n"

# --- arduino-dw1000 DW1000Ranging ----------------------------------------------------

DW1000_RANGE = b"from: 1782\t Range: 1.23 m\t RX power: -78.45 dBm\r\n"
DW1000_ADDED = b"ranging init; 1 device added ! ->  short:1782\r\n"
DW1000_DELETED = b"delete inactive device: 1782\r\n"
DW1000_TAG_MONITOR = b"13:38:49.068 -> [TAG] A2 = 3.28 m\r\n"
DW1000_GARBAGE_RANGE = b"from: 1782\t Range: -4500.00 m\t RX power: -81.02 dBm\r\n"
DW1000_BANNER = (
    b"### TAG ###\r\ndevice address: 7D:00:22:EA:82:60:3B:9C\r\n" + DW1000_ADDED + DW1000_DELETED
)

# --- plain CSV --------------------------------------------------------------------------

CSV_HEADER = b"anchor_id,range_m,rx_power_dbm\n"
CSV_LINES = (b"B,3.25,-80.1\n", b"2f2f,2.20\r\n", b"A,12.5\n")

# --- DWM1001 TLV ----------------------------------------------------------------------------

# The notes' spec-consistent test vector: 2 anchors, tag at 1.59/1.65/1.27 m, qf 44.
TLV_SPEC_VECTOR = bytes.fromhex(
    "40 01 00 41 0d 36 06 00 00 72 06 00 00 f6 04 00 00 2c 49 29 02 2f 2f a2 08 00 00 64 ea"
    " 0b 00 00 78 0a 00 00 00 00 00 00 64 9d 2c 56 09 00 00 64 d8 ff ff ff 5e 0b 00 00 00"
    " 00 00 00 64"
)


def tlv_loc_get(
    pos_mm: tuple[int, int, int],
    qf: int,
    anchors: list[tuple[int, int, int, tuple[int, int, int], int]],
) -> bytes:
    """A tag's ``dwm_loc_get`` answer; anchors are (addr, dist_mm, dist_qf, xyz_mm, pos_qf)."""
    body = b"".join(struct.pack("<HiBiiiB", a, d, q, *xyz, pq) for a, d, q, xyz, pq in anchors)
    return (
        b"\x40\x01\x00\x41\x0d"
        + struct.pack("<iiiB", *pos_mm, qf)
        + bytes([0x49, 1 + len(body), len(anchors)])
        + body
    )


def tlv_loc_get_anchor(
    pos_mm: tuple[int, int, int], qf: int, entries: list[tuple[int, int, int]]
) -> bytes:
    """An anchor's ``dwm_loc_get`` answer; entries are (addr64, dist_mm, qf)."""
    body = b"".join(struct.pack("<QiB", a, d, q) for a, d, q in entries)
    return (
        b"\x40\x01\x00\x41\x0d"
        + struct.pack("<iiiB", *pos_mm, qf)
        + bytes([0x48, 1 + len(body), len(entries)])
        + body
    )


TLV_NEGATIVE = tlv_loc_get(
    (-1500, 2300, -20),
    61,
    [(0x022E, 3440, 100, (7940, 8030, 0), 100), (0xDCAE, -120, 5, (0, -8030, 0), 90)],
)
TLV_ANCHOR = tlv_loc_get_anchor((7940, 8030, 0), 100, [(0xDECA0000000A2F2F, 5120, 100)])
TLV_NO_ANCHORS = tlv_loc_get((100, 200, 300), 10, [])

# --- Nooploop LinkTrack NLink -------------------------------------------------------------

# Real capture: NodeFrame1 from nooploop-dev/nlink_unpack example.c (length 0x44, checksum 0x8e).
NODEFRAME1_FIXTURE = bytes.fromhex(
    "55 03 44 00 03 00 e8 80 00 00 00 86 00 00 01 51 01 e8 01 f2 02 02 92 09 48 13 02 02 00 5f"
    " 0b 00 86 09 00 9b ff ff c9 37 8a 34 06 ee 37 3f aa 02 02 93 09 00 45 09 00 c4 fc ff 8d"
    " 09 00 66 09 00 c4 fc ff 8e"
)


def _int24(v: int) -> bytes:
    return v.to_bytes(3, "little", signed=True)


def _with_checksum(frame: bytearray) -> bytes:
    frame[-1] = sum(frame[:-1]) & 0xFF
    return bytes(frame)


def node_frame2(
    tag_id: int,
    nodes: list[tuple[int, int, int, int, int]],
    pos_mm: tuple[int, int, int] = (0, 0, 0),
) -> bytes:
    """A NodeFrame2 (mark 0x04); nodes are (role, id, dis_mm, fp_rssi_byte, rx_rssi_byte)."""
    n = len(nodes)
    frame = bytearray(119 + 13 * n + 1)
    frame[0:2] = b"\x55\x04"
    frame[2:4] = len(frame).to_bytes(2, "little")
    frame[4], frame[5] = 2, tag_id  # role tag
    frame[6:10] = (123456).to_bytes(4, "little")
    frame[13:22] = b"".join(_int24(v) for v in pos_mm)
    frame[116:118] = (4950).to_bytes(2, "little")  # 4.95 V
    frame[118] = n
    for i, (role, nid, dis, fp, rx) in enumerate(nodes):
        off = 119 + 13 * i
        frame[off : off + 7] = bytes([role, nid]) + _int24(dis) + bytes([fp, rx])
        frame[off + 7 : off + 11] = (1000 + i).to_bytes(4, "little")
    return _with_checksum(frame)


def node_frame3(tag_id: int, nodes: list[tuple[int, int, int, int, int]]) -> bytes:
    """A NodeFrame3 (mark 0x05); nodes are (role, id, dis_mm, fp_rssi_byte, rx_rssi_byte)."""
    n = len(nodes)
    frame = bytearray(21 + 7 * n + 1)
    frame[0:2] = b"\x55\x05"
    frame[2:4] = len(frame).to_bytes(2, "little")
    frame[4], frame[5] = 2, tag_id
    frame[20] = n
    for i, (role, nid, dis, fp, rx) in enumerate(nodes):
        off = 21 + 7 * i
        frame[off : off + 7] = bytes([role, nid]) + _int24(dis) + bytes([fp, rx])
    return _with_checksum(frame)


def tag_frame0(tag_id: int, dis_mm: list[int], pos_mm: tuple[int, int, int]) -> bytes:
    """A TagFrame0 (mark 0x01, 128 B) with distances to A0..A7 (0 = no range)."""
    frame = bytearray(128)
    frame[0:2] = b"\x55\x01"
    frame[2], frame[3] = tag_id, 2
    frame[4:13] = b"".join(_int24(v) for v in pos_mm)
    frame[22:46] = b"".join(_int24(v) for v in dis_mm)
    return _with_checksum(frame)


NODE_FRAME2_4 = node_frame2(
    0,
    [(1, 0, 3440, 160, 150), (1, 1, 5680, 170, 158), (1, 2, 7760, 180, 164), (1, 3, -25, 190, 170)],
    pos_mm=(6950, 5370, -1970),
)
NODE_FRAME3_2 = node_frame3(1, [(1, 0, 12345, 170, 160), (1, 7, 800, 160, 150)])
TAG_FRAME0 = tag_frame0(3, [3440, 5680, 0, 8730, 0, 0, 0, 0], (1590, 1650, 1270))

VALID: dict[str, list[bytes]] = {
    "dwm1001-lec": [LEC_4, LEC_3, LEC_NEGATIVE, LEC_CORRUPT, LES, LEP, LEP_LISTENER, LEC_MM],
    "dw1000-ranging": [DW1000_RANGE, DW1000_TAG_MONITOR, DW1000_GARBAGE_RANGE],
    "csv": list(CSV_LINES),
    "dwm1001-tlv": [TLV_SPEC_VECTOR, TLV_NEGATIVE, TLV_ANCHOR, TLV_NO_ANCHORS],
    "linktrack": [NODE_FRAME2_4, NODE_FRAME3_2, TAG_FRAME0],
}
"""Per protocol: byte strings that each decode, alone, to exactly one ``Frame``."""

NOISE: dict[str, list[bytes]] = {
    "dwm1001-lec": [LEC_PROMPT, b"dwm> \r\n", b"\r\n"],
    "dw1000-ranging": [DW1000_BANNER],
    "csv": [CSV_HEADER, b"# comment\n"],
    "dwm1001-tlv": [b"\x40\x01\x00"],
    "linktrack": [NODEFRAME1_FIXTURE],
}
"""Per protocol: valid device output that decodes to no ``Frame`` (status, prompts, acks)."""

LINE_PROTOCOLS = frozenset({"dwm1001-lec", "dw1000-ranging", "csv"})
"""Protocols whose frames are newline-terminated lines."""
