import contextlib
import gzip
import math
import struct
from pathlib import Path

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from companion.cli import app
from companion.ros.pbstream import (
    MAGIC,
    LandmarkPose,
    PbstreamError,
    decode_pbstream,
    encode_pbstream,
    header_message,
    options_message,
    pose_graph_message,
    read_pbstream,
    site_landmarks,
    write_site_pbstream,
)
from shared.config import DockConfig, FrameConfig, RobotConfig, load_site
from tests.conftest import SITE_EXAMPLE

TWO = [LandmarkPose("B", 9.0, 1.13, 1.7), LandmarkPose("A", 27.0, -0.5, 0.0)]

# Hand-checked against the .proto field numbers (see companion/ros/pbstream.py) and against
# protobuf's own serializer below: PoseGraph{landmark_poses(5): {landmark_id(1) "B",
# global_pose(2): Rigid3d{translation(1): {x(1), y(2), z(3)}, rotation(2): {w(4) = 1}}}}.
GOLDEN_POSE_GRAPH = bytes.fromhex(
    "0a55"  # SerializedData.pose_graph, 85 bytes
    "2a2d"  # PoseGraph.landmark_poses, 45 bytes
    "0a0142"  # landmark_id "B"
    "1228"  # global_pose, 40 bytes
    "0a1b"  # translation, 27 bytes
    "090000000000002240"  # x 9.0
    "1114ae47e17a14f23f"  # y 1.13
    "19333333333333fb3f"  # z 1.7
    "1209"  # rotation, 9 bytes
    "21000000000000f03f"  # w 1.0 (x, y, z zero: not written)
    "2a24"  # second landmark, 36 bytes
    "0a0141"  # "A"
    "121f"  # 31 bytes
    "0a12"  # translation: y and x only (z = 0 is not written)
    "090000000000003b40"  # x 27.0
    "11000000000000e0bf"  # y -0.5
    "1209"
    "21000000000000f03f"
)


def test_golden_messages() -> None:
    assert header_message() == b"\x08\x02"
    assert options_message() == b"\x12\x00"
    assert pose_graph_message(TWO) == GOLDEN_POSE_GRAPH


def test_framing() -> None:
    data = encode_pbstream(TWO)
    assert data[:8] == bytes.fromhex("db01f55b7b1f1d7b")
    assert struct.unpack_from("<Q", data)[0] == MAGIC
    pos, payloads = 8, []
    while pos < len(data):
        (n,) = struct.unpack_from("<Q", data, pos)
        payloads.append(gzip.decompress(data[pos + 8 : pos + 8 + n]))
        pos += 8 + n
    assert pos == len(data)
    assert payloads == [b"\x08\x02", GOLDEN_POSE_GRAPH, b"\x12\x00"]
    assert encode_pbstream(TWO) == data  # deterministic (gzip mtime 0)


def _protobuf_classes() -> dict[str, type]:
    """The five messages built from descriptors (field numbers from the upstream .proto)."""
    pytest.importorskip("google.protobuf")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="t.proto", package="t", syntax="proto3")

    def msg(name: str, fields: list[tuple[str, int, int, str | None, bool]]) -> None:
        m = fdp.message_type.add(name=name)
        for fname, num, typ, tname, rep in fields:
            f = m.field.add(name=fname, number=num, type=typ)
            f.label = F.LABEL_REPEATED if rep else F.LABEL_OPTIONAL
            if tname:
                f.type_name = ".t." + tname

    d, s, m, u = F.TYPE_DOUBLE, F.TYPE_STRING, F.TYPE_MESSAGE, F.TYPE_UINT32
    msg("Vector3d", [("x", 1, d, None, False), ("y", 2, d, None, False), ("z", 3, d, None, False)])
    msg("Quaterniond", [(n, i + 1, d, None, False) for i, n in enumerate("xyzw")])
    msg("Rigid3d", [("translation", 1, m, "Vector3d", False), ("rotation", 2, m, "Quaterniond",
                                                                 False)])
    msg("LandmarkPose", [("landmark_id", 1, s, None, False), ("global_pose", 2, m, "Rigid3d",
                                                               False)])
    msg("PoseGraph", [("landmark_poses", 5, m, "LandmarkPose", True)])
    msg("Opts", [])
    msg("SerializedData", [("pose_graph", 1, m, "PoseGraph", False),
                           ("all_trajectory_builder_options", 2, m, "Opts", False)])
    msg("SerializationHeader", [("format_version", 1, u, None, False)])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return {
        n: message_factory.GetMessageClass(pool.FindMessageTypeByName("t." + n))
        for n in ("SerializedData", "SerializationHeader")
    }


