"""Loopback tests of the secure Zenoh network: mutual TLS and the router's access-control list.

A real router process is started with the shipped ``deploy/zenoh-router.json5`` rendered
for a temporary site (certificates by ``shared/certs.py``); clients use the shipped
edge/companion configs, rendered the same way, with the endpoint overridden to a free
loopback port. Every negative check has a positive control on the same subscriber, so
a test cannot pass because nothing works at all.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from shared import keys, records
from shared.certs import SiteCerts, generate_site, render_configs
from shared.zenoh_session import ZenohOptions, build_config

zenoh = pytest.importorskip("zenoh")

pytestmark = [
    pytest.mark.integration,
    pytest.mark.timeout(30),
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl"),
]

REPO = Path(__file__).resolve().parents[2]
ROBOT = "bot7"
LANDMARK_TYPE = "cartographer_ros_msgs/msg/LandmarkList"
REFUSE_TIMEOUT_MS = 1500
"""How long a client keeps trying before its open() gives up (the router refuses it)."""

_ROUTER_SCRIPT = """
import sys
from shared.zenoh_session import ZenohOptions, open_session
session = open_session(ZenohOptions(config_file=sys.argv[1], listen=(sys.argv[2],),
                                    scouting=False))
print("READY", flush=True)
sys.stdin.read()  # run until the test closes our stdin
session.close()
"""


@dataclass(frozen=True)
class Site:
    certs: SiteCerts
    configs: dict[str, Path]
    other: SiteCerts
    self_signed: tuple[Path, Path]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Site:
    root = tmp_path_factory.mktemp("secure-site")
    good = generate_site(
        "test-site", root / "site", robot=ROBOT, days=2, extra_roles=["ros", "visitor"]
    )
    configs = render_configs(root / "site", ROBOT)
    # Another site's CA issuing a certificate with the very same CN as our edge.
    other = generate_site("evil-site", root / "other", robot=ROBOT, days=2)
    key, cert = root / "self-key.pem", root / "self-cert.pem"
    subprocess.run(
        [
            "openssl",
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-keyout",
            str(key),
            "-out",
            str(cert),
            "-days",
            "2",
            "-subj",
            f"/CN=edge.{ROBOT}",
            "-addext",
            "subjectAltName=DNS:localhost,IP:127.0.0.1",
        ],
        check=True,
        capture_output=True,
        timeout=30,
    )
    return Site(certs=good, configs=configs, other=other, self_signed=(cert, key))


def _wait_listening(port: int, proc: subprocess.Popen[str], deadline_s: float) -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            err = proc.stderr.read() if proc.stderr else ""
            raise AssertionError(f"router exited early: {err}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"router not listening on {port} after {deadline_s} s")


@pytest.fixture(scope="module")
def router(site: Site) -> Iterator[int]:
    """A router process with the rendered deploy/zenoh-router.json5; yields its port."""
    port = _free_port()
    env = {**os.environ, "PYTHONPATH": str(REPO), "RUST_LOG": "error"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            _ROUTER_SCRIPT,
            str(site.configs["router"]),
            f"tls/127.0.0.1:{port}",
        ],
        cwd=REPO,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_listening(port, proc, 15.0)
        yield port
    finally:
        if proc.stdin:
            proc.stdin.close()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _conf(
    config: Path,
    port: int,
    *,
    tls: dict[str, Any] | None = None,
    mode: str = "client",
    proto: str = "tls",
    timeout_ms: int | None = None,
) -> Any:
    conf = build_config(
        ZenohOptions(
            config_file=str(config),
            mode=mode,  # type: ignore[arg-type]
            connect=(f"{proto}/127.0.0.1:{port}",),
            scouting=False,
        )
    )
    if tls is not None:
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if proto != "tls":
        conf.insert_json5("transport/link/protocols", json.dumps([proto]))
    if timeout_ms is not None:
        conf.insert_json5("connect/timeout_ms", str(timeout_ms))
    if mode == "peer":  # a peer opens without any link and keeps trying in the background
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("connect/exit_on_failure", "false")
    return conf


def _tls(ca: Path, cert: Path | None = None, key: Path | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"root_ca_certificate": str(ca), "enable_mtls": cert is not None}
    if cert is not None and key is not None:
        out.update(connect_certificate=str(cert), connect_private_key=str(key))
    return out


def _as(site: Site, role: str) -> dict[str, Any]:
    """TLS section for a site machine ``role`` (e.g. the extra ``visitor``)."""
    m = site.certs.machines[role]
    return _tls(m.ca, m.cert, m.key)


class Inbox:
    """Collects samples from a subscriber callback (Zenoh calls it on its own thread)."""

    def __init__(self) -> None:
        self.items: list[tuple[str, str, bytes]] = []
        self._cond = threading.Condition()

    def __call__(self, sample: Any) -> None:
        with self._cond:
            self.items.append(
                (str(sample.key_expr), str(sample.kind), bytes(sample.payload.to_bytes()))
            )
            self._cond.notify_all()

    def payloads(self) -> list[bytes]:
        with self._cond:
            return [p for _, _, p in self.items]

    def wait_for(
        self, pred: Callable[[list[tuple[str, str, bytes]]], bool], timeout: float = 5.0
    ) -> bool:
        end = time.monotonic() + timeout
        with self._cond:
            while not pred(self.items):
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True


@pytest.fixture
def sessions() -> Iterator[list[Any]]:
    opened: list[Any] = []
    yield opened
    for s in reversed(opened):
        s.close()


def _open(sessions: list[Any], conf: Any) -> Any:
    s = zenoh.open(conf)
    sessions.append(s)
    return s


def _put_until_received(
    publish: Callable[[], None], inbox: Inbox, marker: bytes, timeout: float = 8.0
) -> None:
    """Publish repeatedly until ``marker`` arrives (declarations take a moment to route)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        publish()
        if inbox.wait_for(lambda items: any(p == marker for _, _, p in items), 0.2):
            return
    raise AssertionError(f"{marker!r} never arrived: the legitimate path is broken")


