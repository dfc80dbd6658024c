"""Bridge mappings: pinned keys, the rmw_zenoh attachment and tokens, and loopback I/O."""

from __future__ import annotations

import struct
import threading
from typing import Any

import pytest

from companion.errors import CompanionError, RosMessageError
from companion.ros.bridge import (
    BridgeConfig,
    ZenohBridge,
    dds_type_name,
    decode_attachment,
    encode_attachment,
    entity_token,
    find_landmark_hash,
    fully_qualified,
    node_token,
    parse_token,
    plan,
    qos_keyexpr,
    ros2dds_key,
)
from companion.ros.messages import LANDMARK_LIST, Transform, get_codec

from .loopback import pair, wait_for

JAZZY_LM = "RIHS01_91cf75ebb6b5419b66923085970174af6122b71136d9aac7d98bffe3c2eed2bb"
LM_TYPE = "cartographer_ros_msgs::msg::dds_::LandmarkList_"


def test_ros2dds_keys_are_pinned() -> None:
    codec = get_codec("jazzy")
    p = plan(BridgeConfig(kind="ros2dds"), codec)
    assert (p.landmark_key, p.tf_key, p.tracked_pose_key) == ("landmark", "tf", "tracked_pose")
    assert not p.attachment
    p = plan(BridgeConfig(kind="ros2dds", namespace="/bot1"), codec)
    assert (p.landmark_key, p.tf_key, p.tracked_pose_key) == (
        "bot1/landmark", "bot1/tf", "bot1/tracked_pose"
    )
    assert ros2dds_key("/landmark") == "landmark"
    assert ros2dds_key("/tf", "bot1/") == "bot1/tf"


def test_rmw_zenoh_keys_are_pinned() -> None:
    codec = get_codec("jazzy")
    p = plan(BridgeConfig(kind="rmw_zenoh", distro="jazzy"), codec)
    assert p.landmark_key == f"0/landmark/{LM_TYPE}/{JAZZY_LM}"
    assert p.tf_key == "0/tf/*/*"
    assert p.tracked_pose_key == "0/tracked_pose/*/*"
    assert p.attachment
    p = plan(BridgeConfig(kind="rmw_zenoh", distro="humble", domain=7, namespace="bot1"),
             get_codec("humble"))
    assert p.landmark_key == f"7/bot1/landmark/{LM_TYPE}/TypeHashNotSupported"
    assert p.tf_key == "7/tf/*/*"  # /tf is absolute: no namespace
    assert p.tracked_pose_key == "7/bot1/tracked_pose/*/*"
    p = plan(BridgeConfig(kind="rmw_zenoh"), codec, landmark_hash="RIHS01_abc")
    assert p.landmark_key == f"0/landmark/{LM_TYPE}/RIHS01_abc"


def test_names() -> None:
    assert dds_type_name("tf2_msgs/msg/TFMessage") == "tf2_msgs::msg::dds_::TFMessage_"
    assert fully_qualified("landmark", "/bot1/") == "/bot1/landmark"
    assert fully_qualified("/tf", "bot1") == "/tf"
    for bad in ("a b", "x//y", "*", ""):
        with pytest.raises(CompanionError):
            fully_qualified(bad)


def test_attachment_layout_is_pinned() -> None:
    gid = bytes(range(16))
    att = encode_attachment(1, 1_700_000_000_000_000_123, gid)
    assert len(att) == 33
    assert att.hex() == (
        "0100000000000000" "7b002a36fe9c9717" "10" "000102030405060708090a0b0c0d0e0f"
    )
    assert att == struct.pack("<qqB", 1, 1_700_000_000_000_000_123, 16) + gid
    assert decode_attachment(att) == (1, 1_700_000_000_000_000_123, gid)
    with pytest.raises(RosMessageError, match="33"):
        decode_attachment(att[:-1])
    with pytest.raises(CompanionError, match="16 bytes"):
        encode_attachment(1, 2, b"short")


def test_attachment_matches_zenoh_ext_serializer() -> None:
    from zenoh.ext import Int64, z_serialize

    gid = b"\xaa" * 16
    assert encode_attachment(5, 99, gid) == z_serialize((Int64(5), Int64(99), gid)).to_bytes()


