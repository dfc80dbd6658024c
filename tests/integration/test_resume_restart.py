"""A companion killed mid-run resumes from the state its edge kept: no jump in the relayed odometry.

The real processes on loopback (``tools.faults.rig.Rig``: ``uwb-edge run`` on the pty tag,
``uwb-carto run`` with the odometry relay on, the fake Cartographer), and this test as the
robot's wheel odometry: raw ``nav_msgs/Odometry`` at 20 Hz, 5 cm per message, on ``odom``;
the relayed messages are read back on ``odom_scaled``.

The scale estimate must be away from 1 for a jump to show, and the estimator needs tens of
metres of corridor driving past anchors to become ready (the real-library loop,
``python -m tools.faults.realloop --restart-companion T``, measures that case). Here it is
given to the first companion the way a restarted companion gets it: a state with three
agreeing segments (k = 1.1) and a relayed pose 3 m ahead of the raw one is published on
the robot's resume key before the first companion starts, the edge keeps it, and the
first companion resumes from it; it then relays at scale ~1.099 and publishes its own
state every second. The companion is killed (SIGKILL) and started again.

No jump means: every relayed pose of both companions lies on one relayed trajectory,
``out_i = out_ref + s·(raw_i − raw_ref)`` (the relay integrates the raw increments
linearly and nothing changes the scale here: the tag stands still, so no new segment is
fitted), within 1 mm. The continuation is exact algebra, so only float rounding (≪ 1 µm)
is expected; 1 mm is generous and still far below the jump a companion that did not
resume makes, 3 m + 0.099 × the distance driven (≥ 3.3 m): a restart that restored
nothing, or only the scale, fails it.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from companion.ros.messages import Odometry, get_codec
from shared import keys
from shared import records as r
from tools.faults.procs import final_counters
from tools.faults.rig import Rig

pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

CODEC = get_codec("jazzy")
ROBOT = "zr"
TOLERANCE_M = 1e-3
SEED_OFFSET_M = 3.0
# Through peers the edge reconnects to the restarted companion's endpoint with Zenoh's
# connect retry: allow it a few seconds (landmarks wait for that link anyway).
TABLES = '\n[fusion]\nodometry_scale = "estimate"\n\n[companion]\nresume_timeout_s = 6.0\n'


class Robot:
    """Raw odometry out at 20 Hz (moving along x at 1 m/s), relayed odometry in."""

    def __init__(self, session: Any) -> None:
        self.lock = threading.Lock()
        self.raw: dict[int, tuple[float, float]] = {}
        self.relayed: list[tuple[float, int, float, float]] = []  # (arrival, stamp, x, y)
        self.stop = threading.Event()
        self.pub = session.declare_publisher("odom")
        self.sub = session.declare_subscriber("odom_scaled", self._on_relayed)
        self.i = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _on_relayed(self, s: Any) -> None:
        o = CODEC.decode_odometry(s.payload.to_bytes())
        with self.lock:
            self.relayed.append((time.monotonic(), o.stamp_ns, o.x, o.y))

    def pose(self, i: int) -> tuple[float, float, float]:
        return (1.0 + 0.05 * i, 0.4, 0.0)

    def _run(self) -> None:
        while not self.stop.is_set():
            self.i += 1
            x, y, yaw = self.pose(self.i)
            stamp = time.time_ns()
            with self.lock:
                self.raw[stamp] = (x, y)
            self.pub.put(CODEC.encode_odometry(Odometry(
                stamp_ns=stamp, frame_id="odom", child_frame_id="base_link", x=x, y=y, z=0.0,
                qx=0.0, qy=0.0, qz=math.sin(yaw / 2), qw=math.cos(yaw / 2), vx=1.0)))
            time.sleep(0.05)

    def pairs(self, after: float = 0.0, before: float = math.inf
              ) -> list[tuple[float, tuple[float, float], tuple[float, float]]]:
        """(arrival, raw xy, relayed xy) of the relayed messages in [after, before)."""
        with self.lock:
            return [(t, self.raw[s], (x, y)) for t, s, x, y in self.relayed
                    if after <= t < before and s in self.raw]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.sub.undeclare()
        self.pub.undeclare()


def seed_state(raw: tuple[float, float, float]) -> r.ResumeState:
    segs = tuple(r.SegmentState(a, 1.1, 10.0, 100, 0.01) for a in "ABC")
    out = (raw[0] + SEED_OFFSET_M, raw[1], raw[2])
    return r.ResumeState(r.SCHEMA_VERSION, r.RESUME_FORMAT, ROBOT, time.time_ns(), 1,
                         r.RelayOdometryState(raw, out, 0.0, r.ScaleState(segs, 0)), None)


def kept_stamp(session: Any) -> int:
    """Stamp of the state the edge answers with (0: none yet)."""
    for rep in session.get(keys.resume_state(ROBOT), timeout=1.0):
        if rep.ok is not None:
            return r.decode_resume_state(rep.ok.payload.to_bytes()).stamp_ns
    return 0


def test_companion_killed_resumes_the_relayed_odometry_without_a_jump(tmp_path: Path) -> None:
    with Rig(tmp_path, robot=ROBOT) as rig:
        rig.site.write_text(rig.site.read_text() + TABLES)
        robot = Robot(rig.session)
        try:
            rig.tag.start()
            rig.start_edge()
            seed = seed_state(robot.pose(0))
            data = r.encode(seed)
            assert rig.wait(lambda: rig.session.put(keys.resume_state(ROBOT), data)
                            or kept_stamp(rig.session) == seed.stamp_ns, 20.0), rig.logs()
            robot.thread.start()
            t_start = time.monotonic()
            comp1 = rig.start_companion()
            assert rig.carto.first(t_start, nonempty=True, timeout=25.0) is not None, rig.logs()
            # The first companion's own state replaced the seed at the edge.
            assert rig.wait(lambda: kept_stamp(rig.session) > seed.stamp_ns, 5.0), rig.logs()
            time.sleep(1.5)
            first_run = robot.pairs()
            assert len(first_run) > 20, rig.logs()
            st = rig.last_status()
            assert st is not None and 1.09 < st.odometry_scale < 1.1, "seed scale taken"

            t_kill = time.monotonic()
            assert comp1.stop(signal.SIGKILL) == -signal.SIGKILL
            time.sleep(1.0)
            t_up = time.monotonic()
            comp2 = rig.start_companion()
            t_land = rig.carto.first(t_up, nonempty=True, timeout=25.0)
            assert t_land is not None, rig.logs()
            assert rig.wait(lambda: len(robot.pairs(t_up)) >= 20, 10.0), rig.logs()
            before, after = robot.pairs(0.0, t_kill), robot.pairs(t_up)
            k = rig.last_status().odometry_scale  # type: ignore[union-attr]

            # One relayed trajectory through both companions.
            _, raw_ref, out_ref = before[0]
            worst = max(math.dist(out, (out_ref[0] + k * (raw[0] - raw_ref[0]),
                                        out_ref[1] + k * (raw[1] - raw_ref[1])))
                        for _, raw, out in before + after)
            (_, raw_a, out_a), (t_b, raw_b, out_b) = before[-1], after[0]
            jump = math.dist(out_b, (out_a[0] + k * (raw_b[0] - raw_a[0]),
                                     out_a[1] + k * (raw_b[1] - raw_a[1])))
            assert jump < TOLERANCE_M and worst < TOLERANCE_M, (jump, worst, rig.logs())
            assert out_b[0] - raw_b[0] > SEED_OFFSET_M, "the relayed odometry is not the raw"
            log2 = comp2.output()
            assert "resuming from the state of" in log2, log2
            assert comp2.stop() == 0
            c = final_counters(comp2.output())
            assert c["resumed"] == 1 and c["resume_refused"] == 0 and c["cycle_errors"] == 0
            print("FAULT " + json.dumps({
                "fault": "companion killed, resumed from the edge's state",
                "relayed_jump_m": jump, "worst_off_trajectory_m": worst, "scale": round(k, 4),
                "relayed_offset_at_restart_m": round(out_b[0] - raw_b[0], 3),
                "odometry_again_after_start_s": round(t_b - t_up, 3),
                "landmarks_again_after_start_s": round(t_land - t_up, 3),
                "outage_s": round(t_land - t_kill, 3)}, sort_keys=True))
        finally:
            robot.close()
