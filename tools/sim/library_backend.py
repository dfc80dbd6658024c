"""The real Cartographer as a lockstep backend: wheel odometry and simulated LiDAR in, /tf out.

``RealBackend`` drives the upstream library through ``tools.cartographer`` (built by
``make cartographer``) the way cartographer_ros would on the robot:

* sensors: the wheel odometry of ``tools.sim.world`` (``Odometry.x/y/yaw``, with its
  scale error and slips; the odom frame starts at the start pose) every cycle, the
  simulated LiDAR's scans (``tools.sim.lidar``: ray-cast from the true pose, per-ray
  times) at their own rate, and every LandmarkList the real fusion produced (an empty
  one too, as the companion publishes every cycle);
* options: what the site deploys (``companion.cartographer.options_of``: Cartographer's own
  Lua defaults, the deployment's necessities, the site's profile and its own options, the
  same data ``uwb-carto cartographer-config`` renders to Lua), then the scenario's
  resolved ``[cartographer]`` table mapped onto the pose graph and the motion filter
  (``optimize_every_n_nodes``, ``huber_scale``, chain weights, node distance/angle/time;
  equal to the site's unless the scenario changes them), plus the caller's overrides
  (dotted Lua paths); frozen landmarks load a landmark-only pbstream
  (``companion.ros.pbstream``) of the surveyed anchors before the trajectory starts;
* the pose a ROS user reads: ``map→odom = local_to_global ∘ L(t_s) ∘ O(t_s)⁻¹`` from the
  newest local-SLAM result ``L`` at its scan time ``t_s`` and the odometry ``O`` at that
  time (cartographer_ros with ``provide_odom_frame = false`` and ``published_frame =
  odom``), then ``map→base = map→odom ∘ O(t)``. cartographer_ros also extrapolates the
  local pose to the wall-clock "now" it publishes at; in lockstep now is the scan time,
  so that step is left out;
* frames: Cartographer's map frame is the robot's pose when the trajectory started, and
  that is the frame of ``published_pose``/``map_to_odom`` (the ``Backend`` contract); the
  fusion converts to the site frame with the site's ``[frame.dock]`` as the companion
  does. ``site_from_map`` is the run's true start pose (for the map's quality figures);
  the frozen landmarks are written with the site's dock (``companion.ros.pbstream``), as a
  deployment's ``uwb-carto anchors-pbstream`` would, right or wrong.

Runs are reproducible by default (instant mode): the driver waits until Cartographer's
background work for each piece of data is done before simulated time advances
(``deterministic=True``). With ``[cartographer] pace = X`` (or ``--pace X``) the run is
*paced*: nothing waits for the pose graph, and each cycle's data is fed no earlier than
``X`` times real time after the first (the loop sleeps until then), so the library's
background threads (constraint search, global optimization) run while simulated time
advances and their results reach the published pose as late as this machine makes them,
as on a robot. Paced runs depend on the machine and its load and are not reproducible; a
cycle the loop could not keep up with is fed late (``pace_max_lag_s`` says by how much).

``tools.sim.real_run.run_real(scenario, seed, mode, overrides)`` is the one-call Python
entry point (it lives above ``tools.sim.lockstep``, which this module sits under).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from companion.cartographer import SHIPPED, options_of
from companion.core.odomscale import scale_increment
from shared.errors import UwbCartoError

# Pure pose algebra of the driver's package: importing it needs no built library.
from tools.cartographer.conversion import compose as _compose
from tools.cartographer.conversion import inverse as _inverse
from tools.sim.backend import BackendStats, Kind
from tools.sim.lidar import LidarTrace, simulate_lidar
from tools.sim.pose_graph import Observation
from tools.sim.scenario import LoadedScenario, with_profile
from tools.sim.world import Odometry, Truth

if TYPE_CHECKING:
    from tools.sim.mapquality import OccupancyGrid

Pose2 = tuple[float, float, float]
OptionValue = float | int | bool | str

LIDAR_STREAM = 0x4C494441
"""Mixed into the seed for the LiDAR's noise stream (independent of odometry and radio)."""

OWN_WEIGHTS: dict[str, OptionValue] = {
    k: SHIPPED[k] for k in (
        "POSE_GRAPH.optimization_problem.huber_scale",
        "POSE_GRAPH.constraint_builder.sampling_ratio",
        "POSE_GRAPH.matcher_translation_weight",
        "POSE_GRAPH.optimization_problem.local_slam_pose_translation_weight",
        "POSE_GRAPH.optimization_problem.odometry_translation_weight",
    )
}
"""Cartographer's own values of the pose-graph weights the corridor profile changes."""

PAPER_WEIGHTS: dict[str, float] = {"base": 10.0, "base_turnaround": 15.0, "max": 100.0}
"""The paper's landmark weights (sized for its own pose graph, not for the corridor profile)."""


