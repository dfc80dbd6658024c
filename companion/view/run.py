"""Where ``uwb-carto view`` reads from: a recording (rosbag2 MCAP) or the live Zenoh network.

Both feed the same pure ``ViewModel`` and log its frames to a ``RerunSink``:

* ``view_recording(path, model, sink, robot)``: every message of a bag written by
  ``uwb-carto record`` / ``run --record``, in log-time order. Bad messages are counted
  and skipped.
* ``view_live(session, model, sink, robots, bridge, stop)``: status and range records of
  one robot (or of every robot, ``robots=None``: ``uwbcarto/*/...``), ``/tf`` and the
  published LandmarkLists through the bridge mapping (one robot only: they carry no
  robot id), and the simulator's true pose when one is published
  (``shared.keys.sim_truth``). Zenoh callbacks only enqueue; the caller's thread decodes
  and logs, so the model needs no lock, and a full queue drops (counted) instead of
  growing without bound.

Public API: ``view_recording``, ``view_live``, ``ViewCounts``.
"""

from __future__ import annotations

import queue
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

import msgspec

from companion.errors import CompanionError
from companion.ros.messages import RosCodec
from companion.view.model import ViewModel
from companion.view.rerun_sink import RerunSink
from shared.errors import RecordError


class ViewCounts(msgspec.Struct):
    """What a view received.

    Attributes:
        messages: Messages per kind (``status``, ``ranges``, ``tf``, ``landmark``, ``truth``).
        bad: Messages that failed to decode.
        dropped: Messages dropped because the hand-off queue was full (live).
        robots: Robots seen.
    """

    messages: dict[str, int]
    bad: int
    dropped: int
    robots: list[str]


class _Lazy:
    """Per robot: the newest ``/tf`` and true-pose bytes, decoded when a status needs them.

    /tf and the simulator's truth come at the pose rate (3x faster in the demo) but are
    drawn once per cycle: decoding all of them cost a third of the command's CPU.
    """

    def __init__(self) -> None:
        self.tf: dict[str, deque[bytes]] = {}
        self.truth: dict[str, bytes] = {}

    def flush(self, robot: str, model: ViewModel, sink: RerunSink, codec: RosCodec) -> None:
        # The status's stamp is that of one of the newest /tf messages (the companion
        # cycles on them): the two newest bracket it for the interpolation.
        for raw in self.tf.pop(robot, ()):
            model.on_tf(robot, codec.decode_tf(raw))
        raw_truth = self.truth.pop(robot, None)
        if raw_truth is not None:
            ps = codec.decode_pose_stamped(raw_truth)
            sink.log(model.on_truth(robot, ps.stamp_ns, ps.x, ps.y))


def _dispatch(kind: str, robot: str, data: bytes, model: ViewModel, sink: RerunSink,
              codec: RosCodec, json_records: bool, lazy: _Lazy) -> None:
    from companion.recording.record import range_update_from_json, status_from_json
    from shared.records import decode_range_update, decode_status

    if kind == "status":
        st = (status_from_json(codec.decode_string(data)) if json_records
              else decode_status(data))
        lazy.flush(robot, model, sink, codec)
        sink.name_series(robot, tuple(a.id for a in model.layout.anchors))
        sink.log(model.on_status(robot, st))
    elif kind == "ranges":
        upd = (range_update_from_json(codec.decode_string(data)) if json_records
               else decode_range_update(data))
        sink.log(model.on_ranges(robot, upd))
    elif kind == "tf":
        lazy.tf.setdefault(robot, deque(maxlen=2)).append(data)
    elif kind == "landmark":
        sink.log(model.on_landmarks(robot, codec.decode_landmark_list(data)))
    elif kind == "truth":
        lazy.truth[robot] = data


