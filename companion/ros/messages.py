"""ROS 2 messages as CDR bytes (with the 4-byte encapsulation header), via rosbags' typestore.

The companion has no ROS installation: it builds and reads the exact bytes a ROS 2
node would put on the wire (rmw_zenoh) or that zenoh-bridge-ros2dds forwards.

Public API (the virtual Cartographer of the simulator uses the same names):

* ``RosCodec(distro="jazzy")`` – one typestore (``ROS2_HUMBLE`` or ``ROS2_JAZZY``) with
  ``cartographer_ros_msgs/msg/LandmarkEntry`` and ``LandmarkList`` registered from the
  ``.msg`` files shipped in ``companion/ros/msg/``. Methods:
  ``encode_tf(transforms) -> bytes``, ``decode_tf(data) -> tuple[Transform, ...]``,
  ``encode_pose_stamped(pose) -> bytes``, ``decode_pose_stamped(data) -> PoseStamped``,
  ``encode_landmark_list(stamp_ns, frame_id, observations) -> bytes``,
  ``decode_landmark_list(data) -> LandmarkList``, ``encode_string(text)`` /
  ``decode_string(data)`` (``std_msgs/msg/String``), ``encode_odometry(odom)`` /
  ``decode_odometry(data)`` (``nav_msgs/msg/Odometry``, for the odometry relay),
  ``encode_laser_scan(scan)`` / ``decode_laser_scan(data)`` (``sensor_msgs/msg/LaserScan``,
  for the wall fit), the generic ``serialize(msg, typename)`` / ``deserialize(data, typename)``, and
  ``type_hash(typename)`` (RIHS01 string).
* ``get_codec(distro)`` – a cached ``RosCodec`` per distro.
* ``legacy_landmark_list_hash()`` – the RIHS01 hash of the pre-2018 definition (array
  named ``landmark``): same bytes, different hash.
* Value types: ``Transform``, ``PoseStamped``, ``Odometry``, ``LaserScan``,
  ``LandmarkEntry``, ``LandmarkList`` and the ``Observation`` protocol that
  ``companion.core.fusion.LandmarkObservation`` satisfies.
* Converters between the value types and rosbags message objects: ``transform_to_ros``,
  ``transform_from_ros``, ``pose_stamped_to_ros``, ``pose_stamped_from_ros``,
  ``landmark_list_from_ros``, ``odometry_to_ros``, ``odometry_from_ros``,
  ``laser_scan_to_ros``, ``laser_scan_from_ros``;
  ``stamp_to_ros`` / ``stamp_from_ros`` for times.

Every rosbags or struct failure becomes ``RosMessageError`` naming the type.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal, Protocol

import msgspec

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

from companion.errors import RosMessageError

Distro = Literal["humble", "jazzy"]
"""ROS 2 distribution whose message definitions (typestore) are used."""

TF_MESSAGE: Final = "tf2_msgs/msg/TFMessage"
POSE_STAMPED: Final = "geometry_msgs/msg/PoseStamped"
STRING: Final = "std_msgs/msg/String"
LANDMARK_ENTRY: Final = "cartographer_ros_msgs/msg/LandmarkEntry"
LANDMARK_LIST: Final = "cartographer_ros_msgs/msg/LandmarkList"
MARKER_ARRAY: Final = "visualization_msgs/msg/MarkerArray"
"""RViz/Foxglove markers (``companion.ros.markers`` builds them)."""
ODOMETRY: Final = "nav_msgs/msg/Odometry"
"""The robot's wheel odometry, and the relayed one Cartographer takes (odometry relay)."""
LASER_SCAN: Final = "sensor_msgs/msg/LaserScan"
"""The robot's 2D LiDAR scan (``fusion.across = "walls"``, ``companion.ros.scan``)."""
COVARIANCE_SIZE: Final = 36
"""Entries of a ``float64[36]`` pose or twist covariance (row-major 6×6)."""

MSG_DIR: Final = Path(__file__).resolve().parent / "msg"
"""Folder of the shipped ``.msg`` definitions (Cartographer's, not built into rosbags)."""

_NS_PER_S: Final = 1_000_000_000
_INT32_MAX: Final = 2**31 - 1