def test_liveliness_tokens_are_pinned_and_parse() -> None:
    assert qos_keyexpr("reliable", 10) == "::,10:,:,:,,"
    assert qos_keyexpr("best_effort", 5) == "2::,5:,:,:,,"
    nn = node_token(0, "abc123", 0, "", "uwb_carto")
    assert nn == "@ros2_lv/0/abc123/0/0/NN/%/%/uwb_carto"
    mp = entity_token(0, "abc123", 0, 1, "MP", "bot1", "uwb_carto", "/bot1/landmark",
                      LANDMARK_LIST, JAZZY_LM, qos_keyexpr())
    assert mp == (
        f"@ros2_lv/0/abc123/0/1/MP/%/%bot1/uwb_carto/%bot1%landmark/{LM_TYPE}/{JAZZY_LM}/"
        "::,10:,:,:,,"
    )
    ent = parse_token(mp)
    assert ent is not None
    assert (ent.kind, ent.namespace, ent.node, ent.topic, ent.type_hash) == (
        "MP", "/bot1", "uwb_carto", "/bot1/landmark", JAZZY_LM
    )
    assert parse_token(nn) is not None and parse_token(nn).kind == "NN"  # type: ignore[union-attr]
    assert parse_token("uwbcarto/x/edge/alive") is None
    # Cartographer's subscription (SensorDataQoS) tells the real hash; publishers don't count.
    ms = mp.replace("/MP/", "/MS/").replace(JAZZY_LM, "RIHS01_real")
    assert find_landmark_hash([mp, ms], "/bot1/landmark", 0) == "RIHS01_real"
    assert find_landmark_hash([mp], "/bot1/landmark", 0) is None
    assert find_landmark_hash([ms], "/landmark", 0) is None


class _Rx:
    def __init__(self) -> None:
        self.samples: list[tuple[str, bytes, bytes | None]] = []
        self.lock = threading.Lock()

    def __call__(self, s: Any) -> None:
        att = s.attachment
        with self.lock:
            self.samples.append(
                (str(s.key_expr), s.payload.to_bytes(), None if att is None else att.to_bytes())
            )


def test_rmw_zenoh_bridge_reads_cartographer_hash_and_publishes_with_attachment() -> None:
    codec = get_codec("jazzy")
    carto, comp, _ = pair()
    try:
        # The fake Cartographer: its node + landmark subscription tokens, with a hash
        # that differs from the computed one, and a subscriber on its exact key.
        real_hash = "RIHS01_" + "ab" * 32
        carto_zid = str(carto.info.zid())
        t1 = carto.liveliness().declare_token(
            f"@ros2_lv/0/{carto_zid}/0/0/NN/%/%/cartographer_node")
        t2 = carto.liveliness().declare_token(
            f"@ros2_lv/0/{carto_zid}/0/12/MS/%/%/cartographer_node/%landmark/{LM_TYPE}/"
            f"{real_hash}/2::,5:,:,:,,")
        rx = _Rx()
        sub = carto.declare_subscriber(f"0/landmark/{LM_TYPE}/{real_hash}", rx)
        tokens_seen = _Rx()
        lsub = carto.liveliness().declare_subscriber("@ros2_lv/0/**", tokens_seen, history=True)
        tf_rx: list[bytes] = []
        bridge = ZenohBridge(comp, BridgeConfig(kind="rmw_zenoh"), codec, on_tf=tf_rx.append,
                             clock=lambda: 123)
        bridge.start(discover_timeout_s=1.0)
        assert bridge.hash_source == "liveliness"
        assert bridge.landmark_key.endswith(real_hash)
        assert "liveliness" in bridge.status_text
        payload = codec.encode_landmark_list(5, "base_link", [])

        def sent() -> bool:
            bridge.publish_landmarks(payload)
            return bool(rx.samples)

        assert wait_for(sent)
        _key, data, att = rx.samples[0]
        assert data == payload
        assert att is not None and len(att) == 33
        a = decode_attachment(att)
        assert a.ts_ns == 123 and a.seq >= 1
        # seq increases by one per publication, starting at 1 (as rmw_zenoh's).
        for _ in range(3):
            bridge.publish_landmarks(payload)
        assert wait_for(
            lambda: decode_attachment(rx.samples[-1][2] or b"").seq == bridge.published)
        seqs = [decode_attachment(s[2] or b"").seq for s in rx.samples]
        assert seqs == list(range(seqs[0], bridge.published + 1))
        # ros2 topic list would see us: NN + MP landmark + MS tf tokens.
        assert wait_for(lambda: sum(
            1 for k, _, _ in tokens_seen.samples if "/uwb_carto" in k) >= 3)
        kinds = {parse_token(k).kind for k, _, _ in tokens_seen.samples  # type: ignore[union-attr]
                 if "uwb_carto" in k}
        assert kinds == {"NN", "MP", "MS"}
        # /tf from a Humble or Jazzy publisher reaches on_tf through the wildcard.
        tfb = codec.encode_tf([Transform(1, "map", "odom", 0, 0, 0, 0, 0, 0, 1)])
        carto.put("0/tf/tf2_msgs::msg::dds_::TFMessage_/TypeHashNotSupported", tfb)
        assert wait_for(lambda: tf_rx == [tfb])
        bridge.close()
        for h in (sub, lsub, t1, t2):
            h.undeclare()
    finally:
        comp.close()
        carto.close()


