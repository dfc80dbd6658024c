"""Landmark-only Cartographer pbstream files: the surveyed anchors as frozen landmarks.

Cartographer loads a pbstream with ``MapBuilder::LoadState`` (cartographer_ros:
``load_state_filename``) and sets every ``PoseGraph.landmark_poses`` entry frozen,
whatever ``load_frozen_state`` says (that flag only freezes loaded trajectories). A file
holding only landmark poses therefore pins the anchors at their surveyed positions in
the map frame, which is the setting the project's accuracy figures assume.

The format (upstream ``io/proto_stream.cc`` and ``io/proto_stream_deserializer.cc``):
the 8-byte magic ``0x7b1d1f7b5bf501db`` (little-endian), then messages, each
gzip-compressed and preceded by its compressed size as a little-endian uint64:

1. ``SerializationHeader`` {``format_version`` = 2};
2. ``SerializedData`` {``pose_graph`` (1): ``PoseGraph`` {``landmark_poses`` (5):
   ``LandmarkPose`` {``landmark_id`` (1), ``global_pose`` (2): ``Rigid3d``
   {``translation`` (1): ``Vector3d`` {x 1, y 2, z 3}, ``rotation`` (2):
   ``Quaterniond`` {x 1, y 2, z 3, w 4}}}}};
3. ``SerializedData`` {``all_trajectory_builder_options`` (2): empty} (the loader checks
   that it has as many entries as the pose graph has trajectories: none).

Why a hand-written wire codec and not the ``protobuf`` package: the file needs five
message types out of Cartographer's ~80, generated classes would mean either running
``protoc`` on third-party ``.proto`` files at build time or committing generated code,
and proto3's encoding of these types is fixed and small (varints, 64-bit doubles,
length-delimited fields). The encoder writes fields in field-number order and omits
zero scalars, as protobuf's own serializer does, so the message bytes are the ones
Cartographer would write; the decoder reads any pbstream (unknown fields and
other ``SerializedData`` kinds, e.g. submaps and nodes, are skipped and counted).
"""

from __future__ import annotations

import gzip
import math
import struct
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Final

import msgspec

from companion.core.frames import anchor_in_map
from companion.errors import CompanionError
from shared.config import SiteConfig

MAGIC: Final = 0x7B1D1F7B5BF501DB
"""First eight bytes of a proto stream (little-endian uint64)."""
FORMAT_VERSION: Final = 2
"""``kMappingStateSerializationFormatVersion``; 1 (no submap histograms) also loads."""
SUPPORTED_VERSIONS: Final = (1, 2)

# SerializedData's oneof field numbers (serialization.proto), for the summary.
DATA_KINDS: Final = {
    1: "pose_graph",
    2: "all_trajectory_builder_options",
    3: "submap",
    4: "node",
    5: "trajectory_data",
    6: "imu_data",
    7: "odometry_data",
    8: "fixed_frame_pose_data",
    9: "landmark_data",
}
# A gzip member inflating past this is refused (a landmark file is a few hundred bytes;
# real maps are megabytes): bounds memory on a hostile or corrupt file.
_MAX_MESSAGE_BYTES: Final = 1 << 30

_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5


class PbstreamError(CompanionError):
    """A pbstream cannot be written or read (corrupt, truncated, not a pbstream)."""


class LandmarkPose(msgspec.Struct, frozen=True):
    """One ``PoseGraph.LandmarkPose``: a landmark's global (map-frame) pose.

    Attributes:
        id: ``landmark_id``, the id the companion publishes in its LandmarkLists.
        x: Map-frame x (m).
        y: Map-frame y (m).
        z: Map-frame z (m).
        qw: Rotation quaternion w.
        qx: Rotation quaternion x.
        qy: Rotation quaternion y.
        qz: Rotation quaternion z.
    """

    id: str
    x: float
    y: float
    z: float
    qw: float = 1.0
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0


class Pbstream(msgspec.Struct, frozen=True):
    """What a decoded pbstream holds (landmarks in full, the rest counted).

    Attributes:
        format_version: ``SerializationHeader.format_version``.
        landmarks: ``PoseGraph.landmark_poses`` in file order.
        trajectories: Trajectories in the pose graph.
        constraints: Constraints in the pose graph.
        trajectory_options: Entries of ``AllTrajectoryBuilderOptions``.
        data: Count of every ``SerializedData`` kind after the two leading messages.
        size_bytes: Size of the file.
    """

    format_version: int
    landmarks: tuple[LandmarkPose, ...]
    trajectories: int
    constraints: int
    trajectory_options: int
    data: dict[str, int]
    size_bytes: int