class Transform(msgspec.Struct, frozen=True):
    """One stamped transform: the pose of ``child`` in ``parent`` (a TransformStamped).

    Attributes:
        stamp_ns: Header stamp (ns since the epoch of the ROS clock in use).
        parent: ``header.frame_id``.
        child: ``child_frame_id``.
        x: Translation x (m).
        y: Translation y (m).
        z: Translation z (m).
        qx: Rotation quaternion x.
        qy: Rotation quaternion y.
        qz: Rotation quaternion z.
        qw: Rotation quaternion w.
    """

    stamp_ns: int
    parent: str
    child: str
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float


class PoseStamped(msgspec.Struct, frozen=True):
    """A ``geometry_msgs/PoseStamped`` (Cartographer's ``tracked_pose``).

    Attributes:
        stamp_ns: Header stamp (ns).
        frame_id: Frame the pose is expressed in (Cartographer's map frame).
        x: Position x (m).
        y: Position y (m).
        z: Position z (m).
        qx: Orientation quaternion x.
        qy: Orientation quaternion y.
        qz: Orientation quaternion z.
        qw: Orientation quaternion w.
    """

    stamp_ns: int
    frame_id: str
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float


class Odometry(msgspec.Struct, frozen=True):
    """A ``nav_msgs/Odometry``: the pose of ``child_frame_id`` in ``frame_id``, and its twist.

    Attributes:
        stamp_ns: Header stamp (ns).
        frame_id: Header frame id (the odometry frame, ``odom``).
        child_frame_id: The frame whose pose this is (``base_link``, ``base_footprint``).
        x: Position x (m).
        y: Position y (m).
        z: Position z (m).
        qx: Orientation quaternion x.
        qy: Orientation quaternion y.
        qz: Orientation quaternion z.
        qw: Orientation quaternion w.
        pose_covariance: The 36 entries of the pose covariance.
        vx: Linear velocity x (m/s, in ``child_frame_id``).
        vy: Linear velocity y (m/s).
        vz: Linear velocity z (m/s).
        wx: Angular velocity x (rad/s, in ``child_frame_id``).
        wy: Angular velocity y (rad/s).
        wz: Angular velocity z (rad/s).
        twist_covariance: The 36 entries of the twist covariance.
    """

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float
    pose_covariance: tuple[float, ...] = (0.0,) * COVARIANCE_SIZE
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    wx: float = 0.0
    wy: float = 0.0
    wz: float = 0.0
    twist_covariance: tuple[float, ...] = (0.0,) * COVARIANCE_SIZE


class LaserScan(msgspec.Struct, frozen=True, eq=False):
    """A ``sensor_msgs/LaserScan``: one sweep of a 2D LiDAR, in its own frame.

    The readings stay numpy arrays (a scan has hundreds to thousands of them and comes
    at 10-40 Hz), so two values are not compared with ``==``: compare the fields.

    Attributes:
        stamp_ns: Header stamp (ns): the time of the first reading.
        frame_id: Header frame id (the LiDAR's frame, ``laser``).
        angle_min: Angle of the first reading (rad, counter-clockwise from the frame's x).
        angle_max: Angle of the last reading (rad), as the driver states it.
        angle_increment: Angle between two readings (rad; negative for a clockwise
            sweep).
        time_increment: Time between two readings (s).
        scan_time: Time between two scans (s).
        range_min: Shortest valid range (m).
        range_max: Longest valid range (m).
        ranges: The ranges (m, float32); readings outside [range_min, range_max], NaN
            and inf are not returns.
        intensities: The intensities (float32; empty when the LiDAR gives none).
    """

    stamp_ns: int
    frame_id: str
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: npt.NDArray[np.float32]
    intensities: npt.NDArray[np.float32]


class LandmarkEntry(msgspec.Struct, frozen=True):
    """One ``cartographer_ros_msgs/LandmarkEntry``.

    Attributes:
        id: Landmark id (the anchor id).
        x: ``tracking_from_landmark_transform.position.x`` (m).
        y: Position y (m).
        z: Position z (m).
        qx: Orientation quaternion x.
        qy: Orientation quaternion y.
        qz: Orientation quaternion z.
        qw: Orientation quaternion w.
        translation_weight: Translation weight (acts like 1/σ in Cartographer).
        rotation_weight: Rotation weight (0: rotation unconstrained).
    """

    id: str
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float
    translation_weight: float
    rotation_weight: float


