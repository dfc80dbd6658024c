"""CDR messages: golden tests against real ROS 2 bytes, pinned LandmarkList bytes."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.fusion import LandmarkObservation as Obs
from companion.errors import RosMessageError
from companion.ros.messages import (
    LANDMARK_LIST,
    LASER_SCAN,
    ODOMETRY,
    POSE_STAMPED,
    TF_MESSAGE,
    LandmarkEntry,
    LandmarkList,
    LaserScan,
    Odometry,
    PoseStamped,
    RosCodec,
    Transform,
    get_codec,
)

CODEC = get_codec("jazzy")


def _bag(datasets: Path) -> Path:
    return datasets / "tiers_rosbag2" / "over_parallel"


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_every_real_tf_message_decodes_and_reencodes_byte_identically(
    datasets: Path, distro: str
) -> None:
    from rosbags.rosbag2 import Reader

    codec = get_codec(distro)  # type: ignore[arg-type]
    n = 0
    frames: set[tuple[str, str]] = set()
    with Reader(_bag(datasets)) as reader:
        conns = [c for c in reader.connections if c.topic == "/tf"]
        assert conns and all(c.msgtype == TF_MESSAGE for c in conns)
        for _conn, _t, raw in reader.messages(connections=conns):
            transforms = codec.decode_tf(raw)
            assert transforms
            for tr in transforms:
                frames.add((tr.parent, tr.child))
                assert tr.stamp_ns > 1_600_000_000 * 10**9
            assert codec.encode_tf(transforms) == bytes(raw)
            n += 1
    assert n == 1008
    assert ("world", "uwb_02") in frames


def test_real_pose_stamped_messages_reencode_byte_identically(datasets: Path) -> None:
    from rosbags.rosbag2 import Reader

    codec = get_codec("jazzy")
    n = 0
    with Reader(_bag(datasets)) as reader:
        conns = [c for c in reader.connections if c.msgtype == POSE_STAMPED]
        assert conns
        for _conn, _t, raw in reader.messages(connections=conns):
            pose = codec.decode_pose_stamped(raw)
            assert codec.encode_pose_stamped(pose) == bytes(raw)
            n += 1
    assert n > 2000


# One entry, stamp 1700000000.123456789, frame base_link: 116 bytes (the notes' figure).
PINNED_ONE = (
    "0001000000f1536515cd5b070a000000626173655f6c696e6b000000010000000200000041000000"
    "00000000000000000000f83f00000000000002c0333333333333fb3f0000000000000000000000000000"
    "00000000000000000000000000000000f03f00000000000024400000000000000000"
)
PINNED_EMPTY = "0001000001000000020000000a000000626173655f6c696e6b00000000000000"


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_landmark_list_bytes_are_pinned(distro: str) -> None:
    obs = [Obs(id="A", x=1.5, y=-2.25, z=1.7, translation_weight=10.0, rotation_weight=0.0)]
    data = get_codec(distro).encode_landmark_list(1_700_000_000_123_456_789, "base_link", obs)  # type: ignore[arg-type]
    assert data.hex() == PINNED_ONE
    assert len(data) == 116
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header
    empty = get_codec(distro).encode_landmark_list(1_000_000_002, "base_link", [])  # type: ignore[arg-type]
    assert empty.hex() == PINNED_EMPTY


def test_landmark_list_round_trips() -> None:
    obs = [
        Obs(id="B", x=9.0, y=2.1, z=1.7, translation_weight=12.5, rotation_weight=0.0),
        Obs(id="022E", x=-3.0, y=0.25, z=0.0, translation_weight=1.0, rotation_weight=0.5),
    ]
    lst = CODEC.decode_landmark_list(CODEC.encode_landmark_list(42, "base_link", obs))
    assert lst == LandmarkList(
        stamp_ns=42,
        frame_id="base_link",
        landmarks=(
            LandmarkEntry("B", 9.0, 2.1, 1.7, 0.0, 0.0, 0.0, 1.0, 12.5, 0.0),
            LandmarkEntry("022E", -3.0, 0.25, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.5),
        ),
    )


def test_landmark_list_field_is_landmarks_and_hash_is_the_known_one() -> None:
    codec = RosCodec("jazzy")
    cls = codec.typestore.types[LANDMARK_LIST]
    assert "landmarks" in cls.__dataclass_fields__
    assert "landmark" not in cls.__dataclass_fields__
    expected = "RIHS01_91cf75ebb6b5419b66923085970174af6122b71136d9aac7d98bffe3c2eed2bb"
    assert codec.type_hash(LANDMARK_LIST) == expected
    assert RosCodec("humble").type_hash(LANDMARK_LIST) == expected
    assert codec.type_hash(TF_MESSAGE) == (
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    )


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.text(min_size=0, max_size=8),
            st.floats(allow_nan=False, allow_infinity=False, width=64),
            st.floats(allow_nan=False, allow_infinity=False, width=64),
            st.floats(min_value=0, max_value=1e6),
        ),
        max_size=5,
    ),
    st.integers(min_value=0, max_value=(2**31 - 1) * 10**9),
)
def test_landmark_list_round_trip_property(
    entries: list[tuple[str, float, float, float]], stamp: int
) -> None:
    obs = [Obs(id=i, x=x, y=y, z=0.3, translation_weight=w) for i, x, y, w in entries]
    lst = CODEC.decode_landmark_list(CODEC.encode_landmark_list(stamp, "base_link", obs))
    assert lst.stamp_ns == stamp
    assert [(e.id, e.x, e.y, e.translation_weight) for e in lst.landmarks] == entries


def test_tf_and_pose_round_trip() -> None:
    codec = get_codec("humble")
    tfs = (
        Transform(5, "map", "odom", 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        Transform(5, "odom", "base_link", 0.5, 0.0, 0.0, 0.0, 0.0, 0.7071, 0.7071),
    )
    assert codec.decode_tf(codec.encode_tf(tfs)) == tfs
    pose = PoseStamped(7, "map", 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    assert codec.decode_pose_stamped(codec.encode_pose_stamped(pose)) == pose
    assert codec.decode_string(codec.encode_string('{"a": 1}')) == '{"a": 1}'


@pytest.mark.parametrize(
    "data",
    [b"", b"\x00\x01", b"\x00\x01\x00\x00\xff\xff\xff\xff", bytes.fromhex(PINNED_EMPTY) + b"\0" * 8,
     b"\x07\x07\x00\x00" + bytes(28)],
)
def test_bad_bytes_raise_ros_message_error(data: bytes) -> None:
    with pytest.raises(RosMessageError, match="LandmarkList"):
        CODEC.decode_landmark_list(data)


def test_bad_values_raise_ros_message_error() -> None:
    obs = [Obs(id="A", x=float("nan"), y=0.0, z=0.0, translation_weight=1.0)]
    with pytest.raises(RosMessageError, match="non-finite"):
        CODEC.encode_landmark_list(1, "base_link", obs)
    with pytest.raises(RosMessageError, match="must not start"):
        CODEC.encode_landmark_list(1, "/base_link", [])
    with pytest.raises(RosMessageError, match="negative"):
        CODEC.encode_landmark_list(-1, "base_link", [])
    with pytest.raises(RosMessageError, match="does not fit"):
        CODEC.encode_landmark_list(2**31 * 10**9, "base_link", [])
    with pytest.raises(RosMessageError, match="distro"):
        RosCodec("rolling")  # type: ignore[arg-type]


def test_old_landmark_field_name_same_bytes_different_hash() -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from companion.ros.messages import MSG_DIR, legacy_landmark_list_hash

    old = get_typestore(Stores.ROS2_JAZZY)
    types = get_types_from_msg(
        (MSG_DIR / "LandmarkEntry.msg").read_text(), "cartographer_ros_msgs/msg/LandmarkEntry"
    )
    types.update(get_types_from_msg(
        "std_msgs/Header header\ncartographer_ros_msgs/LandmarkEntry[] landmark\n", LANDMARK_LIST
    ))
    old.register(types)
    obs = [Obs(id="A", x=1.5, y=-2.25, z=1.7, translation_weight=10.0)]
    new_bytes = CODEC.encode_landmark_list(1_700_000_000_123_456_789, "base_link", obs)
    msg = old.deserialize_cdr(new_bytes, LANDMARK_LIST)
    assert msg.landmark[0].id == "A"
    assert bytes(old.serialize_cdr(msg, LANDMARK_LIST)) == new_bytes  # CDR is positional
    legacy = "RIHS01_a800ee2bd9dd4ddbfafcddc1d77b18e3423dc1f74cd850ae18cdd36d03336424"
    assert old.hash_rihs01(LANDMARK_LIST) == legacy == legacy_landmark_list_hash()
    assert legacy != get_codec("jazzy").type_hash(LANDMARK_LIST)


# -- nav_msgs/Odometry (the odometry relay) ----------------------------------------
def _rosbags_odometry(codec: RosCodec) -> tuple[bytes, Any]:
    """A nav_msgs/Odometry built and serialized by rosbags alone (not our converters)."""
    import numpy as np

    t = codec.typestore.types
    msg = t[ODOMETRY](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=1_700_000_000, nanosec=123_456_789),
            frame_id="odom",
        ),
        child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=12.5, y=-3.25, z=0.125),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.01, y=-0.02, z=0.3, w=0.95),
            ),
            covariance=np.arange(36, dtype=np.float64) * 0.5,
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](x=0.8, y=-0.05, z=0.0),
                angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.4),
            ),
            covariance=np.arange(36, dtype=np.float64) * -0.25,
        ),
    )
    return bytes(codec.typestore.serialize_cdr(msg, ODOMETRY)), msg


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_odometry_round_trips_rosbags_own_bytes(distro: str) -> None:
    codec = get_codec(distro)  # type: ignore[arg-type]
    raw, _ = _rosbags_odometry(codec)
    o = codec.decode_odometry(raw)
    assert o == Odometry(
        stamp_ns=1_700_000_000_123_456_789, frame_id="odom", child_frame_id="base_link",
        x=12.5, y=-3.25, z=0.125, qx=0.01, qy=-0.02, qz=0.3, qw=0.95,
        pose_covariance=tuple(i * 0.5 for i in range(36)),
        vx=0.8, vy=-0.05, vz=0.0, wx=0.0, wy=0.0, wz=0.4,
        twist_covariance=tuple(i * -0.25 for i in range(36)),
    )
    assert codec.encode_odometry(o) == raw


def test_odometry_bytes_match_a_hand_built_cdr() -> None:
    """The layout written out with struct, independent of rosbags (CDR v1, little endian)."""
    raw, _ = _rosbags_odometry(CODEC)
    cov_p = [i * 0.5 for i in range(36)]
    cov_t = [i * -0.25 for i in range(36)]
    body = struct.pack("<iI", 1_700_000_000, 123_456_789)
    body += struct.pack("<I", 5) + b"odom\0" + b"\0" * 3  # string, then align 4
    body += struct.pack("<I", 10) + b"base_link\0"
    body += b"\0" * (-len(body) % 8)  # doubles align to 8 (offsets after the header)
    body += struct.pack("<7d", 12.5, -3.25, 0.125, 0.01, -0.02, 0.3, 0.95)
    body += struct.pack("<36d", *cov_p)
    body += struct.pack("<6d", 0.8, -0.05, 0.0, 0.0, 0.0, 0.4)
    body += struct.pack("<36d", *cov_t)
    assert raw == b"\x00\x01\x00\x00" + body
    assert len(raw) == 4 + 40 + 8 * (7 + 36 + 6 + 36)


def test_odometry_type_hash_is_the_known_one() -> None:
    # The value rmw_zenoh on Jazzy puts in nav_msgs/Odometry keys and tokens.
    want = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    assert CODEC.type_hash(ODOMETRY) == want
    assert RosCodec("humble").type_hash(ODOMETRY) == want


@pytest.mark.parametrize(
    "data", [b"", b"\x00\x01\x00\x00" + bytes(30), b"garbage-garbage-garbage"])
def test_bad_odometry_bytes_raise_ros_message_error(data: bytes) -> None:
    with pytest.raises(RosMessageError, match="Odometry"):
        CODEC.decode_odometry(data)
    raw, _ = _rosbags_odometry(CODEC)
    with pytest.raises(RosMessageError, match="Odometry"):
        CODEC.decode_odometry(raw[:-1])
    with pytest.raises(RosMessageError, match="Odometry"):
        CODEC.decode_odometry(CODEC.encode_tf([]))


def test_odometry_covariance_must_have_36_entries() -> None:
    o = Odometry(1, "odom", "base_link", 0, 0, 0, 0, 0, 0, 1, pose_covariance=(0.0,) * 9)
    with pytest.raises(RosMessageError, match="36"):
        CODEC.encode_odometry(o)


# -- sensor_msgs/LaserScan (the wall fit) -------------------------------------------
def _rosbags_laser_scan(codec: RosCodec) -> bytes:
    """A sensor_msgs/LaserScan built and serialized by rosbags alone (not our converters)."""
    import numpy as np

    t = codec.typestore.types
    msg = t[LASER_SCAN](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=1_700_000_000, nanosec=987_654_321),
            frame_id="laser",
        ),
        angle_min=-1.5, angle_max=1.5, angle_increment=0.75, time_increment=0.0625,
        scan_time=0.125, range_min=0.25, range_max=12.0,
        ranges=np.array([1.0, 2.5, np.nan, np.inf, 0.125], dtype=np.float32),
        intensities=np.array([10.0, 20.0, 0.0, 0.0, 5.0], dtype=np.float32),
    )
    return bytes(codec.typestore.serialize_cdr(msg, LASER_SCAN))


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_laser_scan_round_trips_rosbags_own_bytes(distro: str) -> None:
    import numpy as np

    codec = get_codec(distro)  # type: ignore[arg-type]
    raw = _rosbags_laser_scan(codec)
    sc = codec.decode_laser_scan(raw)
    assert isinstance(sc, LaserScan)
    assert (sc.stamp_ns, sc.frame_id) == (1_700_000_000_987_654_321, "laser")
    assert (sc.angle_min, sc.angle_max, sc.angle_increment) == (-1.5, 1.5, 0.75)
    assert (sc.time_increment, sc.scan_time, sc.range_min, sc.range_max) == (
        0.0625, 0.125, 0.25, 12.0)
    np.testing.assert_array_equal(sc.ranges, [1.0, 2.5, np.nan, np.inf, 0.125])
    np.testing.assert_array_equal(sc.intensities, [10.0, 20.0, 0.0, 0.0, 5.0])
    assert sc.ranges.dtype == np.float32
    assert codec.encode_laser_scan(sc) == raw
    # Built from plain lists too (the simulator's and the tests' robot side).
    again = LaserScan(sc.stamp_ns, "laser", -1.5, 1.5, 0.75, 0.0625, 0.125, 0.25, 12.0,
                      np.array([1.0, 2.5, np.nan, np.inf, 0.125]),
                      np.array([10.0, 20.0, 0.0, 0.0, 5.0]))
    assert codec.encode_laser_scan(again) == raw


def test_laser_scan_bytes_match_a_hand_built_cdr() -> None:
    """The layout written out with struct, independent of rosbags (CDR v1, little endian)."""
    raw = _rosbags_laser_scan(CODEC)
    body = struct.pack("<iI", 1_700_000_000, 987_654_321)
    body += struct.pack("<I", 6) + b"laser\0" + b"\0" * 2  # string, then align 4
    body += struct.pack("<7f", -1.5, 1.5, 0.75, 0.0625, 0.125, 0.25, 12.0)
    body += struct.pack("<I5f", 5, 1.0, 2.5, float("nan"), float("inf"), 0.125)
    body += struct.pack("<I5f", 5, 10.0, 20.0, 0.0, 0.0, 5.0)
    assert raw == b"\x00\x01\x00\x00" + body


def test_laser_scan_type_hash_is_the_known_one() -> None:
    # The value rmw_zenoh on Jazzy puts in sensor_msgs/LaserScan keys and tokens.
    want = "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828"
    assert CODEC.type_hash(LASER_SCAN) == want
    assert RosCodec("humble").type_hash(LASER_SCAN) == want


@pytest.mark.parametrize(
    "data", [b"", b"\x00\x01\x00\x00" + bytes(30), b"garbage-garbage-garbage"])
def test_bad_laser_scan_bytes_raise_ros_message_error(data: bytes) -> None:
    with pytest.raises(RosMessageError, match="LaserScan"):
        CODEC.decode_laser_scan(data)
    raw = _rosbags_laser_scan(CODEC)
    with pytest.raises(RosMessageError, match="LaserScan"):
        CODEC.decode_laser_scan(raw[:-1])
    with pytest.raises(RosMessageError, match="LaserScan"):
        CODEC.decode_laser_scan(CODEC.encode_tf([]))
