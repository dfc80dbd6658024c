"""Simulator scenarios: TOML files decoded into msgspec Structs (unknown keys are errors).

A scenario names the site (a ``site_file`` relative to the scenario, usually
``deploy/site.example.toml``, or an inline ``[site]`` table with the same fields as
``shared.config.SiteConfig``) and adds what only a simulation needs: the robot's
speed profile, the wheel-odometry and scan-matching error models, the UWB radio
model and the virtual Cartographer's settings. Every table forbids unknown
fields, so a typo is an error naming the field and the file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import msgspec
import numpy as np

from companion.cartographer import SHIPPED, options_of, profile_of
from shared.config import DockConfig, FrameConfig, SiteConfig, load_site, replace_fusion
from shared.errors import ConfigError

if TYPE_CHECKING:
    from tools.sim.perturb import TrueWorld
# Re-exported: the scenario's [world] and [lidar] feature tables are defined there.
from tools.sim.worldtable import PERTURBATIONS as PERTURBATIONS
from tools.sim.worldtable import REALISTIC as REALISTIC
from tools.sim.worldtable import LidarFeature as LidarFeature
from tools.sim.worldtable import Pose3Deg as Pose3Deg
from tools.sim.worldtable import WorldTable as WorldTable
from tools.sim.worldtable import resolve_world as resolve_world
from tools.sim.worldtable import world_is_site as world_is_site

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
"""Where the shipped scenarios live."""


class Stop(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A planned stop on one leg.

    Attributes:
        x_m: Along-corridor position of the stop (site x).
        duration_s: How long the robot stands still.
        leg: ``out`` (away from the start) or ``back``.
    """

    x_m: float
    duration_s: float
    leg: Literal["out", "back"] = "out"


class MotionConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The robot's speed profile: out along the corridor, turn around, back.

    Attributes:
        start_x_m: Start (and end) position along the corridor (site x).
        far_x_m: Position of the far turnaround.
        lane_y_m: Lateral position of the path (site y); None = corridor centre.
        start_yaw_deg: Heading at the start (a dock), degrees; the robot turns in place
            to the path's heading before driving off (during ``start_pause_s``, longer
            if the turn needs it). None = the path's heading. The true start pose
            (``true_start``) is Cartographer's map frame.
        weave_amplitude_m: Amplitude of a slow lateral weave (a real robot is never
            perfectly straight).
        weave_period_m: Along-track period of the weave.
        cruise_speed_mps: Cruise speed.
        accel_mps2: Peak acceleration of the (cosine-shaped) speed ramps.
        turn_rate_radps: Peak yaw rate of the in-place turnaround.
        start_pause_s: Standing still before driving off.
        end_pause_s: Standing still after arriving back.
        turnaround_pause_s: Standing still before and after the rotation.
        laps: Number of out-and-back laps.
        one_way: Drive out only: the run ends at ``far_x_m`` (one leg, no turnaround).
        stops: Planned stops.
    """

    start_x_m: float = 0.0
    far_x_m: float = 72.0
    lane_y_m: float | None = None
    start_yaw_deg: float | None = None
    weave_amplitude_m: float = 0.05
    weave_period_m: float = 20.0
    cruise_speed_mps: float = 1.0
    accel_mps2: float = 0.5
    turn_rate_radps: float = 0.6
    start_pause_s: float = 1.0
    end_pause_s: float = 1.0
    turnaround_pause_s: float = 0.5
    laps: int = 1
    one_way: bool = False
    stops: list[Stop] = msgspec.field(default_factory=list)


class OdometryConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Wheel odometry error model.

    Distance increments are ``ds * (1 + scale + slip) + noise``; yaw increments
    ``dyaw * (1 + yaw_scale) + noise``.

    Attributes:
        scale_error: Fixed distance scale error (0.01 = odometry reports 1 % more).
        scale_error_sd: σ of an additional per-run random scale error.
        noise_m_per_sqrt_m: Distance noise, σ per √m travelled.
        yaw_scale_error_sd: σ of the per-run yaw scale error.
        yaw_noise_rad_per_sqrt_m: Yaw noise per √m travelled.
        yaw_noise_rad_per_sqrt_rad: Yaw noise per √rad turned.
        slip_rate_per_100m: Random slip events per 100 m travelled.
        slip_duration_s: Mean duration of a random slip event (exponential).
        slip_fraction_mean: Mean extra distance fraction during a slip (wheel spin > 0).
        slip_fraction_sd: σ of the slip fraction, drawn per event.
        turnaround_slip_probability: Chance of slip at each turnaround.
        turnaround_brake_fraction_mean: Mean slip fraction while braking into a
            turnaround (negative: the wheels lock and the robot slides further than
            the odometry says).
        turnaround_brake_fraction_sd: Its σ, drawn per turnaround.
        turnaround_launch_fraction_mean: Mean slip fraction while accelerating out
            of a turnaround (positive: wheel spin).
        turnaround_launch_fraction_sd: Its σ, drawn per turnaround.
        turnaround_slip_window_m: Distance before (braking) and after (launch) the
            turnaround point over which that slip acts.
    """

    scale_error: float = 0.0
    scale_error_sd: float = 0.01
    noise_m_per_sqrt_m: float = 0.01
    yaw_scale_error_sd: float = 0.01
    yaw_noise_rad_per_sqrt_m: float = 0.002
    yaw_noise_rad_per_sqrt_rad: float = 0.01
    slip_rate_per_100m: float = 0.0
    slip_duration_s: float = 1.5
    slip_fraction_mean: float = 0.2
    slip_fraction_sd: float = 0.1
    turnaround_slip_probability: float = 0.0
    turnaround_brake_fraction_mean: float = 0.0
    turnaround_brake_fraction_sd: float = 0.0
    turnaround_launch_fraction_mean: float = 0.0
    turnaround_launch_fraction_sd: float = 0.0
    turnaround_slip_window_m: float = 3.0


class ScanMatchingConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The corridor-degenerate scan matcher of Cartographer's local SLAM.

    Lateral position and heading are seen against the parallel walls and stay
    bounded; the along-corridor increment is the odometry's, of which only the
    fraction ``along_quality`` of the error is removed (0 = featureless), and of
    which the matcher keeps only the fraction ``along_gain`` away from the end
    walls: scans of parallel walls match best where the submap already has them,
    so the matcher resists along-corridor motion (corridor shortening).

    Attributes:
        along_gain_mean: Mean fraction of along-corridor motion kept in the
            featureless stretch (1 = no shortening).
        along_gain_sd: σ of that fraction, drawn per run.
        across_sigma_m: σ of the lateral error (AR(1) process).
        yaw_sigma_rad: σ of the heading error (AR(1) process).
        correlation_s: Correlation time of the lateral and heading errors.
        along_quality: Fraction of the odometry's along-corridor error the scan
            matcher removes in the featureless stretch.
        along_quality_near_ends: The same within ``end_wall_range_m`` of a corridor
            end, where the end wall is in view.
        end_wall_range_m: Distance from an end wall within which it helps.
        along_noise_m_per_sqrt_m: The scan matcher's own along-corridor noise.
    """

    along_gain_mean: float = 1.0
    along_gain_sd: float = 0.0
    across_sigma_m: float = 0.03
    yaw_sigma_rad: float = 0.005
    correlation_s: float = 2.0
    along_quality: float = 0.0
    along_quality_near_ends: float = 0.5
    end_wall_range_m: float = 6.0
    along_noise_m_per_sqrt_m: float = 0.003


class Outage(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """An anchor that is silent for a while.

    Attributes:
        anchor: Site anchor id.
        start_s: Start, seconds from the episode start.
        end_s: End, seconds from the episode start.
    """

    anchor: str
    start_s: float
    end_s: float


class AnchorRadio(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Per-anchor radio parameters that replace the ``[radio]`` ones for one anchor.

    A real site has one anchor behind a pillar (NLOS far more often, larger bias) and
    one mounted in the open; None keeps the ``[radio]`` value. The constant offset of an
    uncalibrated anchor is ``radio.offsets_m``, its outages ``radio.outages``.

    Attributes:
        los_sigma_m: Line-of-sight noise σ.
        nlos_fraction: Long-run fraction of samples in NLOS.
        nlos_bias_median_m: Median of the per-episode NLOS bias.
        dropout_probability: Chance that the anchor is missing from an update.
    """

    los_sigma_m: float | None = None
    nlos_fraction: float | None = None
    nlos_bias_median_m: float | None = None
    dropout_probability: float | None = None


class RadioConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """UWB two-way-ranging error model (one tag, all anchors in radio range).

    Attributes:
        update_rate_hz: Tag update rate (one ``lec`` line per update).
        los_sigma_m: Line-of-sight noise σ.
        offset_sd_m: σ of the constant per-anchor offset drawn per run.
        offsets_m: Fixed per-anchor offsets (added to the random one).
        nlos_fraction: Long-run fraction of samples in NLOS, per anchor.
        nlos_mean_duration_s: Mean NLOS episode duration (exponential).
        nlos_bias_median_m: Median of the positive per-episode NLOS bias (log-normal).
        nlos_bias_shape: Log-normal shape σ of that bias (heavy tail).
        nlos_sigma_m: Extra noise σ during NLOS.
        dropout_probability: Chance that an anchor is missing from an update.
        spike_probability: Chance that a reported range is a spike.
        spike_min_m: Smallest spike magnitude.
        spike_max_m: Largest spike magnitude (sign random).
        max_range_m: Anchors farther than this are not heard.
        quantum_m: Printed resolution (the ``lec`` shell prints centimetres).
        latency_s: Delay between the measurement and the line's arrival stamp.
        device_ids: Id the tag prints per site anchor (default: the site's
            ``device_id`` or ``id``). DWM1001 ids are 1-16 hex digits.
        outages: Anchor outage windows.
        anchors: Per-anchor parameters by site anchor id (``AnchorRadio``).
    """

    update_rate_hz: float = 10.0
    los_sigma_m: float = 0.05
    offset_sd_m: float = 0.03
    offsets_m: dict[str, float] = msgspec.field(default_factory=dict)
    nlos_fraction: float = 0.05
    nlos_mean_duration_s: float = 2.0
    nlos_bias_median_m: float = 0.3
    nlos_bias_shape: float = 0.6
    nlos_sigma_m: float = 0.15
    dropout_probability: float = 0.02
    spike_probability: float = 0.003
    spike_min_m: float = 1.0
    spike_max_m: float = 8.0
    max_range_m: float = 60.0
    quantum_m: float = 0.01
    latency_s: float = 0.0
    device_ids: dict[str, str] = msgspec.field(default_factory=dict)
    outages: list[Outage] = msgspec.field(default_factory=list)
    anchors: dict[str, AnchorRadio] = msgspec.field(default_factory=dict)

    def for_anchor(self, anchor_id: str) -> RadioConfig:
        """This model with ``anchor_id``'s own parameters (``anchors``) applied."""
        own = self.anchors.get(anchor_id)
        if own is None:
            return self
        changes = {
            f: getattr(own, f) for f in own.__struct_fields__ if getattr(own, f) is not None
        }
        return msgspec.structs.replace(self, **changes) if changes else self


class CartographerConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The pose graph a run uses, resolved (``CartographerTable`` + the site's profile).

    Attributes:
        node_distance_m: Motion filter: a node after this much travel.
        node_angle_rad: Motion filter: a node after this much rotation.
        node_time_s: Motion filter: a node after this much time.
        optimize_every_n_nodes: Global optimization cadence (Cartographer default 90).
        huber_scale: Huber loss scale of landmark residuals (Cartographer default 10).
        frozen_landmarks: Landmarks fixed at the surveyed anchor positions instead of
            free variables initialised from their first observation.
        between_sigma_along_m: σ per node of the consecutive-node constraint along
            the robot's heading (the degenerate direction).
        between_sigma_across_m: Its σ across the heading.
        between_sigma_yaw_rad: Its σ in heading.
        extra_iterations: Additional ISAM2 iterations after each optimization's update.
        optimization_delay_s: Sim time between the node that triggers an
            optimization and the moment its map→odom is published.
        chain_translation_weight: When set, Cartographer's
            ``POSE_GRAPH.optimization_problem.local_slam_pose_translation_weight`` and
            ``odometry_translation_weight`` (both this value; the real backend passes them
            on): the virtual chain becomes the two isotropic constraints they make,
            σ = 1/(√2·w) per node, instead of the ``between_sigma_*`` model.
        chain_rotation_weight: The same for the two rotation weights (with
            ``chain_translation_weight``; None = Cartographer's 1e5).
        pace: Real backend only. 0 (default): instant, each datum waits until the pose
            graph is idle (reproducible). X > 0: paced, simulated time advances at X times
            real time while the library's background threads run, so optimizations land
            as late as the machine makes them (as on a robot; not reproducible).
    """

    node_distance_m: float = 0.2
    node_angle_rad: float = math.radians(1.0)
    node_time_s: float = 5.0
    optimize_every_n_nodes: int = 90
    huber_scale: float = 10.0
    frozen_landmarks: bool = False
    between_sigma_along_m: float = 0.05
    between_sigma_across_m: float = 0.001
    between_sigma_yaw_rad: float = 0.0003
    extra_iterations: int = 2
    optimization_delay_s: float = 0.0
    chain_translation_weight: float | None = None
    chain_rotation_weight: float | None = None
    pace: float = 0.0


class CartographerTable(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A scenario's ``[cartographer]`` table: what it changes from the site's Cartographer.

    The pose-graph fields left out (None) come from the Cartographer configuration the
    site deploys (``companion.cartographer``: its profile and ``[cartographer] options``),
    so a scenario runs what a deployment of its site runs; a field given here overrides it
    (sweeps, ablations). ``resolve_cartographer`` gives the resolved ``CartographerConfig``,
    whose docstring describes each field; the ``between_sigma_*``, ``extra_iterations``
    and ``optimization_delay_s`` fields belong to the virtual model only, ``pace`` to the
    real backend only.
    """

    node_distance_m: float | None = None
    node_angle_rad: float | None = None
    node_time_s: float | None = None
    optimize_every_n_nodes: int | None = None
    huber_scale: float | None = None
    frozen_landmarks: bool | None = None
    between_sigma_along_m: float = 0.05
    between_sigma_across_m: float = 0.001
    between_sigma_yaw_rad: float = 0.0003
    extra_iterations: int = 2
    optimization_delay_s: float = 0.0
    chain_translation_weight: float | None = None
    chain_rotation_weight: float | None = None
    pace: float = 0.0


_OP = "POSE_GRAPH.optimization_problem"
_MF = "TRAJECTORY_BUILDER_2D.motion_filter"


def resolve_cartographer(table: CartographerTable, site: SiteConfig) -> CartographerConfig:
    """The pose graph of a run: the table's fields where given, else the site's deployment.

    The chain weights stay None (the virtual model's ``between_sigma_*`` chain) unless the
    table or the site's options set ``local_slam_pose_translation_weight``.
    """
    deployed = options_of(site)
    opts = {**SHIPPED, **deployed}

    def chain(given: float | None, key: str) -> float | None:
        if given is not None:
            return given
        v = deployed.get(key)
        return None if v is None else float(v)

    t = table
    return CartographerConfig(
        node_distance_m=(t.node_distance_m if t.node_distance_m is not None
                         else float(opts[f"{_MF}.max_distance_meters"])),
        node_angle_rad=(t.node_angle_rad if t.node_angle_rad is not None
                        else float(opts[f"{_MF}.max_angle_radians"])),
        node_time_s=(t.node_time_s if t.node_time_s is not None
                     else float(opts[f"{_MF}.max_time_seconds"])),
        optimize_every_n_nodes=(t.optimize_every_n_nodes if t.optimize_every_n_nodes is not None
                                else int(opts["POSE_GRAPH.optimize_every_n_nodes"])),
        huber_scale=(t.huber_scale if t.huber_scale is not None
                     else float(opts[f"{_OP}.huber_scale"])),
        frozen_landmarks=(t.frozen_landmarks if t.frozen_landmarks is not None
                          else profile_of(site).frozen_landmarks),
        between_sigma_along_m=t.between_sigma_along_m,
        between_sigma_across_m=t.between_sigma_across_m,
        between_sigma_yaw_rad=t.between_sigma_yaw_rad,
        extra_iterations=t.extra_iterations,
        optimization_delay_s=t.optimization_delay_s,
        chain_translation_weight=chain(t.chain_translation_weight,
                                       f"{_OP}.local_slam_pose_translation_weight"),
        chain_rotation_weight=chain(t.chain_rotation_weight,
                                    f"{_OP}.local_slam_pose_rotation_weight"),
        pace=t.pace,
    )


class LidarConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The simulated 2D LiDAR (``tools.sim.lidar``) that drives the real Cartographer.

    The scan is ray-cast from the true pose at each ray's own time (a rotating
    scanner sweeps while the robot moves), so Cartographer must unwarp it like a
    real one. Rays that hit nothing within ``max_range_m`` return nothing, as
    cartographer_ros drops out-of-range LaserScan readings.

    Attributes:
        rate_hz: Scans per second (one revolution per scan).
        angular_resolution_deg: Angle between consecutive rays.
        fov_deg: Field of view, centred on the robot's heading (360 = all around).
        min_range_m: Readings closer than this are dropped.
        max_range_m: Readings beyond this are dropped (no return).
        range_sigma_m: Gaussian range noise σ.
        dropout_probability: Chance that a single ray returns nothing.
        end_margin_m: The end walls stand this far beyond the corridor's ends
            (the path runs to the very ends of the corridor).
        features: Door recesses, pillars and cabinets on the walls.
    """

    rate_hz: float = 10.0
    angular_resolution_deg: float = 1.0
    fov_deg: float = 360.0
    min_range_m: float = 0.15
    max_range_m: float = 12.0
    range_sigma_m: float = 0.02
    dropout_probability: float = 0.0
    end_margin_m: float = 1.0
    features: list[LidarFeature] = msgspec.field(default_factory=list)


def _check_world(s: Scenario, site: SiteConfig) -> None:
    w = resolve_world(s.world)
    ids = {a.id for a in site.anchors}
    for name in REALISTIC:
        value = getattr(w, name)
        if name in ("people", "open_doors"):
            if not 0 <= value <= 50:
                raise ConfigError(f"world.{name} must be an integer in [0, 50], got {value}")
            continue
        if not math.isfinite(value):
            raise ConfigError(f"world.{name} must be finite, got {value}")
        if name in ("lidar_dropout", "glass_fraction"):
            if not 0.0 <= value < 1.0:
                raise ConfigError(f"world.{name} must be in [0, 1), got {value}")
        elif name in ("anchor_survey_sigma_m", "dock_error_m", "lidar_mount_error_m") and (
                value < 0.0):
            raise ConfigError(f"world.{name} must be >= 0, got {value}")
    limits = {"corridor_rotation_deg": 10.0, "bend_deg": 30.0, "dock_error_deg": 45.0,
              "lidar_mount_error_deg": 45.0, "odometry_scale_drift_per_100m": 0.5,
              "odometry_turn_asymmetry": 0.1, "anchor_survey_sigma_m": 2.0,
              "dock_error_m": 2.0, "lidar_mount_error_m": 0.5}
    for name, limit in limits.items():
        if abs(getattr(w, name)) > limit:
            raise ConfigError(f"world.{name} must be within ±{limit:g}, got {getattr(w, name)}")
    width = site.corridor.width_m
    for name in ("wall_offset_m", "width_error_m"):
        if abs(getattr(w, name)) >= width / 2.0:
            raise ConfigError(f"world.{name} must be less than half the corridor width "
                              f"({width / 2.0:g} m), got {getattr(w, name)}")
    for name in ("lidar_dropout_run_rays", "glass_panel_m", "people_speed_mps",
                 "people_radius_m", "door_width_m", "room_depth_m", "room_width_m",
                 "odometry_track_width_m"):
        value = getattr(w, name)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"world.{name} must be > 0, got {value}")
    if w.door_width_m >= w.room_width_m:
        raise ConfigError("world.door_width_m must be < world.room_width_m")
    x0, length = site.corridor.origin_m, site.corridor.length_m
    if w.bend_at_m is not None and not x0 < w.bend_at_m < x0 + length:
        raise ConfigError(f"world.bend_at_m must lie inside the corridor ({x0:g}, "
                          f"{x0 + length:g}) m, got {w.bend_at_m}")
    for aid, off in w.anchor_offsets_m.items():
        if aid not in ids:
            raise ConfigError(f"world.anchor_offsets_m names unknown anchor {aid!r}")
        if not all(math.isfinite(v) and abs(v) <= 5.0 for v in off):
            raise ConfigError(f"world.anchor_offsets_m.{aid} must be finite and within ±5 m")
    if w.lidar_pose is not None:
        lx, ly, lyaw = w.lidar_pose
        if not (all(math.isfinite(v) for v in w.lidar_pose) and abs(lx) <= 10.0
                and abs(ly) <= 10.0 and abs(lyaw) <= 360.0):
            raise ConfigError("world.lidar_pose must be [x_m, y_m, yaw_deg] within ±10 m, "
                              f"±360°, got {list(w.lidar_pose)}")


class SmootherConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The non-causal reference smoother.

    Attributes:
        enabled: Run it (and report it in the summary).
        range_kernel: Robust kernel of the range factors.
        kernel_k: Its scale, in σ of the LOS noise.
        known_offsets: Subtract the true per-anchor offsets (part of the true model).
    """

    enabled: bool = True
    range_kernel: Literal["huber", "cauchy", "tukey"] = "cauchy"
    kernel_k: float = 2.0
    known_offsets: bool = True


class Scenario(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One simulated run: the site plus every error model.

    Attributes:
        name: Scenario name.
        description: What this scenario stresses.
        seed: Default random seed (the CLI can override it).
        duration_s: Stop after this much sim time; 0 = when the profile ends.
        pose_rate_hz: Cartographer pose rate (the fusion cycle rate).
        site_file: Site TOML, relative to the scenario file.
        site: Inline site (same fields as ``shared.config.SiteConfig``).
        motion: Speed profile.
        odometry: Wheel-odometry error model.
        scan_matching: Local-SLAM scan-matching model.
        radio: UWB radio model.
        cartographer: Virtual Cartographer settings.
        lidar: The simulated 2D LiDAR (used with the real Cartographer).
        smoother: Reference smoother settings.
        site_dock: The start pose the site file claims, when it should be wrong (to
            test the start-pose check, or the old "map frame = site frame" assumption
            with ``x_m = y_m = yaw_deg = 0``). None (default): the simulator writes the
            true start pose (``true_start``) into the site's ``[frame.dock]``, whatever
            the site file says, because the scenario decides where the robot starts
            (off by ``world.dock_error_m``/``dock_error_deg`` when the world says so).
        world: What the truth does that the site file does not say (``WorldTable``);
            absent: the world is the site.
    """

    name: str
    description: str
    seed: int = 0
    duration_s: float = 0.0
    pose_rate_hz: float = 20.0
    site_file: str | None = None
    site: SiteConfig | None = None
    motion: MotionConfig = msgspec.field(default_factory=MotionConfig)
    odometry: OdometryConfig = msgspec.field(default_factory=OdometryConfig)
    scan_matching: ScanMatchingConfig = msgspec.field(default_factory=ScanMatchingConfig)
    radio: RadioConfig = msgspec.field(default_factory=RadioConfig)
    cartographer: CartographerTable = msgspec.field(default_factory=CartographerTable)
    lidar: LidarConfig = msgspec.field(default_factory=LidarConfig)
    smoother: SmootherConfig = msgspec.field(default_factory=SmootherConfig)
    site_dock: DockConfig | None = None
    world: WorldTable = msgspec.field(default_factory=WorldTable)


class LoadedScenario(msgspec.Struct, frozen=True):
    """A scenario with its site resolved.

    Attributes:
        scenario: The decoded scenario.
        site: The site it runs on (with the device ids the virtual tag prints).
        source: Where it came from (for messages).
        declared_dock: The start pose the site file itself gives (None: none), before
            the simulator wrote the true (or ``site_dock``) one into ``site``.
    """

    scenario: Scenario
    site: SiteConfig
    source: str
    declared_dock: DockConfig | None = None

    @property
    def cartographer(self) -> CartographerConfig:
        """The run's pose graph: the scenario's ``[cartographer]`` on the site's deployment."""
        return resolve_cartographer(self.scenario.cartographer, self.site)


def _check(s: Scenario, site: SiteConfig) -> None:
    ids = {a.id for a in site.anchors}
    m, o, r = s.motion, s.odometry, s.radio
    c = resolve_cartographer(s.cartographer, site)
    positive = {
        "pose_rate_hz": s.pose_rate_hz,
        "motion.cruise_speed_mps": m.cruise_speed_mps,
        "motion.accel_mps2": m.accel_mps2,
        "motion.turn_rate_radps": m.turn_rate_radps,
        "motion.weave_period_m": m.weave_period_m,
        "radio.update_rate_hz": r.update_rate_hz,
        "radio.los_sigma_m": r.los_sigma_m,
        "radio.nlos_mean_duration_s": r.nlos_mean_duration_s,
        "radio.max_range_m": r.max_range_m,
        "radio.quantum_m": r.quantum_m,
        "odometry.slip_duration_s": o.slip_duration_s,
        "cartographer.node_distance_m": c.node_distance_m,
        "cartographer.huber_scale": c.huber_scale,
        "cartographer.between_sigma_along_m": c.between_sigma_along_m,
        "cartographer.between_sigma_across_m": c.between_sigma_across_m,
        "cartographer.between_sigma_yaw_rad": c.between_sigma_yaw_rad,
        "cartographer.chain_translation_weight": c.chain_translation_weight or 1.0,
        "cartographer.chain_rotation_weight": c.chain_rotation_weight or 1.0,
        "lidar.rate_hz": s.lidar.rate_hz,
        "lidar.angular_resolution_deg": s.lidar.angular_resolution_deg,
        "lidar.fov_deg": s.lidar.fov_deg,
        "lidar.max_range_m": s.lidar.max_range_m,
    }
    for name, value in positive.items():
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{name} must be > 0, got {value}")
    probabilities = {
        "radio.nlos_fraction": r.nlos_fraction,
        "radio.dropout_probability": r.dropout_probability,
        "radio.spike_probability": r.spike_probability,
        "odometry.turnaround_slip_probability": o.turnaround_slip_probability,
        "scan_matching.along_quality": s.scan_matching.along_quality,
        "scan_matching.along_quality_near_ends": s.scan_matching.along_quality_near_ends,
        "lidar.dropout_probability": s.lidar.dropout_probability,
    }
    for name, value in probabilities.items():
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"{name} must be in [0, 1], got {value}")
    if r.nlos_fraction >= 1.0:
        raise ConfigError("radio.nlos_fraction must be < 1")
    if site.corridor.axis != "x":
        raise ConfigError("the simulator drives along site x: the site's corridor.axis must be 'x'")
    if m.far_x_m <= m.start_x_m:
        raise ConfigError("motion.far_x_m must be > motion.start_x_m")
    if m.laps < 1:
        raise ConfigError("motion.laps must be >= 1")
    if m.one_way and m.laps != 1:
        raise ConfigError("motion.one_way needs motion.laps = 1")
    if c.optimize_every_n_nodes < 1:
        raise ConfigError("cartographer.optimize_every_n_nodes must be >= 1")
    if not (math.isfinite(c.pace) and c.pace >= 0.0):
        raise ConfigError(f"cartographer.pace must be >= 0 (0 = instant), got {c.pace}")
    if r.spike_max_m < r.spike_min_m:
        raise ConfigError("radio.spike_max_m must be >= radio.spike_min_m")
    for i, st in enumerate(m.stops):
        if not m.start_x_m < st.x_m < m.far_x_m:
            raise ConfigError(f"motion.stops[{i}].x_m must lie between start_x_m and far_x_m")
        if st.duration_s < 0:
            raise ConfigError(f"motion.stops[{i}].duration_s must be >= 0")
    for aid in r.anchors:
        if aid not in ids:
            raise ConfigError(f"radio.anchors names unknown anchor {aid!r}")
        ra = r.for_anchor(aid)
        for name, value in (("los_sigma_m", ra.los_sigma_m),
                            ("nlos_bias_median_m", ra.nlos_bias_median_m)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"radio.anchors.{aid}.{name} must be > 0, got {value}")
        for name, value in (("nlos_fraction", ra.nlos_fraction),
                            ("dropout_probability", ra.dropout_probability)):
            if not 0.0 <= value < 1.0:
                raise ConfigError(f"radio.anchors.{aid}.{name} must be in [0, 1), got {value}")
    _check_lidar(s, site)
    _check_world(s, site)
    for table, keys in (("radio.offsets_m", r.offsets_m), ("radio.device_ids", r.device_ids)):
        for k in keys:
            if k not in ids:
                raise ConfigError(f"{table} names unknown anchor {k!r}")
    for i, out in enumerate(r.outages):
        if out.anchor not in ids:
            raise ConfigError(f"radio.outages[{i}].anchor names unknown anchor {out.anchor!r}")
        if not out.start_s < out.end_s:
            raise ConfigError(f"radio.outages[{i}]: start_s must be < end_s")


def _check_lidar(s: Scenario, site: SiteConfig) -> None:
    li = s.lidar
    if li.fov_deg > 360.0:
        raise ConfigError(f"lidar.fov_deg must be <= 360, got {li.fov_deg}")
    for name, value in (("lidar.min_range_m", li.min_range_m),
                        ("lidar.range_sigma_m", li.range_sigma_m),
                        ("lidar.end_margin_m", li.end_margin_m)):
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"{name} must be >= 0, got {value}")
    if li.min_range_m >= li.max_range_m:
        raise ConfigError("lidar.min_range_m must be < lidar.max_range_m")
    corridor = site.corridor
    x0, x1, width = corridor.origin_m, corridor.origin_m + corridor.length_m, corridor.width_m
    spans: dict[str, list[tuple[float, float, int]]] = {"left": [], "right": []}
    for i, f in enumerate(li.features):
        where = f"lidar.features[{i}]"
        if not (f.width_m > 0 and f.depth_m > 0):
            raise ConfigError(f"{where}: width_m and depth_m must be > 0")
        a, b = f.x_m - f.width_m / 2.0, f.x_m + f.width_m / 2.0
        if not (x0 <= a and b <= x1):
            raise ConfigError(f"{where}: x_m ± width_m/2 must lie within the corridor "
                              f"[{x0:g}, {x1:g}] m")
        if f.kind != "recess" and f.depth_m >= width / 2.0:
            raise ConfigError(f"{where}: a {f.kind} must protrude less than half the corridor "
                              f"width ({width / 2.0:g} m)")
        for a2, b2, j in spans[f.side]:
            if a < b2 and a2 < b:
                raise ConfigError(f"{where} overlaps lidar.features[{j}] on the {f.side} wall")
        spans[f.side].append((a, b, i))