def test_rmw_zenoh_bridge_without_cartographer_uses_computed_hash_then_follows() -> None:
    codec = get_codec("jazzy")
    carto, comp, _ = pair()
    try:
        bridge = ZenohBridge(comp, BridgeConfig(kind="rmw_zenoh"), codec)
        bridge.start(discover_timeout_s=0.3)
        assert bridge.hash_source == "computed"
        assert bridge.landmark_key == f"0/landmark/{LM_TYPE}/{JAZZY_LM}"
        # Cartographer appears later with another hash: the bridge follows it.
        new = "RIHS01_" + "cd" * 32
        tok = carto.liveliness().declare_token(
            f"@ros2_lv/0/{carto.info.zid()}/0/12/MS/%/%/cartographer_node/%landmark/"
            f"{LM_TYPE}/{new}/2::,5:,:,:,,")
        assert wait_for(lambda: bridge.landmark_key.endswith(new))
        assert bridge.hash_source == "liveliness"
        bridge.close()
        tok.undeclare()
    finally:
        comp.close()
        carto.close()


def test_ros2dds_bridge_plain_put_and_tf_subscription() -> None:
    codec = get_codec("jazzy")
    robot, comp, _ = pair()
    try:
        rx = _Rx()
        sub = robot.declare_subscriber("bot1/landmark", rx)
        tp: list[bytes] = []
        bridge = ZenohBridge(comp, BridgeConfig(kind="ros2dds", namespace="bot1"), codec,
                             on_tracked_pose=tp.append)
        bridge.start()
        payload = codec.encode_landmark_list(5, "base_link", [])

        def sent() -> bool:
            bridge.publish_landmarks(payload)
            return bool(rx.samples)

        assert wait_for(sent)
        assert rx.samples[0][1] == payload and rx.samples[0][2] is None
        robot.put("bot1/tracked_pose", b"xyz")
        assert wait_for(lambda: tp == [b"xyz"])
        assert bridge.token_keys == ()
        bridge.close()
        sub.undeclare()
    finally:
        comp.close()
        robot.close()


# -- the odometry relay's keys and I/O ---------------------------------------------
ODOM_TYPE = "nav_msgs::msg::dds_::Odometry_"
JAZZY_ODOM = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"


def test_odometry_keys_are_pinned_for_both_mappings() -> None:
    codec = get_codec("jazzy")
    p = plan(BridgeConfig(kind="ros2dds"), codec)
    assert (p.odom_in_key, p.odom_out_key) == ("odom", "odom_scaled")
    assert p.odom_hash == ""
    p = plan(BridgeConfig(kind="ros2dds", namespace="/bot1"), codec)
    assert (p.odom_in_key, p.odom_out_key) == ("bot1/odom", "bot1/odom_scaled")
    p = plan(BridgeConfig(kind="rmw_zenoh", distro="jazzy"), codec)
    assert p.odom_in_key == "0/odom/*/*"
    assert p.odom_out_key == f"0/odom_scaled/{ODOM_TYPE}/{JAZZY_ODOM}"
    assert (p.odom_in_fqn, p.odom_out_fqn, p.odom_hash) == ("/odom", "/odom_scaled", JAZZY_ODOM)
    p = plan(BridgeConfig(kind="rmw_zenoh", distro="humble", domain=7, namespace="bot1",
                          odom_in_topic="wheel/odom", odom_out_topic="/odom_uwb"),
             get_codec("humble"))
    assert p.odom_in_key == "7/bot1/wheel/odom/*/*"
    assert p.odom_out_key == f"7/odom_uwb/{ODOM_TYPE}/TypeHashNotSupported"


