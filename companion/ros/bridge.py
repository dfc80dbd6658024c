"""How ROS 2 topics map onto Zenoh: zenoh-bridge-ros2dds keys, or rmw_zenoh keys + attachments.

Two mappings, chosen by ``BridgeConfig.kind``:

* ``ros2dds`` (zenoh-bridge-ros2dds next to a DDS Cartographer): the key is the topic
  without its leading slash (``/landmark`` → ``landmark``, ``/tf`` → ``tf``), prefixed
  by the bridge's namespace when it has one (``bot1/landmark``, also ``bot1/tf``).
  Payload: CDR with its 4-byte header, no attachment.
* ``rmw_zenoh`` (Cartographer itself on rmw_zenoh): the key is
  ``<domain>/<fully qualified topic without leading slash>/<dds type>/<type hash>``,
  the hash being REP-2016 ``RIHS01_…`` on Jazzy and ``TypeHashNotSupported`` on Humble.
  Every publication carries the 33-byte attachment (``encode_attachment``) or the
  rmw_zenoh subscriber drops it. Liveliness tokens (``node_token``, ``entity_token``)
  make the companion show up in ``ros2 node list`` / ``ros2 topic list``; Cartographer's
  own subscription token tells the real hash of ``LandmarkList`` (``parse_token``).

Pure helpers (no Zenoh): ``BridgeConfig``, ``dds_type_name``, ``fully_qualified``,
``ros2dds_key``, ``rmw_zenoh_key``, ``type_hash``, ``qos_keyexpr``, ``mangle``,
``node_token``, ``entity_token``, ``parse_token``, ``LivelinessEntity``,
``encode_attachment``, ``decode_attachment``, ``Attachment``, ``BridgePlan`` /
``plan(config, codec, landmark_hash=None)``.

I/O shell: ``ZenohBridge(session, config, codec, on_tf=..., on_tracked_pose=...)`` with
``start(discover_timeout_s)``, ``publish_landmarks(cdr)``, ``publish_markers(cdr)``
(with ``markers=True``; key ``BridgePlan.markers_key``), ``landmark_key``,
``hash_source`` and ``close()``. The odometry relay (``fusion.odometry_scale =
"estimate"``): with ``on_odometry=...`` the bridge also subscribes to the robot's raw
``nav_msgs/Odometry`` (``BridgePlan.odom_in_key``) and declares the publisher of the
relayed one, ``publish_odometry(cdr)`` (``BridgePlan.odom_out_key``). The wall fit
(``fusion.across = "walls"``): with ``on_scan=...`` it subscribes to the robot's
``sensor_msgs/LaserScan`` (``BridgePlan.scan_key``).
"""

from __future__ import annotations

import hashlib
import logging
import re
import struct
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Final, Literal, NamedTuple

import msgspec

from companion.errors import CompanionError, RosMessageError
from companion.ros.messages import (
    LANDMARK_LIST,
    LASER_SCAN,
    MARKER_ARRAY,
    ODOMETRY,
    POSE_STAMPED,
    TF_MESSAGE,
    Distro,
    RosCodec,
    legacy_landmark_list_hash,
)

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger(__name__)

BridgeKind = Literal["ros2dds", "rmw_zenoh"]
TYPE_HASH_NOT_SUPPORTED: Final = "TypeHashNotSupported"
"""What rmw_zenoh on Humble (0.1.x) puts where Jazzy puts the RIHS01 hash."""
ADMIN_SPACE: Final = "@ros2_lv"
ATTACHMENT_SIZE: Final = 33
_ATTACHMENT: Final = struct.Struct("<qqB")
_NAME_RE: Final = re.compile(r"^[A-Za-z0-9_/~]*$")


class BridgeError(CompanionError):
    """A bridge mapping cannot be built (bad namespace, topic, or config)."""


class BridgeConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Which ROS 2 ↔ Zenoh mapping to speak and with which names.

    Attributes:
        kind: ``ros2dds`` (zenoh-bridge-ros2dds) or ``rmw_zenoh``.
        namespace: ros2dds: the bridge's ``namespace`` option (prefixes every key).
            rmw_zenoh: Cartographer's ROS namespace (prefixes relative topics).
        domain: ROS domain id (rmw_zenoh keys start with it).
        distro: ``humble`` or ``jazzy`` (rmw_zenoh type hash; message store).
        landmark_topic: Cartographer's landmark topic (relative, as in cartographer_ros).
        tf_topic: The TF topic (absolute, as tf2_ros uses).
        tracked_pose_topic: Cartographer's ``tracked_pose`` (relative).
        node_name: ROS node name the companion announces (rmw_zenoh tokens).
        markers_topic: The RViz/Foxglove ``visualization_msgs/MarkerArray`` topic
            (relative, so it follows the namespace like ``landmark``).
        odom_in_topic: The robot's raw wheel odometry (``nav_msgs/Odometry``), read by
            the odometry relay (relative, as cartographer_ros's ``odom``).
        odom_out_topic: Where the relay publishes the rescaled odometry; Cartographer's
            ``odom`` is remapped to it. Must differ from ``odom_in_topic``.
        scan_topic: The robot's 2D LiDAR (``sensor_msgs/LaserScan``), read for the wall
            fit (relative, as cartographer_ros's ``scan``).
    """

    kind: BridgeKind = "ros2dds"
    namespace: str = ""
    domain: int = 0
    distro: Distro = "jazzy"
    landmark_topic: str = "landmark"
    tf_topic: str = "/tf"
    tracked_pose_topic: str = "tracked_pose"
    node_name: str = "uwb_carto"
    markers_topic: str = "uwb_carto/markers"
    odom_in_topic: str = "odom"
    odom_out_topic: str = "odom_scaled"
    scan_topic: str = "scan"


def _check_name(what: str, name: str) -> str:
    if not _NAME_RE.fullmatch(name) or "//" in name:
        raise BridgeError(f"{what} {name!r} is not a valid ROS name (letters, digits, _ and /)")
    return name


def normalize_namespace(namespace: str) -> str:
    """``"/bot1/"`` → ``"bot1"``; ``"/"`` or ``""`` → ``""``."""
    return _check_name("namespace", namespace).strip("/")


def fully_qualified(topic: str, namespace: str = "") -> str:
    """The fully qualified ROS name: absolute names stay, relative ones get the namespace.

    >>> fully_qualified("landmark", "bot1"), fully_qualified("/tf", "bot1")
    ('/bot1/landmark', '/tf')
    """
    _check_name("topic", topic)
    if not topic.strip("/"):
        raise BridgeError("empty topic name")
    if topic.startswith("/"):
        return "/" + topic.strip("/")
    ns = normalize_namespace(namespace)
    return f"/{ns}/{topic.strip('/')}" if ns else f"/{topic.strip('/')}"


def dds_type_name(typename: str) -> str:
    """``pkg/msg/Name`` → ``pkg::msg::dds_::Name_`` (the DDS/rmw_zenoh type name)."""
    parts = typename.split("/")
    if len(parts) != 3 or not all(parts):
        raise BridgeError(f"type name {typename!r} is not of the form pkg/msg/Name")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def ros2dds_key(topic: str, namespace: str = "") -> str:
    """zenoh-bridge-ros2dds key of a topic: no leading slash, bridge namespace prefixed.

    The bridge prefixes every topic with its namespace, absolute ones included
    (``/tf`` with namespace ``/bot1`` → ``bot1/tf``).
    """
    _check_name("topic", topic)
    name = topic.strip("/")
    if not name:
        raise BridgeError("empty topic name")
    ns = normalize_namespace(namespace)
    return f"{ns}/{name}" if ns else name


def type_hash(codec: RosCodec, typename: str, distro: Distro) -> str:
    """The type-hash key chunk rmw_zenoh uses for this distro."""
    if distro == "humble":
        return TYPE_HASH_NOT_SUPPORTED
    return codec.type_hash(typename)


def rmw_zenoh_key(domain: int, topic_fqn: str, typename: str, hash_: str) -> str:
    """rmw_zenoh data key: ``<domain>/<topic without slashes at the ends>/<dds type>/<hash>``."""
    if domain < 0:
        raise BridgeError(f"domain id {domain} must be >= 0")
    return f"{domain}/{topic_fqn.strip('/')}/{dds_type_name(typename)}/{hash_}"


# -- attachment -----------------------------------------------------------------------
class Attachment(NamedTuple):
    """The rmw_zenoh per-sample attachment.

    Attributes:
        seq: Publisher sequence number (rmw starts at 1).
        ts_ns: Source timestamp, ns since the UNIX epoch.
        gid: The publisher's 16-byte GID.
    """

    seq: int
    ts_ns: int
    gid: bytes


def encode_attachment(seq: int, ts_ns: int, gid: bytes) -> bytes:
    """33 bytes: int64 LE seq, int64 LE source timestamp (ns), u8 16, 16 GID bytes.

    Byte-identical to ``zenoh.ext.z_serialize((Int64(seq), Int64(ts_ns), gid))``.
    """
    if len(gid) != 16:
        raise BridgeError(f"GID must be 16 bytes, got {len(gid)}")
    return _ATTACHMENT.pack(seq, ts_ns, 16) + bytes(gid)


def decode_attachment(data: bytes) -> Attachment:
    """Parse an rmw_zenoh attachment (the inverse of ``encode_attachment``)."""
    if len(data) != ATTACHMENT_SIZE:
        raise RosMessageError(f"rmw_zenoh attachment must be 33 bytes, got {len(data)}")
    seq, ts_ns, n = _ATTACHMENT.unpack_from(data)
    if n != 16:
        raise RosMessageError(f"rmw_zenoh attachment GID length is {n}, expected 16")
    return Attachment(seq, ts_ns, bytes(data[17:]))


def gid_for(key: str) -> bytes:
    """A stable 16-byte GID for an entity (rmw_zenoh hashes its token key the same way)."""
    return hashlib.blake2b(key.encode(), digest_size=16).digest()


# -- liveliness tokens -----------------------------------------------------------------
def mangle(name: str) -> str:
    """rmw_zenoh name mangling: ``/`` → ``%``; an empty name or ``/`` becomes ``%``."""
    return name.replace("/", "%") if name not in ("", "/") else "%"


def demangle(chunk: str) -> str:
    """Inverse of ``mangle``."""
    return chunk.replace("%", "/")


def qos_keyexpr(
    reliability: Literal["reliable", "best_effort"] = "reliable",
    depth: int = 10,
    durability: Literal["volatile", "transient_local"] = "volatile",
) -> str:
    """The compact QoS chunk of an rmw_zenoh liveliness token.

    rmw_zenoh's defaults (reliable, volatile, keep-last 42, infinite deadline, lifespan
    and lease, automatic liveliness) are left empty, as rmw_zenoh writes them.

    >>> qos_keyexpr("reliable", 10), qos_keyexpr("best_effort", 5)
    ('::,10:,:,:,,', '2::,5:,:,:,,')
    """
    rel = "" if reliability == "reliable" else "2"
    dur = "" if durability == "volatile" else "1"
    dep = "" if depth == 42 else str(depth)
    return f"{rel}:{dur}:,{dep}:,:,:,,"


def node_token(
    domain: int, zid: str, nid: int, namespace: str, node: str, enclave: str = ""
) -> str:
    """Liveliness key of a node: ``@ros2_lv/<d>/<zid>/<nid>/<nid>/NN/<enclave>/<ns>/<node>``."""
    ns = normalize_namespace(namespace)
    return (
        f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/"
        f"{mangle('/' + ns if ns else '')}/{mangle(node)}"
    )


def entity_token(
    domain: int,
    zid: str,
    nid: int,
    eid: int,
    kind: Literal["MP", "MS"],
    namespace: str,
    node: str,
    topic_fqn: str,
    typename: str,
    hash_: str,
    qos: str,
    enclave: str = "",
) -> str:
    """Liveliness key of a publisher (``MP``) or subscription (``MS``)."""
    ns = normalize_namespace(namespace)
    return (
        f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/"
        f"{mangle('/' + ns if ns else '')}/{mangle(node)}/{mangle(topic_fqn)}/"
        f"{dds_type_name(typename)}/{hash_}/{qos}"
    )


class LivelinessEntity(msgspec.Struct, frozen=True):
    """A parsed rmw_zenoh liveliness token.

    Attributes:
        domain: Domain id.
        zid: Zenoh session id.
        nid: Node id.
        eid: Entity id.
        kind: ``NN``, ``MP``, ``MS``, ``SS`` or ``SC``.
        namespace: Node namespace (``/`` for the root).
        node: Node name.
        topic: Fully qualified topic ("" for nodes).
        dds_type: DDS type name ("" for nodes).
        type_hash: Type hash chunk ("" for nodes).
        qos: QoS chunk ("" for nodes).
    """

    domain: int
    zid: str
    nid: str
    eid: str
    kind: str
    namespace: str
    node: str
    topic: str = ""
    dds_type: str = ""
    type_hash: str = ""
    qos: str = ""


def parse_token(key: str) -> LivelinessEntity | None:
    """Parse an ``@ros2_lv/...`` key; None if it is not a well-formed rmw_zenoh token."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or not parts[1].isdigit():
        return None
    kind = parts[5]
    if kind not in ("NN", "MP", "MS", "SS", "SC"):
        return None
    base = {
        "domain": int(parts[1]),
        "zid": parts[2],
        "nid": parts[3],
        "eid": parts[4],
        "kind": kind,
        "namespace": demangle(parts[7]),
        "node": demangle(parts[8]),
    }
    if kind == "NN":
        return LivelinessEntity(**base)  # type: ignore[arg-type]
    if len(parts) < 13:
        return None
    return LivelinessEntity(
        **base,  # type: ignore[arg-type]
        topic=demangle(parts[9]),
        dds_type=parts[10],
        type_hash=parts[11],
        qos=parts[12],
    )


# -- the resolved plan -----------------------------------------------------------------
class BridgePlan(msgspec.Struct, frozen=True):
    """Every key the companion uses for one configuration (pure; pinned by tests).

    Attributes:
        kind: The mapping.
        landmark_key: Key the LandmarkLists are put on.
        tf_key: Key (or wildcard) subscribed for ``/tf``.
        tracked_pose_key: Key (or wildcard) subscribed for ``tracked_pose``.
        attachment: Whether every publication needs the 33-byte attachment.
        landmark_fqn: Fully qualified landmark topic (for matching Cartographer's token).
        landmark_hash: Type hash chunk used in ``landmark_key`` ("" for ros2dds).
        markers_key: Key the MarkerArrays are put on.
        markers_fqn: Fully qualified markers topic (rmw_zenoh token).
        markers_hash: Type hash chunk of ``markers_key`` ("" for ros2dds).
        odom_in_key: Key (or wildcard) subscribed for the raw odometry.
        odom_out_key: Key the relayed odometry is put on.
        odom_in_fqn: Fully qualified raw odometry topic (rmw_zenoh token).
        odom_out_fqn: Fully qualified relayed odometry topic (rmw_zenoh token).
        odom_hash: Type hash chunk of ``nav_msgs/Odometry`` ("" for ros2dds).
        scan_key: Key (or wildcard) subscribed for the LiDAR scans.
        scan_fqn: Fully qualified scan topic (rmw_zenoh token).
        scan_hash: Type hash chunk of ``sensor_msgs/LaserScan`` ("" for ros2dds).
    """

    kind: BridgeKind
    landmark_key: str
    tf_key: str
    tracked_pose_key: str
    attachment: bool
    landmark_fqn: str
    landmark_hash: str = ""
    markers_key: str = ""
    markers_fqn: str = ""
    markers_hash: str = ""
    odom_in_key: str = ""
    odom_out_key: str = ""
    odom_in_fqn: str = ""
    odom_out_fqn: str = ""
    odom_hash: str = ""
    scan_key: str = ""
    scan_fqn: str = ""
    scan_hash: str = ""


def plan(config: BridgeConfig, codec: RosCodec, landmark_hash: str | None = None) -> BridgePlan:
    """Resolve the keys of a configuration.

    Args:
        config: The bridge configuration.
        codec: Supplies RIHS01 hashes (Jazzy).
        landmark_hash: A hash read from Cartographer's liveliness token, overriding
            the computed one (rmw_zenoh only).

    Raises:
        BridgeError: a bad name, or the relay's output topic is its input topic (the
            companion would read back what it publishes and rescale it again).
    """
    ns = normalize_namespace(config.namespace)
    if config.kind == "ros2dds":
        same = ros2dds_key(config.odom_in_topic, ns) == ros2dds_key(config.odom_out_topic, ns)
    else:
        same = fully_qualified(config.odom_in_topic, ns) == fully_qualified(
            config.odom_out_topic, ns)
    if same:
        raise BridgeError(
            f"odom_out_topic {config.odom_out_topic!r} is the odometry input topic "
            f"{config.odom_in_topic!r}: the relay would read back its own output")
    if config.kind == "ros2dds":
        return BridgePlan(
            kind="ros2dds",
            landmark_key=ros2dds_key(config.landmark_topic, ns),
            tf_key=ros2dds_key(config.tf_topic, ns),
            tracked_pose_key=ros2dds_key(config.tracked_pose_topic, ns),
            attachment=False,
            landmark_fqn=fully_qualified(config.landmark_topic, ""),
            markers_key=ros2dds_key(config.markers_topic, ns),
            markers_fqn=fully_qualified(config.markers_topic, ""),
            odom_in_key=ros2dds_key(config.odom_in_topic, ns),
            odom_out_key=ros2dds_key(config.odom_out_topic, ns),
            odom_in_fqn=fully_qualified(config.odom_in_topic, ""),
            odom_out_fqn=fully_qualified(config.odom_out_topic, ""),
            scan_key=ros2dds_key(config.scan_topic, ns),
            scan_fqn=fully_qualified(config.scan_topic, ""),
        )
    lm_fqn = fully_qualified(config.landmark_topic, ns)
    h = landmark_hash or type_hash(codec, LANDMARK_LIST, config.distro)
    # Subscriptions use wildcards for type and hash so a Humble or Jazzy publisher (or
    # one built from a slightly different definition) is still heard.
    tf_fqn = fully_qualified(config.tf_topic, ns)
    tp_fqn = fully_qualified(config.tracked_pose_topic, ns)
    mk_fqn = fully_qualified(config.markers_topic, ns)
    mk_hash = type_hash(codec, MARKER_ARRAY, config.distro)
    od_in_fqn = fully_qualified(config.odom_in_topic, ns)
    od_out_fqn = fully_qualified(config.odom_out_topic, ns)
    od_hash = type_hash(codec, ODOMETRY, config.distro)
    sc_fqn = fully_qualified(config.scan_topic, ns)
    return BridgePlan(
        kind="rmw_zenoh",
        landmark_key=rmw_zenoh_key(config.domain, lm_fqn, LANDMARK_LIST, h),
        tf_key=f"{config.domain}/{tf_fqn.strip('/')}/*/*",
        tracked_pose_key=f"{config.domain}/{tp_fqn.strip('/')}/*/*",
        attachment=True,
        landmark_fqn=lm_fqn,
        landmark_hash=h,
        markers_key=rmw_zenoh_key(config.domain, mk_fqn, MARKER_ARRAY, mk_hash),
        markers_fqn=mk_fqn,
        markers_hash=mk_hash,
        # The raw odometry is heard whatever type hash its publisher's distro puts in
        # the key, like /tf; the relayed one carries this distro's own hash.
        odom_in_key=f"{config.domain}/{od_in_fqn.strip('/')}/*/*",
        odom_out_key=rmw_zenoh_key(config.domain, od_out_fqn, ODOMETRY, od_hash),
        odom_in_fqn=od_in_fqn,
        odom_out_fqn=od_out_fqn,
        odom_hash=od_hash,
        # Heard whatever hash the LiDAR driver's distro puts in its key, like /tf.
        scan_key=f"{config.domain}/{sc_fqn.strip('/')}/*/*",
        scan_fqn=sc_fqn,
        scan_hash=type_hash(codec, LASER_SCAN, config.distro),
    )


def find_landmark_hash(keys: list[str], landmark_fqn: str, domain: int) -> str | None:
    """The type hash of a LandmarkList subscription on ``landmark_fqn`` among token keys."""
    want_type = dds_type_name(LANDMARK_LIST)
    for key in keys:
        ent = parse_token(key)
        if (
            ent is not None
            and ent.kind == "MS"
            and ent.domain == domain
            and ent.topic == landmark_fqn
            and ent.dds_type == want_type
        ):
            return ent.type_hash
    return None


# -- I/O shell -------------------------------------------------------------------------
class ZenohBridge:
    """Publishes LandmarkLists, receives ``/tf`` / ``tracked_pose`` over one Zenoh session.

    With ``on_odometry`` it also receives the raw odometry and publishes the relayed one;
    with ``on_scan`` it also receives the LiDAR scans.

    Callbacks run on Zenoh threads; they receive the raw CDR bytes and must be quick
    (the app decodes under its own lock).

    Args:
        session: An open Zenoh session.
        config: The mapping.
        codec: CDR codec (for hashes).
        on_tf: Called with the CDR bytes of each ``/tf`` sample.
        on_tracked_pose: Called with the CDR bytes of each ``tracked_pose`` sample.
        clock: ns wall clock for the attachment's source timestamp.
        markers: Also declare the MarkerArray publisher (``publish_markers``).
        on_odometry: Called with the CDR bytes of each raw odometry sample; given, the
            bridge also declares the relayed odometry's publisher (``publish_odometry``).
        on_scan: Called with the CDR bytes of each ``sensor_msgs/LaserScan`` sample.
    """

    def __init__(
        self,
        session: zenoh.Session,
        config: BridgeConfig,
        codec: RosCodec,
        on_tf: Callable[[bytes], None] | None = None,
        on_tracked_pose: Callable[[bytes], None] | None = None,
        clock: Callable[[], int] = time.time_ns,
        markers: bool = False,
        on_odometry: Callable[[bytes], None] | None = None,
        on_scan: Callable[[bytes], None] | None = None,
    ) -> None:
        self._session = session
        self._markers = markers
        self._markers_pub: Any = None
        self._markers_seq = 0
        self._markers_gid = b""
        self._odom_gid = b""
        self.config = config
        self._codec = codec
        self._on_tf = on_tf
        self._on_tracked_pose = on_tracked_pose
        self._on_odometry = on_odometry
        self._on_scan = on_scan
        self._odom_pub: Any = None
        self._odom_seq = 0
        self._clock = clock
        self._lock = threading.Lock()
        self._seq = 0
        self._handles: list[Any] = []
        self._tokens: dict[str, Any] = {}
        self._publisher: Any = None
        self.plan = plan(config, codec)
        self.hash_source = "n/a" if config.kind == "ros2dds" else "computed"
        self._gid = gid_for(self.plan.landmark_key)
        self.publish_errors = 0

    @property
    def landmark_key(self) -> str:
        """The key LandmarkLists currently go to."""
        return self.plan.landmark_key

    @property
    def status_text(self) -> str:
        """One line for logs/status: mapping, key, and where the type hash came from."""
        if self.config.kind == "ros2dds":
            return f"ros2dds key {self.plan.landmark_key!r}"
        return f"rmw_zenoh key {self.plan.landmark_key!r} (type hash {self.hash_source})"

    def start(self, discover_timeout_s: float = 1.0) -> None:
        """Declare subscribers, the publisher and (rmw_zenoh) liveliness tokens.

        For rmw_zenoh it first asks for Cartographer's liveliness tokens and uses the
        hash of its ``landmark`` subscription when one is found, then keeps watching
        so a Cartographer started later (or with another hash) is followed.
        """
        if self.config.kind == "rmw_zenoh":
            self._discover(discover_timeout_s)
            self._handles.append(
                self._session.liveliness().declare_subscriber(
                    f"{ADMIN_SPACE}/{self.config.domain}/**", self._on_token
                )
            )
        self._declare_publisher()
        if self._markers:
            self._markers_pub = self._session.declare_publisher(self.plan.markers_key)
            self._markers_gid = gid_for(self.plan.markers_key)
        if self._on_odometry is not None:
            # The publisher first, so the first relayed message has somewhere to go.
            self._odom_pub = self._session.declare_publisher(self.plan.odom_out_key)
            self._odom_gid = gid_for(self.plan.odom_out_key)
            cb_od = self._on_odometry
            self._handles.append(
                self._session.declare_subscriber(
                    self.plan.odom_in_key, lambda s: cb_od(bytes(s.payload.to_bytes()))
                )
            )
        if self._on_scan is not None:
            cb_sc = self._on_scan
            self._handles.append(
                self._session.declare_subscriber(
                    self.plan.scan_key, lambda s: cb_sc(bytes(s.payload.to_bytes()))
                )
            )
        if self._on_tf is not None:
            cb_tf = self._on_tf
            self._handles.append(
                self._session.declare_subscriber(
                    self.plan.tf_key, lambda s: cb_tf(bytes(s.payload.to_bytes()))
                )
            )
        if self._on_tracked_pose is not None:
            cb_tp = self._on_tracked_pose
            self._handles.append(
                self._session.declare_subscriber(
                    self.plan.tracked_pose_key, lambda s: cb_tp(bytes(s.payload.to_bytes()))
                )
            )
        if self.config.kind == "rmw_zenoh":
            self._declare_tokens()
        log.info("bridge: %s", self.status_text)

    def _discover(self, timeout_s: float) -> None:
        keys: list[str] = []
        try:
            replies = self._session.liveliness().get(
                f"{ADMIN_SPACE}/{self.config.domain}/**", timeout=timeout_s
            )
            for reply in replies:
                ok = getattr(reply, "ok", None)
                if ok is not None:
                    keys.append(str(ok.key_expr))
        except Exception as err:  # a failed query must not stop the companion
            log.warning("bridge: liveliness query failed: %s", err)
        found = find_landmark_hash(keys, self.plan.landmark_fqn, self.config.domain)
        self._adopt_hash(found, initial=True)

    def _adopt_hash(self, found: str | None, initial: bool = False) -> None:
        if found is None:
            if initial:
                log.warning(
                    "bridge: no Cartographer subscription on %s seen; using the computed "
                    "type hash %s", self.plan.landmark_fqn, self.plan.landmark_hash
                )
            return
        if found == self.plan.landmark_hash and self.hash_source == "liveliness":
            return
        if found == legacy_landmark_list_hash():
            log.warning(
                "bridge: Cartographer's LandmarkList has the pre-2018 array name "
                "'landmark' (hash %s); the bytes are identical, publishing on its key", found,
            )
        elif found != self.plan.landmark_hash:
            log.warning(
                "bridge: Cartographer's landmark subscription has type hash %s, the "
                "computed one is %s (different LandmarkList definition?); using Cartographer's",
                found, self.plan.landmark_hash,
            )
        self.plan = plan(self.config, self._codec, landmark_hash=found)
        self.hash_source = "liveliness"

    def _on_token(self, sample: Any) -> None:
        import zenoh

        if sample.kind != zenoh.SampleKind.PUT:
            return
        found = find_landmark_hash([str(sample.key_expr)], self.plan.landmark_fqn,
                                   self.config.domain)
        if found is None:
            return
        with self._lock:
            old = self.plan.landmark_key
            self._adopt_hash(found)
            if self.plan.landmark_key != old:
                self._declare_publisher()
                self._declare_tokens()
                log.info("bridge: now %s", self.status_text)

    def _declare_publisher(self) -> None:
        if self._publisher is not None:
            self._publisher.undeclare()
        self._publisher = self._session.declare_publisher(self.plan.landmark_key)
        self._gid = gid_for(self.plan.landmark_key)

    def _declare_tokens(self) -> None:
        for tok in self._tokens.values():
            tok.undeclare()
        self._tokens.clear()
        c = self.config
        zid = str(self._session.info.zid())
        ns = normalize_namespace(c.namespace)
        keys = [node_token(c.domain, zid, 0, ns, c.node_name)]
        keys.append(
            entity_token(
                c.domain, zid, 0, 1, "MP", ns, c.node_name, self.plan.landmark_fqn,
                LANDMARK_LIST, self.plan.landmark_hash, qos_keyexpr("reliable", 10),
            )
        )
        h_tf = type_hash(self._codec, TF_MESSAGE, c.distro)
        if self._on_tf is not None:
            keys.append(
                entity_token(
                    c.domain, zid, 0, 2, "MS", ns, c.node_name,
                    fully_qualified(c.tf_topic, ns), TF_MESSAGE, h_tf,
                    qos_keyexpr("reliable", 100),
                )
            )
        if self._on_tracked_pose is not None:
            keys.append(
                entity_token(
                    c.domain, zid, 0, 3, "MS", ns, c.node_name,
                    fully_qualified(c.tracked_pose_topic, ns), POSE_STAMPED,
                    type_hash(self._codec, POSE_STAMPED, c.distro), qos_keyexpr("reliable", 10),
                )
            )
        if self._markers:
            keys.append(
                entity_token(
                    c.domain, zid, 0, 4, "MP", ns, c.node_name, self.plan.markers_fqn,
                    MARKER_ARRAY, self.plan.markers_hash, qos_keyexpr("reliable", 1),
                )
            )
        if self._on_odometry is not None:
            # Subscription best effort (compatible with any publisher's QoS); publisher
            # reliable (compatible with any subscription, Cartographer's SensorDataQoS too).
            keys.append(
                entity_token(
                    c.domain, zid, 0, 5, "MS", ns, c.node_name, self.plan.odom_in_fqn,
                    ODOMETRY, self.plan.odom_hash, qos_keyexpr("best_effort", 5),
                )
            )
            keys.append(
                entity_token(
                    c.domain, zid, 0, 6, "MP", ns, c.node_name, self.plan.odom_out_fqn,
                    ODOMETRY, self.plan.odom_hash, qos_keyexpr("reliable", 10),
                )
            )
        if self._on_scan is not None:
            # Best effort: LiDAR drivers publish with SensorDataQoS (best effort), which
            # a reliable subscription would not match.
            keys.append(
                entity_token(
                    c.domain, zid, 0, 7, "MS", ns, c.node_name, self.plan.scan_fqn,
                    LASER_SCAN, self.plan.scan_hash, qos_keyexpr("best_effort", 5),
                )
            )
        liveliness = self._session.liveliness()
        for k in keys:
            self._tokens[k] = liveliness.declare_token(k)

    @property
    def published(self) -> int:
        """LandmarkLists put so far (the last attachment sequence number)."""
        return self._seq

    @property
    def token_keys(self) -> tuple[str, ...]:
        """The liveliness keys currently declared (rmw_zenoh)."""
        return tuple(self._tokens)

    def publish_landmarks(self, cdr: bytes) -> None:
        """Put one LandmarkList (CDR with header) with the attachment when required.

        Failures are counted in ``publish_errors`` and logged, never raised: the next
        cycle publishes again.
        """
        with self._lock:
            pub = self._publisher
            if pub is None:
                raise BridgeError("bridge not started")
            self._seq += 1
            self._put(pub, cdr, self._seq, self._gid, self.plan.landmark_key)

    def _put(self, pub: Any, cdr: bytes, seq: int, gid: bytes, key: str) -> None:
        # One publication, with the rmw_zenoh attachment when the mapping needs it; a
        # failure is counted and logged, never raised (the next one publishes again).
        # Called with ``_lock`` held.
        try:
            if self.plan.attachment:
                pub.put(cdr, attachment=encode_attachment(seq, self._clock(), gid))
            else:
                pub.put(cdr)
        except Exception as err:
            self.publish_errors += 1
            log.warning("bridge: publishing on %s failed: %s", key, err)

    def publish_markers(self, cdr: bytes) -> None:
        """Put one MarkerArray (CDR); failures counted in ``publish_errors``, never raised."""
        with self._lock:
            pub = self._markers_pub
            if pub is None:
                raise BridgeError("bridge not started with markers=True")
            self._markers_seq += 1
            self._put(pub, cdr, self._markers_seq, self._markers_gid, self.plan.markers_key)

    @property
    def markers_published(self) -> int:
        """MarkerArrays put so far."""
        return self._markers_seq

    def publish_odometry(self, cdr: bytes) -> None:
        """Put one relayed ``nav_msgs/Odometry`` (CDR); failures counted, never raised.

        Raises:
            BridgeError: the bridge was not started with ``on_odometry``.
        """
        with self._lock:
            pub = self._odom_pub
            if pub is None:
                raise BridgeError("bridge not started with on_odometry")
            self._odom_seq += 1
            self._put(pub, cdr, self._odom_seq, self._odom_gid, self.plan.odom_out_key)

    @property
    def odometry_published(self) -> int:
        """Relayed odometry messages put so far."""
        return self._odom_seq

    def close(self) -> None:
        """Undeclare everything (tokens first, so ``ros2 topic list`` updates at once)."""
        with self._lock:
            for tok in self._tokens.values():
                tok.undeclare()
            self._tokens.clear()
            for h in self._handles:
                h.undeclare()
            self._handles.clear()
            if self._publisher is not None:
                self._publisher.undeclare()
                self._publisher = None
            if self._markers_pub is not None:
                self._markers_pub.undeclare()
                self._markers_pub = None
            if self._odom_pub is not None:
                self._odom_pub.undeclare()
                self._odom_pub = None