def _publish_for(seconds: float, put: Callable[[], None]) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        put()
        time.sleep(0.05)


# ---------------------------------------------------------------- (a) no valid certificate
def _bad_tls(site: Site, kind: str) -> tuple[dict[str, Any] | None, str]:
    ca = site.certs.machines["edge"].ca
    if kind == "no-certificate":
        return _tls(ca), "tls"
    if kind == "other-site-ca":
        m = site.other.machines["edge"]
        return _tls(ca, m.cert, m.key), "tls"
    if kind == "self-signed":
        cert, key = site.self_signed
        return _tls(ca, cert, key), "tls"
    if kind == "plain-tcp":
        return None, "tcp"
    raise AssertionError(kind)


BAD_KINDS = ["no-certificate", "other-site-ca", "self-signed", "plain-tcp"]


@pytest.mark.parametrize("kind", BAD_KINDS)
def test_client_without_valid_certificate_cannot_connect(
    site: Site, router: int, kind: str
) -> None:
    tls, proto = _bad_tls(site, kind)
    conf = _conf(site.configs["edge"], router, tls=tls, proto=proto, timeout_ms=REFUSE_TIMEOUT_MS)
    if proto == "tcp":
        conf.insert_json5("transport/link/tls", "{}")
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(conf)
    assert time.monotonic() - t0 < 10.0


@pytest.mark.parametrize("kind", BAD_KINDS)
def test_peer_without_valid_certificate_puts_never_arrive(
    site: Site, router: int, sessions: list[Any], kind: str
) -> None:
    inbox = Inbox()
    listener = _open(sessions, _conf(site.configs["companion"], router))
    listener.declare_subscriber(keys.ranges(ROBOT), inbox)
    tls, proto = _bad_tls(site, kind)
    conf = _conf(site.configs["edge"], router, tls=tls, proto=proto, mode="peer")
    if proto == "tcp":
        conf.insert_json5("transport/link/tls", "{}")
    intruder = _open(sessions, conf)  # a peer opens even when its links are refused
    _publish_for(1.0, lambda: intruder.put(keys.ranges(ROBOT), b"intruder"))
    assert list(intruder.info.routers_zid()) == []
    edge = _open(sessions, _conf(site.configs["edge"], router))
    _put_until_received(lambda: edge.put(keys.ranges(ROBOT), b"edge"), inbox, b"edge")
    time.sleep(0.3)
    assert b"intruder" not in inbox.payloads()