# ------------------------------------------------------------------ wire encoding
def _varint(value: int) -> bytes:
    if value < 0:
        value += 1 << 64  # int32/int64 negatives are 10-byte two's complement varints
    out = bytearray()
    while True:
        b = value & 0x7F
        value >>= 7
        if value:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _key(field: int, wire: int) -> bytes:
    return _varint(field << 3 | wire)


def _double(field: int, value: float) -> bytes:
    packed = struct.pack("<d", value)
    # proto3 implicit presence: a field whose bits are all zero (+0.0) is not written;
    # -0.0 is, as protobuf's serializer does.
    return b"" if packed == bytes(8) else _key(field, _I64) + packed


def _message(field: int, body: bytes) -> bytes:
    return _key(field, _LEN) + _varint(len(body)) + body


def _string(field: int, value: str) -> bytes:
    raw = value.encode("utf-8")
    return _message(field, raw) if raw else b""


def encode_landmark_pose(lm: LandmarkPose) -> bytes:
    """``PoseGraph.LandmarkPose`` message bytes (without its field key)."""
    translation = _double(1, lm.x) + _double(2, lm.y) + _double(3, lm.z)
    rotation = _double(1, lm.qx) + _double(2, lm.qy) + _double(3, lm.qz) + _double(4, lm.qw)
    rigid = _message(1, translation) + _message(2, rotation)
    return _string(1, lm.id) + _message(2, rigid)


def header_message(version: int = FORMAT_VERSION) -> bytes:
    """``SerializationHeader`` bytes."""
    return _key(1, _VARINT) + _varint(version) if version else b""


def pose_graph_message(landmarks: Sequence[LandmarkPose]) -> bytes:
    """``SerializedData{pose_graph}`` bytes holding only ``landmark_poses``."""
    graph = b"".join(_message(5, encode_landmark_pose(lm)) for lm in landmarks)
    return _message(1, graph)


def options_message() -> bytes:
    """``SerializedData{all_trajectory_builder_options}`` bytes with no trajectory."""
    return _message(2, b"")


def _check_landmarks(landmarks: Sequence[LandmarkPose]) -> None:
    seen: set[str] = set()
    for lm in landmarks:
        if not lm.id:
            raise PbstreamError("a landmark id must not be empty")
        if lm.id in seen:
            raise PbstreamError(f"duplicate landmark id {lm.id!r}")
        seen.add(lm.id)
        values = (lm.x, lm.y, lm.z, lm.qw, lm.qx, lm.qy, lm.qz)
        if not all(math.isfinite(v) for v in values):
            raise PbstreamError(f"landmark {lm.id!r} has a non-finite value: {values}")
        norm = math.sqrt(lm.qw**2 + lm.qx**2 + lm.qy**2 + lm.qz**2)
        if abs(norm - 1.0) > 1e-9:
            raise PbstreamError(f"landmark {lm.id!r}: rotation is not a unit quaternion ({norm})")


def _frame(payload: bytes) -> bytes:
    # Level 1 like upstream's FastGzipString (zlib best_speed); mtime 0 so a file is a
    # function of its landmarks.
    compressed = gzip.compress(payload, compresslevel=1, mtime=0)
    return struct.pack("<Q", len(compressed)) + compressed


def encode_pbstream(landmarks: Sequence[LandmarkPose]) -> bytes:
    """A whole landmark-only pbstream.

    Raises:
        PbstreamError: an empty or duplicate id, a non-finite value, a non-unit rotation.
    """
    _check_landmarks(landmarks)
    return (
        struct.pack("<Q", MAGIC)
        + _frame(header_message())
        + _frame(pose_graph_message(landmarks))
        + _frame(options_message())
    )


# ------------------------------------------------------------------ wire decoding
def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = 0
    for shift in range(0, 70, 7):
        if pos >= len(buf):
            raise PbstreamError("truncated varint")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value & ((1 << 64) - 1), pos
    raise PbstreamError("varint longer than 10 bytes")


def _fields(buf: bytes) -> Iterator[tuple[int, int, int | bytes]]:
    """(field number, wire type, value) of every field of a message; values raw."""
    pos = 0
    n = len(buf)
    while pos < n:
        key, pos = _read_varint(buf, pos)
        field, wire = key >> 3, key & 7
        if field == 0:
            raise PbstreamError("field number 0")
        value: int | bytes
        if wire == _VARINT:
            value, pos = _read_varint(buf, pos)
        elif wire == _I64:
            if pos + 8 > n:
                raise PbstreamError(f"truncated 64-bit field {field}")
            value, pos = buf[pos : pos + 8], pos + 8
        elif wire == _LEN:
            length, pos = _read_varint(buf, pos)
            if pos + length > n:
                raise PbstreamError(f"field {field}: length {length} runs past the message")
            value, pos = buf[pos : pos + length], pos + length
        elif wire == _I32:
            if pos + 4 > n:
                raise PbstreamError(f"truncated 32-bit field {field}")
            value, pos = buf[pos : pos + 4], pos + 4
        else:
            raise PbstreamError(f"field {field}: unsupported wire type {wire}")
        yield field, wire, value