class LandmarkList(msgspec.Struct, frozen=True):
    """A decoded ``cartographer_ros_msgs/LandmarkList``.

    Attributes:
        stamp_ns: Header stamp (ns).
        frame_id: Header frame id (the frame the landmark poses are expressed in).
        landmarks: The entries (field ``landmarks``).
    """

    stamp_ns: int
    frame_id: str
    landmarks: tuple[LandmarkEntry, ...]


class Observation(Protocol):
    """What ``encode_landmark_list`` needs of an observation.

    ``companion.core.fusion.LandmarkObservation`` has exactly these attributes: an anchor
    position in the tracking frame with identity rotation, and the two weights.
    """

    @property
    def id(self) -> str:
        """Landmark (anchor) id."""
        ...

    @property
    def x(self) -> float:
        """The x coordinate in the tracking frame (m)."""
        ...

    @property
    def y(self) -> float:
        """The y coordinate in the tracking frame (m)."""
        ...

    @property
    def z(self) -> float:
        """The z coordinate in the tracking frame (m)."""
        ...

    @property
    def translation_weight(self) -> float:
        """Translation weight."""
        ...

    @property
    def rotation_weight(self) -> float:
        """Rotation weight."""
        ...


def stamp_to_ros(stamp_ns: int) -> tuple[int, int]:
    """Split ns into ``(sec, nanosec)`` of a ``builtin_interfaces/Time``.

    Raises:
        RosMessageError: negative, or past what an int32 ``sec`` holds (year 2038).
    """
    if stamp_ns < 0:
        raise RosMessageError(f"stamp {stamp_ns} ns is negative; ROS times start at 0")
    sec, nsec = divmod(stamp_ns, _NS_PER_S)
    if sec > _INT32_MAX:
        raise RosMessageError(f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time.sec")
    return sec, nsec


def stamp_from_ros(stamp: Any) -> int:
    """Nanoseconds from a ``builtin_interfaces/Time`` message object."""
    return int(stamp.sec) * _NS_PER_S + int(stamp.nanosec)


def _read_msg(name: str) -> str:
    path = MSG_DIR / f"{name}.msg"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as err:
        raise RosMessageError(f"cannot read message definition {path.name}: {err}") from err


class RosCodec:
    """CDR encoder/decoder for the messages the companion exchanges with Cartographer.

    Args:
        distro: ``"humble"`` or ``"jazzy"``: which rosbags store supplies the standard
            message definitions. Both give identical bytes and hashes for these types;
            the choice exists so a future definition change stays explicit.

    Raises:
        RosMessageError: unknown distro, or the shipped ``.msg`` files do not register.
    """

    def __init__(self, distro: Distro = "jazzy") -> None:
        from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

        stores = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY}
        if distro not in stores:
            raise RosMessageError(f"unknown ROS 2 distro {distro!r}; use 'humble' or 'jazzy'")
        self.distro: Distro = distro
        # get_typestore returns a fresh store per call, so registering here does not
        # leak Cartographer's types into other users of rosbags.
        self._ts: Any = get_typestore(stores[distro])
        try:
            types: dict[str, Any] = {}
            for name in ("LandmarkEntry", "LandmarkList"):
                types.update(
                    get_types_from_msg(_read_msg(name), f"cartographer_ros_msgs/msg/{name}")
                )
            self._ts.register(types)
        except TypesysError as err:
            raise RosMessageError(f"cannot register cartographer_ros_msgs: {err}") from err
        t = self._ts.types
        self._Time = t["builtin_interfaces/msg/Time"]
        self._Header = t["std_msgs/msg/Header"]
        self._Vector3 = t["geometry_msgs/msg/Vector3"]
        self._Point = t["geometry_msgs/msg/Point"]
        self._Quaternion = t["geometry_msgs/msg/Quaternion"]
        self._Pose = t["geometry_msgs/msg/Pose"]
        self._PoseCov = t["geometry_msgs/msg/PoseWithCovariance"]
        self._Twist = t["geometry_msgs/msg/Twist"]
        self._TwistCov = t["geometry_msgs/msg/TwistWithCovariance"]
        self._Odometry = t[ODOMETRY]
        self._LaserScan = t[LASER_SCAN]
        self._Tf = t["geometry_msgs/msg/Transform"]
        self._TfStamped = t["geometry_msgs/msg/TransformStamped"]
        self._TFMessage = t[TF_MESSAGE]
        self._PoseStamped = t[POSE_STAMPED]
        self._String = t[STRING]
        self._Entry = t[LANDMARK_ENTRY]
        self._List = t[LANDMARK_LIST]

    @property
    def typestore(self) -> Any:
        """The underlying rosbags ``Typestore`` (for bag readers and writers)."""
        return self._ts

    # -- generic ------------------------------------------------------------------
    def serialize(self, msg: Any, typename: str) -> bytes:
        """CDR bytes (little endian, with the 4-byte header) of a rosbags message object.

        Raises:
            RosMessageError: the message does not fit the type (wrong field, out of range).
        """
        try:
            return bytes(self._ts.serialize_cdr(msg, typename))
        except Exception as err:  # rosbags raises SerdeError, struct.error, TypeError...
            raise RosMessageError(f"cannot encode {typename}: {err}") from err

    def deserialize(self, data: bytes | memoryview, typename: str) -> Any:
        """A rosbags message object from CDR bytes (header included).

        Raises:
            RosMessageError: truncated, trailing bytes, bad encapsulation, bad string...
        """
        try:
            return self._ts.deserialize_cdr(bytes(data), typename)
        except Exception as err:  # SerdeError, struct.error, UnicodeDecodeError...
            raise RosMessageError(f"cannot decode {typename} ({len(data)} bytes): {err}") from err

    def type_hash(self, typename: str) -> str:
        """REP-2016 ``RIHS01_<sha256>`` hash of a type (what rmw_zenoh on Jazzy puts in keys).

        Raises:
            RosMessageError: the type is unknown to this store.
        """
        try:
            return str(self._ts.hash_rihs01(typename))
        except Exception as err:
            raise RosMessageError(f"cannot hash {typename}: {err}") from err

    # -- converters ---------------------------------------------------------------
    def _time(self, stamp_ns: int) -> Any:
        sec, nsec = stamp_to_ros(stamp_ns)
        return self._Time(sec=sec, nanosec=nsec)

    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        return self._Header(stamp=self._time(stamp_ns), frame_id=frame_id)

    def transform_to_ros(self, t: Transform) -> Any:
        """A ``geometry_msgs/TransformStamped`` object from a ``Transform``."""
        return self._TfStamped(
            header=self._header(t.stamp_ns, t.parent),
            child_frame_id=t.child,
            transform=self._Tf(
                translation=self._Vector3(x=t.x, y=t.y, z=t.z),
                rotation=self._Quaternion(x=t.qx, y=t.qy, z=t.qz, w=t.qw),
            ),
        )

    def pose_stamped_to_ros(self, p: PoseStamped) -> Any:
        """A ``geometry_msgs/PoseStamped`` object from a ``PoseStamped``."""
        return self._PoseStamped(
            header=self._header(p.stamp_ns, p.frame_id),
            pose=self._Pose(
                position=self._Point(x=p.x, y=p.y, z=p.z),
                orientation=self._Quaternion(x=p.qx, y=p.qy, z=p.qz, w=p.qw),
            ),
        )

    def odometry_to_ros(self, o: Odometry) -> Any:
        """A ``nav_msgs/Odometry`` object from an ``Odometry``.

        Raises:
            RosMessageError: a covariance that does not have 36 entries.
        """
        import numpy as np

        for name, cov in (("pose", o.pose_covariance), ("twist", o.twist_covariance)):
            if len(cov) != COVARIANCE_SIZE:
                raise RosMessageError(
                    f"{ODOMETRY} {name} covariance has {len(cov)} entries, not {COVARIANCE_SIZE}")
        return self._Odometry(
            header=self._header(o.stamp_ns, o.frame_id),
            child_frame_id=o.child_frame_id,
            pose=self._PoseCov(
                pose=self._Pose(
                    position=self._Point(x=o.x, y=o.y, z=o.z),
                    orientation=self._Quaternion(x=o.qx, y=o.qy, z=o.qz, w=o.qw),
                ),
                covariance=np.array(o.pose_covariance, dtype=np.float64),
            ),
            twist=self._TwistCov(
                twist=self._Twist(
                    linear=self._Vector3(x=o.vx, y=o.vy, z=o.vz),
                    angular=self._Vector3(x=o.wx, y=o.wy, z=o.wz),
                ),
                covariance=np.array(o.twist_covariance, dtype=np.float64),
            ),
        )

    def laser_scan_to_ros(self, sc: LaserScan) -> Any:
        """A ``sensor_msgs/LaserScan`` object from a ``LaserScan``."""
        import numpy as np

        return self._LaserScan(
            header=self._header(sc.stamp_ns, sc.frame_id),
            angle_min=sc.angle_min,
            angle_max=sc.angle_max,
            angle_increment=sc.angle_increment,
            time_increment=sc.time_increment,
            scan_time=sc.scan_time,
            range_min=sc.range_min,
            range_max=sc.range_max,
            ranges=np.asarray(sc.ranges, dtype=np.float32),
            intensities=np.asarray(sc.intensities, dtype=np.float32),
        )

    def landmark_list_to_ros(self, lst: LandmarkList) -> Any:
        """A ``cartographer_ros_msgs/LandmarkList`` object from a ``LandmarkList``."""
        return self._List(
            header=self._header(lst.stamp_ns, lst.frame_id),
            landmarks=[
                self._Entry(
                    id=e.id,
                    tracking_from_landmark_transform=self._Pose(
                        position=self._Point(x=e.x, y=e.y, z=e.z),
                        orientation=self._Quaternion(x=e.qx, y=e.qy, z=e.qz, w=e.qw),
                    ),
                    translation_weight=e.translation_weight,
                    rotation_weight=e.rotation_weight,
                )
                for e in lst.landmarks
            ],
        )

    # -- TFMessage ----------------------------------------------------------------
    def encode_tf(self, transforms: Iterable[Transform]) -> bytes:
        """CDR of a ``tf2_msgs/TFMessage`` carrying these transforms, in order."""
        try:
            msg = self._TFMessage(transforms=[self.transform_to_ros(t) for t in transforms])
        except RosMessageError:
            raise
        except Exception as err:
            raise RosMessageError(f"cannot build {TF_MESSAGE}: {err}") from err
        return self.serialize(msg, TF_MESSAGE)

    def decode_tf(self, data: bytes | memoryview) -> tuple[Transform, ...]:
        """The transforms of a ``tf2_msgs/TFMessage`` in CDR."""
        return tuple(transform_from_ros(t) for t in self.deserialize(data, TF_MESSAGE).transforms)

    # -- PoseStamped --------------------------------------------------------------
    def encode_pose_stamped(self, pose: PoseStamped) -> bytes:
        """CDR of a ``geometry_msgs/PoseStamped``."""
        return self.serialize(self.pose_stamped_to_ros(pose), POSE_STAMPED)

    def decode_pose_stamped(self, data: bytes | memoryview) -> PoseStamped:
        """A ``PoseStamped`` from CDR."""
        return pose_stamped_from_ros(self.deserialize(data, POSE_STAMPED))

    # -- Odometry -----------------------------------------------------------------
    def encode_odometry(self, odom: Odometry) -> bytes:
        """CDR of a ``nav_msgs/Odometry``.

        Raises:
            RosMessageError: bad stamp, or a covariance without 36 entries.
        """
        return self.serialize(self.odometry_to_ros(odom), ODOMETRY)

    def decode_odometry(self, data: bytes | memoryview) -> Odometry:
        """An ``Odometry`` from CDR.

        Raises:
            RosMessageError: the bytes are not a ``nav_msgs/Odometry``.
        """
        return odometry_from_ros(self.deserialize(data, ODOMETRY))

    # -- LaserScan ----------------------------------------------------------------
    def encode_laser_scan(self, scan: LaserScan) -> bytes:
        """CDR of a ``sensor_msgs/LaserScan`` (the tests and the simulator are the robot).

        Raises:
            RosMessageError: bad stamp, or a field that does not fit the type.
        """
        return self.serialize(self.laser_scan_to_ros(scan), LASER_SCAN)

    def decode_laser_scan(self, data: bytes | memoryview) -> LaserScan:
        """A ``LaserScan`` from CDR.

        Raises:
            RosMessageError: the bytes are not a ``sensor_msgs/LaserScan``.
        """
        return laser_scan_from_ros(self.deserialize(data, LASER_SCAN))

    # -- LandmarkList -------------------------------------------------------------
    def encode_landmark_list(
        self, stamp_ns: int, frame_id: str, observations: Sequence[Observation]
    ) -> bytes:
        """CDR of a ``cartographer_ros_msgs/LandmarkList``.

        Each observation becomes one entry with identity orientation (UWB gives no
        bearing-free rotation; ``rotation_weight`` is normally 0). An empty sequence
        gives the empty list Cartographer expects when there is nothing to say.

        Args:
            stamp_ns: Header stamp: the pose stamp the observations refer to.
            frame_id: Header frame (the tracking frame; no leading slash).
            observations: ``companion.core.fusion.LandmarkObservation`` or compatible.

        Raises:
            RosMessageError: leading slash in ``frame_id``, bad stamp, non-finite value.
        """
        if frame_id.startswith("/"):
            # cartographer_ros CHECK-fails on a leading slash (CheckNoLeadingSlash).
            raise RosMessageError(f"frame_id {frame_id!r} must not start with '/'")
        lst = LandmarkList(
            stamp_ns=stamp_ns,
            frame_id=frame_id,
            landmarks=tuple(
                LandmarkEntry(
                    id=o.id,
                    x=float(o.x),
                    y=float(o.y),
                    z=float(o.z),
                    qx=0.0,
                    qy=0.0,
                    qz=0.0,
                    qw=1.0,
                    translation_weight=float(o.translation_weight),
                    rotation_weight=float(o.rotation_weight),
                )
                for o in observations
            ),
        )
        return self.encode_landmark_list_value(lst)

    def encode_landmark_list_value(self, lst: LandmarkList) -> bytes:
        """CDR of a ``LandmarkList`` value (entries with arbitrary orientation)."""
        for e in lst.landmarks:
            values = (
                e.x, e.y, e.z, e.qx, e.qy, e.qz, e.qw, e.translation_weight, e.rotation_weight
            )
            if not all(math.isfinite(v) for v in values):
                raise RosMessageError(f"landmark {e.id!r} has a non-finite value: {values}")
        return self.serialize(self.landmark_list_to_ros(lst), LANDMARK_LIST)

    def decode_landmark_list(self, data: bytes | memoryview) -> LandmarkList:
        """A ``LandmarkList`` from CDR."""
        return landmark_list_from_ros(self.deserialize(data, LANDMARK_LIST))

    # -- std_msgs/String ----------------------------------------------------------
    def encode_string(self, text: str) -> bytes:
        """CDR of a ``std_msgs/String`` (used to record JSON records in bags)."""
        return self.serialize(self._String(data=text), STRING)

    def decode_string(self, data: bytes | memoryview) -> str:
        """The text of a ``std_msgs/String`` in CDR."""
        return str(self.deserialize(data, STRING).data)