def test_edge_refuses_a_router_of_another_ca(site: Site, sessions: list[Any]) -> None:
    # An impostor router (valid chain, but of another site) must not get the edge's data.
    port = _free_port()
    rogue = site.other.machines["router"]
    rconf = zenoh.Config.from_file(str(site.configs["router"]))
    rconf.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    rconf.insert_json5(
        "transport/link/tls",
        json.dumps(
            {
                **_tls(rogue.ca, None, None),
                "enable_mtls": True,
                "listen_certificate": str(rogue.cert),
                "listen_private_key": str(rogue.key),
            }
        ),
    )
    rconf.insert_json5("access_control/enabled", "false")
    _open(sessions, rconf)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(_conf(site.configs["edge"], port, timeout_ms=REFUSE_TIMEOUT_MS))


# ------------------------------------------------------- (b) valid certificate, wrong role
@pytest.mark.parametrize("mode", ["client", "peer", "router"])
def test_companion_certificate_cannot_publish_edge_keys(
    site: Site, router: int, sessions: list[Any], mode: str
) -> None:
    # Whatever mode the rogue session claims, the router's ACL applies on its link.
    inbox, alive = Inbox(), Inbox()
    listener = _open(sessions, _conf(site.configs["companion"], router))
    listener.declare_subscriber(f"uwbcarto/{ROBOT}/edge/**", inbox)
    listener.liveliness().declare_subscriber(keys.edge_alive(ROBOT), alive)
    rogue_conf = _conf(site.configs["companion"], router, mode=mode)
    if mode == "router":
        rogue_conf.insert_json5("listen/endpoints", "[]")
    rogue = _open(sessions, rogue_conf)
    end = time.monotonic() + 5.0
    while not list(rogue.info.routers_zid()) and time.monotonic() < end:
        time.sleep(0.05)
    assert len(list(rogue.info.routers_zid())) == 1, "the rogue is connected (TLS is valid)"
    pub = rogue.declare_publisher(keys.ranges(ROBOT))
    forged_token = rogue.liveliness().declare_token(keys.edge_alive(ROBOT))  # kept alive

    def forge() -> None:
        pub.put(b"forged-range")
        rogue.put(keys.health(ROBOT), b"forged-health")

    _publish_for(1.0, forge)
    # The forged token was declared a second ago and is still held: nobody sees it.
    assert alive.items == []
    edge = _open(sessions, _conf(site.configs["edge"], router))
    edge_token = edge.liveliness().declare_token(keys.edge_alive(ROBOT))
    _put_until_received(lambda: edge.put(keys.ranges(ROBOT), b"edge"), inbox, b"edge")
    assert alive.wait_for(lambda items: len(items) >= 1), "the edge's token never arrived"
    time.sleep(0.3)
    assert not {b"forged-range", b"forged-health"} & set(inbox.payloads())
    assert [kind for _, kind, _ in alive.items] == ["SampleKind.PUT"]
    for token in (forged_token, edge_token):
        token.undeclare()


def test_edge_certificate_cannot_publish_landmarks_or_status(
    site: Site, router: int, sessions: list[Any]
) -> None:
    from companion.ros.bridge import rmw_zenoh_key

    rmw_key = rmw_zenoh_key(0, "landmark", LANDMARK_TYPE, "RIHS01_" + "0" * 64)
    ros_inbox, status_inbox = Inbox(), Inbox()
    ros = _open(sessions, _conf(site.configs["edge"], router, tls=_as(site, "ros")))
    ros.declare_subscriber("landmark", ros_inbox)
    ros.declare_subscriber(rmw_key, ros_inbox)
    monitor = _open(sessions, _conf(site.configs["companion"], router))
    monitor.declare_subscriber(keys.status(ROBOT), status_inbox)
    edge = _open(sessions, _conf(site.configs["edge"], router))

    def forge() -> None:
        edge.put("landmark", b"forged-landmark")
        edge.put(rmw_key, b"forged-rmw")
        edge.put(keys.status(ROBOT), b"forged-status")

    _publish_for(1.0, forge)
    companion = _open(sessions, _conf(site.configs["companion"], router))
    _put_until_received(lambda: companion.put("landmark", b"lm"), ros_inbox, b"lm")
    _put_until_received(lambda: companion.put(rmw_key, b"rmw"), ros_inbox, b"rmw")
    _put_until_received(lambda: companion.put(keys.status(ROBOT), b"st"), status_inbox, b"st")
    time.sleep(0.3)
    assert not {b"forged-landmark", b"forged-rmw"} & set(ros_inbox.payloads())
    assert b"forged-status" not in status_inbox.payloads()