def scenario_world(s: Scenario, site: SiteConfig) -> TrueWorld:
    """The true world of a decoded scenario on its site, with the scenario's seed."""
    from tools.sim.perturb import draw_world

    return draw_world(s.world, site, s.seed, s.lidar.features)


def true_world(loaded: LoadedScenario) -> TrueWorld:
    """The true world of a loaded scenario (its seed, site and LiDAR features)."""
    return scenario_world(loaded.scenario, loaded.site)


def true_start(s: Scenario, site: SiteConfig) -> DockConfig:
    """Where the simulated robot really starts: its dock, Cartographer's map frame.

    Position ``(motion.start_x_m, lane)`` (the weave is 0 there), heading
    ``motion.start_yaw_deg`` or the path's heading (the weave's slope at the start); in a
    ``[world]`` whose corridor stands elsewhere, that pose where the corridor really is.
    """
    m = s.motion
    lane = m.lane_y_m if m.lane_y_m is not None else site.corridor.width_m / 2.0
    if m.start_yaw_deg is not None:
        yaw_deg = m.start_yaw_deg
    else:
        slope = m.weave_amplitude_m * 2.0 * math.pi / m.weave_period_m
        yaw_deg = math.degrees(math.atan2(slope, 1.0))
    if world_is_site(s.world):
        return DockConfig(x_m=m.start_x_m, y_m=lane, yaw_deg=yaw_deg)
    w = scenario_world(s, site)
    if not w.warps:
        return DockConfig(x_m=m.start_x_m, y_m=lane, yaw_deg=yaw_deg)
    x, y, yaw = w.warp_path(*(np.array([v]) for v in (m.start_x_m, lane,
                                                      math.radians(yaw_deg))))
    return DockConfig(x_m=float(x[0]), y_m=float(y[0]), yaw_deg=math.degrees(float(yaw[0])))


