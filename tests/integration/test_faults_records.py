"""Bad records and a stalled pose source, against the real ``uwb-carto run`` process.

The test's Zenoh session plays the edge (it publishes range records itself, valid ones
at 10 Hz plus the faulty ones) and Cartographer (``FakeCartographer``), and reads the
companion's status records. Figures are printed as ``FAULT {...}`` JSON lines.
"""

from __future__ import annotations

import json
import math
import random
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import pytest

from shared import keys
from shared.records import AnchorRange, EdgeHealth, RangeUpdate, encode
from tools.faults.procs import final_counters
from tools.faults.rig import Rig
from tools.faults.tag import POSE, TAG_Z
from tools.virtual_tag import DEFAULT_ANCHORS, SITE_NAMES

pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(45)]


def report(name: str, **fig: Any) -> None:
    """Print the measured figures of one fault as a JSON line."""
    print("FAULT " + json.dumps({"fault": name, **fig}, sort_keys=True))


def valid_update(seq: int, rng: random.Random) -> RangeUpdate:
    """A plausible processed update from a tag at ``POSE`` (every anchor usable)."""
    out = []
    for name, a in zip(SITE_NAMES, DEFAULT_ANCHORS, strict=True):
        d = math.sqrt((a.x - POSE[0]) ** 2 + (a.y - POSE[1]) ** 2 + (a.z - TAG_Z) ** 2)
        mm = round((d + rng.gauss(0.0, 0.02)) * 1000)
        out.append(AnchorRange(name, mm, mm, 950))
    return RangeUpdate(v=1, stamp_ns=time.time_ns(), seq=seq, ranges=tuple(out))


class FakeEdge:
    """Publishes valid range records at ``hz`` from the observer session; ``inject`` adds others."""

    def __init__(self, session: Any, robot: str, hz: float = 10.0) -> None:
        self.pub = session.declare_publisher(keys.ranges(robot))
        self.seq = 0
        self.last = b""
        self.rng = random.Random(3)
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.hz = hz
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1.0 / self.hz):
            with self.lock:
                self.last = encode(valid_update(self.seq, self.rng))
                self.pub.put(self.last)
                self.seq += 1

    def inject(self, data: bytes) -> None:
        with self.lock:
            self.pub.put(data)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.pub.undeclare()