def test_certificate_without_a_role_can_neither_publish_nor_listen(
    site: Site, router: int, sessions: list[Any]
) -> None:
    # "visitor" is signed by the site CA, but the ACL names no such subject: deny all.
    visitor = _open(sessions, _conf(site.configs["edge"], router, tls=_as(site, "visitor")))
    spy = Inbox()
    visitor.declare_subscriber(keys.ranges(ROBOT), spy)
    inbox = Inbox()
    listener = _open(sessions, _conf(site.configs["companion"], router))
    listener.declare_subscriber(keys.ranges(ROBOT), inbox)
    _publish_for(0.5, lambda: visitor.put(keys.ranges(ROBOT), b"visitor"))
    edge = _open(sessions, _conf(site.configs["edge"], router))
    _put_until_received(lambda: edge.put(keys.ranges(ROBOT), b"edge"), inbox, b"edge")
    time.sleep(0.3)
    assert b"visitor" not in inbox.payloads()
    assert b"edge" not in spy.payloads()


# --------------------------------------------------------------- (c) the legitimate pair
def test_legitimate_edge_and_companion_work(site: Site, router: int, sessions: list[Any]) -> None:
    from companion.ros.bridge import encode_attachment, gid_for, rmw_zenoh_key
    from companion.ros.messages import get_codec

    ranges_in, alive_in, ros_in = Inbox(), Inbox(), Inbox()
    companion = _open(sessions, _conf(site.configs["companion"], router))
    companion.declare_subscriber(keys.ranges(ROBOT), ranges_in)
    companion.liveliness().declare_subscriber(keys.edge_alive(ROBOT), alive_in, history=True)
    hash_ = get_codec("jazzy").type_hash(LANDMARK_TYPE)
    rmw_key = rmw_zenoh_key(0, "landmark", LANDMARK_TYPE, hash_)
    ros = _open(sessions, _conf(site.configs["edge"], router, tls=_as(site, "ros")))
    ros.declare_subscriber("landmark", ros_in)
    ros.declare_subscriber(rmw_key, ros_in)

    edge = _open(sessions, _conf(site.configs["edge"], router))
    token = edge.liveliness().declare_token(keys.edge_alive(ROBOT))
    publisher = edge.declare_publisher(keys.ranges(ROBOT))
    update = records.RangeUpdate(
        v=records.SCHEMA_VERSION,
        stamp_ns=1_700_000_000_000_000_000,
        seq=42,
        ranges=(
            records.AnchorRange(
                anchor="A",
                raw_mm=12_345,
                filtered_mm=12_300,
                confidence_pm=930,
                flags=int(records.RangeFlag.NONE),
            ),
        ),
    )
    wire = records.encode(update)
    _put_until_received(lambda: publisher.put(wire), ranges_in, wire)
    assert records.decode_range_update(ranges_in.payloads()[0]) == update
    assert alive_in.wait_for(lambda items: any(k == keys.edge_alive(ROBOT) for k, _, _ in items))

    @dataclass(frozen=True)
    class Obs:
        id: str
        x: float
        y: float
        z: float
        translation_weight: float
        rotation_weight: float = 0.0

    codec = get_codec("jazzy")
    cdr = codec.encode_landmark_list(update.stamp_ns, "base_link", [Obs("A", 3.0, 1.5, 1.7, 42.0)])
    _put_until_received(lambda: companion.put("landmark", cdr), ros_in, cdr)
    att = encode_attachment(1, update.stamp_ns, gid_for(rmw_key))
    got_rmw = Inbox()
    ros.declare_subscriber(rmw_key, got_rmw)
    _put_until_received(lambda: companion.put(rmw_key, cdr, attachment=att), got_rmw, cdr)
    lm = codec.decode_landmark_list(ros_in.payloads()[0])
    assert [e.id for e in lm.landmarks] == ["A"] and lm.landmarks[0].translation_weight == 42.0

    # The edge going away is seen at once through its liveliness token.
    token.undeclare()
    assert alive_in.wait_for(lambda items: any(kind == "SampleKind.DELETE" for _, kind, _ in items))