def _as_bytes(field: int, wire: int, value: int | bytes, what: str) -> bytes:
    if wire != _LEN or not isinstance(value, bytes):
        raise PbstreamError(f"{what}: field {field} should be length-delimited (wire {wire})")
    return value


def _as_double(field: int, wire: int, value: int | bytes, what: str) -> float:
    if wire != _I64 or not isinstance(value, bytes):
        raise PbstreamError(f"{what}: field {field} should be a double (wire {wire})")
    return float(struct.unpack("<d", value)[0])


def _doubles(buf: bytes, what: str, count: int) -> list[float]:
    out = [0.0] * count
    for f, w, v in _fields(buf):
        if 1 <= f <= count:
            out[f - 1] = _as_double(f, w, v, what)
    return out


def decode_landmark_pose(buf: bytes) -> LandmarkPose:
    """Parse ``PoseGraph.LandmarkPose`` message bytes."""
    lid = ""
    t = [0.0, 0.0, 0.0]
    q = [0.0, 0.0, 0.0, 1.0]
    have_rotation = False
    for f, w, v in _fields(buf):
        if f == 1:
            try:
                lid = _as_bytes(f, w, v, "LandmarkPose").decode("utf-8")
            except UnicodeDecodeError as err:
                raise PbstreamError(f"landmark_id is not UTF-8: {err}") from err
        elif f == 2:
            for gf, gw, gv in _fields(_as_bytes(f, w, v, "LandmarkPose")):
                if gf == 1:
                    t = _doubles(_as_bytes(gf, gw, gv, "Rigid3d"), "Vector3d", 3)
                elif gf == 2:
                    q = _doubles(_as_bytes(gf, gw, gv, "Rigid3d"), "Quaterniond", 4)
                    have_rotation = True
    if not have_rotation:
        # An absent Quaterniond decodes as all zeros in protobuf; Eigen would then hold a
        # zero quaternion. Report what the file says rather than inventing identity.
        q = [0.0, 0.0, 0.0, 0.0]
    return LandmarkPose(lid, t[0], t[1], t[2], qw=q[3], qx=q[0], qy=q[1], qz=q[2])


def _messages(data: bytes) -> Iterator[bytes]:
    if len(data) < 8:
        raise PbstreamError(f"{len(data)} bytes: too short for a pbstream (8-byte magic)")
    (magic,) = struct.unpack_from("<Q", data, 0)
    if magic != MAGIC:
        raise PbstreamError(f"not a pbstream: magic {magic:#018x}, expected {MAGIC:#018x}")
    pos = 8
    index = 0
    while pos < len(data):
        if pos + 8 > len(data):
            raise PbstreamError(f"message {index}: truncated size ({len(data) - pos} bytes left)")
        (size,) = struct.unpack_from("<Q", data, pos)
        pos += 8
        if size > len(data) - pos:
            raise PbstreamError(
                f"message {index}: size {size} but only {len(data) - pos} bytes left (truncated)"
            )
        chunk = data[pos : pos + size]
        pos += size
        try:
            d = zlib.decompressobj(wbits=31)  # gzip container only
            payload = d.decompress(chunk, _MAX_MESSAGE_BYTES)
            if d.unconsumed_tail:
                raise PbstreamError(f"message {index}: inflates past {_MAX_MESSAGE_BYTES} bytes")
            if not d.eof:
                raise PbstreamError(f"message {index}: truncated gzip data")
            if d.unused_data:
                raise PbstreamError(
                    f"message {index}: {len(d.unused_data)} bytes after the gzip data"
                )
        except zlib.error as err:
            raise PbstreamError(f"message {index}: not gzip data: {err}") from err
        yield payload
        index += 1