@pytest.mark.parametrize("kind", ["ros2dds", "rmw_zenoh"])
def test_odometry_output_topic_must_not_be_the_input(kind: str) -> None:
    codec = get_codec("jazzy")
    with pytest.raises(CompanionError, match="read back its own output"):
        plan(BridgeConfig(kind=kind, odom_out_topic="odom"), codec)  # type: ignore[arg-type]
    # The same topic spelled differently (leading slash, namespace) is still the same.
    with pytest.raises(CompanionError, match="read back"):
        plan(BridgeConfig(kind=kind, odom_in_topic="/odom_scaled/"), codec)  # type: ignore[arg-type]
    if kind == "rmw_zenoh":  # ros2dds prefixes absolute names too: these differ there
        with pytest.raises(CompanionError, match="read back"):
            plan(BridgeConfig(kind=kind, namespace="bot1", odom_in_topic="/bot1/odom_scaled"),
                 codec)
    else:
        p = plan(BridgeConfig(kind=kind, namespace="bot1", odom_in_topic="/bot1/odom_scaled"),
                 codec)
        assert (p.odom_in_key, p.odom_out_key) == ("bot1/bot1/odom_scaled", "bot1/odom_scaled")


def test_ros2dds_bridge_relays_odometry_keys_without_attachment() -> None:
    codec = get_codec("jazzy")
    robot, comp, _ = pair()
    try:
        rx = _Rx()
        sub = robot.declare_subscriber("bot1/odom_scaled", rx)
        raw: list[bytes] = []
        bridge = ZenohBridge(comp, BridgeConfig(kind="ros2dds", namespace="bot1"), codec,
                             on_odometry=raw.append)
        bridge.start()
        assert wait_for(lambda: robot.put("bot1/odom", b"raw-odom") or bool(raw))
        assert raw[0] == b"raw-odom"

        def sent() -> bool:
            bridge.publish_odometry(b"relayed")
            return bool(rx.samples)

        assert wait_for(sent)
        assert rx.samples[0][1:] == (b"relayed", None)
        assert bridge.odometry_published >= 1
        bridge.close()
        sub.undeclare()
    finally:
        comp.close()
        robot.close()


def test_odometry_publish_needs_on_odometry() -> None:
    codec = get_codec("jazzy")
    robot, comp, _ = pair()
    try:
        bridge = ZenohBridge(comp, BridgeConfig(), codec)
        bridge.start()
        with pytest.raises(CompanionError, match="on_odometry"):
            bridge.publish_odometry(b"x")
        bridge.close()
    finally:
        comp.close()
        robot.close()


def test_rmw_zenoh_bridge_relays_odometry_with_attachment_and_tokens() -> None:
    codec = get_codec("jazzy")
    robot, comp, _ = pair()
    try:
        rx = _Rx()
        sub = robot.declare_subscriber(f"0/odom_scaled/{ODOM_TYPE}/{JAZZY_ODOM}", rx)
        tokens_seen = _Rx()
        lsub = robot.liveliness().declare_subscriber("@ros2_lv/0/**", tokens_seen, history=True)
        raw: list[bytes] = []
        bridge = ZenohBridge(comp, BridgeConfig(kind="rmw_zenoh"), codec, on_odometry=raw.append,
                             clock=lambda: 77)
        bridge.start(discover_timeout_s=0.2)
        # A Humble robot's odometry (no hash in its key) reaches the relay too.
        humble_key = f"0/odom/{ODOM_TYPE}/TypeHashNotSupported"
        assert wait_for(lambda: robot.put(humble_key, b"raw") or bool(raw))

        def sent() -> bool:
            bridge.publish_odometry(b"relayed")
            return bool(rx.samples)

        assert wait_for(sent)
        _key, data, att = rx.samples[0]
        assert data == b"relayed" and att is not None
        a = decode_attachment(att)
        assert (a.seq, a.ts_ns) == (1, 77)
        assert wait_for(lambda: len({
            k for k, _, _ in tokens_seen.samples if "odom" in k and "uwb_carto" in k}) >= 2)
        odom_tokens = {
            (e.kind, e.topic, e.dds_type, e.type_hash)
            for k, _, _ in tokens_seen.samples
            if (e := parse_token(k)) is not None and e.node == "uwb_carto" and "odom" in e.topic
        }
        assert odom_tokens == {
            ("MS", "/odom", ODOM_TYPE, JAZZY_ODOM),
            ("MP", "/odom_scaled", ODOM_TYPE, JAZZY_ODOM),
        }
        bridge.close()
        for h in (sub, lsub):
            h.undeclare()
    finally:
        comp.close()
        robot.close()