def test_resume_state_goes_to_the_edge_and_back_to_the_companion_only(
    site: Site, router: int, sessions: list[Any]
) -> None:
    # The companion's resume state passes the ACL to the edge (which keeps it,
    # edge/resume.py) and the edge's answer to the companion's query comes back; the
    # ros certificate, which has no rule for it, gets no answer to the same query.
    from edge.resume import ResumeStore

    key = keys.resume_state(ROBOT)
    store = ResumeStore(ROBOT)
    edge = _open(sessions, _conf(site.configs["edge"], router))
    kept = Inbox()

    def on_state(sample: Any) -> None:
        store.offer(sample.payload.to_bytes())
        kept(sample)

    def on_query(query: Any) -> None:
        data = store.answer()
        if data is not None:
            query.reply(key, data)

    edge.declare_subscriber(key, on_state)
    edge.declare_queryable(key, on_query)
    companion = _open(sessions, _conf(site.configs["companion"], router))
    state = records.ResumeState(
        records.SCHEMA_VERSION, records.RESUME_FORMAT, ROBOT, 1_700_000_000_000_000_000, 3,
        records.RelayOdometryState((1.0, 2.0, 0.5), (1.1, 2.2, 0.5), 2.3,
                                   records.ScaleState((), 0, None)),
        None)
    wire = records.encode(state)
    _put_until_received(lambda: companion.put(key, wire), kept, wire)
    assert store.accepted >= 1 and store.refused == 0

    def answers(session: Any) -> list[bytes]:
        return [bytes(r.ok.payload.to_bytes()) for r in session.get(key, timeout=1.0)
                if r.ok is not None]

    got: list[bytes] = []
    end = time.monotonic() + 8.0
    while not got and time.monotonic() < end:  # the queryable takes a moment to route
        got = answers(companion)
    assert got and records.decode_resume_state(got[0]) == state
    ros = _open(sessions, _conf(site.configs["edge"], router, tls=_as(site, "ros")))
    assert answers(ros) == [] and answers(ros) == []
    assert answers(companion)  # the positive control, after the negative one


@pytest.mark.parametrize(
    ("kind", "namespace"),
    [("ros2dds", ""), ("ros2dds", "bot1"), ("rmw_zenoh", ""), ("rmw_zenoh", "bot1")],
)
def test_acl_admits_the_companion_bridge_keys(
    site: Site, router: int, sessions: list[Any], kind: str, namespace: str
) -> None:
    # The keys companion/ros/bridge.py really uses must pass the shipped ACL: pose in
    # from the ROS side, landmarks out to it, and (rmw_zenoh) the graph tokens.
    from companion.ros.bridge import BridgeConfig, plan
    from companion.ros.messages import get_codec

    p = plan(BridgeConfig(kind=kind, namespace=namespace), get_codec("jazzy"))  # type: ignore[arg-type]
    concrete = "tf2_msgs::msg::dds_::TFMessage_/RIHS01_" + "1" * 64
    tf_key = p.tf_key.replace("*/*", concrete)
    tp_key = p.tracked_pose_key.replace("*/*", concrete)
    pose_in, lm_in = Inbox(), Inbox()
    companion = _open(sessions, _conf(site.configs["companion"], router))
    companion.declare_subscriber(p.tf_key, pose_in)
    companion.declare_subscriber(p.tracked_pose_key, pose_in)
    ros = _open(sessions, _conf(site.configs["edge"], router, tls=_as(site, "ros")))
    ros.declare_subscriber(p.landmark_key, lm_in)
    _put_until_received(lambda: ros.put(tf_key, b"tf"), pose_in, b"tf")
    _put_until_received(lambda: ros.put(tp_key, b"pose"), pose_in, b"pose")
    _put_until_received(lambda: companion.put(p.landmark_key, b"lm"), lm_in, b"lm")
    # The odometry relay (fusion.odometry_scale): raw odometry in, relayed odometry out,
    # and the markers out to RViz/Foxglove.
    odo_concrete = "nav_msgs::msg::dds_::Odometry_/RIHS01_" + "2" * 64
    odom_in, out_in = Inbox(), Inbox()
    companion.declare_subscriber(p.odom_in_key, odom_in)
    ros.declare_subscriber(p.odom_out_key, out_in)
    ros.declare_subscriber(p.markers_key, out_in)
    _put_until_received(lambda: ros.put(p.odom_in_key.replace("*/*", odo_concrete), b"odo"),
                        odom_in, b"odo")
    _put_until_received(lambda: companion.put(p.odom_out_key, b"relayed"), out_in, b"relayed")
    _put_until_received(lambda: companion.put(p.markers_key, b"markers"), out_in, b"markers")
    # The LiDAR scans in, for the wall fit (fusion.across = "walls").
    scan_concrete = "sensor_msgs::msg::dds_::LaserScan_/RIHS01_" + "3" * 64
    scan_in = Inbox()
    companion.declare_subscriber(p.scan_key, scan_in)
    _put_until_received(lambda: ros.put(p.scan_key.replace("*/*", scan_concrete), b"scan"),
                        scan_in, b"scan")
    if kind == "rmw_zenoh":
        token_key = "@ros2_lv/0/abcdef/0/10/MS/%/%/cartographer_node/%landmark/x/y/z"
        token = ros.liveliness().declare_token(token_key)  # keep it: dropping undeclares
        end = time.monotonic() + 5.0
        found: list[str] = []
        while not found and time.monotonic() < end:
            replies = companion.liveliness().get("@ros2_lv/0/**", timeout=1.0)
            found = [str(r.ok.key_expr) for r in replies if r.ok is not None]
        assert found == [token_key]
        token.undeclare()