def claimed_dock(s: Scenario, site: SiteConfig) -> DockConfig:
    """The start pose the simulator writes into the site's ``[frame.dock]``.

    ``site_dock`` when the scenario gives one, else the true start (``true_start``), off by
    the world's dock error (``world.dock_error_m``/``dock_error_deg``, drawn per seed).
    """
    if s.site_dock is not None:
        return s.site_dock
    start = true_start(s, site)
    if world_is_site(s.world):
        return start
    dx, dy, dyaw = scenario_world(s, site).dock_error
    if not (dx or dy or dyaw):
        return start
    yaw = math.degrees(math.remainder(math.radians(start.yaw_deg) + dyaw, 2.0 * math.pi))
    return DockConfig(x_m=start.x_m + dx, y_m=start.y_m + dy, yaw_deg=yaw)


def _world_site(s: Scenario, site: SiteConfig) -> SiteConfig:
    # What the world writes into the site the companion gets: the dock it claims, and the
    # LiDAR mount the robot's description gives.
    frame = FrameConfig(name=site.frame.name, dock=claimed_dock(s, site))
    site = msgspec.structs.replace(site, frame=frame)
    if s.world.lidar_pose is not None:
        robot = msgspec.structs.replace(site.robot, lidar_pose=tuple(s.world.lidar_pose))
        site = msgspec.structs.replace(site, robot=robot)
    return site