def decode_pbstream(data: bytes) -> Pbstream:
    """Parse a pbstream (any: landmark-only or a full map) into a ``Pbstream``.

    Checks what ``ProtoStreamDeserializer`` checks: the magic, a supported header
    version, a ``PoseGraph`` then ``AllTrajectoryBuilderOptions``, and as many options
    as trajectories.

    Raises:
        PbstreamError: naming the first problem found.
    """
    msgs = _messages(data)
    try:
        header = next(msgs)
    except StopIteration:
        raise PbstreamError("no SerializationHeader after the magic") from None
    version = 0
    for f, w, v in _fields(header):
        if f == 1 and w == _VARINT and isinstance(v, int):
            version = v
    if version not in SUPPORTED_VERSIONS:
        raise PbstreamError(
            f"unsupported format_version {version} (Cartographer reads {SUPPORTED_VERSIONS})"
        )

    def data_of(payload: bytes) -> tuple[int, bytes]:
        kind, body = 0, b""
        for f, w, v in _fields(payload):
            kind, body = f, _as_bytes(f, w, v, "SerializedData")
        return kind, body

    landmarks: list[LandmarkPose] = []
    trajectories = constraints = options = 0
    try:
        kind, body = data_of(next(msgs))
    except StopIteration:
        raise PbstreamError("the stream has no PoseGraph") from None
    if kind != 1:
        got = DATA_KINDS.get(kind, kind)
        raise PbstreamError(f"expected PoseGraph after the header, got {got}")
    for f, w, v in _fields(body):
        if f == 5:
            landmarks.append(decode_landmark_pose(_as_bytes(f, w, v, "PoseGraph")))
        elif f == 4:
            trajectories += 1
        elif f == 2:
            constraints += 1
    try:
        kind, body = data_of(next(msgs))
    except StopIteration:
        raise PbstreamError("the stream has no AllTrajectoryBuilderOptions") from None
    if kind != 2:
        raise PbstreamError(
            f"expected AllTrajectoryBuilderOptions after the PoseGraph, got "
            f"{DATA_KINDS.get(kind, kind)}"
        )
    options = sum(1 for f, _, _ in _fields(body) if f == 1)
    if options != trajectories:
        raise PbstreamError(
            f"{trajectories} trajectories but {options} trajectory builder options"
        )
    counts: dict[str, int] = {}
    for payload in msgs:
        kind, _ = data_of(payload)
        name = DATA_KINDS.get(kind, f"field_{kind}")
        counts[name] = counts.get(name, 0) + 1
    return Pbstream(
        format_version=version,
        landmarks=tuple(landmarks),
        trajectories=trajectories,
        constraints=constraints,
        trajectory_options=options,
        data=counts,
        size_bytes=len(data),
    )


# ------------------------------------------------------------------ site <-> file
def site_landmarks(site: SiteConfig) -> list[LandmarkPose]:
    """The site's anchors as map-frame landmark poses, as the companion observes them.

    Ids are the anchors' site ids (``AnchorConfig.id``, what ``LandmarkObservation.id``
    carries, not the tag's ``device_id``); x, y are the surveyed position moved into
    Cartographer's map frame with the site's dock (``companion.core.frames``); z is
    ``companion.core.frames.landmark_z``, the height the observations use; identity rotation.
    """
    out = []
    for a in site.anchors:
        x, y, z = anchor_in_map(site, a)
        out.append(LandmarkPose(a.id, x, y, z))
    return out


def write_site_pbstream(site: SiteConfig, path: str | Path) -> Pbstream:
    """Write the site's anchors pbstream to ``path`` and return what it decodes to.

    The file is written to a temporary name and renamed, so a reader never sees half a
    file; it is decoded back before the rename.

    Raises:
        PbstreamError: the name does not end in ``.pbstream`` (cartographer_ros checks),
            the landmarks are unusable, or the file cannot be written.
    """
    p = Path(path)
    if p.suffix != ".pbstream":
        raise PbstreamError(
            f"{p}: the file name must end in .pbstream (cartographer_ros refuses others)"
        )
    data = encode_pbstream(site_landmarks(site))
    decoded = decode_pbstream(data)
    tmp = p.with_name(p.name + ".tmp")
    try:
        tmp.write_bytes(data)
        tmp.replace(p)
    except OSError as err:
        raise PbstreamError(f"{p}: cannot write: {err.strerror}") from err
    return decoded


def read_pbstream(path: str | Path) -> Pbstream:
    """Read and decode a pbstream file.

    Raises:
        PbstreamError: unreadable or not a valid pbstream (the message names the file).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise PbstreamError(f"{p}: cannot read: {err.strerror}") from err
    try:
        return decode_pbstream(data)
    except PbstreamError as err:
        raise PbstreamError(f"{p}: {err}") from err


def describe(pb: Pbstream) -> list[str]:
    """Human-readable lines: the header, counts, and one line per landmark."""
    lines = [
        f"pbstream: {pb.size_bytes} bytes, format_version {pb.format_version}, "
        f"{len(pb.landmarks)} landmarks, {pb.trajectories} trajectories, "
        f"{pb.constraints} constraints, {pb.trajectory_options} trajectory options"
        + ("".join(f", {n} {k}" for k, n in sorted(pb.data.items())) if pb.data else "")
    ]
    for lm in pb.landmarks:
        lines.append(
            f"  {lm.id}: x={lm.x:.4f} y={lm.y:.4f} z={lm.z:.4f} "
            f"q=(w={lm.qw:.6f} x={lm.qx:.6f} y={lm.qy:.6f} z={lm.qz:.6f})"
        )
    return lines