def _position_orientation(p: Any, q: Any) -> dict[str, float]:
    """``x, y, z, qx, qy, qz, qw`` of a ROS point/vector and quaternion, as floats."""
    return {"x": float(p.x), "y": float(p.y), "z": float(p.z),
            "qx": float(q.x), "qy": float(q.y), "qz": float(q.z), "qw": float(q.w)}


def transform_from_ros(msg: Any) -> Transform:
    """A ``Transform`` from a ``geometry_msgs/TransformStamped`` object."""
    return Transform(
        stamp_ns=stamp_from_ros(msg.header.stamp),
        parent=str(msg.header.frame_id),
        child=str(msg.child_frame_id),
        **_position_orientation(msg.transform.translation, msg.transform.rotation),
    )


def pose_stamped_from_ros(msg: Any) -> PoseStamped:
    """A ``PoseStamped`` from a ``geometry_msgs/PoseStamped`` object."""
    return PoseStamped(
        stamp_ns=stamp_from_ros(msg.header.stamp),
        frame_id=str(msg.header.frame_id),
        **_position_orientation(msg.pose.position, msg.pose.orientation),
    )


def odometry_from_ros(msg: Any) -> Odometry:
    """An ``Odometry`` from a ``nav_msgs/Odometry`` object."""
    v = msg.twist.twist.linear
    w = msg.twist.twist.angular
    return Odometry(
        stamp_ns=stamp_from_ros(msg.header.stamp),
        frame_id=str(msg.header.frame_id),
        child_frame_id=str(msg.child_frame_id),
        **_position_orientation(msg.pose.pose.position, msg.pose.pose.orientation),
        pose_covariance=tuple(float(c) for c in msg.pose.covariance),
        vx=float(v.x),
        vy=float(v.y),
        vz=float(v.z),
        wx=float(w.x),
        wy=float(w.y),
        wz=float(w.z),
        twist_covariance=tuple(float(c) for c in msg.twist.covariance),
    )


