"""The closed loop on loopback: pty tag, real uwb-edge run, real uwb-carto run, fake Cartographer.

Processes (all real, all on 127.0.0.1, scouting off):

* ``uwb-carto run`` listens; the others connect to it (peers do not route for each
  other, so every link goes to the companion);
* a fake Cartographer (this module run with ``fake-cartographer``) publishes ``/tf``
  (``map→odom`` + ``odom→base_link`` in one TFMessage, CDR with header) at 20 Hz and
  subscribes to the landmark topic, printing one JSON line per LandmarkList received.
  Either as zenoh-bridge-ros2dds would (keys ``tf`` / ``landmark``) or as an rmw_zenoh
  Cartographer would (typed keys, attachments, graph tokens with the hash of the old
  ``landmark`` definition, which the companion must read from the token);
* ``uwb-edge run`` reads D's pty virtual DWM1001 tag (``tools/virtual_tag.py``)
  whose ranges are those of a tag standing at the fake Cartographer's pose.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO
from tools.faults.procs import Proc, free_port, wait_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

ROBOT = "loop"
POSE = (30.0, 1.27)  # zone A (18..36 m): the landmark must be anchor "A" (device 9280)
TAG_Z = 0.3


@pytest.mark.parametrize("bridge", ["ros2dds", "rmw_zenoh"])
def test_edge_to_companion_to_cartographer_and_degrade_when_edge_stops(
    tmp_path: Path, bridge: str
) -> None:
    from tools.virtual_tag import DEFAULT_ANCHORS, VirtualTag, site_toml

    site = tmp_path / "site.toml"
    site.write_text(site_toml())
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    bag = tmp_path / "run.mcap"

    rng = random.Random(1)

    def ranges(_t: float) -> dict[str, float]:
        # A tag standing at the fake Cartographer's pose, with 2 cm of noise as a real
        # tag has: a perfectly constant reading is (rightly) flagged STUCK by the edge
        # after edge.stuck_s, which would stop the landmarks.
        return {
            a.id: math.sqrt((a.x - POSE[0]) ** 2 + (a.y - POSE[1]) ** 2 + (a.z - TAG_Z) ** 2)
            + rng.gauss(0.0, 0.02)
            for a in DEFAULT_ANCHORS
        }

    procs: list[Proc] = []
    tag = VirtualTag(tmp_path / "uwb0", rate_hz=10, mode="tlv", ranges_fn=ranges,
                     max_range_m=100.0)
    try:
        comp = Proc("companion", [
            sys.executable, "-m", "companion.cli", "run", "--site", str(site),
            "--mode", "uwb", "--bridge", bridge, "--robot", ROBOT, "--listen", ep,
            "--no-scouting", "--record", str(bag),
        ], tmp_path)  # fmt: skip
        procs.append(comp)
        assert wait_port(port, 20.0), comp.output()
        carto = Proc("carto", [
            sys.executable, "-m", "tests.integration.test_companion_loop", "fake-cartographer",
            "--connect", ep, "--x", str(POSE[0]), "--y", str(POSE[1]), "--bridge", bridge,
        ], tmp_path, json_lines=True)  # fmt: skip
        procs.append(carto)

        def lists(after: float = 0.0) -> list[dict[str, Any]]:
            with carto.lock:
                return [o for o in carto.lines if o["t"] >= after]

        # Before the edge exists Cartographer already gets a steady stream: empty lists.
        end = time.monotonic() + 20.0
        while time.monotonic() < end and len(lists()) < 10:
            time.sleep(0.05)
        got = lists()
        assert len(got) >= 10, comp.output()
        assert all(o["ids"] == [] for o in got)

        tag.start()
        t_edge = time.monotonic()
        edge = Proc("edge", [
            sys.executable, "-m", "edge.cli", "run", "--site", str(site),
            "--source", f"serial://{tag.link}?baud=115200&protocol=dwm1001-lec&listen_s=0.3",
            "--robot", ROBOT, "--connect", ep, "--mode", "peer", "--no-scouting",
        ], tmp_path)  # fmt: skip
        procs.append(edge)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not any(o["ids"] for o in lists()):
            time.sleep(0.05)
        nonempty = [o for o in lists() if o["ids"]]
        assert nonempty, comp.output() + edge.output()
        assert all(o["ids"] == ["A"] for o in nonempty), nonempty[:3]
        print(f"first landmark {nonempty[0]['t'] - t_edge:.2f} s after starting the edge")
        first = nonempty[0]
        assert first["frame_id"] == "base_link"
        # rmw_zenoh: every sample carried the 33-byte attachment (rmw_zenoh drops it
        # otherwise); ros2dds: none
        assert {o["att"] for o in lists()} == ({33} if bridge == "rmw_zenoh" else {0})
        # the entry is anchor A seen from the pose: horizontal range ~ the true one
        ax, ay = next((a.x, a.y) for a in DEFAULT_ANCHORS if a.id == "9280")
        assert first["r_h"] == pytest.approx(math.hypot(ax - POSE[0], ay - POSE[1]), abs=0.3)
        assert first["w"] > 0
        time.sleep(1.0)  # let it run steadily (past edge.stuck_s from the first range)
        t_run = time.monotonic()
        time.sleep(1.5)
        steady = lists(t_run)
        assert len(steady) >= 20
        assert sum(1 for o in steady if o["ids"] == ["A"]) >= 0.9 * len(steady), steady

        # The live status view sees the companion's status records.
        st = subprocess.run(
            [sys.executable, "-m", "companion.cli", "status", "--robot", ROBOT,
             "--connect", ep, "--no-scouting", "--once", "--timeout", "10"],
            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "120"},
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
        assert st.returncode == 0, st.stdout + st.stderr
        assert "zone / anchor" in st.stdout and "A / A" in st.stdout, st.stdout
        if bridge == "rmw_zenoh":
            # the hash came from the fake Cartographer's subscription token (it uses the
            # pre-2018 'landmark' definition, so the computed hash would not match)
            assert "hash=liveliness" in st.stdout, st.stdout

        # Stop the edge: Cartographer gets empty lists within 0.5 s, and keeps getting them.
        t_stop = time.monotonic()
        edge.proc.send_signal(signal.SIGTERM)
        end = t_stop + 3.0
        first_empty = None
        while time.monotonic() < end and first_empty is None:
            first_empty = next(
                (o["t"] for o in list(carto.lines) if o["t"] >= t_stop and not o["ids"]), None
            )
            time.sleep(0.01)
        assert first_empty is not None, comp.output()
        assert first_empty - t_stop < 0.5, first_empty - t_stop
        print(f"empty lists {first_empty - t_stop:.3f} s after SIGTERM to the edge")
        time.sleep(1.0)
        late = lists(t_stop + 0.5)
        assert len(late) >= 10 and all(o["ids"] == [] for o in late)
        assert edge.stop() == 0, edge.output()

        assert carto.stop() == 0
        assert comp.stop() == 0, comp.output()
        out = comp.output()
        assert "decode_errors=0" in out and "cycle_errors=0" in out, out
    finally:
        for p in procs:
            p.kill()
        tag.stop()

    # The companion's --record bag opens with rosbags and holds every topic.
    from rosbags.highlevel import AnyReader

    from companion.recording.bag import TOPICS

    with AnyReader([tmp_path / "run"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert set(counts) == set(TOPICS)
    assert counts["/landmark"] == counts["/uwbcarto/status"] > 40
    assert counts["/tf"] > 40 and counts["/uwbcarto/ranges"] > 10


# ----------------------------------------------------------------- the fake Cartographer
def _fake_cartographer(argv: list[str]) -> int:
    """Publish /tf at 20 Hz (static pose), print every LandmarkList received as JSON."""
    from companion.ros.messages import Transform, get_codec
    from shared.zenoh_session import ZenohOptions, open_session

    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--x", type=float, required=True)
    p.add_argument("--y", type=float, required=True)
    p.add_argument("--hz", type=float, default=20.0)
    p.add_argument("--bridge", choices=("ros2dds", "rmw_zenoh"), default="ros2dds")
    args = p.parse_args(argv)
    codec = get_codec("jazzy")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_session(ZenohOptions(mode="peer", connect=(args.connect,), scouting=False))
    out_lock = threading.Lock()

    def on_landmark(sample: Any) -> None:
        lst = codec.decode_landmark_list(sample.payload.to_bytes())
        e = lst.landmarks[0] if lst.landmarks else None
        att = sample.attachment
        line = json.dumps({
            "t": time.monotonic(), "stamp": lst.stamp_ns, "frame_id": lst.frame_id,
            "ids": [x.id for x in lst.landmarks],
            "r_h": math.hypot(e.x, e.y) if e else None,
            "w": e.translation_weight if e else None,
            "att": 0 if att is None else len(att.to_bytes()),
        })  # fmt: skip
        with out_lock:
            print(line, flush=True)

    tokens = []
    if args.bridge == "ros2dds":
        lm_key, tf_key = "landmark", "tf"
    else:
        # rmw_zenoh: Cartographer's node and its landmark subscription (SensorDataQoS)
        # announced as graph tokens; an old-definition Cartographer, so only a companion
        # that reads the token finds the key.
        from companion.ros.bridge import ADMIN_SPACE, dds_type_name, encode_attachment
        from companion.ros.messages import LANDMARK_LIST, TF_MESSAGE, legacy_landmark_list_hash

        h = legacy_landmark_list_hash()
        lm_type = dds_type_name(LANDMARK_LIST)
        zid = str(session.info.zid())
        lv = session.liveliness()
        tokens.append(lv.declare_token(f"{ADMIN_SPACE}/0/{zid}/0/0/NN/%/%/cartographer_node"))
        tokens.append(lv.declare_token(
            f"{ADMIN_SPACE}/0/{zid}/0/12/MS/%/%/cartographer_node/%landmark/{lm_type}/{h}/"
            "2::,5:,:,:,,"
        ))  # fmt: skip
        lm_key = f"0/landmark/{lm_type}/{h}"
        tf_key = f"0/tf/{dds_type_name(TF_MESSAGE)}/{codec.type_hash(TF_MESSAGE)}"
    sub = session.declare_subscriber(lm_key, on_landmark)
    pub = session.declare_publisher(tf_key)
    seq = 0
    while not stop.is_set():
        t = time.time_ns()
        seq += 1
        payload = codec.encode_tf([
            Transform(t, "map", "odom", args.x - 1.0, args.y, 0.0, 0.0, 0.0, 0.0, 1.0),
            Transform(t, "odom", "base_link", 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        ])  # fmt: skip
        if args.bridge == "ros2dds":
            pub.put(payload)
        else:
            pub.put(payload, attachment=encode_attachment(seq, t, b"\x01" * 16))
        stop.wait(1.0 / args.hz)
    for tok in tokens:
        tok.undeclare()
    sub.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["fake-cartographer"]:
        sys.exit(_fake_cartographer(sys.argv[2:]))
    sys.exit(f"usage: {sys.argv[0]} fake-cartographer --connect EP --x X --y Y")
