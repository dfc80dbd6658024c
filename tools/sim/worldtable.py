"""A scenario's ``[world]`` table and ``[lidar]`` wall features: what the truth adds to the site.

Kept apart from ``tools.sim.scenario`` (which re-exports every name) so that
``tools.sim.perturb``, which draws the true world from these tables, and the scenario
loader, which asks it for the true start pose, do not import each other.
"""

from __future__ import annotations

from typing import Any, Literal

import msgspec

__all__ = ["PERTURBATIONS", "REALISTIC", "LidarFeature", "Pose3Deg", "WorldTable",
           "resolve_world", "world_is_site"]


class LidarFeature(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A sparse structure the simulated LiDAR sees on a corridor wall.

    Attributes:
        kind: ``recess`` (a door recess: an opening in the wall with a box behind
            it), ``pillar`` or ``cabinet`` (a box standing against the wall and
            protruding into the corridor; a pillar is a short one, a cabinet a long one).
        x_m: Along-corridor centre of the feature (site x).
        side: Wall it is on: ``left`` (y = corridor width, left of +x) or ``right`` (y = 0).
        width_m: Its extent along the corridor.
        depth_m: How far a recess goes into the wall, or a box protrudes into the corridor.
    """

    kind: Literal["recess", "pillar", "cabinet"]
    x_m: float
    side: Literal["left", "right"] = "left"
    width_m: float = 1.0
    depth_m: float = 0.3


Pose3Deg = tuple[float, float, float]
"""``(x_m, y_m, yaw_deg)``: a planar pose as the site file writes one."""


class WorldTable(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A scenario's ``[world]`` table: what the truth does that the site file does not say.

    The companion is always given the site file; the simulated truth follows this table:
    the anchors stand where the survey missed them, the walls the LiDAR sees are off,
    rotated or bent, the dock is not where the site says, the LiDAR is not mounted where
    the robot's description says, rays drop out, glass lets rays through, people walk,
    doors stand open, and the wheel odometry's scale drifts and depends on the turning
    direction. Every magnitude left out (None) is 0, i.e. the world is the site, unless
    ``realistic`` is true: then it takes its realistic magnitude (``REALISTIC``; sources in
    ``tools/sim/scenarios/README.md``). Draws come from the scenario seed, one stream per
    field (``tools.sim.perturb``), so each perturbation is the same whatever the others do.

    Signed quantities (offsets, angles, drifts) are magnitudes whose sign is drawn per
    seed while ``random_signs`` is true (the default), and taken as written otherwise.

    Attributes:
        realistic: Fill every magnitude left out with its realistic value.
        random_signs: Draw the sign of each signed magnitude from the seed.
        anchor_survey_sigma_m: σ of each anchor's survey error in x and y (z: half of it),
            drawn per anchor: the true anchor = the surveyed one + the error.
        anchor_offsets_m: Fixed per-anchor survey errors ``[dx, dy, dz]`` (true minus
            surveyed, m) by site anchor id, added to the drawn ones.
        wall_offset_m: Both side walls (and the robot's lane along them) stand this far
            across from where ``[corridor]`` says.
        width_error_m: The left wall (y = width) stands this much farther out.
        corridor_rotation_deg: The corridor (walls and path) is rotated this much against
            the site's x axis, about the centre of its start end.
        bend_deg: The corridor is two straight pieces at this angle: beyond ``bend_at_m``
            the walls (and the path, over a smooth 2 m) turn by it.
        bend_at_m: Where the bend is (site x); None: drawn in the middle third.
        dock_error_m: The dock the site file gives is this far from the true start
            (direction drawn per seed).
        dock_error_deg: And this much off in heading.
        lidar_pose: The LiDAR's mount ``[x_m, y_m, yaw_deg]`` in the tracking frame: written
            into the site's ``robot.lidar_pose`` (what the robot's description says) and
            the true mount up to the errors below. None: the site's own.
        lidar_mount_error_m: The true mount is this far from the told one (direction drawn).
        lidar_mount_error_deg: And turned this much.
        lidar_dropout: Fraction of rays lost in runs (dark or specular surfaces), on top
            of ``lidar.dropout_probability``.
        lidar_dropout_run_rays: Mean length of a dropout run (rays).
        glass_fraction: Fraction of the side walls' length that is glass (rays pass).
        glass_panel_m: Length of one glass panel.
        people: People walking up and down the corridor (moving obstacles).
        people_speed_mps: Their mean walking speed (±15 % per person).
        people_radius_m: A person as the LiDAR's scan plane cuts them (a disc).
        open_doors: Doorways that open into rooms the LiDAR sees into.
        door_width_m: Width of an open doorway.
        room_depth_m: Depth of the room behind it.
        room_width_m: Width of that room along the corridor.
        odometry_scale_drift_per_100m: The odometry's scale error changes by this much
            per 100 m travelled (load, tyre warm-up and wear).
        odometry_turn_asymmetry: Relative difference of the wheel radii (right − left) the
            odometry does not know: a distance error that depends on the turning
            direction and a heading drift per metre (``odometry_track_width_m``).
        odometry_track_width_m: Wheel track of the differential drive.
    """

    realistic: bool = False
    random_signs: bool = True
    anchor_survey_sigma_m: float | None = None
    anchor_offsets_m: dict[str, tuple[float, float, float]] = msgspec.field(
        default_factory=dict)
    wall_offset_m: float | None = None
    width_error_m: float | None = None
    corridor_rotation_deg: float | None = None
    bend_deg: float | None = None
    bend_at_m: float | None = None
    dock_error_m: float | None = None
    dock_error_deg: float | None = None
    lidar_pose: Pose3Deg | None = None
    lidar_mount_error_m: float | None = None
    lidar_mount_error_deg: float | None = None
    lidar_dropout: float | None = None
    lidar_dropout_run_rays: float = 6.0
    glass_fraction: float | None = None
    glass_panel_m: float = 2.0
    people: int | None = None
    people_speed_mps: float = 1.3
    people_radius_m: float = 0.2
    open_doors: int | None = None
    door_width_m: float = 0.9
    room_depth_m: float = 3.0
    room_width_m: float = 3.0
    odometry_scale_drift_per_100m: float | None = None
    odometry_turn_asymmetry: float | None = None
    odometry_track_width_m: float = 0.3


REALISTIC: dict[str, float | int] = {
    "anchor_survey_sigma_m": 0.05,
    "wall_offset_m": 0.05,
    "width_error_m": 0.05,
    "corridor_rotation_deg": 0.3,
    "bend_deg": 1.0,
    "dock_error_m": 0.05,
    "dock_error_deg": 1.0,
    "lidar_mount_error_m": 0.01,
    "lidar_mount_error_deg": 1.0,
    "lidar_dropout": 0.1,
    "glass_fraction": 0.1,
    "people": 2,
    "open_doors": 2,
    "odometry_scale_drift_per_100m": 0.01,
    "odometry_turn_asymmetry": 0.001,
}
"""Each perturbation's realistic magnitude (``[world] realistic = true``); the sources are in
``tools/sim/scenarios/README.md``. The robustness sweep runs each alone at this and twice it."""

PERTURBATIONS: tuple[str, ...] = tuple(REALISTIC)
"""The ``[world]`` magnitudes, in the order of ``REALISTIC``."""


def resolve_world(table: WorldTable) -> WorldTable:
    """The table with every magnitude filled in: its value, else realistic or 0."""
    changes: dict[str, Any] = {}
    for name, value in REALISTIC.items():
        if getattr(table, name) is None:
            changes[name] = value if table.realistic else type(value)(0)
    return msgspec.structs.replace(table, **changes) if changes else table


def world_is_site(table: WorldTable) -> bool:
    """True when the table changes nothing: the world is the site (today's simulator)."""
    w = resolve_world(table)
    return (all(getattr(w, k) == 0 for k in REALISTIC) and not w.anchor_offsets_m
            and w.lidar_pose is None)