def test_bytes_equal_protobufs_own_serializer() -> None:
    cls = _protobuf_classes()
    sd = cls["SerializedData"]()
    for lm in TWO:
        e = sd.pose_graph.landmark_poses.add()
        e.landmark_id = lm.id
        t = e.global_pose.translation
        t.x, t.y, t.z = lm.x, lm.y, lm.z
        e.global_pose.rotation.w = lm.qw
    assert sd.SerializeToString() == pose_graph_message(TWO)
    opts = cls["SerializedData"]()
    opts.all_trajectory_builder_options.SetInParent()
    assert opts.SerializeToString() == options_message()
    assert cls["SerializationHeader"](format_version=2).SerializeToString() == header_message()
    # And protobuf parses ours back to the same values.
    back = cls["SerializedData"].FromString(pose_graph_message(TWO))
    assert [p.landmark_id for p in back.pose_graph.landmark_poses] == ["B", "A"]
    assert back.pose_graph.landmark_poses[0].global_pose.translation.y == 1.13


_f = st.floats(-1e5, 1e5, allow_nan=False)


@st.composite
def _landmarks(draw: st.DrawFn) -> list[LandmarkPose]:
    ids = draw(st.lists(st.text(min_size=1, max_size=12), max_size=6, unique=True))
    out = []
    for i in ids:
        q = [draw(st.floats(-1, 1)) for _ in range(4)]
        n = math.sqrt(sum(v * v for v in q))
        q = [1.0, 0.0, 0.0, 0.0] if n < 1e-3 else [v / n for v in q]
        out.append(LandmarkPose(i, draw(_f), draw(_f), draw(_f), *q))
    return out


@settings(max_examples=60, deadline=None)
@given(_landmarks())
def test_round_trip(lms: list[LandmarkPose]) -> None:
    pb = decode_pbstream(encode_pbstream(lms))
    assert pb.format_version == 2
    assert pb.trajectories == pb.trajectory_options == 0
    for a, b in zip(pb.landmarks, lms, strict=True):
        assert a.id == b.id
        # Exact floats; a quaternion component of -0.0 may come back +0.0 only if written 0.
        assert (a.x, a.y, a.z, a.qw, a.qx, a.qy, a.qz) == (b.x, b.y, b.z, b.qw, b.qx, b.qy, b.qz)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_garbage_is_a_clear_error(junk: bytes) -> None:
    for data in (junk, struct.pack("<Q", MAGIC) + junk):
        with contextlib.suppress(PbstreamError):
            decode_pbstream(data)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 400), st.integers(0, 255))
def test_corruption_never_crashes(pos: int, byte: int) -> None:
    data = bytearray(encode_pbstream(TWO))
    data[pos % len(data)] = byte
    try:
        pb = decode_pbstream(bytes(data))
    except PbstreamError:
        return
    assert len(pb.landmarks) <= 2


def test_errors_name_the_problem() -> None:
    good = encode_pbstream(TWO)
    with pytest.raises(PbstreamError, match="magic"):
        decode_pbstream(b"\x00" * 8 + good[8:])
    with pytest.raises(PbstreamError, match=r"truncated|left"):
        decode_pbstream(good[:-5])
    with pytest.raises(PbstreamError, match="PoseGraph"):
        decode_pbstream(good[:8] + good[8 : 8 + 8 + struct.unpack_from("<Q", good, 8)[0]])
    with pytest.raises(PbstreamError, match="duplicate"):
        encode_pbstream([TWO[0], TWO[0]])
    with pytest.raises(PbstreamError, match="unit quaternion"):
        encode_pbstream([LandmarkPose("X", 0, 0, 0, qw=2.0)])
    with pytest.raises(PbstreamError, match="non-finite"):
        encode_pbstream([LandmarkPose("X", math.nan, 0, 0)])


def test_site_landmarks_in_the_start_pose_map_frame() -> None:
    site = load_site(SITE_EXAMPLE)
    site = msgspec.structs.replace(
        site,
        frame=FrameConfig(dock=DockConfig(x_m=10.0, y_m=1.0, yaw_deg=90.0)),
        robot=RobotConfig(tag_height_m=0.3, tag_offset_m=(0.1, 0.0, 0.05)),
    )
    lms = {lm.id: lm for lm in site_landmarks(site)}
    assert set(lms) == {a.id for a in site.anchors}
    b = lms["B"]  # anchor B at site (9, 2.4, 2.0): map = R(-90°)(site - dock)
    assert b.x == pytest.approx(1.4) and b.y == pytest.approx(1.0)
    assert b.z == pytest.approx(2.0 - 0.3 + 0.05)
    assert (b.qw, b.qx, b.qy, b.qz) == (1.0, 0.0, 0.0, 0.0)


def test_write_and_check_cli(tmp_path: Path) -> None:
    out = tmp_path / "anchors.pbstream"
    runner = CliRunner()
    res = runner.invoke(app, ["anchors-pbstream", "--site", str(SITE_EXAMPLE),
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    pb = read_pbstream(out)
    assert [lm.id for lm in pb.landmarks] == ["B", "A", "C", "D"]
    res = runner.invoke(app, ["anchors-pbstream", "--check", str(out)])
    assert res.exit_code == 0 and "4 landmarks" in res.output and "  D: x=" in res.output
    with pytest.raises(PbstreamError, match=r"\.pbstream"):
        write_site_pbstream(load_site(SITE_EXAMPLE), tmp_path / "anchors.pb")