def laser_scan_from_ros(msg: Any) -> LaserScan:
    """A ``LaserScan`` from a ``sensor_msgs/LaserScan`` object.

    The arrays are rosbags' own (read-only views on the CDR bytes): no copy per scan.
    """
    return LaserScan(
        stamp_ns=stamp_from_ros(msg.header.stamp),
        frame_id=str(msg.header.frame_id),
        angle_min=float(msg.angle_min),
        angle_max=float(msg.angle_max),
        angle_increment=float(msg.angle_increment),
        time_increment=float(msg.time_increment),
        scan_time=float(msg.scan_time),
        range_min=float(msg.range_min),
        range_max=float(msg.range_max),
        ranges=msg.ranges,
        intensities=msg.intensities,
    )


def landmark_list_from_ros(msg: Any) -> LandmarkList:
    """A ``LandmarkList`` from a ``cartographer_ros_msgs/LandmarkList`` object."""
    entries = []
    for e in msg.landmarks:
        p = e.tracking_from_landmark_transform.position
        q = e.tracking_from_landmark_transform.orientation
        entries.append(
            LandmarkEntry(
                id=str(e.id),
                x=float(p.x),
                y=float(p.y),
                z=float(p.z),
                qx=float(q.x),
                qy=float(q.y),
                qz=float(q.z),
                qw=float(q.w),
                translation_weight=float(e.translation_weight),
                rotation_weight=float(e.rotation_weight),
            )
        )
    return LandmarkList(
        stamp_ns=stamp_from_ros(msg.header.stamp),
        frame_id=str(msg.header.frame_id),
        landmarks=tuple(entries),
    )