def _with_cartographer(loaded: LoadedScenario, **changes: Any) -> LoadedScenario:
    c = msgspec.structs.replace(loaded.scenario.cartographer, **changes)
    return msgspec.structs.replace(
        loaded, scenario=msgspec.structs.replace(loaded.scenario, cartographer=c))


def recommended(loaded: LoadedScenario) -> tuple[LoadedScenario, dict[str, OptionValue]]:
    """A scenario whose site deploys the ``corridor`` profile, and no further overrides.

    The profile (``companion.cartographer.CORRIDOR``) is what ``uwb-carto
    cartographer-config`` writes for a corridor site; the landmark weights are the site's.
    The empty overrides are returned for ``RealBackend``'s ``overrides``.
    """
    return with_profile(loaded, "corridor"), {}


def own_weights(loaded: LoadedScenario, overrides: Mapping[str, OptionValue]
                ) -> tuple[LoadedScenario, dict[str, OptionValue]]:
    """``recommended``'s scenario with Cartographer's own pose-graph weights.

    Everything else of the profile (frozen anchors, cadence, submap size...) stays; the
    landmark weights become the paper's (``PAPER_WEIGHTS``), the ones sized for that graph.
    """
    ls = _with_cartographer(
        loaded, chain_translation_weight=float(
            OWN_WEIGHTS["POSE_GRAPH.optimization_problem.local_slam_pose_translation_weight"]))
    fu = ls.site.fusion
    fu = msgspec.structs.replace(fu, weight=msgspec.structs.replace(fu.weight, **PAPER_WEIGHTS))
    ls = msgspec.structs.replace(ls, site=msgspec.structs.replace(ls.site, fusion=fu))
    return ls, {**overrides, **OWN_WEIGHTS}


class NotBuiltError(UwbCartoError):
    """The real Cartographer library or its driver is not built."""


NOT_BUILT = ("the real Cartographer is not built: run `make cartographer` "
             "(or use --cartographer virtual)")


def _api() -> Any:
    try:
        import tools.cartographer as api
    except ImportError as err:
        raise NotBuiltError(f"{NOT_BUILT} ({err})") from err
    try:
        api.require()
    except api.NotBuiltError as err:
        raise NotBuiltError(f"{err} (or use --cartographer virtual)") from err
    return api


def require() -> None:
    """Raise ``NotBuiltError`` unless the real Cartographer can be used."""
    _api()


def upstream_commit() -> str | None:
    """The upstream commit the driver is built from (None when not built)."""
    try:
        return str(_api().UPSTREAM_COMMIT)
    except NotBuiltError:
        return None




def site_from_map(truth: Truth) -> Pose2:
    """The run's site←map transform: the true start pose (where Cartographer's map begins)."""
    return (float(truth.x[0]), float(truth.y[0]), float(truth.yaw[0]))


def scenario_options(loaded: LoadedScenario) -> dict[str, OptionValue]:
    """The scenario's ``[cartographer]`` table as Cartographer option overrides."""
    c = loaded.cartographer
    mf = "TRAJECTORY_BUILDER_2D.motion_filter"
    chain: dict[str, OptionValue] = {}
    op = "POSE_GRAPH.optimization_problem"
    if c.chain_translation_weight is not None:
        chain[f"{op}.local_slam_pose_translation_weight"] = float(c.chain_translation_weight)
        chain[f"{op}.odometry_translation_weight"] = float(c.chain_translation_weight)
    if c.chain_rotation_weight is not None:
        chain[f"{op}.local_slam_pose_rotation_weight"] = float(c.chain_rotation_weight)
        chain[f"{op}.odometry_rotation_weight"] = float(c.chain_rotation_weight)
    return {
        **chain,
        "POSE_GRAPH.optimize_every_n_nodes": int(c.optimize_every_n_nodes),
        "POSE_GRAPH.optimization_problem.huber_scale": float(c.huber_scale),
        f"{mf}.max_distance_meters": float(c.node_distance_m),
        f"{mf}.max_angle_radians": float(c.node_angle_rad),
        f"{mf}.max_time_seconds": float(c.node_time_s),
    }


def write_frozen_pbstream(loaded: LoadedScenario, path: Path) -> Path:
    """The surveyed anchors as a landmark-only pbstream in the map frame the site implies.

    The pbstream writer moves the anchors into the map frame through the site's
    ``[frame.dock]`` (the simulator writes the true start pose there unless the scenario's
    ``site_dock`` makes it wrong on purpose).
    """
    from companion.ros.pbstream import write_site_pbstream

    write_site_pbstream(loaded.site, path)
    return path


