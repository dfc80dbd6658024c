"""One CARMEN log through the real Cartographer, as a cartographer_ros node would run it.

``load_log`` reads a ``.clf`` with the sans-I/O reader; ``run_log`` feeds its odometry and
scans in time order to ``tools.cartographer.RealCartographer`` (deterministic: every call
waits for the pose graph's background work, so a run is reproducible and its real-time
factor is honest about the optimizer's cost), records the pose published after each scan,
runs the final optimization and returns the trajectories; ``write_outputs`` writes the
files of ``python -m tools.carmen run``.

Odometry: the log's ``ODOM`` stream when it has one (intel, fr079: the raw odometry at its
own rate), else the raw odometry pose embedded in each FLASER line (mit-csail), sent just
before its scan. Cartographer's collator holds a scan until odometry at least as new has
arrived, so a scan's local pose appears after the next odometry sample.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from tools.carmen.errors import LogError
from tools.carmen.reader import (
    LAYOUTS,
    BeamLayout,
    CarmenReader,
    Odometry,
    ParseError,
    ReaderStats,
    Scan,
)
from tools.cartographer.conversion import OptionValue, Pose2, compose, inverse

CHUNK = 1 << 16

USE_ODOMETRY: dict[str, bool] = {}
"""Whether a log's odometry goes to Cartographer (default True), by log name."""


@dataclass
class LogData:
    """A whole log as the reader gave it.

    Attributes:
        name: Log name (file stem).
        layout: Beam layout used (None: by beam count).
        scans: Scans in file order.
        odometry: ODOM lines in file order.
        errors: Lines that did not parse.
        stats: The reader's counters.
    """

    name: str
    layout: BeamLayout | None
    scans: list[Scan]
    odometry: list[Odometry]
    errors: list[ParseError]
    stats: ReaderStats

    @property
    def duration_s(self) -> float:
        """Time from the first to the last scan (s)."""
        return self.scans[-1].t - self.scans[0].t if self.scans else 0.0


def load_log(path: Path, scan_limit: int | None = None) -> LogData:
    """Read a ``.clf`` log (its beam layout from ``LAYOUTS`` by file stem, else by count).

    Args:
        path: The log.
        scan_limit: Keep only the first this many scans (and the odometry up to the last).

    Raises:
        LogError: no such file, or no scan in it.
    """
    if not path.is_file():
        raise LogError(f"{path}: no such log")
    layout = LAYOUTS.get(path.stem)
    reader = CarmenReader(layout)
    scans: list[Scan] = []
    odo: list[Odometry] = []
    errors: list[ParseError] = []
    with path.open("rb") as f:
        while chunk := f.read(CHUNK):
            _sort(reader.feed(chunk), scans, odo, errors)
    _sort(reader.close(), scans, odo, errors)
    if not scans:
        raise LogError(f"{path}: no FLASER/ROBOTLASER1 scan ({reader.stats.errors} bad lines)")
    if scan_limit is not None and len(scans) > scan_limit:
        scans = scans[:scan_limit]
        odo = [o for o in odo if o.t <= scans[-1].t + 1.0]
    return LogData(path.stem, layout, scans, odo, errors, reader.stats)


def _sort(events: list[Scan | Odometry | ParseError], scans: list[Scan],
          odo: list[Odometry], errors: list[ParseError]) -> None:
    for e in events:
        if isinstance(e, Scan):
            scans.append(e)
        elif isinstance(e, Odometry):
            odo.append(e)
        else:
            errors.append(e)


Input = tuple[float, int, int, Pose2 | Scan]
"""(feed time, order within equal times, kind 0 odometry / 1 scan, payload)."""

RETIME_WINDOW = 21
"""Scans averaged per feed time when a log's timestamps are bunched (about 4 s of intel).

Cartographer's extrapolator turns the robot by the previous interval's odometry angular
velocity times the new interval (``PoseExtrapolator``: the extrapolation tracker keeps the
rate set at the last pose), so its predicted turn is right only when the feed intervals are
in proportion to the true ones. The window is long enough to spread the intel log's bursts
(several scans within 1 ms after a pause of up to 0.6 s) as evenly as the laser's own
steady rate would, while the log's real pauses of seconds still show (tools/carmen/README.md
counts the predicted turns outside the scan matcher's window for each window length)."""

