"""LandmarkList CDR → sensor::LandmarkData and the other pure conversions (no library needed)."""

from __future__ import annotations

import math
import struct

import pytest

from companion.ros.messages import LandmarkEntry, LandmarkList, get_codec
from tools.cartographer import (
    CartographerInputError,
    compose,
    inverse,
    landmark_data_from_list,
    seconds_to_universal,
    stamp_to_universal,
    universal_to_seconds,
)
from tools.cartographer.conversion import UTS_EPOCH_OFFSET_S, lua_literal, lua_overrides


def _align(buf: bytearray, n: int) -> None:
    # CDR aligns relative to the end of the 4-byte encapsulation header.
    while (len(buf) - 4) % n:
        buf.append(0)


def _string(buf: bytearray, s: str) -> None:
    _align(buf, 4)
    raw = s.encode() + b"\0"
    buf += struct.pack("<I", len(raw)) + raw


def landmark_list_cdr(sec: int, nanosec: int, frame: str,
                      entries: list[tuple[str, tuple[float, ...], float, float]]) -> bytes:
    """A LandmarkList in little-endian CDR, assembled by hand from the message definition."""
    buf = bytearray(b"\x00\x01\x00\x00")
    buf += struct.pack("<iI", sec, nanosec)
    _string(buf, frame)
    _align(buf, 4)
    buf += struct.pack("<I", len(entries))
    for eid, pose, tw, rw in entries:
        _string(buf, eid)
        _align(buf, 8)
        buf += struct.pack("<7d", *pose)  # position x y z, orientation x y z w
        buf += struct.pack("<2d", tw, rw)
    return bytes(buf)


ENTRIES = [
    ("anchor-7", (1.25, -0.5, 1.75, 0.0, 0.0, math.sin(0.3), math.cos(0.3)), 12.5, 0.0),
    ("b", (-3.0, 2.0, 0.25, 0.5, 0.5, 0.5, 0.5), 0.0, 3.0),
]


def test_hand_built_cdr_matches_rosbags() -> None:
    lst = LandmarkList(stamp_ns=1_700_000_123_456_789_123, frame_id="base_link",
                       landmarks=tuple(
                           LandmarkEntry(id=e[0], x=e[1][0], y=e[1][1], z=e[1][2], qx=e[1][3],
                                         qy=e[1][4], qz=e[1][5], qw=e[1][6],
                                         translation_weight=e[2], rotation_weight=e[3])
                           for e in ENTRIES))
    sec, nsec = divmod(lst.stamp_ns, 10**9)
    assert landmark_list_cdr(sec, nsec, "base_link", ENTRIES) == \
        get_codec().encode_landmark_list_value(lst)


def test_landmark_list_cdr_to_landmark_data_field_by_field() -> None:
    sec, nsec = 1_234_567, 987_654_349  # nsec rounds down to ...543 ticks (FromRos: +50, /100)
    data = landmark_data_from_list(
        get_codec().decode_landmark_list(landmark_list_cdr(sec, nsec, "base_link", ENTRIES)))
    assert data.time == (sec + UTS_EPOCH_OFFSET_S) * 10_000_000 + 9_876_543
    assert len(data.observations) == 2
    for obs, (eid, pose, tw, rw) in zip(data.observations, ENTRIES, strict=True):
        assert obs.id == eid
        assert obs.translation == pose[:3]
        # Eigen::Quaterniond(w, x, y, z), as cartographer_ros' ToEigen builds it.
        assert obs.rotation == (pose[6], pose[3], pose[4], pose[5])
        assert obs.translation_weight == tw
        assert obs.rotation_weight == rw


def test_from_ros_rounding_to_100ns_ticks() -> None:
    base = UTS_EPOCH_OFFSET_S * 10_000_000
    assert stamp_to_universal(0, 49) == base
    assert stamp_to_universal(0, 50) == base + 1
    assert stamp_to_universal(2, 999_999_999) == base + 3 * 10_000_000
    assert seconds_to_universal(1.5) == base + 15_000_000
    assert universal_to_seconds(seconds_to_universal(12.3456789)) == pytest.approx(12.3456789,
                                                                                   abs=1e-7)


def test_landmark_list_frames_refused() -> None:
    cdr = landmark_list_cdr(1, 0, "/base_link", ENTRIES)
    with pytest.raises(CartographerInputError, match="leading slash"):
        landmark_data_from_list(get_codec().decode_landmark_list(cdr))
    cdr = landmark_list_cdr(1, 0, "uwb_tag", ENTRIES)
    with pytest.raises(CartographerInputError, match="tracking frame"):
        landmark_data_from_list(get_codec().decode_landmark_list(cdr))
    bad = [("x", (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0), 1.0, 0.0)]
    with pytest.raises(CartographerInputError, match="norm"):
        cdr = landmark_list_cdr(1, 0, "base_link", bad)
        landmark_data_from_list(get_codec().decode_landmark_list(cdr))


def test_lua_literals_and_keys() -> None:
    assert lua_literal(True) == "true"
    assert lua_literal(10) == "10"
    assert lua_literal(1e-5) == "1e-05"
    assert lua_literal('a"b') == '"a\\"b"'
    with pytest.raises(CartographerInputError):
        lua_literal(float("nan"))
    assert lua_overrides({"POSE_GRAPH.optimize_every_n_nodes": 10}) == [
        ("POSE_GRAPH.optimize_every_n_nodes", "10")]
    for key in ("optimize_every_n_nodes", "POSE_GRAPH.x = 1; os.exit()", "A..b"):
        with pytest.raises(CartographerInputError, match="dotted"):
            lua_overrides({key: 1})


def test_pose_algebra() -> None:
    a, b = (1.0, 2.0, 0.5), (-0.3, 0.7, -1.2)
    c = compose(a, b)
    back = compose(inverse(a), c)
    assert back == pytest.approx(b)