class RealBackend:
    """The real Cartographer library in the lockstep loop (see the module docstring).

    Attributes:
        overrides: Every option override given to the library (deployment, scenario,
            caller), for the run's summary.
        site_from_map: The run's site←map transform.
        scans: The simulated LiDAR scans of the run.
        grid: The occupancy grid after ``finish`` (None unless ``want_map``).
    """

    kind: Kind = "real"

    def __init__(self, loaded: LoadedScenario, truth: Truth, odometry: Odometry,
                 overrides: Mapping[str, OptionValue] | None = None, *,
                 want_map: bool = False, scans: LidarTrace | None = None) -> None:
        """Start one trajectory of the real library.

        Args:
            loaded: The scenario (LiDAR, corridor, ``[cartographer]`` settings, anchors).
            truth: The true trajectory (the LiDAR is cast from it).
            odometry: The wheel odometry fed to Cartographer.
            overrides: Cartographer option overrides on top of the deployment's and the
                scenario's (dotted Lua paths).
            want_map: Run the final optimization at ``finish`` and keep the grid.
            scans: Precomputed scans (default: simulated from the truth with the seed's
                LiDAR noise stream).

        Raises:
            NotBuiltError: the library or its driver is not built.
        """
        api = _api()
        self.upstream_commit: str | None = str(api.UPSTREAM_COMMIT)
        self.overrides: dict[str, OptionValue] = {
            **options_of(loaded.site), **scenario_options(loaded), **dict(overrides or {})}
        self.site_from_map = site_from_map(truth)
        self._map_from_site = _inverse(self.site_from_map)
        self.scans = scans if scans is not None else simulate_lidar(
            loaded, truth, np.random.default_rng([loaded.scenario.seed, LIDAR_STREAM]))
        # Odometry in its own frame, starting at identity (the odom frame is the start pose).
        o0 = (float(odometry.x[0]), float(odometry.y[0]), float(odometry.yaw[0]))
        inv0 = _inverse(o0)
        self._odom = [
            _compose(inv0, (float(x), float(y), float(th)))
            for x, y, th in zip(odometry.x, odometry.y, odometry.yaw, strict=True)
        ]
        # The raw odometry; ``_odom`` becomes the relayed one as the run advances.
        self._raw = list(self._odom)
        self._t = truth.t
        self._want_map = want_map
        self.grid: OccupancyGrid | None = None
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        load_state = None
        if loaded.cartographer.frozen_landmarks:
            self._tmp = tempfile.TemporaryDirectory(prefix="uwb-carto-real-")
            load_state = write_frozen_pbstream(loaded, Path(self._tmp.name) / "anchors.pbstream")
        self._api = api
        self.pace = float(loaded.cartographer.pace)
        """Simulated seconds per real second (0: instant, deterministic)."""
        self.pace_max_lag_s = 0.0
        """Paced runs: the most (wall-clock s) a cycle was fed after its scheduled moment."""
        self._wall0: float | None = None
        self._carto = api.RealCartographer(self.overrides, load_state=load_state,
                                           deterministic=self.pace <= 0.0)
        self._scan_i = 0
        self._k = -1
        self._map_to_odom: Pose2 = (0.0, 0.0, 0.0)
        self._final_stats = BackendStats(0, 0, 0)
        self._finished = False
        self._pose: Pose2 = (0.0, 0.0, 0.0)
        self._n_opt = 0
        self._node_l2g: Pose2 = (0.0, 0.0, 0.0)
        self.final_node_poses = np.zeros((0, 4))
        self.node_anchored: list[tuple[float, float, float, float]] = []
        """Per cycle ``(t, x, y, yaw)``, map frame: the pose through the newest optimised node.

        Cartographer publishes ``local_to_global ∘ local``, where ``local_to_global`` comes
        from the trajectory's last optimised *submap*; this is the same local pose through
        the newest node's optimised pose (``global_node ∘ local_node⁻¹``) as of the latest
        optimization. It is causal (what a node-based publisher would have shown then) and
        is what the error budget's "published pose vs optimised node" row scores."""

    def __getstate__(self) -> dict[str, object]:
        """Pickle support: the library handle and the scans are dropped."""
        state = self.__dict__.copy()
        state["_carto"] = None
        state["_api"] = None
        state["_tmp"] = None
        state["scans"] = None
        return state

    def _odom_at(self, t: float) -> Pose2:
        i = int(np.searchsorted(self._t, t - 1e-9))
        i = min(max(i, 0), len(self._odom) - 1)
        return self._odom[i]

    def advance(self, k: int, t: float, odometry_scale: float = 1.0) -> None:
        """Feed cycle ``k``'s odometry and the scans that ended by ``t``; read /tf.

        ``odometry_scale`` (the companion's odometry relay) multiplies the translation of
        this cycle's odometry increment; the relayed odometry is what Cartographer gets and
        what the published pose is composed with.
        """
        c = self._carto
        if self.pace > 0.0:
            self._keep_pace(t)
        if k > 0 and (odometry_scale != 1.0 or self._odom[k - 1] != self._raw[k - 1]):
            self._odom[k] = scale_increment(self._raw[k - 1], self._raw[k], self._odom[k - 1],
                                            odometry_scale)
        self._k = k
        odom = self._odom[k]
        c.add_odometry(t, *odom)
        sc = self.scans
        while self._scan_i < sc.count and sc.t[self._scan_i] <= t + 1e-9:
            ts, pts, offs = sc.scan(self._scan_i)
            if pts.shape[0]:
                if sc.origin != (0.0, 0.0):
                    c.add_scan(ts, pts, offs, origin=sc.origin)
                else:
                    c.add_scan(ts, pts, offs)
            self._scan_i += 1
        local = c.local_pose()
        n_opt = c.num_optimizations
        if n_opt != self._n_opt:
            self._n_opt = n_opt
            self._node_l2g = self._newest_node_l2g()
        if local is not None:
            t_s, pose_l = local
            # map→odom as a robot with its own odometry publishes it: the newest local
            # SLAM pose at its scan time, through the pose graph, minus the odometry then.
            self._map_to_odom = _compose(_compose(c.map_to_odom, pose_l),
                                         _inverse(self._odom_at(t_s)))
        self._pose = _compose(self._map_to_odom, odom)
        if local is not None:
            t_s, pose_l = local
            self.node_anchored.append((t, *_compose(_compose(
                _compose(self._node_l2g, pose_l), _inverse(self._odom_at(t_s))), odom)))
        else:
            self.node_anchored.append((t, *self._pose))

    def _keep_pace(self, t: float) -> None:
        # Cycle data arrive at their scheduled wall-clock moment; the background threads work
        # in the meantime (the GIL is free while this thread sleeps).
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0 = now - t / self.pace
        due = self._wall0 + t / self.pace
        if due > now:
            time.sleep(due - now)
        else:
            self.pace_max_lag_s = max(self.pace_max_lag_s, now - due)

    def _newest_node_l2g(self) -> Pose2:
        # Right after an optimization (deterministic runs) the newest node is in it; in a
        # paced run it may be newer than the optimization, and carries its insertion pose.
        glob = self._carto.node_poses()
        if not len(glob):
            return self._node_l2g
        loc = self._carto.local_node_poses()
        g = (float(glob[-1, 1]), float(glob[-1, 2]), float(glob[-1, 3]))
        lo = (float(loc[-1, 1]), float(loc[-1, 2]), float(loc[-1, 3]))
        return _compose(g, _inverse(lo))

    def published_pose(self) -> Pose2:
        """map→odom ∘ odom→base of this cycle, in Cartographer's map frame."""
        return self._pose

    @property
    def map_to_odom(self) -> Pose2:
        """map→odom (the odom frame in the map frame)."""
        return self._map_to_odom

    @property
    def odom_to_base(self) -> Pose2:
        """This cycle's wheel odometry (odom frame = the start pose)."""
        return self._odom[max(self._k, 0)]

    def add_landmarks(self, t: float, observations: Sequence[Observation]) -> None:
        """One LandmarkList (possibly empty) stamped ``t``."""
        data = self._api.LandmarkObservationData
        self._carto.add_landmarks(t, [
            data(id=ob.landmark, translation=ob.point, rotation=(1.0, 0.0, 0.0, 0.0),
                 translation_weight=ob.weight, rotation_weight=0.0)
            for ob in observations])

    def finish(self) -> None:
        """With ``want_map``: Cartographer's final optimization, then keep the grid.

        ``final_node_poses`` keeps the node poses (map frame) as the run left them,
        before any final optimization.
        """
        self._final_stats = self.stats()
        self.final_node_poses = self._carto.node_poses()
        self._finished = True
        if self._want_map:
            self._carto.run_final_optimization()
            self.grid = self.occupancy_grid()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def occupancy_grid(self, resolution: float = 0.05) -> OccupancyGrid:
        """The grid of all submaps in the map frame."""
        from tools.sim.mapquality import OccupancyGrid

        g = self._carto.occupancy_grid(resolution)
        return OccupancyGrid(np.asarray(g.probability, dtype=float), float(g.resolution),
                             float(g.origin[0]), float(g.origin[1]))

    def stats(self) -> BackendStats:
        """Map updates seen, nodes and landmark observations in the graph."""
        if self._finished or self._carto is None:
            return self._final_stats
        c = self._carto
        return BackendStats(c.num_optimizations, len(c.node_poses()),
                            sum(int(v.observations) for v in c.landmark_nodes().values()))
