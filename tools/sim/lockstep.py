"""Lockstep runner: sim → real edge pipeline → real fusion → virtual Cartographer, one process.

Every 20 Hz cycle on simulated time:

1. the tag lines that have arrived by the cycle's stamp go through the real
   ``dwm1001-lec`` parser and the real ``edge.pipeline.RangePipeline``; each
   ``RangeUpdate`` goes to the companion's real loop (``companion.core.loop.CompanionLoop``,
   the object the live app, replay and the tests drive), arriving at its stamp;
2. the local-SLAM pose of this cycle goes to the virtual Cartographer (motion
   filter, nodes, global optimization every ``optimize_every_n_nodes`` nodes);
3. the pose it publishes (map→odom ⊕ local) goes to ``CompanionLoop.on_pose``;
   in ``ai`` mode an optional ``boost_policy`` (training's expert) sees the
   cycle's ground truth first and may override ai_boost and the refusal;
4. the landmark list goes back to the virtual Cartographer.

Python API (training and evaluation call this)::

    from tools.sim.lockstep import run_episode
    ep = run_episode("paper-corridor", mode="uwb", seed=3)
    ep.records        # list[CycleRecord]: truth, estimate, status, features, range truth
    ep.arrays()       # dict of numpy arrays, one row per cycle
    ep.summary()      # Summary: drift (eq. 2) and true-error stats, smoother, timing
    ep.write(out_dir) # estimate.tum, truth.tum, status.jsonl, summary.json (+ smoother.tum)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import msgspec
import numpy as np

from companion.core.frames import SiteFrames
from companion.core.fusion import LandmarkObservation, Pose2D
from companion.core.loop import CompanionLoop, first_published
from edge.pipeline import RangePipeline
from edge.protocols import get_parser
from edge.protocols.base import Frame
from shared.records import CompanionStatus
from tools.sim.backend import Backend, Kind, VirtualBackend
from tools.sim.metrics import Stats, position_errors, stats, write_tum
from tools.sim.pose_graph import Observation, OptimizationRecord, VirtualCartographer
from tools.sim.radio import (
    RadioTrace,
    simulate_radio,
    tag_positions,
    true_anchor_xyz,
    true_ranges,
)
from tools.sim.scenario import LoadedScenario, load_scenario, with_overrides
from tools.sim.smoother import SmootherResult, smooth
from tools.sim.world import (
    EPOCH_NS,
    PHASE_TURN,
    Odometry,
    Truth,
    make_odometry,
    make_truth,
    to_map,
)

if TYPE_CHECKING:
    from companion.core.predictor import DriftPredictor

Mode = Literal["baseline", "uwb", "ai"]


class CycleTruth(msgspec.Struct, frozen=True):
    """Privileged information about one cycle (what an expert with ground truth knows).

    Per-anchor tuples follow the site's anchor order (``Episode.anchors``).

    Attributes:
        t: Sim time (s).
        stamp_ns: Pose stamp (ns).
        x: True x (m, site frame).
        y: True y (m, site frame).
        yaw: True heading (rad, site frame).
        est_x: Cartographer's published x this cycle in the site frame, converted with
            the site's ``[frame.dock]`` as the companion does (what the fusion uses).
        est_y: Cartographer's published y (site frame).
        est_yaw: Cartographer's published heading (site frame).
        speed_mps: True speed.
        turning: Inside a turnaround manoeuvre.
        slip: Odometry slip fraction acting now.
        true_range_m: True 3D range to each anchor now.
        raw_error_m: Raw range error (printed − true) of each anchor's latest update,
            NaN if it never reported.
        filtered_error_m: The edge's filtered range minus the true range at that
            update, NaN when there is no filtered value.
        nlos: Whether each anchor's latest update was in an NLOS episode.
        range_age_s: Age of each anchor's latest update (s), NaN if none.
        est_map_x: Cartographer's published x in its own map frame (the true start pose).
        est_map_y: Published y in the map frame.
        est_map_yaw: Published heading in the map frame.
    """

    t: float
    stamp_ns: int
    x: float
    y: float
    yaw: float
    est_x: float
    est_y: float
    est_yaw: float
    speed_mps: float
    turning: bool
    slip: float
    true_range_m: tuple[float, ...]
    raw_error_m: tuple[float, ...]
    filtered_error_m: tuple[float, ...]
    nlos: tuple[bool, ...]
    range_age_s: tuple[float, ...]
    est_map_x: float = math.nan
    est_map_y: float = math.nan
    est_map_yaw: float = math.nan


class CycleRecord(msgspec.Struct, frozen=True):
    """Everything about one cycle: ground truth, the fusion's status and output.

    Attributes:
        truth: The cycle's ground truth (also given to a boost policy).
        status: The fusion cycle's status record.
        features: The fusion's feature vector (``companion.core.features.FEATURE_NAMES``).
        landmarks: Landmark entries sent to the virtual Cartographer.
        boost_override: ai_boost injected by the boost policy, None if none.
        map_to_odom: The virtual Cartographer's map→odom when the pose was published.
        refuse_override: The refusal injected by the boost policy (its tuple form),
            None if none.
    """

    truth: CycleTruth
    status: CompanionStatus
    features: tuple[float, ...] | None
    landmarks: tuple[LandmarkObservation, ...]
    boost_override: float | None
    map_to_odom: tuple[float, float, float]
    refuse_override: bool | None = None


def _plain(value: object) -> object:
    # Wire records are array_like (MessagePack arrays); the JSON lines name every field.
    if isinstance(value, msgspec.Struct):
        return {f: _plain(getattr(value, f)) for f in value.__struct_fields__}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def record_to_dict(record: CycleRecord) -> dict[str, object]:
    """A cycle record as plain JSON-able data with every field named (NaN → null)."""
    out = _plain(record)
    assert isinstance(out, dict)
    return out


BoostPolicy = Callable[[CycleTruth], "float | tuple[float | None, bool | None] | None"]
"""Given a cycle's ground truth, the ai_boost to inject (None = let the fusion decide), or
a tuple ``(boost, refuse)``: ``boost`` as the float form, ``refuse`` True to drop the zone
anchor's landmark this cycle, False to never drop it, None to let the fusion decide
(``FusionCycle.step``'s ``boost_override`` and ``refuse_override``)."""


def split_policy(
    value: float | tuple[float | None, bool | None] | None,
) -> tuple[float | None, bool | None]:
    """A boost policy's answer as ``(boost_override, refuse_override)``.

    Raises:
        TypeError: neither a number, a ``(boost, refuse)`` pair nor None.
    """
    if value is None:
        return None, None
    if isinstance(value, tuple):
        if len(value) != 2 or not (value[1] is None or isinstance(value[1], bool)):
            raise TypeError(f"boost policy returned {value!r}; expected (boost, refuse: bool)")
        boost, refuse = value
        return None if boost is None else float(boost), refuse
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"boost policy returned {value!r}; expected a float or (boost, refuse)")
    return float(value), None

