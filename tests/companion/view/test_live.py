"""``view_live`` and ``view_recording`` into a saved ``.rrd``: real Zenoh sessions on loopback."""

import threading
import time
from pathlib import Path

import pytest

from companion.ros.bridge import BridgeConfig
from companion.view.model import ViewModel
from companion.view.rerun_sink import RerunSink
from companion.view.run import view_live, view_recording
from shared import keys
from shared.records import encode
from tests.companion.helpers import site
from tests.companion.ros.loopback import pair
from tests.companion.view.run_bag import CODEC, make_bag
from tests.companion.view.test_scene import status


def test_live_view_follows_status_ranges_and_truth_and_survives_bad_bytes(tmp_path: Path) -> None:
    a, b, _ = pair()
    stop = threading.Event()
    sink = RerunSink("save", ("r1",), path=str(tmp_path / "live.rrd"))
    out: list = []
    th = threading.Thread(target=lambda: out.append(view_live(
        b, ViewModel(site()), sink, CODEC, ["r1"], BridgeConfig(), stop, duration_s=8.0)))
    th.start()
    try:
        time.sleep(0.8)
        pub = a.declare_publisher(keys.status("r1"))
        truth = a.declare_publisher(keys.sim_truth("r1"))
        from companion.ros.messages import PoseStamped

        for k in range(20):
            pub.put(encode(status(stamp_ns=1 + k * 50_000_000, seq=k)))
            truth.put(CODEC.encode_pose_stamped(PoseStamped(1 + k * 50_000_000, "site",
                                                            20.0, 1.2, 0, 0, 0, 0, 1)))
        pub.put(b"\x00garbage")
        time.sleep(1.0)
    finally:
        stop.set()
        th.join(10)
        sink.close()
        a.close()
        b.close()
    counts = out[0]
    assert counts.messages.get("status") == 20 and counts.messages.get("truth") == 20
    assert counts.bad == 1 and counts.robots == ["r1"]
    assert (tmp_path / "live.rrd").stat().st_size > 1000


def test_recording_view_counts_every_message(tmp_path: Path) -> None:
    bag = make_bag(tmp_path / "run.mcap", seconds=2.0)
    sink = RerunSink("save", ("r1",), path=str(tmp_path / "rec.rrd"))
    try:
        c = view_recording(bag, ViewModel(site()), sink, CODEC, "r1")
    finally:
        sink.close()
    assert c.messages == {"ranges": 20, "tf": 40, "landmark": 40, "status": 40} and c.bad == 0


def test_view_cli_errors_are_clear(tmp_path: Path) -> None:
    import subprocess
    import sys

    from tests.conftest import REPO, SITE_EXAMPLE

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "companion.cli", "view", "--site",
                               str(SITE_EXAMPLE), *args], cwd=REPO,
                              capture_output=True, text=True, timeout=60)

    r = run(str(tmp_path / "missing"), "--save", str(tmp_path / "x.rrd"))
    assert r.returncode == 2 and "cannot open bag" in r.stderr
    r = run("--trajectory", "nofile", "--save", str(tmp_path / "x.rrd"))
    assert r.returncode == 2 and "NAME=FILE.tum" in r.stderr
    tum = tmp_path / "t.tum"
    tum.write_text("1 2 3\n")
    r = run("--trajectory", f"ref={tum}", "--save", str(tmp_path / "x.rrd"))
    assert r.returncode == 2 and "expected 8 numbers" in r.stderr
    pytest.importorskip("rerun")