def bad_payloads(rng: random.Random) -> dict[str, list[bytes]]:
    good = encode(valid_update(10**6, rng))
    health = EdgeHealth(1, time.time_ns(), 0, "open", "x", 0, 0, 0, 0, 0, ())
    return {
        "malformed": [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 200)))
                      for _ in range(20)] + [b"", b"\xc1", b"not msgpack at all"],
        "truncated": [good[:n] for n in range(1, len(good), max(1, len(good) // 10))],
        "wrong_version": [encode(msgspec.structs.replace(valid_update(1, rng), v=v))
                          for v in (0, 2, 99)],
        "wrong_record_type": [encode(health)],
    }


def test_malformed_truncated_wrong_version_records_are_counted_never_fatal(
    tmp_path: Path,
) -> None:
    rng = random.Random(7)
    with Rig(tmp_path, robot="badrec") as rig:
        comp = rig.start_companion()
        edge = FakeEdge(rig.session, rig.robot)
        try:
            assert rig.carto.first(0.0, nonempty=True, timeout=15.0), comp.output()
            time.sleep(0.5)
            before = rig.last_status()
            assert before is not None and before.decode_errors == 0
            groups = bad_payloads(rng)
            n_bad = sum(len(v) for v in groups.values())
            t_inj = time.monotonic()
            for payloads in groups.values():
                for p in payloads:
                    edge.inject(p)
            t_counted = rig.first_status(t_inj, lambda s: s.decode_errors >= n_bad, 3.0)
            assert t_counted is not None, (n_bad, rig.last_status())
            time.sleep(0.5)
            after = rig.statuses(t_counted)
            assert comp.alive(), "bad records are never fatal"
            assert after and all(s.landmarks == 1 for _, s in after), "landmarks continue"
            last = after[-1][1]
            assert last.decode_errors == n_bad and last.seq_gaps == 0
        finally:
            edge.close()
        assert comp.stop() == 0
        c = final_counters(comp.output())
        assert c["decode_errors"] == n_bad and c["cycle_errors"] == 0
        report(
            "companion: malformed/truncated/wrong-version/wrong-type records",
            injected={k: len(v) for k, v in groups.items()},
            decode_errors_in_status=last.decode_errors,
            counted_within_s=round(t_counted - t_inj, 3),
            landmark_lists_lost=0,
            good_records_lost=c["seq_gaps"],
        )


def test_out_of_order_and_duplicate_records(tmp_path: Path) -> None:
    """An old (reordered) or repeated record must not be used, nor count as loss."""
    with Rig(tmp_path, robot="ooo") as rig:
        comp = rig.start_companion()
        edge = FakeEdge(rig.session, rig.robot)
        try:
            assert rig.carto.first(0.0, nonempty=True, timeout=15.0), comp.output()
            time.sleep(0.5)
            t_inj = time.monotonic()
            with edge.lock:
                seq = edge.seq
                old = msgspec.structs.replace(
                    valid_update(seq - 5, edge.rng), stamp_ns=time.time_ns() - 500_000_000
                )
                edge.pub.put(encode(old))  # a record delayed by 0.5 s (reordered)
                edge.pub.put(edge.last)  # the last record again (duplicated on the way)
            time.sleep(1.0)
            last = rig.last_status()
            assert comp.alive() and last is not None
            after = rig.statuses(t_inj)
            landmarks_kept = all(s.landmarks == 1 for _, s in after)
        finally:
            edge.close()
        assert comp.stop() == 0
        c = final_counters(comp.output())
        report(
            "companion: out-of-order and duplicate records",
            status_out_of_order=last.out_of_order,
            status_seq_gaps=last.seq_gaps,
            status_decode_errors=last.decode_errors,
            counted_edge_restarts=c["edge_restarts"],
            counted_seq_gaps=c["seq_gaps"],
            landmarks_kept=landmarks_kept,
        )
        assert landmarks_kept and c["cycle_errors"] == 0 and last.decode_errors == 0
        assert last.out_of_order == 2 and c["out_of_order"] == 2, "rejected and counted"
        assert c["seq_gaps"] == 0 and c["edge_restarts"] == 0, "no false loss or restart"


def test_pose_source_stalls(tmp_path: Path) -> None:
    with Rig(tmp_path, robot="stall") as rig:
        comp = rig.start_companion()
        edge = FakeEdge(rig.session, rig.robot)
        try:
            assert rig.carto.first(0.0, nonempty=True, timeout=15.0), comp.output()
            time.sleep(0.5)
            t_stall = time.monotonic()
            rig.carto.stall()
            time.sleep(2.0)
            during = rig.carto.seen(t_stall + 0.2)
            status_during = rig.statuses(t_stall + 0.2)
            t_resume = time.monotonic()
            rig.carto.resume()
            t_back = rig.carto.first(t_resume, nonempty=True, timeout=3.0)
            assert t_back is not None
            assert comp.alive()
        finally:
            edge.close()
        assert comp.stop() == 0
        first_stale = next((t for t, s in status_during if s.reason == "pose_stale"), None)
        report(
            "pose source stalls for 2 s",
            first_pose_stale_status_s=None if first_stale is None else round(
                first_stale - t_stall, 3),
            lists_during_stall=len(during),
            empty_lists_during_stall=sum(1 for s in during if not s.ids),
            status_reasons_during_stall=sorted({str(s.reason) for _, s in status_during}),
            recover_after_resume_s=round(t_back - t_resume, 3),
        )
        assert t_back - t_resume < 1.0
        stale = [s for s in during if s.t >= t_stall + 0.7]  # past pose_timeout_s (0.5 s)
        assert len(stale) >= 10, "empty lists keep coming (~20 Hz) while the pose stalls"
        assert all(not s.ids for s in during), "never a landmark without a pose"
        assert {s.reason for t, s in status_during if t >= t_stall + 0.7} == {"pose_stale"}


@pytest.mark.parametrize("tf_hz", [20.0, 200.0])
def test_cycle_rate_follows_the_pose_rate_up_to_max_rate(tmp_path: Path, tf_hz: float) -> None:
    """/tf at exactly the cycle rate (20 Hz, with jitter) must give ~20 cycles/s, not ~12."""
    with Rig(tmp_path, robot="rate", tf_hz=tf_hz) as rig:
        comp = rig.start_companion()
        edge = FakeEdge(rig.session, rig.robot)
        try:
            assert rig.carto.first(0.0, nonempty=True, timeout=15.0), comp.output()
            time.sleep(0.5)
            n0, t0 = rig.carto.lists_total, time.monotonic()
            time.sleep(3.0)
            rate = (rig.carto.lists_total - n0) / (time.monotonic() - t0)
        finally:
            edge.close()
        assert comp.stop() == 0
        report(f"cycle rate with /tf at {tf_hz:.0f} Hz", lists_per_s=round(rate, 1))
        assert 17.0 <= rate <= 21.0, rate