ObservationHook = Callable[[CycleTruth, "list[Observation]"], "list[Observation]"]
"""Given a cycle's ground truth and the observations the fusion made, what Cartographer gets
(an ablation's stand-in for a better fusion, e.g. the error budget's "true bearing")."""


class Summary(msgspec.Struct, frozen=True):
    """The JSON summary of one run.

    Attributes:
        scenario: Scenario name.
        mode: Fusion mode.
        seed: Seed.
        frozen_landmarks: Landmarks frozen at the surveyed positions.
        optimize_every_n_nodes: Global optimization cadence.
        cycles: Fusion cycles run.
        sim_duration_s: Simulated time.
        distance_m: Distance driven.
        drift: The paper's drift (eq. 2) as the fusion computed it, over cycles where it
            was computable.
        error: True horizontal position error of the published pose.
        error_along: |along-corridor (x) error|.
        error_across: |across-corridor (y) error|.
        final_error_m: True error at the end of the run.
        smoother: True error of the reference smoother (None when not run).
        smoother_zone: The same with only the zone anchor's ranges (the information the
            companion uses; None when not run).
        landmarks_sent: Cycles that sent a landmark.
        reasons: Count of each no-landmark reason.
        optimizations: Global optimizations run.
        nodes: Trajectory nodes.
        landmark_factors: Landmark observations in the final graph.
        wall_time_s: Wall time of the run: world generation and the lockstep loop
            (without the smoother).
        smoother_wall_time_s: Wall time of the reference smoother.
        realtime_factor: Simulated time / lockstep wall time.
        odometry_scale_error: The run's odometry scale error.
        along_gain: The run's scan-matcher along-corridor gain (virtual backend only).
        cartographer: Which Cartographer ran: ``virtual`` or ``real``.
        upstream_commit: The real library's upstream commit (None for virtual).
        overrides: Cartographer option overrides given to the real library.
        warnings: What went wrong for the whole run (``run_warnings``): a landmark mode
            that sent no landmark, a start-pose mismatch, site warnings.
        pace: The real backend's pace (simulated s per real s; 0 = instant).
        pace_max_lag_s: Paced runs: the most a cycle was fed after its scheduled
            wall-clock moment (the machine could not keep up then).
    """

    scenario: str
    mode: str
    seed: int
    frozen_landmarks: bool
    optimize_every_n_nodes: int
    cycles: int
    sim_duration_s: float
    distance_m: float
    drift: Stats
    error: Stats
    error_along: Stats
    error_across: Stats
    final_error_m: float
    smoother: Stats | None
    landmarks_sent: int
    reasons: dict[str, int]
    optimizations: int
    nodes: int
    landmark_factors: int
    wall_time_s: float
    smoother_wall_time_s: float
    realtime_factor: float
    odometry_scale_error: float
    along_gain: float
    cartographer: str = "virtual"
    upstream_commit: str | None = None
    smoother_zone: Stats | None = None
    overrides: dict[str, float | int | bool | str] = msgspec.field(default_factory=dict)
    warnings: list[str] = msgspec.field(default_factory=list)
    pace: float = 0.0
    pace_max_lag_s: float = 0.0