def _resolve_site(
    s: Scenario, base: Path | None, source: str
) -> tuple[SiteConfig, DockConfig | None]:
    if (s.site is None) == (s.site_file is None):
        raise ConfigError(f"{source}: give exactly one of site_file and [site]")
    if s.site is not None:
        site = s.site  # decoded as a SiteConfig: every rule of shared.config already ran
    else:
        assert s.site_file is not None
        path = Path(s.site_file)
        if not path.is_absolute():
            path = (base or Path.cwd()) / path
        site = load_site(path)
    # The virtual tag prints each anchor's device id; make the site map it back.
    anchors = []
    for a in site.anchors:
        dev = s.radio.device_ids.get(a.id)
        anchors.append(msgspec.structs.replace(a, device_id=dev) if dev else a)
    # The site's start pose: the true one unless the scenario (or its world) makes the
    # site file wrong.
    declared = site.frame.dock
    return _world_site(s, msgspec.structs.replace(site, anchors=anchors)), declared


def parse_scenario(text: str | bytes, source: str = "<scenario>", base: Path | None = None) -> (
    LoadedScenario
):
    """Decode and validate a scenario from TOML text.

    Args:
        text: TOML document.
        source: Name used in error messages (usually the file path).
        base: Directory ``site_file`` is relative to.

    Raises:
        ConfigError: naming the file and the offending field.
    """
    try:
        s = msgspec.toml.decode(text, type=Scenario)
    except msgspec.ValidationError as err:
        raise ConfigError(f"{source}: {err}") from err
    except msgspec.DecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from err
    return check_scenario(s, source, base)