LATE_WINDOW = 30
"""Scans back (about 6 s of intel) where a late scan may be put back."""
LATE_LOOKAHEAD = 4
"""Scans ahead in which the odometry must come back to where it was before a late scan."""
LATE_MIN_STEP = 0.08
"""Pose distance from the previous scan (m, radians at 0.5 m) below which a scan is in order:
about one scan's step of these robots (0.3 m/s at 5 Hz)."""
POSE_DISTANCE_M_PER_RAD = 0.5
"""Weight of a heading difference in ``pose_distance`` (a point 0.5 m from the robot)."""


def pose_distance(a: Pose2, b: Pose2) -> float:
    """Planar distance plus ``POSE_DISTANCE_M_PER_RAD`` times the wrapped heading difference."""
    dth = (a[2] - b[2] + math.pi) % (2.0 * math.pi) - math.pi
    return math.hypot(a[0] - b[0], a[1] - b[1]) + POSE_DISTANCE_M_PER_RAD * abs(dth)


def acquisition_order(poses: list[Pose2]) -> tuple[list[int], list[int]]:
    """The order scans were taken in, from their odometry, and the indices of late scans.

    The intel log's stamps are the time each message was handled, not taken: some scans
    arrived seconds late, each with the odometry pose of its own (earlier) moment, and
    sorting by stamp put them among younger scans. There the odometry jumps back and forth
    (turning on the spot, by tens of degrees between consecutive scans, alternately), while
    each such scan's ranges match its own odometry (the shift between two scans' ranges is
    their odometry heading change): the scan and its pose belong together, only the order
    is wrong. Fed in stamp order, Cartographer's extrapolator predicts each of them (and the
    scan after it) from the wrong neighbour, far outside the scan matcher's search window,
    and the wrong matches go into the submaps.

    A scan is late when its pose is more than ``LATE_MIN_STEP`` from the scan before it, lies
    on the path of the last ``LATE_WINDOW`` scans (putting it between two of them lengthens the
    path by under 0.3 of that step), and the path comes back to the scan before it within
    ``LATE_LOOKAHEAD`` scans (a robot that turns round does not come back). It is put where
    it fits. A log without late scans keeps its order.

    Args:
        poses: Each scan's odometry pose, in stamp order.

    Returns:
        The scan indices in acquisition order, and the indices of the scans moved.
    """
    out: list[int] = []
    late: list[int] = []
    n = len(poses)
    for i, p in enumerate(poses):
        if len(out) < 2:
            out.append(i)
            continue
        front = poses[out[-1]]
        step = pose_distance(front, p)
        best: tuple[float, int] | None = None
        if step > LATE_MIN_STEP and any(
                pose_distance(front, poses[k]) < 0.5 * step
                for k in range(i + 1, min(n, i + 1 + LATE_LOOKAHEAD))):
            for j in range(max(1, len(out) - LATE_WINDOW), len(out)):
                a, b = poses[out[j - 1]], poses[out[j]]
                cost = pose_distance(a, p) + pose_distance(p, b) - pose_distance(a, b)
                if best is None or cost < best[0]:
                    best = (cost, j)
        if best is not None and best[0] < 0.3 * step:
            out.insert(best[1], i)
            late.append(i)
        else:
            out.append(i)
    return out, late


def bunched(t: npt.NDArray[np.float64]) -> bool:
    """Whether scan stamps come in bursts: over 0.5 % of the intervals under a tenth of the mean.

    The intel log's stamps are the logging computer's, written in bursts: many of its scan
    intervals are under 1 ms, yet the odometry step per scan is the same whatever the
    interval (the laser ran at a steady rate), and its ODOM stream comes in bursts too.
    Cartographer's extrapolator divides odometry and pose differences by these intervals,
    gets velocities of hundreds of m/s and local SLAM falls apart. The other logs' intervals
    are steady.
    """
    if len(t) < 20:
        return False
    d = np.diff(t)
    return bool(np.mean(d < 0.1 * np.mean(d)) > 0.005)