def run_warnings(mode: str, records: list[CycleRecord]) -> list[str]:
    """The whole-run warnings of an episode (its summary says them; see ``Summary``)."""
    out: list[str] = []
    reasons: dict[str, int] = {}
    for r in records:
        key = r.status.reason or "landmark"
        reasons[key] = reasons.get(key, 0) + 1
    if mode != "baseline" and records and "landmark" not in reasons:
        top = sorted(reasons.items(), key=lambda kv: -kv[1])[:4]
        out.append(f"mode {mode} published no landmark in {len(records)} cycles (reasons: "
                   + ", ".join(f"{k} {n}" for k, n in top) + ")")
    mis = next((r for r in records if r.status.frame_check == "mismatch"), None)
    if mis is not None:
        out.append(f"start pose inconsistent with the ranges from t = {mis.truth.t:.1f} s "
                   f"(frame_check mismatch, residual {mis.status.frame_residual_m:.2f} m): "
                   "the site's [frame.dock] is wrong")
    seen: list[str] = []
    for r in records:
        w = r.status.site_warning
        if w and w not in seen:
            seen.append(w)
    # A corridor option that stepped back (its self-check): said once per run, by kind.
    stepped = {}
    for r in records:
        for part in r.status.option_warning.split("; "):
            kind = part.split(":")[0] if part else ""
            if kind and kind not in stepped:
                stepped[kind] = f"t = {r.truth.t:.1f} s: {part}"
    return out + seen + list(stepped.values())


@dataclass
class World:
    """The open-loop part of a run: truth, odometry/local SLAM and radio.

    Attributes:
        scenario: The scenario (with the run's seed).
        truth: True trajectory.
        odometry: Wheel odometry and local-SLAM poses.
        radio: Tag updates with their ground truth.
    """

    scenario: LoadedScenario
    truth: Truth
    odometry: Odometry
    radio: RadioTrace


def make_world(loaded: LoadedScenario) -> World:
    """Generate truth, odometry and radio for a scenario with its seed."""
    rng = np.random.default_rng(loaded.scenario.seed)
    # Independent streams so changing one model does not reshuffle the others.
    r_odo, r_radio = (np.random.default_rng(s) for s in rng.integers(0, 2**63, size=2))
    truth = make_truth(loaded)
    return World(loaded, truth, make_odometry(loaded, truth, r_odo), simulate_radio(
        loaded, truth, r_radio
    ))


