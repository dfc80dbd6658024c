"""``uwb-carto record`` killed with SIGKILL at random moments: what survives, and ``--recover``.

A real ``uwb-carto record`` process (peer, loopback) records range records that
this test publishes at 100 Hz with consecutive sequence numbers, remembering
when each was published. The recorder is killed at seeded random moments
after it opened its bag (including right after opening), the bag is rebuilt
with ``uwb-carto record --recover`` and read back with rosbags: it must open,
hold a gap-free run of sequence numbers, and lose at most ~1 s before the kill.
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from shared import keys
from shared.records import SCHEMA_VERSION, AnchorRange, RangeUpdate, encode
from shared.zenoh_session import ZenohOptions, open_session
from tools.faults.procs import REPO, Proc, free_port

pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

ROBOT = "rk"
RATE_HZ = 100.0
MAX_LOSS_S = 1.0
KILLS = 4
"""Kill moments per run (bounded: each costs one recorder start, ~2 s)."""


class Publisher:
    """Range records at ``RATE_HZ`` with consecutive seq; remembers each publish time."""

    def __init__(self, port: int) -> None:
        self.session = open_session(
            ZenohOptions(mode="peer", connect=(f"tcp/127.0.0.1:{port}",), scouting=False)
        )
        self.pub = self.session.declare_publisher(keys.ranges(ROBOT))
        self.sent: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq = 0
        t_next = time.monotonic()
        while not self._stop.is_set():
            rec = RangeUpdate(SCHEMA_VERSION, time.time_ns(), seq,
                              (AnchorRange("A", 5000 + seq % 100, 5000, 900, 0),))  # fmt: skip
            self.pub.put(encode(rec))
            self.sent[seq] = time.time()
            seq += 1
            t_next += 1.0 / RATE_HZ
            time.sleep(max(0.0, t_next - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.session.close()


def _recorded_seqs(bag: Path) -> list[int]:
    from companion.recording.bag import TOPIC_RANGES
    from companion.recording.record import iter_bag, range_update_from_json
    from companion.ros.messages import get_codec

    codec = get_codec("jazzy")
    return [
        range_update_from_json(codec.decode_string(raw)).seq
        for topic, _t, raw in iter_bag(bag, codec)
        if topic == TOPIC_RANGES
    ]


def test_sigkill_at_random_moments_loses_at_most_a_second(tmp_path: Path) -> None:
    rng = random.Random(20261216)
    delays = [0.0, *(rng.uniform(0.2, 3.0) for _ in range(KILLS - 1))]
    figures = []
    for i, delay in enumerate(delays):
        port = free_port()
        out = tmp_path / f"run{i}.mcap"
        bag = tmp_path / f"run{i}"
        cmd = [sys.executable, "-m", "companion.cli", "record", str(out), "--robot", ROBOT,
               "--listen", f"tcp/127.0.0.1:{port}", "--no-scouting"]  # fmt: skip
        rec = Proc(f"record{i}", cmd, tmp_path)
        pub = None
        try:
            deadline = time.monotonic() + 30.0
            while not (bag / f"run{i}.mcap").exists():  # the recorder opened its bag
                assert rec.alive() and time.monotonic() < deadline, rec.output()
                time.sleep(0.01)
            pub = Publisher(port)
            time.sleep(delay)
            t_kill = time.time()
            rec.proc.send_signal(signal.SIGKILL)
            rec.proc.wait(5.0)
        finally:
            rec.kill()
            if pub is not None:
                pub.close()
        assert not (bag / "metadata.yaml").exists(), "killed: the bag was not closed"
        res = subprocess.run(
            [sys.executable, "-m", "companion.cli", "record", str(out), "--recover"],
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert res.returncode == 0, res.stdout + res.stderr
        assert "recovered" in res.stdout and (bag / "metadata.yaml").is_file()
        seqs = _recorded_seqs(bag)  # rosbags opens the rebuilt bag
        assert pub is not None
        before_kill = [s for s, t in pub.sent.items() if t < t_kill]
        if seqs:
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "no hole in what survived"
            loss_s = t_kill - pub.sent[seqs[-1]]
        else:  # killed before a single record arrived and was flushed
            loss_s = t_kill - min((pub.sent[s] for s in before_kill), default=t_kill)
        figures.append({
            "kill_after_s": round(delay, 2), "kept": len(seqs),
            "sent_before_kill": len(before_kill), "loss_s": round(loss_s, 3),
        })  # fmt: skip
        assert loss_s <= MAX_LOSS_S + 0.2, figures[-1]
        again = subprocess.run(
            [sys.executable, "-m", "companion.cli", "record", str(out), "--recover"],
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert again.returncode == 0 and "already complete" in again.stdout
    print("\nKILL " + json.dumps(figures))