@dataclass(frozen=True)
class Timeline:
    """When and in which order a log's scans are fed, and the stamps they are reported at.

    Attributes:
        order: Scan indices (into ``LogData.scans``) in feed order.
        stamps: Each fed scan's own stamp (the benchmark's key), in feed order.
        acquired: The time each fed scan was taken: its stamp, or for a late scan the
            stamps of its new neighbours interpolated; non-decreasing.
        feed: The time each scan is fed at: ``acquired``, or for a bunched log its moving
            average over ``RETIME_WINDOW`` scans; strictly increasing when re-timed.
        late: Scans put back by ``acquisition_order``.
        bunched: The stamps were bunched (``feed`` is the moving average).
    """

    order: npt.NDArray[np.int64]
    stamps: npt.NDArray[np.float64]
    acquired: npt.NDArray[np.float64]
    feed: npt.NDArray[np.float64]
    late: int
    bunched: bool

    @property
    def retimed(self) -> bool:
        """Whether scans are fed at other times or in another order than their stamps."""
        return self.late > 0 or self.bunched

    def stamp_of(self, feed_t: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """The stamp of the scan fed nearest to each feed time (exact at scan feed times)."""
        f = np.asarray(feed_t, dtype=np.float64)
        j = np.clip(np.searchsorted(self.feed, f), 1, max(len(self.feed) - 1, 1))
        if len(self.feed) < 2:
            return np.full(f.shape, self.stamps[0] if len(self.stamps) else math.nan)
        j = np.where(np.abs(self.feed[j - 1] - f) <= np.abs(self.feed[j] - f), j - 1, j)
        return np.asarray(self.stamps[j], dtype=np.float64)

    def to_acquired(self, traj: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """A trajectory keyed by scan stamps (a run's TUM) on the acquisition time axis.

        Each row moves by the shift of the scan whose stamp is nearest to its time, and the
        rows are sorted again: the trajectory in the order the robot went, as a truth that
        is interpolated over time (the UWB ranges) needs it.
        """
        if not self.retimed or not len(traj) or not len(self.stamps):
            return traj
        by_stamp = np.argsort(self.stamps, kind="stable")
        s = self.stamps[by_stamp]
        shift = (self.acquired - self.stamps)[by_stamp]
        t = traj[:, 0]
        j = np.clip(np.searchsorted(s, t), 1, max(len(s) - 1, 1)) if len(s) > 1 else \
            np.zeros(len(t), dtype=np.int64)
        if len(s) > 1:
            j = np.where(np.abs(s[j - 1] - t) <= np.abs(s[j] - t), j - 1, j)
        out = traj.copy()
        out[:, 0] = t + shift[j]
        return out[np.argsort(out[:, 0], kind="stable")]

    def acquired_at(self, feed_t: float) -> float:
        """The acquisition time that a feed time stands for (monotonic)."""
        if not self.retimed:
            return feed_t
        return float(np.interp(feed_t, self.feed, self.acquired))


def timeline(log: LogData) -> Timeline:
    """The feed order and times of a log: late scans put back, bunched stamps spread out.

    Late scans (``acquisition_order``) are taken at their new neighbours' stamps
    interpolated by position; when the result is bunched (``bunched``) the feed times are its
    moving average over ``RETIME_WINDOW`` scans, which spreads a burst evenly over the time
    it stands for; either way they are made strictly increasing. A log in order with steady
    stamps is fed at its stamps. Outputs are reported at the scans' own stamps (the
    benchmark's keys).
    """
    stamps_file = np.array([s.t for s in log.scans], dtype=np.float64)
    order_l, late = acquisition_order([s.odom for s in log.scans])
    order = np.asarray(order_l, dtype=np.int64)
    stamps = stamps_file[order]
    acquired = stamps.copy()
    if late:
        moved = np.zeros(len(order), dtype=bool)
        moved[np.isin(order, late)] = True
        pos = np.arange(len(order), dtype=np.float64)
        acquired[moved] = np.interp(pos[moved], pos[~moved], stamps[~moved])
    acquired = np.maximum.accumulate(acquired)
    is_bunched = bunched(acquired)
    if is_bunched:
        k = RETIME_WINDOW
        pad = np.concatenate([np.full(k // 2, acquired[0]), acquired,
                              np.full(k // 2, acquired[-1])])
        feed = np.convolve(pad, np.ones(k) / k, mode="valid")
    else:
        feed = acquired.copy()
    if late or is_bunched:
        for i in range(1, len(feed)):
            feed[i] = max(feed[i], feed[i - 1] + 1e-4)
    return Timeline(order, stamps, acquired, feed, len(late), is_bunched)


def predicted_turn_error_deg(log: LogData, order: npt.ArrayLike,
                             feed: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """How far Cartographer's extrapolated turn of each scan is from its odometry's (deg).

    Without an IMU the extrapolator turns by the odometry rate of the previous interval
    times the new interval (``RETIME_WINDOW``), so scan ``k`` (from the third on) is
    predicted to turn ``dθ[k-1] · dt[k] / dt[k-1]`` where its odometry turns ``dθ[k]``.
    Where the error exceeds the real-time correlative matcher's window the match starts
    from the wrong heading: a property of the feed alone, no SLAM run needed.

    Args:
        log: The log.
        order: Scan indices in feed order (``Timeline.order``).
        feed: Their feed times (``Timeline.feed``), strictly increasing.
    """
    idx = np.asarray(order, dtype=np.int64)
    th = np.array([log.scans[int(i)].odom[2] for i in idx], dtype=np.float64)
    dth = (np.diff(th) + math.pi) % (2.0 * math.pi) - math.pi
    dt = np.diff(np.asarray(feed, dtype=np.float64))
    if len(dth) < 2:
        return np.zeros(0)
    pred = dth[:-1] * dt[1:] / dt[:-1]
    return np.asarray(np.degrees(np.abs(pred - dth[1:])), dtype=np.float64)


def inputs(log: LogData, tl: Timeline | None = None) -> list[Input]:
    """The log's odometry and scans in the order they are fed (time, odometry first).

    In stamp order and time (``tl.retimed`` false) the odometry is the log's ``ODOM`` stream
    when it has one, else the pose on each scan's line. A re-timed or re-ordered log gets the
    pose on each scan's line at the scan's feed time: the ODOM stream's stamps are bunched
    and its late messages out of order like the scans'.
    """
    tl = tl or timeline(log)
    scans = [log.scans[int(i)] for i in tl.order]
    items: list[Input] = []
    if log.odometry and not tl.retimed:
        items += [(o.t, 0, 0, o.pose) for o in log.odometry]
    else:
        items += [(float(t), 0, 0, s.odom) for t, s in zip(tl.feed, scans, strict=True)]
    items += [(float(t), 1, 1, s) for t, s in zip(tl.feed, scans, strict=True)]
    items.sort(key=lambda it: (it[0], it[1]))
    # Cartographer refuses odometry that does not advance in time (its extrapolator needs
    # increasing stamps); a repeated stamp in the log is dropped.
    out: list[Input] = []
    last_odom = -math.inf
    for it in items:
        if it[2] == 0:
            if it[0] <= last_odom:
                continue
            last_odom = it[0]
        out.append(it)
    return out


class Hook:
    """What the UWB loop adds to a run (the baseline uses this no-op).

    ``before`` sees each input's time before it is fed; ``published`` each new published
    pose (Cartographer's map frame) with the library, to send landmarks.
    """

    def before(self, t: float, carto: Any) -> None:
        """Called before the input at ``t`` is fed."""

    def odometry(self, t: float, pose: Pose2) -> Pose2:
        """The odometry pose Cartographer gets for the raw ``pose`` (the relay's)."""
        return pose

    def scan(self, scan: Scan) -> None:
        """Each scan, as it is fed."""

    def published(self, t: float, pose: Pose2, carto: Any, feed_t: float) -> None:
        """A new published pose at scan stamp ``t`` (fed to the library at ``feed_t``)."""


@dataclass
class RunResult:
    """What one run produced.

    Attributes:
        published: (N, 4) t, x, y, yaw: the pose as published right after each local
            SLAM result (map→odom ∘ odom→base), one per scan.
        local: (N, 4) the local SLAM pose of each scan.
        nodes: (K, 4) trajectory nodes after the final optimization.
        optimized: (N, 4) each scan's local pose through its nearest node's correction
            after the final optimization (the optimized trajectory at every scan).
        wall_s: Wall time of feeding plus the final optimization.
        optimizations: Global optimizations run.
        overrides: Options given to the library.
        grid: The occupancy grid after the final optimization.
        lost_results: Scans whose local result was overwritten before it was read.
    """

    published: npt.NDArray[np.float64]
    local: npt.NDArray[np.float64]
    nodes: npt.NDArray[np.float64]
    optimized: npt.NDArray[np.float64]
    wall_s: float
    optimizations: int
    overrides: dict[str, OptionValue]
    grid: Any
    lost_results: int
    extra: dict[str, Any] = field(default_factory=dict)


def optimized_at_scans(local: npt.NDArray[np.float64], nodes_global: npt.NDArray[np.float64],
                       nodes_local: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Each local pose through the correction ``G_k ∘ L_k⁻¹`` of the node nearest in time."""
    out = np.empty_like(local)
    out[:, 0] = local[:, 0]
    if not len(nodes_global):
        out[:, 1:] = local[:, 1:]
        return out
    tn = nodes_global[:, 0]
    corr = [compose((float(g[1]), float(g[2]), float(g[3])),
                    inverse((float(lo[1]), float(lo[2]), float(lo[3]))))
            for g, lo in zip(nodes_global, nodes_local, strict=True)]
    idx = np.searchsorted(tn, local[:, 0])
    for i, (t, x, y, th) in enumerate(local):
        j = int(idx[i])
        cands = [k for k in (j - 1, j) if 0 <= k < len(tn)]
        k = min(cands, key=lambda c: abs(tn[c] - t))
        out[i, 1:] = compose(corr[k], (float(x), float(y), float(th)))
    return out


def run_log(log: LogData, overrides: Mapping[str, OptionValue], *,
            hook: Hook | None = None, load_state: Path | None = None,
            use_landmarks: bool = False, use_odometry: bool | None = None,
            progress: Callable[[int, int], None] | None = None) -> RunResult:
    """Feed a log through the real library and return its trajectories (module docstring).

    Raises:
        tools.cartographer.NotBuiltError: the library is not built.
    """
    from tools.cartographer import RealCartographer

    hook = hook or Hook()
    if use_odometry is None:
        use_odometry = USE_ODOMETRY.get(log.name, True)
    carto = RealCartographer(dict(overrides), load_state=load_state, deterministic=True,
                             use_landmarks=use_landmarks, use_odometry=use_odometry)
    wall0 = time.perf_counter()
    published: list[tuple[float, float, float, float]] = []
    local: list[tuple[float, float, float, float]] = []
    n_seen = 0
    lost = 0
    tl = timeline(log)
    feed = inputs(log, tl)
    for i, (t, _o, kind, payload) in enumerate(feed):
        hook.before(tl.acquired_at(t), carto)
        if kind == 0:
            assert isinstance(payload, tuple)
            pose = hook.odometry(t, payload)
            if use_odometry:
                carto.add_odometry(t, *pose)
        else:
            assert isinstance(payload, Scan)
            hook.scan(payload)
            carto.add_scan(t, payload.points)
        n = carto.num_local_results
        if n != n_seen:
            lost += n - n_seen - 1
            n_seen = n
            res = carto.local_pose()
            if res is not None:
                ts, pl = res
                local.append((ts, *pl))
                pose_pub = compose(carto.map_to_odom, pl)
                published.append((ts, *pose_pub))
                hook.published(tl.acquired_at(ts), pose_pub, carto, ts)
        if progress is not None and i % 2000 == 0:
            progress(i, len(feed))
    carto.finish_trajectory()
    n = carto.num_local_results
    if n != n_seen:
        lost += n - n_seen - 1
        res = carto.local_pose()
        if res is not None:
            ts, pl = res
            local.append((ts, *pl))
            published.append((ts, *compose(carto.map_to_odom, pl)))
    n_opt = carto.num_optimizations
    carto.optimize()
    wall = time.perf_counter() - wall0
    loc = np.asarray(local, dtype=np.float64).reshape(-1, 4)
    pub = np.asarray(published, dtype=np.float64).reshape(-1, 4)
    ng = carto.node_poses()
    nl = carto.local_node_poses()
    opt = optimized_at_scans(loc, ng, nl)  # in feed time, where nodes and scans are ordered
    arrays = [pub, loc, ng, opt]
    if tl.retimed:
        # Back to each scan's own stamp (exact at scans), in stamp order as TUM files are.
        for a in arrays:
            a[:, 0] = tl.stamp_of(a[:, 0])
        arrays = [a[np.argsort(a[:, 0], kind="stable")] for a in arrays]
    pub, loc, ng, opt = arrays
    return RunResult(
        published=pub,
        local=loc, nodes=ng, optimized=opt, wall_s=wall,
        optimizations=n_opt, overrides=dict(carto.overrides), grid=carto.occupancy_grid(),
        lost_results=lost, extra={"use_odometry": use_odometry, "retimed": tl.retimed,
                                  "late_scans": tl.late, "bunched": tl.bunched})


def write_tum(path: Path, traj: npt.NDArray[np.float64]) -> None:
    """``t x y z qx qy qz qw`` lines (yaw about z), times to the microsecond."""
    half = traj[:, 3] / 2.0
    z = np.zeros(len(traj))
    data = np.column_stack([traj[:, 0], traj[:, 1], traj[:, 2], z, z, z, np.sin(half),
                            np.cos(half)])
    np.savetxt(path, data, fmt=["%.6f"] + ["%.6f"] * 7, delimiter=" ")


def read_tum(path: Path) -> npt.NDArray[np.float64]:
    """A TUM file as (N, 4) t, x, y, yaw (the yaw of the quaternion about z).

    Raises:
        LogError: the file is missing or not TUM.
    """
    if not path.is_file():
        raise LogError(f"{path}: no such trajectory")
    try:
        d = np.loadtxt(path, ndmin=2)
    except ValueError as err:
        raise LogError(f"{path}: not a TUM file ({err})") from err
    if d.shape[1] != 8:
        raise LogError(f"{path}: {d.shape[1]} columns, TUM has 8")
    yaw = 2.0 * np.arctan2(d[:, 6], d[:, 7])
    return np.column_stack([d[:, 0], d[:, 1], d[:, 2], yaw])


def ate(est: npt.NDArray[np.float64], ref: npt.NDArray[np.float64],
        tolerance: float = 1e-3) -> npt.NDArray[np.float64]:
    """Position error of ``est`` at each of ``ref``'s times it has a pose for (m).

    No alignment: both trajectories are in Cartographer's map frame of runs of the same
    log, which starts at the first scan's pose, so the frames agree by construction.
    """
    if not len(est) or not len(ref):
        return np.zeros(0)
    order = np.argsort(est[:, 0])
    te = est[order, 0]
    idx = np.clip(np.searchsorted(te, ref[:, 0]), 1, len(te) - 1) if len(te) > 1 else \
        np.zeros(len(ref), dtype=int)
    out = []
    for r, j in zip(ref, idx, strict=True):
        k = min((c for c in (j - 1, j) if 0 <= c < len(te)), key=lambda c: abs(te[c] - r[0]))
        if abs(te[k] - r[0]) <= tolerance:
            e = est[order[k]]
            out.append(math.hypot(e[1] - r[1], e[2] - r[2]))
    return np.asarray(out, dtype=np.float64)


def write_map(path: Path, grid: Any, trajectories: Mapping[str, npt.NDArray[np.float64]],
              title: str) -> None:
    """The occupancy grid (grey: unknown) with trajectories over it, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prob = np.asarray(grid.probability, dtype=np.float64)
    h, w = prob.shape
    x0, y0 = grid.origin
    res = grid.resolution
    img = np.where(np.isnan(prob), 0.5, 1.0 - prob)
    fig, ax = plt.subplots(figsize=(8, 8 * max(h, 1) / max(w, 1) + 0.6))
    ax.imshow(img, cmap="gray", vmin=0, vmax=1, origin="lower",
              extent=(x0, x0 + w * res, y0, y0 + h * res), interpolation="nearest")
    for (label, tr), color in zip(trajectories.items(), ["tab:blue", "tab:red", "tab:green"],
                                  strict=False):
        if len(tr):
            ax.plot(tr[:, 1], tr[:, 2], lw=0.6, color=color, label=label)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    if trajectories:
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def summary_json(summary: Mapping[str, Any]) -> bytes:
    """The summary as one JSON line (NaN as null)."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return msgspec.json.encode(clean(dict(summary)))


def write_fig5(path: Path, panels: list[tuple[str, Any, npt.NDArray[np.float64]]]) -> None:
    """Maps side by side (the paper's Fig. 5 on a real log): title, grid, trajectory each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 6), squeeze=False)
    for ax, (title, grid, traj) in zip(axes[0], panels, strict=True):
        prob = np.asarray(grid.probability, dtype=np.float64)
        h, w = prob.shape
        x0, y0 = grid.origin
        res = grid.resolution
        ax.imshow(np.where(np.isnan(prob), 0.5, 1.0 - prob), cmap="gray", vmin=0, vmax=1,
                  origin="lower", extent=(x0, x0 + w * res, y0, y0 + h * res),
                  interpolation="nearest")
        if len(traj):
            ax.plot(traj[:, 1], traj[:, 2], lw=0.5, color="tab:red")
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
