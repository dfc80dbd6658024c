"""RViz/Foxglove markers: the picture they draw, and their CDR (hand-packed golden bytes)."""

from __future__ import annotations

import math
import struct

import pytest

from companion.core.frames import Rigid2, SiteFrames
from companion.errors import RosMessageError
from companion.ros.markers import (
    ARROW,
    DELETE,
    LINE_STRIP,
    SPHERE_LIST,
    Marker,
    MarkerCodec,
    cycle_markers,
    site_markers,
)
from companion.ros.messages import get_codec
from companion.view.scene import cycle_view, site_layout
from tests.companion.helpers import site
from tests.companion.view.test_scene import status


class _Cdr:
    """A minimal little-endian CDR writer, independent of rosbags (alignment from offset 0)."""

    def __init__(self) -> None:
        self.b = bytearray()

    def _align(self, n: int) -> None:
        self.b += b"\0" * (-len(self.b) % n)

    def put(self, fmt: str, *v: float | int) -> None:
        self._align(struct.calcsize("<" + fmt.lstrip("0123456789")[0]))
        self.b += struct.pack("<" + fmt, *v)

    def string(self, s: str) -> None:
        data = s.encode() + b"\0"
        self.put("I", len(data))
        self.b += data

    def header(self, sec: int, nsec: int, frame: str) -> None:
        self.put("iI", sec, nsec)
        self.string(frame)