def check_scenario(s: Scenario, source: str = "<scenario>", base: Path | None = None) -> (
    LoadedScenario
):
    """Resolve the site of a decoded (or generated) scenario and validate both.

    Raises:
        ConfigError: naming the source and the offending field.
    """
    site, declared = _resolve_site(s, base, source)
    try:
        _check(s, site)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from err
    return LoadedScenario(s, site, source, declared)


def load_scenario(path: str | Path) -> LoadedScenario:
    """Read a scenario file; a bare name (``paper-corridor``) means a shipped scenario.

    Raises:
        ConfigError: missing file, bad TOML, unknown field or failed validation.
    """
    p = Path(path)
    if not p.exists() and not p.suffix:
        p = SCENARIO_DIR / f"{p.name}.toml"
    try:
        data = p.read_bytes()
    except OSError as err:
        raise ConfigError(f"{p}: cannot read scenario: {err.strerror}") from err
    return parse_scenario(data, str(p), p.resolve().parent)


def with_profile(loaded: LoadedScenario, profile: Literal["auto", "corridor", "defaults"]
                 ) -> LoadedScenario:
    """A copy whose site deploys another Cartographer profile (its own options kept)."""
    site = loaded.site
    carto = msgspec.structs.replace(site.cartographer, profile=profile)
    return msgspec.structs.replace(
        loaded, site=msgspec.structs.replace(site, cartographer=carto))