# -- the LiDAR scans for the wall fit ----------------------------------------------
SCAN_TYPE = "sensor_msgs::msg::dds_::LaserScan_"
JAZZY_SCAN = "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828"


def test_scan_keys_are_pinned_for_both_mappings() -> None:
    codec = get_codec("jazzy")
    p = plan(BridgeConfig(kind="ros2dds"), codec)
    assert (p.scan_key, p.scan_fqn, p.scan_hash) == ("scan", "/scan", "")
    p = plan(BridgeConfig(kind="ros2dds", namespace="/bot1", scan_topic="/front/scan"), codec)
    assert p.scan_key == "bot1/front/scan"  # the bridge prefixes absolute names too
    p = plan(BridgeConfig(kind="rmw_zenoh", distro="jazzy"), codec)
    assert (p.scan_key, p.scan_fqn, p.scan_hash) == ("0/scan/*/*", "/scan", JAZZY_SCAN)
    p = plan(BridgeConfig(kind="rmw_zenoh", distro="humble", domain=7, namespace="bot1"),
             get_codec("humble"))
    assert (p.scan_key, p.scan_hash) == ("7/bot1/scan/*/*", "TypeHashNotSupported")
    p = plan(BridgeConfig(kind="rmw_zenoh", namespace="bot1", scan_topic="/base_scan"), codec)
    assert p.scan_key == "0/base_scan/*/*"  # absolute: no namespace


def test_ros2dds_bridge_hears_scans_without_a_token() -> None:
    codec = get_codec("jazzy")
    robot, comp, _ = pair()
    try:
        got: list[bytes] = []
        bridge = ZenohBridge(comp, BridgeConfig(kind="ros2dds", namespace="bot1"), codec,
                             on_scan=got.append)
        bridge.start()
        assert wait_for(lambda: robot.put("bot1/scan", b"scan-cdr") or bool(got))
        assert got[0] == b"scan-cdr"
        assert bridge.token_keys == ()
        bridge.close()
        n = len(got)
        robot.put("bot1/scan", b"after-close")
        assert not wait_for(lambda: len(got) > n, timeout=0.3)
    finally:
        comp.close()
        robot.close()


def test_rmw_zenoh_bridge_hears_humble_and_jazzy_scans_and_declares_the_token() -> None:
    codec = get_codec("jazzy")
    robot, comp, _ = pair()
    try:
        tokens_seen = _Rx()
        lsub = robot.liveliness().declare_subscriber("@ros2_lv/0/**", tokens_seen, history=True)
        got: list[bytes] = []
        bridge = ZenohBridge(comp, BridgeConfig(kind="rmw_zenoh"), codec, on_scan=got.append)
        bridge.start(discover_timeout_s=0.2)
        humble, jazzy = (f"0/scan/{SCAN_TYPE}/TypeHashNotSupported",
                         f"0/scan/{SCAN_TYPE}/{JAZZY_SCAN}")
        assert wait_for(lambda: robot.put(humble, b"humble") or b"humble" in got)
        assert wait_for(lambda: robot.put(jazzy, b"jazzy") or b"jazzy" in got)
        assert wait_for(lambda: any("scan" in k for k, _, _ in tokens_seen.samples))
        scan_tokens = {
            (e.kind, e.topic, e.dds_type, e.type_hash, e.qos)
            for k, _, _ in tokens_seen.samples
            if (e := parse_token(k)) is not None and e.node == "uwb_carto" and "scan" in e.topic
        }
        assert scan_tokens == {
            ("MS", "/scan", SCAN_TYPE, JAZZY_SCAN, qos_keyexpr("best_effort", 5))}
        assert not any("odom" in k for k in bridge.token_keys)  # only what was asked for
        bridge.close()
        lsub.undeclare()
    finally:
        comp.close()
        robot.close()