def _packed_line_strip() -> bytes:
    c = _Cdr()
    c.put("I", 1)  # markers: one
    c.header(1_700_000_000, 500, "map")
    c.string("range")
    c.put("iii", 3, LINE_STRIP, 0)
    c.put("7d", 1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # pose
    c.put("3d", 0.04, 0.0, 0.0)  # scale
    c.put("4f", 31 / 255, 119 / 255, 180 / 255, 1.0)  # color
    c.put("iI", 2, 0)  # lifetime
    c.put("?", False)  # frame_locked
    c.put("I", 2)  # points
    c.put("3d", 0.0, 0.0, 0.0)
    c.put("3d", 1.0, 0.5, 0.0)
    c.put("I", 0)  # colors
    c.string("")  # texture_resource
    c.header(1_700_000_000, 500, "map")  # texture.header
    c.string("")  # texture.format
    c.put("I", 0)  # texture.data
    c.put("I", 0)  # uv_coordinates
    c.string("hi")  # text
    c.string("")  # mesh_resource
    c.string("")  # mesh_file.filename
    c.put("I", 0)  # mesh_file.data
    c.put("?", False)  # mesh_use_embedded_materials
    return b"\x00\x01\x00\x00" + bytes(c.b)


MARKER = Marker("range", 3, LINE_STRIP, position=(1.0, 2.0, 0.0), scale=(0.04, 0.0, 0.0),
                color=(31, 119, 180, 255), points=((0.0, 0.0, 0.0), (1.0, 0.5, 0.0)), text="hi",
                lifetime_s=2.0)


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_marker_array_bytes_equal_a_hand_packed_cdr(distro: str) -> None:
    mc = MarkerCodec(get_codec(distro))  # type: ignore[arg-type]
    data = mc.encode(1_700_000_000_000_000_500, "map", [MARKER])
    assert data == _packed_line_strip()
    stamp, frame, back = mc.decode(data)
    assert (stamp, frame) == (1_700_000_000_000_000_500, "map")
    assert back == [MARKER]


def test_marker_array_type_hash_is_pinned() -> None:
    # rmw_zenoh's key for the markers needs it (computed like LandmarkList's).
    h = get_codec("jazzy").type_hash("visualization_msgs/msg/MarkerArray")
    assert h == "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"


def test_site_markers_draw_corridor_zones_and_anchors() -> None:
    lay = site_layout(site())
    ms = site_markers(lay)
    by = {(m.ns, m.id): m for m in ms}
    assert by[("corridor", 0)].type == LINE_STRIP and len(by[("corridor", 0)].points) == 5
    assert {m.id for m in ms if m.ns == "zones"} == {0, 1, 2, 3}
    zone_a = by[("zones", 1)]
    assert zone_a.position[:2] == (27.0, 1.27) and zone_a.scale[:2] == (18.0, 2.54)
    anchors = by[("anchors", 0)]
    assert anchors.type == SPHERE_LIST and anchors.points[1] == (27.0, 2.4, 2.0)
    assert [by[("anchor_labels", i)].text for i in range(4)] == ["B", "A", "C", "D"]
    # A dock moves the markers into the map frame: the map origin is the dock pose.
    moved = site_markers(lay, SiteFrames(Rigid2(10.0, 0.0, 0.0)))
    assert next(m for m in moved if m.ns == "anchors").points[1][:2] == (17.0, 2.4)


def test_cycle_markers_show_the_observation_or_delete_it() -> None:
    lay = site_layout(site())
    ms = {m.ns: m for m in cycle_markers(lay, cycle_view(lay, status()))}
    assert ms["active"].position == (27.0, 2.4, 2.0)
    circ = ms["range"].points
    assert all(abs(math.dist(p[:2], (27.0, 2.4)) - 7.1) < 1e-9 for p in circ)
    arrow = ms["observation"]
    assert arrow.type == ARROW and arrow.points[0][:2] == (20.0, 1.27)
    assert math.isclose(math.dist(arrow.points[0], arrow.points[1]), 7.1)
    assert "w 8.00" in ms["observation_label"].text and arrow.lifetime_s == 2.0
    empty = {m.ns: m for m in cycle_markers(lay, cycle_view(
        lay, status(landmarks=0, anchor=None, reason="stale", weight=0.0)))}
    assert empty["observation"].action == DELETE
    assert empty["observation_label"].text == "no landmark: stale"


def test_bad_markers_are_refused_with_a_clear_error() -> None:
    mc = MarkerCodec(get_codec())
    with pytest.raises(RosMessageError, match="non-finite"):
        mc.encode(1, "map", [Marker("x", 0, ARROW, position=(math.nan, 0.0, 0.0))])
    with pytest.raises(RosMessageError, match="must not start"):
        mc.encode(1, "/map", [MARKER])
    with pytest.raises(RosMessageError):
        mc.decode(_packed_line_strip()[:-9])


MK_TYPE = "visualization_msgs::msg::dds_::MarkerArray_"
MK_HASH = "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"


def test_marker_keys_follow_the_bridge_mappings() -> None:
    from companion.ros.bridge import BridgeConfig, plan

    c = get_codec("jazzy")
    assert plan(BridgeConfig(), c).markers_key == "uwb_carto/markers"
    assert plan(BridgeConfig(namespace="bot1"), c).markers_key == "bot1/uwb_carto/markers"
    p = plan(BridgeConfig(kind="rmw_zenoh", namespace="bot1", domain=3), c)
    assert p.markers_key == f"3/bot1/uwb_carto/markers/{MK_TYPE}/{MK_HASH}"
    assert p.markers_fqn == "/bot1/uwb_carto/markers"
    h = plan(BridgeConfig(kind="rmw_zenoh", distro="humble"), get_codec("humble"))
    assert h.markers_key == f"0/uwb_carto/markers/{MK_TYPE}/TypeHashNotSupported"


@pytest.mark.parametrize("kind", ["ros2dds", "rmw_zenoh"])
def test_markers_reach_a_subscriber_on_loopback(kind: str) -> None:
    from companion.ros.bridge import BridgeConfig, ZenohBridge, decode_attachment, parse_token
    from tests.companion.ros.loopback import pair, wait_for

    codec = get_codec("jazzy")
    viewer, comp, _ = pair()
    got: list[tuple[bytes, bytes | None]] = []
    tokens: list[str] = []
    try:
        key = "uwb_carto/markers" if kind == "ros2dds" else f"0/uwb_carto/markers/{MK_TYPE}/*"
        sub = viewer.declare_subscriber(key, lambda s: got.append((
            bytes(s.payload.to_bytes()),
            None if s.attachment is None else bytes(s.attachment.to_bytes()))))
        lsub = viewer.liveliness().declare_subscriber(
            "@ros2_lv/**", lambda s: tokens.append(str(s.key_expr)), history=True)
        bridge = ZenohBridge(comp, BridgeConfig(kind=kind), codec, markers=True)  # type: ignore[arg-type]
        bridge.start(discover_timeout_s=0.2)
        mc = MarkerCodec(codec)
        lay = site_layout(site())
        data = mc.encode(5, "map", site_markers(lay))

        def sent() -> bool:
            bridge.publish_markers(data)
            return bool(got)

        assert wait_for(sent)
        assert got[0][0] == data and mc.decode(got[0][0])[2] == site_markers(lay)
        if kind == "rmw_zenoh":
            assert got[0][1] is not None and decode_attachment(got[0][1]).seq >= 1
            assert wait_for(lambda: any("uwb_carto%markers" in k for k in tokens))
            ent = next(parse_token(k) for k in tokens if "uwb_carto%markers" in k)
            assert ent is not None and ent.kind == "MP" and ent.type_hash == MK_HASH
        else:
            assert got[0][1] is None
        bridge.close()
        sub.undeclare()
        lsub.undeclare()
    finally:
        comp.close()
        viewer.close()


def test_marker_stream_gates_by_stamp_and_sends_the_whole_picture() -> None:
    from companion.ros.markers import MarkerStream

    ms = MarkerStream(site(), get_codec(), rate_hz=2.0)
    st = status()
    sent = [ms.on_cycle(msgspec_replace(st, stamp_ns=10**9 + k * 50_000_000)) for k in range(40)]
    got = [b for b in sent if b is not None]
    assert len(got) == 4 and sent[0] is not None and sent[10] is not None  # 2 Hz of 20 Hz
    _stamp, frame, markers = MarkerCodec(get_codec()).decode(got[0])
    assert frame == "map" and {m.ns for m in markers} >= {
        "corridor", "zones", "anchors", "active", "range", "observation"}
    # A stamp far back (a replay restarting, a clock step) restarts the grid at once.
    assert ms.on_cycle(msgspec_replace(st, stamp_ns=1)) is not None
    with pytest.raises(RosMessageError, match="> 0 Hz"):
        MarkerStream(site(), get_codec(), rate_hz=0.0)


def msgspec_replace(st, **kw):  # type: ignore[no-untyped-def]
    import msgspec

    return msgspec.structs.replace(st, **kw)


def test_running_companion_publishes_and_records_markers(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import threading

    from companion.app import AppConfig, CompanionApp
    from companion.recording.bag import TOPIC_MARKERS
    from companion.recording.record import BagRecorder, iter_bag
    from shared.config import load_site, with_companion
    from tests.companion.ros.loopback import wait_for
    from tests.companion.test_app import ROBOT, World
    from tests.conftest import SITE_EXAMPLE

    w = World()
    got: list[bytes] = []
    lock = threading.Lock()

    def on(s):  # type: ignore[no-untyped-def]
        with lock:
            got.append(bytes(s.payload.to_bytes()))

    sub = w.carto.declare_subscriber("uwb_carto/markers", on)
    rec = BagRecorder(tmp_path / "m.mcap", get_codec())
    app = CompanionApp(w.comp, with_companion(load_site(SITE_EXAMPLE), discover_timeout_s=0.2),
                       AppConfig(robot=ROBOT), recorder=rec)
    try:
        app.start()
        w.edge_token(True)
        w.start_ranges()
        w.start_poses("tf")
        assert wait_for(lambda: len(got) >= 3, timeout=6.0)
    finally:
        app.stop()
        rec.close()
        sub.undeclare()
        w.close()
    mc = MarkerCodec(get_codec())
    _s, frame, markers = mc.decode(got[-1])
    assert frame == "map" and any(m.ns == "anchors" for m in markers)
    assert app.markers is not None and app.markers.published >= len(got)
    recorded = [raw for topic, _t, raw in iter_bag(rec.path, get_codec()) if topic == TOPIC_MARKERS]
    assert recorded and mc.decode(recorded[0])[2][0].ns == "corridor"