@dataclass
class Episode:
    """One lockstep run and everything needed to score or learn from it.

    Attributes:
        world: Truth, odometry and radio.
        mode: Fusion mode.
        records: One record per cycle.
        backend: The Cartographer backend after the run.
        smoother: The reference smoother, None when not run.
        wall_time_s: Wall time of the lockstep loop.
        smoother_wall_time_s: Wall time of the smoother.
        smoother_zone: The single-anchor reference smoother (``anchors = "zone"``).
    """

    world: World
    mode: Mode
    records: list[CycleRecord]
    backend: Backend
    smoother: SmootherResult | None
    wall_time_s: float
    smoother_wall_time_s: float
    smoother_zone: SmootherResult | None = None

    @property
    def anchors(self) -> tuple[str, ...]:
        """Site anchor ids, the order of every per-anchor tuple."""
        return self.world.radio.anchors

    @property
    def cartographer(self) -> VirtualCartographer:
        """The virtual Cartographer after the run (virtual backend only)."""
        if not isinstance(self.backend, VirtualBackend):
            raise AttributeError("this episode ran the real Cartographer; see .backend")
        return self.backend.carto

    @property
    def optimizations(self) -> list[OptimizationRecord]:
        """The virtual Cartographer's global optimizations."""
        return self.cartographer.optimizations

    def arrays(self) -> dict[str, np.ndarray]:
        """Per-cycle numpy arrays, one row per cycle.

        Keys: ``t``, ``true_xy``, ``true_yaw``, ``est_xy``, ``est_yaw`` (site frame),
        ``est_map_xy``, ``est_map_yaw``, ``true_map_xy``, ``true_map_yaw`` (Cartographer's
        map frame, the true start pose), ``error``,
        ``drift``, ``weight``, ``landmark`` (bool), ``boost``, ``features`` (NaN rows
        where None), ``true_range``, ``raw_error``, ``filtered_error``, ``nlos``,
        ``turning``, ``slip``, ``speed``.
        """
        rec = self.records
        tr = [r.truth for r in rec]
        n_feat = next((len(r.features) for r in rec if r.features is not None), 0)
        feats = np.full((len(rec), n_feat), np.nan)
        for i, r in enumerate(rec):
            if r.features is not None:
                feats[i] = r.features
        true_xy = np.array([[c.x, c.y] for c in tr])
        est_xy = np.array([[c.est_x, c.est_y] for c in tr])
        true_yaw = np.array([c.yaw for c in tr])
        mx, my, myaw = to_map(self.world.odometry.site_from_map, true_xy[:, 0], true_xy[:, 1],
                              true_yaw) if tr else (np.zeros(0), np.zeros(0), np.zeros(0))
        return {
            "t": np.array([c.t for c in tr]),
            "true_xy": true_xy,
            "true_yaw": true_yaw,
            "est_map_xy": np.array([[c.est_map_x, c.est_map_y] for c in tr]).reshape(-1, 2),
            "est_map_yaw": np.array([c.est_map_yaw for c in tr]),
            "true_map_xy": np.stack([mx, my], axis=1),
            "true_map_yaw": myaw,
            "est_xy": est_xy,
            "est_yaw": np.array([c.est_yaw for c in tr]),
            "error": position_errors(est_xy, true_xy),
            "drift": np.array([r.status.drift_m for r in rec]),
            "weight": np.array([r.status.weight for r in rec]),
            "landmark": np.array([bool(r.landmarks) for r in rec]),
            "boost": np.array([
                r.status.factors.ai_boost if r.status.factors is not None else math.nan
                for r in rec
            ]),
            "features": feats,
            "true_range": np.array([c.true_range_m for c in tr]),
            "raw_error": np.array([c.raw_error_m for c in tr]),
            "filtered_error": np.array([c.filtered_error_m for c in tr]),
            "nlos": np.array([c.nlos for c in tr]),
            "turning": np.array([c.turning for c in tr]),
            "slip": np.array([c.slip for c in tr]),
            "speed": np.array([c.speed_mps for c in tr]),
        }

    def summary(self) -> Summary:
        """The run's figures (see ``Summary``)."""
        sc = self.world.scenario.scenario
        a = self.arrays()
        err = a["error"]
        reasons: dict[str, int] = {}
        for r in self.records:
            key = r.status.reason or "landmark"
            reasons[key] = reasons.get(key, 0) + 1
        sm_stats = None
        if self.smoother is not None:
            sm_stats = stats(position_errors(self.smoother.at(a["t"]), a["true_xy"]))
        sz_stats = None
        if self.smoother_zone is not None:
            sz_stats = stats(position_errors(self.smoother_zone.at(a["t"]), a["true_xy"]))
        sim = float(a["t"][-1] - a["t"][0]) if len(a["t"]) else 0.0
        bs = self.backend.stats()
        real = self.backend.kind == "real"
        return Summary(
            scenario=sc.name,
            mode=self.mode,
            seed=sc.seed,
            frozen_landmarks=self.world.scenario.cartographer.frozen_landmarks,
            optimize_every_n_nodes=self.world.scenario.cartographer.optimize_every_n_nodes,
            cycles=len(self.records),
            sim_duration_s=sim,
            distance_m=float(self.world.truth.s[-1]),
            drift=stats(a["drift"]),
            error=stats(err),
            error_along=stats(np.abs(a["est_xy"][:, 0] - a["true_xy"][:, 0])),
            error_across=stats(np.abs(a["est_xy"][:, 1] - a["true_xy"][:, 1])),
            final_error_m=float(err[-1]) if err.size else math.nan,
            smoother=sm_stats,
            smoother_zone=sz_stats,
            landmarks_sent=int(a["landmark"].sum()),
            reasons=reasons,
            optimizations=bs.optimizations,
            nodes=bs.nodes,
            landmark_factors=bs.landmark_factors,
            wall_time_s=self.wall_time_s,
            smoother_wall_time_s=self.smoother_wall_time_s,
            realtime_factor=sim / self.wall_time_s if self.wall_time_s > 0 else math.inf,
            odometry_scale_error=self.world.odometry.scale_error,
            along_gain=math.nan if real else self.world.odometry.along_gain,
            cartographer=self.backend.kind,
            upstream_commit=self.backend.upstream_commit,
            overrides=dict(getattr(self.backend, "overrides", {})),
            warnings=run_warnings(self.mode, self.records),
            pace=float(getattr(self.backend, "pace", 0.0)),
            pace_max_lag_s=float(getattr(self.backend, "pace_max_lag_s", 0.0)),
        )

    def write(self, out: Path) -> Summary:
        """Write the run's files into ``out`` and return its summary.

        Files: ``estimate.tum``, ``truth.tum`` (site frame), ``estimate_map.tum``,
        ``truth_map.tum`` (Cartographer's map frame: the true start pose, so the truth
        starts at identity), ``status.jsonl`` (one ``CycleRecord`` per cycle),
        ``summary.json`` and, when the smoother ran, ``smoother.tum`` (site frame).
        """
        out.mkdir(parents=True, exist_ok=True)
        a = self.arrays()
        t = a["t"]
        write_tum(out / "estimate.tum", t, a["est_xy"][:, 0], a["est_xy"][:, 1], a["est_yaw"])
        write_tum(out / "truth.tum", t, a["true_xy"][:, 0], a["true_xy"][:, 1], a["true_yaw"])
        write_tum(out / "estimate_map.tum", t, a["est_map_xy"][:, 0], a["est_map_xy"][:, 1],
                  a["est_map_yaw"])
        write_tum(out / "truth_map.tum", t, a["true_map_xy"][:, 0], a["true_map_xy"][:, 1],
                  a["true_map_yaw"])
        if self.smoother is not None:
            s = self.smoother
            write_tum(out / "smoother.tum", s.t, s.x, s.y, s.yaw)
        enc = msgspec.json.Encoder()
        with (out / "status.jsonl").open("wb") as f:
            for r in self.records:
                f.write(enc.encode(record_to_dict(r)))
                f.write(b"\n")
        summary = self.summary()
        (out / "summary.json").write_bytes(msgspec.json.format(msgspec.json.encode(summary)))
        return summary