def view_recording(path: Path | str, model: ViewModel, sink: RerunSink, codec: RosCodec,
                   robot: str = "robot1") -> ViewCounts:
    """Log a whole recording (see the module docstring).

    Raises:
        RecordingError: the bag cannot be opened.
    """
    from companion.recording.bag import (
        TOPIC_LANDMARK,
        TOPIC_RANGES,
        TOPIC_STATUS,
        TOPIC_TF,
        TOPIC_TRUTH,
    )
    from companion.recording.record import iter_bag

    kinds = {TOPIC_STATUS: "status", TOPIC_RANGES: "ranges", TOPIC_TF: "tf",
             TOPIC_LANDMARK: "landmark", TOPIC_TRUTH: "truth"}
    counts: Counter[str] = Counter()
    bad = 0
    lazy = _Lazy()
    sink.log(model.layout_frame())
    for topic, _t, raw in iter_bag(path, codec):
        kind = kinds.get(topic)
        if kind is None:
            continue
        try:
            _dispatch(kind, robot, raw, model, sink, codec, json_records=True, lazy=lazy)
            counts[kind] += 1
        except (CompanionError, RecordError):
            bad += 1
    sink.flush()
    return ViewCounts(dict(counts), bad, 0, list(model.robots))


def view_live(
    session: Any,
    model: ViewModel,
    sink: RerunSink,
    codec: RosCodec,
    robots: list[str] | None,
    bridge: Any,
    stop: Any,
    duration_s: float | None = None,
    queue_size: int = 5000,
) -> ViewCounts:
    """Follow the live traffic until ``stop`` is set or ``duration_s`` passes.

    Args:
        session: Open Zenoh session.
        model: The view model.
        sink: Where frames go.
        codec: CDR codec.
        robots: Robot ids to follow; None = every robot (status and ranges only).
        bridge: A ``companion.ros.bridge.BridgeConfig`` for ``/tf`` and ``landmark``.
        stop: A ``threading.Event``.
        duration_s: Stop by itself after this long.
        queue_size: Hand-off queue length.
    """
    from companion.ros.bridge import plan
    from shared import keys

    q: queue.Queue[tuple[str, str, bytes]] = queue.Queue(maxsize=queue_size)
    dropped = [0]

    def enq(kind: str, robot: str | None) -> Any:
        def cb(sample: Any) -> None:
            # keys are uwbcarto/<robot>/...: the robot id is the second chunk
            who = robot or str(sample.key_expr).split("/")[1]
            try:
                q.put_nowait((kind, who, bytes(sample.payload.to_bytes())))
            except queue.Full:
                dropped[0] += 1

        return cb

    subs: list[Any] = []
    if robots is None:
        subs.append(session.declare_subscriber(f"{keys.PREFIX}/*/companion/status",
                                               enq("status", None)))
        subs.append(session.declare_subscriber(f"{keys.PREFIX}/*/edge/ranges",
                                               enq("ranges", None)))
        subs.append(session.declare_subscriber(f"{keys.PREFIX}/*/sim/truth", enq("truth", None)))
    else:
        for r in robots:
            subs.append(session.declare_subscriber(keys.status(r), enq("status", r)))
            subs.append(session.declare_subscriber(keys.ranges(r), enq("ranges", r)))
            subs.append(session.declare_subscriber(keys.sim_truth(r), enq("truth", r)))
        if len(robots) == 1:
            p = plan(bridge, codec)
            subs.append(session.declare_subscriber(p.tf_key, enq("tf", robots[0])))
            lm_key = (p.landmark_key if p.kind == "ros2dds"
                      else p.landmark_key.rsplit("/", 1)[0] + "/*")
            subs.append(session.declare_subscriber(lm_key, enq("landmark", robots[0])))
    counts: Counter[str] = Counter()
    bad = 0
    lazy = _Lazy()
    sink.log(model.layout_frame())
    end = None if duration_s is None else time.monotonic() + duration_s
    try:
        while not stop.is_set() and (end is None or time.monotonic() < end):
            try:
                kind, robot, data = q.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                _dispatch(kind, robot, data, model, sink, codec, json_records=False, lazy=lazy)
                counts[kind] += 1
            except (CompanionError, RecordError):
                bad += 1
    finally:
        for s in subs:
            s.undeclare()
        sink.flush()
    return ViewCounts(dict(counts), bad, dropped[0], list(model.robots))