@functools.cache
def legacy_landmark_list_hash() -> str:
    """RIHS01 hash of LandmarkList with the pre-2018 array name ``landmark``.

    Old ROS 2 ports of cartographer_ros use that name. Their CDR bytes are identical
    (CDR is positional), only the hash differs, so a publisher that knows this hash
    can still feed them over rmw_zenoh.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    types.update(get_types_from_msg(_read_msg("LandmarkEntry"), LANDMARK_ENTRY))
    types.update(
        get_types_from_msg(
            "std_msgs/Header header\ncartographer_ros_msgs/LandmarkEntry[] landmark\n",
            LANDMARK_LIST,
        )
    )
    ts.register(types)
    return str(ts.hash_rihs01(LANDMARK_LIST))


@functools.cache
def get_codec(distro: Distro = "jazzy") -> RosCodec:
    """The shared ``RosCodec`` of a distro (built once; rosbags codegen is slow-ish)."""
    return RosCodec(distro)


__all__ = [
    "COVARIANCE_SIZE",
    "LANDMARK_ENTRY",
    "LANDMARK_LIST",
    "LASER_SCAN",
    "MARKER_ARRAY",
    "ODOMETRY",
    "POSE_STAMPED",
    "STRING",
    "TF_MESSAGE",
    "Distro",
    "LandmarkEntry",
    "LandmarkList",
    "LaserScan",
    "Observation",
    "Odometry",
    "PoseStamped",
    "RosCodec",
    "Transform",
    "get_codec",
    "landmark_list_from_ros",
    "laser_scan_from_ros",
    "legacy_landmark_list_hash",
    "odometry_from_ros",
    "pose_stamped_from_ros",
    "stamp_from_ros",
    "stamp_to_ros",
    "transform_from_ros",
]