def run_episode(
    scenario: LoadedScenario | str | Path,
    mode: Mode = "uwb",
    *,
    seed: int | None = None,
    frozen: bool | None = None,
    optimize_every: int | None = None,
    predictor: DriftPredictor | None = None,
    boost_policy: BoostPolicy | None = None,
    with_smoother: bool | None = None,
    world: World | None = None,
    cartographer: Kind = "virtual",
    overrides: dict[str, float | int | bool | str] | None = None,
    want_map: bool = False,
    observation_hook: ObservationHook | None = None,
    pace: float | None = None,
) -> Episode:
    """Run one lockstep episode.

    Args:
        scenario: A loaded scenario, a scenario file, or a shipped scenario's name.
        mode: ``baseline``, ``uwb`` or ``ai``.
        seed: Overrides the scenario's seed.
        frozen: Overrides ``cartographer.frozen_landmarks``.
        optimize_every: Overrides ``cartographer.optimize_every_n_nodes``.
        predictor: The drift predictor for ``ai`` mode (None: the fusion falls back to
            ai_boost = 1 unless ``boost_policy`` gives one).
        boost_policy: ``ai`` mode only: called every cycle with the cycle's ground truth
            before the fusion step; a float it returns is passed as ``boost_override``,
            a tuple ``(boost, refuse)`` as ``boost_override`` and ``refuse_override``
            (``BoostPolicy``).
        with_smoother: Run the reference smoother (default: the scenario's setting).
        world: A world made earlier by ``make_world`` for the same scenario and seed
            (lets several modes share one generated world).
        cartographer: ``virtual`` (the modelled local SLAM and the GTSAM pose graph)
            or ``real`` (wheel odometry and simulated LiDAR scans into the real
            Cartographer library; ``tools.sim.library_backend``).
        overrides: Cartographer option overrides for ``real`` (Lua paths such as
            ``POSE_GRAPH.optimize_every_n_nodes``; see ``tools.sim.library_backend``).
        want_map: ``real`` only: after the run, Cartographer's final optimization and
            its occupancy grid (``Episode.backend.grid``).
        observation_hook: Called with each cycle's ground truth and the fusion's
            observations; what it returns goes to Cartographer instead (the records keep
            the fusion's own LandmarkLists).
        pace: Overrides ``cartographer.pace`` (``real`` only): 0 = instant (each datum
            waits until the pose graph is idle), X > 0 = simulated time at X times real
            time with the library's background threads running (``tools.sim.library_backend``).

    Raises:
        tools.sim.library_backend.NotBuiltError: ``real`` asked for but not built.

    Returns:
        The episode.
    """
    if boost_policy is not None and mode != "ai":
        raise ValueError("boost_policy needs mode 'ai'")
    loaded = scenario if isinstance(scenario, LoadedScenario) else load_scenario(scenario)
    loaded = with_overrides(loaded, seed=seed, frozen=frozen, optimize_every=optimize_every,
                            pace=pace)
    wall0 = time.perf_counter()
    if world is None:
        world = make_world(loaded)
    else:
        world = World(loaded, world.truth, world.odometry, world.radio)
    sc, site = loaded.scenario, loaded.site
    truth, odo, radio = world.truth, world.odometry, world.radio
    anchors = radio.anchors
    index = {a: j for j, a in enumerate(anchors)}
    n_anchor = len(anchors)

    parser = get_parser("dwm1001-lec")
    pipeline = RangePipeline(site)
    # The companion's own loop (rate gate, degraded mode, status), on the simulated
    # clock: each input arrives at its stamp.
    loop = CompanionLoop(site, predictor, mode=mode)
    frames = SiteFrames.of(site)
    backend = make_backend(cartographer, loaded, truth, odo, overrides, want_map)
    # fusion.across = "walls": the companion sees the same LiDAR scans Cartographer does
    # (the virtual Cartographer takes none, so they are simulated for the companion alone).
    scans = None
    if loop.wants_scans:
        scans = getattr(backend, "scans", None)
        if scans is None:
            from tools.sim.library_backend import LIDAR_STREAM
            from tools.sim.lidar import simulate_lidar

            scans = simulate_lidar(loaded, truth, np.random.default_rng([sc.seed, LIDAR_STREAM]))
    scan_i = 0
    # True ranges at the pose times, for the per-cycle truth.
    tag = tag_positions(truth, truth.t, site.robot.tag_height_m, site.robot.tag_offset_m[:2])
    rng_true = true_ranges(site, tag, true_anchor_xyz(loaded))
    raw_err = [math.nan] * n_anchor
    filt_err = [math.nan] * n_anchor
    nlos = [False] * n_anchor
    last_t = [math.nan] * n_anchor
    u = 0
    n_upd = radio.t.size
    records: list[CycleRecord] = []
    for k in range(truth.t.size):
        t = float(truth.t[k])
        stamp = EPOCH_NS + round(t * 1e9)
        while u < n_upd and radio.stamp_ns[u] <= stamp:
            line = radio.lines[u]
            if line:
                for ev in parser.feed(line):
                    if not isinstance(ev, Frame):
                        continue
                    upd = pipeline.process(int(radio.stamp_ns[u]), ev)
                    loop.on_ranges(upd, int(radio.stamp_ns[u]))
                    for ar in upd.ranges:
                        j = index.get(ar.anchor)
                        if j is None:
                            continue
                        tr = radio.true_range[u, j]
                        raw_err[j] = float(ar.raw_m - tr)
                        filt_err[j] = float(ar.filtered_m - tr)
                        nlos[j] = bool(radio.nlos[u, j])
                        last_t[j] = float(radio.t[u])
            u += 1
        # The companion's odometry relay (fusion.odometry_scale) sees the raw wheel
        # odometry first; Cartographer gets it with the relay's current scale.
        scale = loop.odometry_scale
        loop.on_odometry(float(odo.x[k]), float(odo.y[k]), float(odo.yaw[k]))
        backend.advance(k, t, scale)
        while scans is not None and scan_i < scans.count and scans.t[scan_i] <= t + 1e-9:
            ts, pts, _ = scans.scan(scan_i)
            loop.on_scan(EPOCH_NS + round(ts * 1e9), pts)
            scan_i += 1
        mx, my, myaw = backend.published_pose()
        ex, ey, eyaw = frames.pose_to_site(mx, my, myaw)
        ctx = CycleTruth(
            t=t, stamp_ns=stamp,
            x=float(truth.x[k]), y=float(truth.y[k]), yaw=float(truth.yaw[k]),
            est_x=ex, est_y=ey, est_yaw=eyaw, est_map_x=mx, est_map_y=my, est_map_yaw=myaw,
            speed_mps=float(truth.speed[k]),
            turning=bool(truth.phase[k] == PHASE_TURN),
            slip=float(odo.slip[k]),
            true_range_m=tuple(float(v) for v in rng_true[k]),
            raw_error_m=tuple(raw_err),
            filtered_error_m=tuple(filt_err),
            nlos=tuple(nlos),
            range_age_s=tuple(t - lt for lt in last_t),
        )
        boost, refuse = split_policy(boost_policy(ctx) if boost_policy is not None else None)
        # The companion gets the map-frame pose, as from /tf, and converts it itself.
        out = first_published(
            loop.on_pose(Pose2D(stamp, mx, my, myaw), stamp, boost, refuse)
        )
        if out is None:  # the rate gate skipped this pose (poses above companion.max_rate_hz)
            continue
        if out.landmarks:
            obs = [Observation(t, lm.id, (lm.x, lm.y, lm.z), lm.translation_weight)
                   for lm in out.landmarks]
            backend.add_landmarks(t, obs if observation_hook is None
                                  else observation_hook(ctx, obs))
        records.append(CycleRecord(ctx, out.status, out.features, out.landmarks, boost,
                                   backend.map_to_odom, refuse))
    backend.finish()
    wall = time.perf_counter() - wall0

    sm: SmootherResult | None = None
    sz: SmootherResult | None = None
    sm_wall = 0.0
    run_sm = sc.smoother.enabled if with_smoother is None else with_smoother
    if run_sm:
        w0 = time.perf_counter()
        sm = smooth(loaded, truth, odo, radio)
        sm_wall = time.perf_counter() - w0
        sz = smooth(loaded, truth, odo, radio, anchors="zone")
    return Episode(world, mode, records, backend, sm, wall, sm_wall, sz)


def make_backend(kind: Kind, loaded: LoadedScenario, truth: Truth, odometry: Odometry,
                 overrides: dict[str, float | int | bool | str] | None = None,
                 want_map: bool = False) -> Backend:
    """The Cartographer backend ``kind`` for one run.

    Raises:
        tools.sim.library_backend.NotBuiltError: ``real`` asked for but not built.
        ValueError: an unknown kind, or overrides for the virtual backend.
    """
    if kind == "virtual":
        if overrides or want_map:
            raise ValueError("Cartographer overrides and maps need the real backend "
                             "(--cartographer real)")
        if loaded.cartographer.pace > 0.0:
            raise ValueError("a paced run (cartographer.pace > 0) needs the real backend "
                             "(--cartographer real)")
        return VirtualBackend(loaded, truth, odometry)
    if kind == "real":
        from tools.sim.library_backend import RealBackend

        return RealBackend(loaded, truth, odometry, overrides or {}, want_map=want_map)
    raise ValueError(f"unknown cartographer backend {kind!r}: virtual or real")
