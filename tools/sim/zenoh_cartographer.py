r"""Live stand-ins: a virtual robot and Cartographer on Zenoh, and the tag on a pty, time-scaled.

One process runs the simulated world on a wall clock ``--time-scale`` times faster
than real time and speaks to the real programs at their process boundaries:

* the tag: with ``--tag LINK`` it drives the pty ``tools.virtual_tag.VirtualTag``
  (boots in TLV mode; the real ``uwb-edge run`` brings it up with ``\\r\\r`` + ``lec``)
  and writes each simulated update as a real ``lec`` line at its scaled time;
* Cartographer: it publishes ``/tf`` (``map→odom`` + ``odom→base_link`` in one
  TFMessage, CDR with header, stamped with the wall clock like a ROS node) at the
  scenario's pose rate, and subscribes to ``landmark`` through the same bridge
  mapping the companion uses (``companion.ros.bridge.plan``: ros2dds key ``landmark``,
  or the rmw_zenoh key), decodes each LandmarkList with ``companion.ros.messages`` and
  feeds its entries to the backend's pose graph (header stamp → sim time);
* the robot's sensors, only when the site asks for them (``--site``: the site file the
  real programs read; default the scenario's own):

  - ``[fusion] odometry_scale = "estimate"``: the simulated wheel odometry as
    ``nav_msgs/Odometry`` on the robot's ``odom`` topic (``BridgePlan.odom_in_key``;
    rmw_zenoh: the typed key with the attachment) at the pose rate, stamped with the
    cycle's ``/tf`` stamp, twist from the last increment. ``/tf`` then carries that raw
    wheel odometry as ``odom→base_link`` and ``map→odom`` = the published pose ∘ its
    inverse, as a robot with its own odometry and cartographer_ros with
    ``published_frame = "odom"`` publish them (``companion/ros/README.md``, the relay).
    Cartographer takes the companion's relayed ``odom_scaled`` instead of the raw
    odometry, as cartographer_ros remapped to it does: ``RelayFollower`` matches each
    relayed message to the raw one of the same stamp and measures the scale of the relayed
    increments, which the backend's ``advance`` applies (the raw odometry until the first
    relayed message, and again after ``--relay-timeout`` sim seconds without one);
  - ``[fusion] across = "walls"``: the simulated LiDAR scans (``tools.sim.lidar``, the
    trace the lockstep runner feeds the companion, at the LiDAR's own rate) as
    ``sensor_msgs/LaserScan`` on ``scan``, in the LiDAR frame ``[robot] lidar_pose``
    implies (``laser_scan``).

Stamps: a message about sim time ``t'`` published in the cycle of sim time ``t`` is stamped
with that cycle's ``/tf`` stamp + ``(t' − t) / time_scale``; durations and velocities in
the messages are in that stamp clock too (the real programs live in wall time).

It prints one JSON object per simulated second (``"kind": "progress"``) and, at the
end one with ``"kind": "trace"`` (the true and published positions behind the final
error figures, the optimizations: sim time and pose correction, and ``wall0_ns`` /
``time_scale``: sim time = (stamp − wall0_ns) · time_scale / 1e9) and one with
``"kind": "final"`` (lists received, non-empty lists, landmark factors
accepted by the pose graph, optimizations, true-error stats; odometry and scan messages
published, relayed odometry messages consumed, refused and relay timeouts).

Faults on the robot's side (sim times; for the fault tests of the real-library loop):

* ``--stop-odometry T:D``: no odometry message for sim times in ``[T, T + D)`` (the
  wheel-odometry node dies, or its topic stops);
* ``--clock-step T:S`` (repeatable): from sim time ``T`` on, every stamp the stand-in
  publishes (``/tf``, odometry, scans, truth) is ``S`` seconds later (an NTP step of the
  robot's clock; a later step of ``-S`` undoes it). Landmark lists coming back are read
  with the step in force;
* ``--swap-scans T`` (repeatable): the first two scans due at or after ``T`` go out in
  reverse order, so the older one arrives after the newer (scans out of order).

The final line lists the faults applied (``faults``: sim time, wall clock ns, what).

Usage::

    python -m tools.sim.zenoh_cartographer --scenario paper-corridor --seed 1 \\
        --connect tcp/127.0.0.1:7447 --tag /tmp/uwb0 --time-scale 4 [--site SITE]
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from companion.core.frames import Rigid2
from companion.ros.messages import LaserScan, Odometry
from tools.sim.backend import VirtualBackend
from tools.sim.lidar import LidarTrace
from tools.sim.lockstep import make_backend, make_world
from tools.sim.metrics import position_errors, stats
from tools.sim.pose_graph import Observation
from tools.sim.scenario import LoadedScenario, check_scenario, load_scenario, with_overrides

RELAY_TIMEOUT_S = 2.0
"""Sim seconds without a relayed odometry message after which Cartographer is fed the raw
odometry again (``--relay-timeout``)."""

MIN_STEP_M = 1e-3
"""Raw travel a relayed increment must span before its scale is measured: standing still or
turning on the spot carries no scale."""


def _sim_window(text: str) -> tuple[float, float]:
    """``"T:D"`` (sim seconds) as ``(T, D)``; argparse type of ``--stop-odometry``."""
    t, sep, d = text.partition(":")
    try:
        a, b = float(t), float(d)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected T:D in sim seconds") from None
    if not sep or not (math.isfinite(a) and a >= 0 and b > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected T:D with T >= 0 and D > 0")
    return a, b


def _sim_step(text: str) -> tuple[float, float]:
    """``"T:S"`` (sim time, step in stamp seconds); argparse type of ``--clock-step``."""
    t, sep, d = text.partition(":")
    try:
        a, b = float(t), float(d)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected T:S in seconds") from None
    if not sep or not (math.isfinite(a) and math.isfinite(b) and a >= 0 and b != 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected T:S with T >= 0 and S != 0")
    return a, b


def _quat_z(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


class RelayFollower:
    """The odometry a Cartographer remapped to the relay takes, as a scale for ``advance``.

    Sans-I/O: the caller says which raw odometry it published (``sent``) and hands over each
    relayed message (``on_relayed``) with the sim time it arrived; ``scale`` is the factor on
    the translation of the next odometry increment (``Backend.advance``'s
    ``odometry_scale``).

    The relay (``companion.core.odomscale.OdometryRelay``) keeps the header and re-integrates
    each raw increment with its translation times the scale in force, so between two relayed
    messages the relayed displacement is the raw one times that scale. The follower matches a
    relayed message to the raw one of the same stamp and measures
    ``scale = (Δrelayed · Δraw) / |Δraw|²`` since the previous one (once the raw travel spans
    ``MIN_STEP_M``). Before the first relayed message, and after ``timeout_s`` without
    one (a relay that stopped), the scale is 1: the raw odometry. A message that matches no
    raw one, is out of order, is not finite or gives a scale outside
    ``[k_min, k_max]`` is refused (``on_relayed`` says why) and counted in ``bad``.

    Args:
        timeout_s: Sim seconds without a relayed message before falling back to the raw
            odometry.
        k_min: Smallest plausible scale (the relay's estimator bounds).
        k_max: Largest plausible scale.
        history: Raw messages remembered for matching.

    Attributes:
        consumed: Relayed messages taken.
        bad: Relayed messages refused.
        timeouts: Times the relay went silent for longer than ``timeout_s``.
    """

    def __init__(self, timeout_s: float = RELAY_TIMEOUT_S, k_min: float = 0.6,
                 k_max: float = 1.6, history: int = 2000) -> None:
        self.timeout_s = timeout_s
        self.k_min, self.k_max = k_min, k_max
        self._sent: dict[int, tuple[float, float]] = {}
        self._order: deque[int] = deque()
        self._history = history
        # (stamp, raw xy, relayed xy) of the message the next increment is measured from.
        self._anchor: tuple[int, tuple[float, float], tuple[float, float]] | None = None
        self._scale = 1.0
        self._last_t = -math.inf
        self.consumed = self.bad = self.timeouts = 0

    @property
    def active(self) -> bool:
        """Whether Cartographer follows the relay now (a relayed message within the timeout)."""
        return self._anchor is not None

    def sent(self, stamp_ns: int, x: float, y: float) -> None:
        """One raw odometry message published (its header stamp and position)."""
        self._sent[stamp_ns] = (x, y)
        self._order.append(stamp_ns)
        while len(self._order) > self._history:
            self._sent.pop(self._order.popleft(), None)

    def on_relayed(self, msg: Odometry, t: float) -> str | None:
        """One relayed message, arrived at sim time ``t``; the reason it was refused, or None."""
        raw = self._sent.get(msg.stamp_ns)
        if raw is None:
            self.bad += 1
            return f"no raw odometry message was published with stamp {msg.stamp_ns}"
        if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
            self.bad += 1
            return f"relayed position ({msg.x}, {msg.y}) is not finite"
        a = self._anchor
        if a is not None and msg.stamp_ns <= a[0]:
            self.bad += 1
            return f"stamp {msg.stamp_ns} is not after the previous relayed one {a[0]}"
        out = (msg.x, msg.y)
        self.consumed += 1
        self._last_t = t
        if a is None:  # the first (again): it gives no increment yet
            self._anchor = (msg.stamp_ns, raw, out)
            return None
        drx, dry = raw[0] - a[1][0], raw[1] - a[1][1]
        n2 = drx * drx + dry * dry
        if n2 < MIN_STEP_M * MIN_STEP_M:
            return None  # keep the anchor until the raw travel says something
        s = ((out[0] - a[2][0]) * drx + (out[1] - a[2][1]) * dry) / n2
        self._anchor = (msg.stamp_ns, raw, out)
        if not (math.isfinite(s) and self.k_min <= s <= self.k_max):
            self.consumed -= 1
            self.bad += 1
            return (f"relayed increment scale {s:.4f} is outside [{self.k_min}, "
                    f"{self.k_max}]")
        self._scale = s
        return None

    def scale(self, t: float) -> float:
        """The factor on the next odometry increment at sim time ``t`` (1: the raw odometry)."""
        if self._anchor is not None and t - self._last_t > self.timeout_s:
            self._anchor = None
            self._scale = 1.0
            self.timeouts += 1
        return self._scale if self._anchor is not None else 1.0


def laser_scan(trace: LidarTrace, i: int, *, period_s: float, resolution_deg: float,
               fov_deg: float, range_min: float, range_max: float,
               lidar_pose: tuple[float, float, float], stamp_ns: int, time_scale: float,
               frame_id: str = "laser") -> LaserScan:
    """Scan ``i`` of the simulated LiDAR as the ``sensor_msgs/LaserScan`` its driver publishes.

    The trace's points are in the tracking frame; the message is in the LiDAR's frame,
    ``lidar_pose = (x_m, y_m, yaw_deg)`` in the tracking frame (``RobotConfig.lidar_pose``),
    so the companion's ``companion.ros.scan.scan_points`` with the same pose gives them back.
    The readings sit on the scanner's angle grid, counter-clockwise from ``angle_min`` (the
    trace's first ray, turned into the LiDAR frame); a ray without a return reads ``+inf``
    (REP 117). With a LiDAR turned but not moved from the tracking origin (the simulated
    scanner's place) every point lands on its own reading, to float32 rounding; a moved
    LiDAR sees the points from elsewhere, off the grid, so each goes to the nearest reading
    (the nearest return wins a reading), at most ``range × resolution / 2`` across its ray.

    Args:
        trace: The run's scans (``tools.sim.lidar.simulate_lidar``).
        i: Which scan.
        period_s: Scan period (sim s).
        resolution_deg: Angle between readings.
        fov_deg: Field of view.
        range_min: Shortest valid range (m).
        range_max: Longest valid range (m).
        lidar_pose: The LiDAR in the tracking frame.
        stamp_ns: Header stamp: the time of the first reading.
        time_scale: Sim seconds per stamp second (``time_increment``, ``scan_time``).
        frame_id: The LiDAR's frame.
    """
    _, pts, _ = trace.scan(i)
    n = trace.rays_per_scan
    inc = math.radians(resolution_deg)
    x0, y0, yaw_deg = lidar_pose
    yaw0 = math.radians(yaw_deg)
    first = -math.pi if fov_deg >= 360.0 else -math.radians(fov_deg) / 2.0
    angle_min = math.remainder(first - yaw0, math.tau)
    c, s = math.cos(yaw0), math.sin(yaw0)
    px, py = pts[:, 0] - x0, pts[:, 1] - y0
    lx, ly = c * px + s * py, -s * px + c * py
    r = np.hypot(lx, ly)
    n_full = max(1, round(360.0 / resolution_deg))
    j = np.rint(np.mod(np.arctan2(ly, lx) - angle_min, math.tau) / inc).astype(np.int64) % n_full
    keep = j < n
    ranges: npt.NDArray[np.float64] = np.full(n, np.inf)
    np.minimum.at(ranges, j[keep], r[keep])
    return LaserScan(
        stamp_ns=stamp_ns, frame_id=frame_id, angle_min=angle_min,
        angle_max=angle_min + (n - 1) * inc, angle_increment=inc,
        time_increment=period_s / n / time_scale, scan_time=period_s / time_scale,
        range_min=range_min, range_max=range_max, ranges=ranges.astype(np.float32),
        intensities=np.zeros(0, dtype=np.float32))


def on_site(loaded: LoadedScenario, site_file: str | Path) -> LoadedScenario:
    """``loaded`` run on another site file (the one the real programs read).

    Raises:
        ConfigError: the file is missing or bad, or the scenario does not fit it.
    """
    path = Path(site_file).resolve()
    s = msgspec.structs.replace(loaded.scenario, site_file=str(path), site=None)
    return check_scenario(s, f"{loaded.source} on {path}", path.parent)


class _Topic:
    """One publisher; the rmw_zenoh attachment (sequence, stamp, GID) when the mapping needs it."""

    def __init__(self, session: Any, key: str, attachment: bool) -> None:
        from companion.ros.bridge import gid_for

        self._pub = session.declare_publisher(key)
        self._gid = gid_for(key) if attachment else b""
        self.count = 0

    def put(self, payload: bytes, stamp_ns: int) -> None:
        self.count += 1
        if self._gid:
            from companion.ros.bridge import encode_attachment

            self._pub.put(payload, attachment=encode_attachment(self.count, stamp_ns, self._gid))
        else:
            self._pub.put(payload)

    def undeclare(self) -> None:
        self._pub.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the live virtual robot and Cartographer (see the module docstring)."""
    p = argparse.ArgumentParser(description="virtual Cartographer (and tag) on Zenoh, time-scaled")
    p.add_argument("--scenario", default="paper-corridor", help="scenario file or name")
    p.add_argument("--site", default=None,
                   help="site file the real programs read (default: the scenario's); its "
                        "[fusion] odometry_scale / across decide whether odometry and scans "
                        "are published")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on")
    p.add_argument("--zenoh", default=None, help="Zenoh JSON5 config file")
    p.add_argument("--tag", default=None, help="create the virtual tag's pty symlink here")
    p.add_argument("--time-scale", type=float, default=1.0, help="sim seconds per wall second")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this much sim time")
    held = p.add_mutually_exclusive_group()
    held.add_argument("--frozen", action="store_true",
                      help="frozen landmarks (default: the site's Cartographer profile)")
    held.add_argument("--free", action="store_true",
                      help="free landmarks (default: the site's Cartographer profile)")
    p.add_argument("--optimize-every", type=int, default=None)
    p.add_argument("--bridge", choices=("ros2dds", "rmw_zenoh"), default="ros2dds")
    p.add_argument("--namespace", default="")
    p.add_argument("--distro", choices=("humble", "jazzy"), default="jazzy")
    p.add_argument("--cartographer", choices=("virtual", "real"), default="virtual",
                   help="virtual pose graph, or the real library fed with wheel odometry and "
                        "simulated LiDAR (needs `make cartographer`)")
    p.add_argument("--relay-timeout", type=float, default=RELAY_TIMEOUT_S,
                   help="sim seconds without a relayed odometry message before Cartographer "
                        "takes the raw odometry again")
    p.add_argument("--robot", default=None,
                   help="also publish the true pose on uwbcarto/<robot>/sim/truth (for the view)")
    p.add_argument("--stop-odometry", type=_sim_window, default=None, metavar="T:D",
                   help="fault: no odometry for sim times in [T, T+D)")
    p.add_argument("--clock-step", type=_sim_step, action="append", default=[],
                   metavar="T:S", help="fault: from sim time T every stamp is S s later "
                   "(repeatable)")
    p.add_argument("--swap-scans", type=float, action="append", default=[], metavar="T",
                   help="fault: the first two scans due at or after sim time T go out in "
                   "reverse order (repeatable)")
    args = p.parse_args(argv)
    if args.time_scale <= 0:
        p.error("--time-scale must be > 0")
    if not args.relay_timeout > 0:
        p.error("--relay-timeout must be > 0")
    if args.cartographer == "real":
        from tools.sim.library_backend import require

        require()  # NotBuiltError: reported by the lab's error boundary (tools.boundary)

    from companion.core.odomscale import ScaleConfig
    from companion.ros.bridge import (
        BridgeConfig,
        fully_qualified,
        plan,
        rmw_zenoh_key,
        type_hash,
    )
    from companion.ros.messages import LASER_SCAN, ODOMETRY, TF_MESSAGE, Transform, get_codec
    from shared.zenoh_session import ZenohOptions, open_session

    loaded = load_scenario(args.scenario)
    if args.site:
        loaded = on_site(loaded, args.site)
    loaded = with_overrides(loaded, seed=args.seed,
                            frozen=True if args.frozen else False if args.free else None,
                            optimize_every=args.optimize_every)
    world = make_world(loaded)
    site = loaded.site
    truth, odo, radio = world.truth, world.odometry, world.radio
    carto = make_backend(args.cartographer, loaded, truth, odo)
    # Backends work in Cartographer's map frame, the true start pose. The companion on the
    # other end converts with the dock its site file declares (none: the site origin), so
    # /tf goes out in that declared map frame (declared map←site ∘ site←true map), as if
    # the robot had started where the file says; the lockstep runner exercises the rest.
    true_dock = Rigid2(*odo.site_from_map)
    declared = loaded.declared_dock
    declared_dock = Rigid2() if declared is None else Rigid2(
        declared.x_m, declared.y_m, math.radians(declared.yaw_deg))
    pub_from_map = declared_dock.inverse() * true_dock
    frame = site.fusion.tracking_frame
    # The robot's sensors, only when the site's companion takes them.
    with_odom = site.fusion.odometry_scale == "estimate"
    with_scans = site.fusion.across == "walls"

    codec = get_codec(args.distro)
    bcfg = BridgeConfig(kind=args.bridge, namespace=args.namespace, distro=args.distro)
    bridge = plan(bcfg, codec)
    rmw = args.bridge == "rmw_zenoh"
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = open_session(ZenohOptions(
        config_file=args.zenoh, mode="peer", connect=tuple(args.connect),
        listen=tuple(args.listen), scouting=False,
    ))
    inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    subs = [session.declare_subscriber(bridge.landmark_key,
                                       lambda s: inbox.put(s.payload.to_bytes()))]
    # rmw_zenoh: the exact keys with the type hash, and the 33-byte attachment; the
    # subscriptions' keys (BridgePlan) are wildcards, a publisher needs its own.
    tf_key = (rmw_zenoh_key(bcfg.domain, fully_qualified("/tf", args.namespace), TF_MESSAGE,
                            type_hash(codec, TF_MESSAGE, args.distro)) if rmw else bridge.tf_key)
    topics: list[_Topic] = []
    tf_pub = _Topic(session, tf_key, rmw)
    topics.append(tf_pub)
    odom_pub = scan_pub = None
    relay_inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    follower = None
    if with_odom:
        odom_pub = _Topic(session, rmw_zenoh_key(bcfg.domain, bridge.odom_in_fqn, ODOMETRY,
                                                 bridge.odom_hash) if rmw else bridge.odom_in_key,
                          rmw)
        topics.append(odom_pub)
        sc = ScaleConfig()
        follower = RelayFollower(args.relay_timeout, sc.k_min, sc.k_max)
        # Cartographer remapped to odom_scaled: the companion's relay publishes there.
        subs.append(session.declare_subscriber(
            bridge.odom_out_key, lambda s: relay_inbox.put(s.payload.to_bytes())))
    scans = None
    lidar = loaded.scenario.lidar
    if with_scans:
        scan_pub = _Topic(session, rmw_zenoh_key(bcfg.domain, bridge.scan_fqn, LASER_SCAN,
                                                 bridge.scan_hash) if rmw else bridge.scan_key,
                          rmw)
        topics.append(scan_pub)
        # The trace the lockstep runner feeds the companion (the real backend's own scans).
        scans = getattr(carto, "scans", None)
        if scans is None:
            from tools.sim.library_backend import LIDAR_STREAM
            from tools.sim.lidar import simulate_lidar

            scans = simulate_lidar(loaded, truth,
                                   np.random.default_rng([loaded.scenario.seed, LIDAR_STREAM]))
    truth_pub = None
    if args.robot:
        from companion.ros.messages import PoseStamped
        from shared.keys import sim_truth

        truth_pub = session.declare_publisher(sim_truth(args.robot))

    tag = None
    if args.tag:
        from tools.virtual_tag import VirtualAnchor, VirtualTag

        anchors = [VirtualAnchor(a.device_id or a.id, a.x, a.y, a.z) for a in site.anchors]
        tag = VirtualTag(args.tag, anchors=anchors, rate_hz=0.0, mode="tlv")
        tag.start()

    steps = sorted(args.clock_step)  # (sim time, stamp seconds), applied in order
    swaps = sorted(args.swap_scans)
    faults: list[list[Any]] = []
    offset_ns = 0  # the robot clock's step in force
    held_scan: tuple[bytes, int] | None = None  # a swapped scan waiting for its successor
    odom_was_off = False
    n_lists = n_nonempty = n_bad = 0
    n_relay_said = 0
    seen: dict[str, int] = {}  # observations per landmark id
    scale = args.time_scale
    wall0 = time.time_ns()
    mono0 = time.monotonic()
    end_t = float(truth.t[-1]) if args.duration <= 0 else min(float(truth.t[-1]), args.duration)
    u = 0
    scan_i = 0
    period = 1.0 / lidar.rate_hz
    n_ray = scans.rays_per_scan if scans is not None else 1
    first_ray = -period + period / n_ray  # a scan's first reading, from its time (last ray)
    odometry_scale = 1.0
    t_sim: list[float] = []
    est: list[tuple[float, float]] = []
    last_print = -1
    last_lm_t = -math.inf
    n_factors = n_opt = 0
    try:
        for k in range(truth.t.size):
            t = float(truth.t[k])
            if t > end_t or stop.is_set():
                break
            delay = mono0 + t / scale - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
            while steps and steps[0][0] <= t:
                step = steps.pop(0)
                offset_ns += round(step[1] * 1e9)
                faults.append([round(t, 3), time.time_ns(), f"clock step {step[1]:+g} s"])
            while u < radio.t.size and radio.t[u] <= t:
                if tag is not None:
                    cols = np.flatnonzero(np.isfinite(radio.measured[u]))
                    if cols.size:
                        tag.write_frame({radio.device_ids[j]: float(radio.measured[u, j])
                                         for j in cols})
                u += 1
            while True:
                try:
                    data = inbox.get_nowait()
                except queue.Empty:
                    break
                try:
                    lst = codec.decode_landmark_list(data)
                except Exception:  # a bad message must not stop the loop; count it
                    n_bad += 1
                    continue
                n_lists += 1
                if lst.landmarks:
                    n_nonempty += 1
                for e in lst.landmarks:
                    seen[e.id] = seen.get(e.id, 0) + 1
                if lst.landmarks or args.cartographer == "real":
                    # Real: every list, empty ones too (the library's landmark sensor).
                    # The stamp is on the robot's clock: the step in force comes off.
                    ts = max((lst.stamp_ns - offset_ns - wall0) / 1e9 * scale, last_lm_t)
                    last_lm_t = ts
                    carto.add_landmarks(ts, [
                        Observation(ts, e.id, (e.x, e.y, e.z), e.translation_weight)
                        for e in lst.landmarks
                    ])
            if follower is not None:
                while True:
                    try:
                        data = relay_inbox.get_nowait()
                    except queue.Empty:
                        break
                    try:
                        why = follower.on_relayed(codec.decode_odometry(data), t)
                    except Exception as err:  # a bad message must not stop the loop
                        follower.bad += 1
                        why = f"does not decode: {err}"
                    if why is not None:
                        n_relay_said += 1
                        if n_relay_said <= 5:
                            print(f"zenoh_cartographer: relayed odometry refused: {why}",
                                  file=sys.stderr, flush=True)
                n_timeouts = follower.timeouts
                odometry_scale = follower.scale(t)
                if follower.timeouts != n_timeouts:
                    print(f"zenoh_cartographer: no relayed odometry for {args.relay_timeout:g} "
                          f"s (sim) at t = {t:.1f} s: Cartographer takes the raw odometry",
                          file=sys.stderr, flush=True)
            carto.advance(k, t, odometry_scale)
            stamp = time.time_ns() + offset_ns
            raw = Rigid2(float(odo.x[k]), float(odo.y[k]), float(odo.yaw[k]))
            if odom_pub is not None:
                # The robot's own odom→base_link (its wheel odometry); Cartographer's map→odom
                # turns it into the published pose (published_frame = "odom").
                m2o = pub_from_map * Rigid2(*carto.published_pose()) * raw.inverse()
                lx, ly, lyaw = raw.x, raw.y, raw.yaw
            else:
                m2o = pub_from_map * Rigid2(*carto.map_to_odom)
                lx, ly, lyaw = carto.odom_to_base
            tf_pub.put(codec.encode_tf([
                Transform(stamp, "map", "odom", m2o.x, m2o.y, 0.0, *_quat_z(m2o.yaw)),
                Transform(stamp, "odom", frame, lx, ly, 0.0, *_quat_z(lyaw)),
            ]), stamp)
            odom_off = args.stop_odometry is not None and (
                args.stop_odometry[0] <= t < args.stop_odometry[0] + args.stop_odometry[1])
            if odom_off != odom_was_off:
                odom_was_off = odom_off
                faults.append([round(t, 3), time.time_ns(), "odometry stopped" if odom_off
                               else "odometry resumed"])
            if odom_pub is not None and follower is not None and not odom_off:
                # Twist: the last increment (body frame) per stamp second.
                dt = (t - float(truth.t[k - 1])) / scale if k > 0 else 0.0
                v = ((float(odo.dx[k - 1]), float(odo.dy[k - 1]), float(odo.dyaw[k - 1]))
                     if k > 0 and dt > 0 else (0.0, 0.0, 0.0))
                inv_dt = 1.0 / dt if dt > 0 else 0.0
                odom_pub.put(codec.encode_odometry(Odometry(
                    stamp, "odom", frame, raw.x, raw.y, 0.0, *_quat_z(raw.yaw),
                    vx=v[0] * inv_dt, vy=v[1] * inv_dt, wz=v[2] * inv_dt)), stamp)
                follower.sent(stamp, raw.x, raw.y)
            while scans is not None and scan_pub is not None and scan_i < scans.count \
                    and scans.t[scan_i] <= t + 1e-9:
                # Stamped at its first reading, on this cycle's /tf clock.
                s_stamp = stamp + round((float(scans.t[scan_i]) + first_ray - t) / scale * 1e9)
                cdr = codec.encode_laser_scan(laser_scan(
                    scans, scan_i, period_s=period, resolution_deg=lidar.angular_resolution_deg,
                    fov_deg=lidar.fov_deg, range_min=lidar.min_range_m,
                    range_max=lidar.max_range_m, lidar_pose=site.robot.lidar_pose,
                    stamp_ns=s_stamp, time_scale=scale))
                scan_i += 1
                if held_scan is None and swaps and swaps[0] <= float(scans.t[scan_i - 1]):
                    swaps.pop(0)
                    held_scan = (cdr, s_stamp)  # goes out after the next one
                    continue
                scan_pub.put(cdr, s_stamp)
                if held_scan is not None:
                    scan_pub.put(*held_scan)
                    faults.append([round(t, 3), time.time_ns(), "scans swapped"])
                    held_scan = None
            if truth_pub is not None:
                # The true pose, stamped like /tf, so the view can draw both at one time.
                truth_pub.put(codec.encode_pose_stamped(PoseStamped(
                    stamp, "site", float(truth.x[k]), float(truth.y[k]), 0.0,
                    *_quat_z(float(truth.yaw[k])))))
            est_site = true_dock * Rigid2(*carto.published_pose())
            ex, ey = est_site.x, est_site.y
            t_sim.append(t)
            est.append((ex, ey))
            if int(t) != last_print:
                last_print = int(t)
                bs = carto.stats()
                n_factors, n_opt = bs.landmark_factors, bs.optimizations
                prog: dict[str, Any] = {
                    "kind": "progress", "t": round(t, 2), "true_x": round(float(truth.x[k]), 3),
                    "true_y": round(float(truth.y[k]), 3),
                    "est_x": round(ex, 3), "est_y": round(ey, 3), "lists": n_lists,
                    "nonempty": n_nonempty,
                    "landmark_factors": n_factors, "optimizations": n_opt}
                if follower is not None:
                    prog["odometry_scale"] = round(odometry_scale, 5)
                _emit(prog)
        # Observations still queued take part in a final optimization, like
        # Cartographer's RunFinalOptimization at the end of a trajectory.
        if isinstance(carto, VirtualBackend):
            carto.carto.optimize()
        carto.finish()
    finally:
        for h in subs:
            h.undeclare()  # type: ignore[no-untyped-call]
        for tp in topics:
            tp.undeclare()
        session.close()  # type: ignore[no-untyped-call]
        if tag is not None:
            tag.stop()
    ts_arr = np.array(t_sim)
    err_st = stats(position_errors(np.array(est).reshape(-1, 2), np.stack(
        [np.interp(ts_arr, truth.t, truth.x), np.interp(ts_arr, truth.t, truth.y)], axis=1)))
    st = carto.stats()
    lms = carto.carto.landmark_poses() if isinstance(carto, VirtualBackend) else {}
    # The arrays behind the final error figures, for plots that must show the same error.
    true_xy = np.stack([np.interp(ts_arr, truth.t, truth.x), np.interp(ts_arr, truth.t, truth.y)],
                       axis=1) if t_sim else np.zeros((0, 2))
    est_xy = np.array(est).reshape(-1, 2)
    opts = carto.carto.optimizations if isinstance(carto, VirtualBackend) else []
    _emit({"kind": "trace", "wall0_ns": wall0, "time_scale": scale,
           "t": [round(v, 3) for v in t_sim],
           "true_xy": np.round(true_xy, 3).tolist(), "est_xy": np.round(est_xy, 3).tolist(),
           "optimizations": [[round(o.t, 2), round(float(np.hypot(*o.correction[:2])), 3)]
                             for o in opts]})
    _emit({"kind": "final", "t": round(t_sim[-1], 2) if t_sim else 0.0, "lists": n_lists,
           "nonempty": n_nonempty, "bad": n_bad, "landmark_factors": st.landmark_factors,
           "optimizations": st.optimizations, "nodes": st.nodes,
           "cartographer": carto.kind, "upstream_commit": carto.upstream_commit,
           "tag_lines": tag.lines_written if tag is not None else 0,
           "error_mean_m": err_st.mean, "error_max_m": err_st.max,
           "landmarks": {k: list(v) for k, v in lms.items()},
           "landmarks_observed": dict(sorted(seen.items())),
           "frozen_landmarks": loaded.cartographer.frozen_landmarks,
           "odometry_published": odom_pub.count if odom_pub is not None else 0,
           "scans_published": scan_pub.count if scan_pub is not None else 0,
           "odometry_relayed": follower.consumed if follower is not None else 0,
           "odometry_relayed_bad": follower.bad if follower is not None else 0,
           "odometry_relay_timeouts": follower.timeouts if follower is not None else 0,
           "odometry_scale": round(odometry_scale, 5), "faults": faults})
    return 0


def _emit(obj: dict[str, Any]) -> None:
    print(json.dumps(obj), flush=True)


if __name__ == "__main__":
    from tools.boundary import run_main

    raise SystemExit(run_main("python -m tools.sim.zenoh_cartographer", main))