# ------------------------------------------------------------------- shipped defaults
def _get(conf: Any, key: str) -> Any:
    return json.loads(conf.get_json(key))


@pytest.mark.parametrize(
    "name", ["zenoh-router.json5", "zenoh-edge.json5", "zenoh-companion.json5"]
)
def test_shipped_configs_are_secure_by_default(name: str) -> None:
    conf = zenoh.Config.from_file(str(REPO / "deploy" / name))
    assert _get(conf, "transport/link/protocols") == ["tls"]
    assert _get(conf, "transport/link/tls/enable_mtls") is True
    assert _get(conf, "transport/link/tls/verify_name_on_connect") is True
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "scouting/gossip/enabled") is False
    endpoints = _get(conf, "listen/endpoints") if name == "zenoh-router.json5" else None
    endpoints = endpoints or _get(conf, "connect/endpoints")
    flat = json.dumps(endpoints)
    assert "tls/" in flat and "tcp/" not in flat
    if name == "zenoh-router.json5":
        assert _get(conf, "access_control/enabled") is True
        assert _get(conf, "access_control/default_permission") == "deny"


def test_loopback_config_is_plain_tcp_on_loopback_only(sessions: list[Any]) -> None:
    path = REPO / "deploy" / "zenoh-loopback.json5"
    assert "LOOPBACK DEMO ONLY" in path.read_text()
    conf = zenoh.Config.from_file(str(path))
    for key in ("listen/endpoints", "connect/endpoints"):
        eps = _get(conf, key)
        eps = eps if isinstance(eps, list) else [e for v in eps.values() for e in v]
        assert eps and all(e.startswith("tcp/127.0.0.1:") for e in eps), eps
    # Two processes using the same file find each other (port moved off 7447 for the test).
    ep = f"tcp/127.0.0.1:{_free_port()}"
    opts = ZenohOptions(config_file=str(path), connect=(ep,), listen=(ep,))
    a, b = _open(sessions, build_config(opts)), _open(sessions, build_config(opts))
    inbox = Inbox()
    a.declare_subscriber(keys.ranges(ROBOT), inbox)
    _put_until_received(lambda: b.put(keys.ranges(ROBOT), b"demo"), inbox, b"demo")


def test_clients_reconnect_over_mtls_after_a_router_restart(
    site: Site, sessions: list[Any]
) -> None:
    # A router restart (robot reboot, upgrade) must not need the edge or companion restarted.
    ep = f"tls/127.0.0.1:{_free_port()}"

    def start_router() -> Any:
        return zenoh.open(
            build_config(ZenohOptions(config_file=str(site.configs["router"]), listen=(ep,)))
        )

    router = start_router()
    port = int(ep.rsplit(":", 1)[1])
    inbox = Inbox()
    companion = _open(sessions, _conf(site.configs["companion"], port))
    companion.declare_subscriber(keys.ranges(ROBOT), inbox)
    edge = _open(sessions, _conf(site.configs["edge"], port))
    pub = edge.declare_publisher(keys.ranges(ROBOT))
    _put_until_received(lambda: pub.put(b"before"), inbox, b"before")
    router.close()
    down = time.monotonic()
    time.sleep(1.0)
    router = start_router()
    try:
        _put_until_received(lambda: pub.put(b"after"), inbox, b"after", timeout=15.0)
        print(
            f"data flowing again {time.monotonic() - down:.2f} s after the router went down "
            "(down for 1.0 s)"
        )
    finally:
        router.close()