def with_overrides(
    loaded: LoadedScenario,
    *,
    seed: int | None = None,
    frozen: bool | None = None,
    optimize_every: int | None = None,
    pace: float | None = None,
) -> LoadedScenario:
    """A copy with the seed, landmark freezing, optimization cadence or pace replaced.

    Raises:
        ConfigError: ``optimize_every`` < 1 or a negative ``pace``.
    """
    s = loaded.scenario
    carto = s.cartographer
    if pace is not None:
        if not (math.isfinite(pace) and pace >= 0.0):
            raise ConfigError(f"pace must be >= 0 (0 = instant), got {pace}")
        carto = msgspec.structs.replace(carto, pace=float(pace))
    if frozen is not None:
        carto = msgspec.structs.replace(carto, frozen_landmarks=frozen)
    if optimize_every is not None:
        if optimize_every < 1:
            raise ConfigError("optimize_every must be >= 1")
        carto = msgspec.structs.replace(carto, optimize_every_n_nodes=optimize_every)
    new_seed = s.seed if seed is None else seed
    s = msgspec.structs.replace(s, cartographer=carto, seed=new_seed)
    if new_seed != loaded.scenario.seed and not world_is_site(s.world):
        # The world's draws (dock error, signs) follow the seed: so does the site's dock.
        return msgspec.structs.replace(loaded, scenario=s, site=_world_site(s, loaded.site))
    return msgspec.structs.replace(loaded, scenario=s)


def with_world(loaded: LoadedScenario, **fields: Any) -> LoadedScenario:
    """A copy whose ``[world]`` table has these fields replaced, validated like the file.

    ``with_world(ls, realistic=True)`` puts every perturbation at its realistic magnitude;
    ``with_world(ls, bend_deg=2 * REALISTIC["bend_deg"])`` one alone at twice it (fields
    given explicitly win over ``realistic``). The site's dock and LiDAR mount follow.

    Raises:
        ConfigError: an unknown field or a bad value, naming ``world.<field>``.
    """
    if not fields:
        return loaded
    s = loaded.scenario
    data = {**msgspec.structs.asdict(s.world), **fields}
    try:
        table = msgspec.convert(data, WorldTable)
    except msgspec.ValidationError as err:
        raise ConfigError(f"{loaded.source}: world: {err}") from err
    s = msgspec.structs.replace(s, world=table)
    site = _world_site(s, loaded.site)
    try:
        _check_world(s, site)
    except ConfigError as err:
        raise ConfigError(f"{loaded.source}: {err}") from err
    return msgspec.structs.replace(loaded, scenario=s, site=site)


def with_fusion(loaded: LoadedScenario, fields: Sequence[tuple[str, Any]]) -> LoadedScenario:
    """``loaded`` with these ``FusionConfig`` fields replaced (validated like a site file).

    ``fields`` as ``shared.config.replace_fusion`` takes them (``side.source``, ``anchors``).

    Raises:
        ConfigError: an unknown or moved field, or a value the fusion cannot work with.
    """
    if not fields:
        return loaded
    fu = replace_fusion(loaded.site.fusion, dict(fields), "--fusion")
    return msgspec.structs.replace(loaded, site=msgspec.structs.replace(loaded.site, fusion=fu))
