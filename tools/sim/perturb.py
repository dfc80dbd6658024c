"""The world as it differs from the site file: true anchors, walls, start, LiDAR mount, people.

A scenario's ``[world]`` table (``tools.sim.scenario.WorldTable``) says what the truth does
that the site file does not. ``draw_world`` turns it, the site and the seed into a
``TrueWorld``: every random choice made once, from its own stream (``WORLD_STREAM``, one
sub-stream per field), so turning one perturbation on never changes another's draw and a
world whose table is absent draws nothing at all. The rest of the simulator asks it:

* the truth (``tools.sim.world.make_truth``) runs the planned path through ``warp_path``:
  the corridor as it really stands, rotated (``corridor_rotation_deg``, about the centre of
  its start end), shifted across (``wall_offset_m``) and bent (``bend_deg`` at
  ``bend_at_m``: beyond it the corridor turns, the path over a smooth 2 m, the walls at a
  sharp knee); the robot drives along the real walls, not along the site's axis;
* the wheel odometry (``tools.sim.world.make_odometry``) gets a scale error that drifts
  with distance and the unequal-wheel-radius error of a differential drive;
* the radio (``tools.sim.radio``) ranges to ``anchor_xyz``, the anchors where they really
  stand (the survey's error added); the ``lec`` lines keep the configured positions;
* the LiDAR (``tools.sim.lidar``) casts from the true mount against ``segments`` (the true
  walls: glass panels left out, open doorways into rooms, the bend's knee) and the
  people's discs at each ray's time, drops rays in runs, and reports points through the
  mount the robot's description gives (``mount_told``);
* the site the companion gets (``tools.sim.scenario``) keeps the site file's corridor and
  anchors; its dock is the true start pose off by ``dock_error``.

Pure numpy on the scenario's config (``tools.sim.scenario`` asks this module for the true
start pose lazily, inside its functions).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from shared.config import SiteConfig
from tools.sim.worldtable import LidarFeature, WorldTable, resolve_world

WORLD_STREAM = 0x574F524C
"""Mixed into the seed for the world's draws (independent of odometry, radio and LiDAR)."""

_FIELDS = ("anchor_survey_sigma_m", "wall_offset_m", "width_error_m", "corridor_rotation_deg",
           "bend_deg", "dock_error", "lidar_mount_error", "lidar_dropout", "glass_fraction",
           "people", "open_doors", "odometry_scale_drift_per_100m", "odometry_turn_asymmetry",
           "bend_at_m")
"""One random sub-stream per field, by index (appending keeps the earlier streams)."""

BEND_BLEND_M = 2.0
"""The path turns through the bend over this distance (the walls at a sharp knee)."""

Pose2 = tuple[float, float, float]


@dataclass(frozen=True)
class Person:
    """Someone walking up and down the corridor at a constant speed.

    Attributes:
        lane_y: Across position in the nominal corridor (site y before the warp).
        speed: Walking speed (m/s).
        x0: Nominal along position at t = 0.
        direction: +1 walking towards +x at t = 0, -1 towards -x.
        xa: Turning point at the start end.
        xb: Turning point at the far end.
    """

    lane_y: float
    speed: float
    x0: float
    direction: float
    xa: float
    xb: float

    def x_at(self, t: np.ndarray) -> np.ndarray:
        """Nominal along position at times ``t`` (a triangle wave between ``xa`` and ``xb``)."""
        span = self.xb - self.xa
        u = np.mod(self.x0 - self.xa + self.direction * self.speed * t, 2.0 * span)
        out: np.ndarray = self.xa + np.where(u < span, u, 2.0 * span - u)
        return out


@dataclass(frozen=True)
class TrueWorld:
    """Everything the truth does differently from the site, drawn for one seed.

    Attributes:
        anchor_xyz: (anchors, 3) where the anchors really stand (site anchor order).
        rotation: Corridor rotation against the site's x axis (rad).
        pivot: Its centre: the middle of the corridor's start end (site frame).
        offset_y: Across shift of the corridor (m).
        bend: Bend angle (rad); 0 = straight.
        bend_at: Site x of the bend's knee (on the nominal centre line).
        width_error: How much farther out the left wall stands (m).
        dock_error: ``(dx, dy, dyaw)`` the site's dock is off from the true start.
        mount_told: The LiDAR mount the robot's description gives (the site's
            ``robot.lidar_pose``, x, y, yaw rad).
        mount_true: Where the LiDAR really is (tracking frame).
        lidar_dropout: Fraction of rays lost in runs.
        dropout_run: Mean run length (rays).
        glass: ``(side, x0, x1)`` glass panels (nominal x).
        doors: ``(side, x)`` open doorways (nominal x of their centre).
        door_width: Doorway width.
        room_depth: Depth of the room behind a doorway.
        room_width: Width of that room.
        people: The people walking.
        people_radius: Radius of a person's disc.
        scale_drift_per_m: Change of the odometry's scale error per metre travelled.
        turn_asymmetry: Relative wheel-radius difference (right − left).
        track_width: Wheel track (m).
    """

    anchor_xyz: np.ndarray
    rotation: float = 0.0
    pivot: tuple[float, float] = (0.0, 0.0)
    offset_y: float = 0.0
    bend: float = 0.0
    bend_at: float = 0.0
    width_error: float = 0.0
    dock_error: Pose2 = (0.0, 0.0, 0.0)
    mount_told: Pose2 = (0.0, 0.0, 0.0)
    mount_true: Pose2 = (0.0, 0.0, 0.0)
    lidar_dropout: float = 0.0
    dropout_run: float = 6.0
    glass: list[tuple[str, float, float]] = field(default_factory=list)
    doors: list[tuple[str, float]] = field(default_factory=list)
    door_width: float = 0.9
    room_depth: float = 3.0
    room_width: float = 3.0
    people: list[Person] = field(default_factory=list)
    people_radius: float = 0.2
    scale_drift_per_m: float = 0.0
    turn_asymmetry: float = 0.0
    track_width: float = 0.3

    @property
    def warps(self) -> bool:
        """Whether the corridor stands elsewhere than the site says (path and walls move)."""
        return bool(self.rotation or self.offset_y or self.bend)

    @property
    def mount_differs(self) -> bool:
        """Whether the LiDAR is off the tracking origin or mounted elsewhere than told."""
        return self.mount_told != (0.0, 0.0, 0.0) or self.mount_true != self.mount_told

    def _bent(self, x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Blend between the straight piece (w = 0) and the piece turned about the knee (w = 1).
        kx, ky = self.bend_at, self.pivot[1]
        c, s = math.cos(self.bend), math.sin(self.bend)
        rx = kx + c * (x - kx) - s * (y - ky)
        ry = ky + s * (x - kx) + c * (y - ky)
        return x + w * (rx - x), y + w * (ry - y)

    def _rigid(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        px, py = self.pivot
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        return (px + c * (x - px) - s * (y - py),
                py + s * (x - px) + c * (y - py) + self.offset_y)

    def warp_points(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal corridor points where they really stand (the walls: a sharp knee)."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if self.bend:
            x, y = self._bent(x, y, (x > self.bend_at).astype(float))
        return self._rigid(x, y)

    def path_weight(self, x: np.ndarray) -> np.ndarray:
        """How far through the bend a path point at nominal ``x`` is (0 … 1, smooth)."""
        u = np.clip((np.asarray(x, dtype=float) - self.bend_at) / BEND_BLEND_M + 0.5, 0.0, 1.0)
        out: np.ndarray = 0.5 - 0.5 * np.cos(math.pi * u)
        return out

    def warp_path(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nominal path poses where they really are (through the bend over ``BEND_BLEND_M``)."""
        x, y, yaw = (np.asarray(v, dtype=float) for v in (x, y, yaw))
        if self.bend:
            w = self.path_weight(x)
            x, y = self._bent(x, y, w)
            yaw = yaw + w * self.bend
        x, y = self._rigid(x, y)
        return x, y, yaw + self.rotation


def _sign(rng: np.random.Generator, random_signs: bool) -> float:
    return (1.0 if rng.uniform() < 0.5 else -1.0) if random_signs else 1.0


def _spans_free(spans: Sequence[tuple[float, float]], a: float, b: float, gap: float) -> bool:
    return all(b + gap <= s0 or s1 + gap <= a for s0, s1 in spans)


def draw_world(table: WorldTable, site: SiteConfig, seed: int,
               features: Sequence[LidarFeature] = ()) -> TrueWorld:
    """The true world of one seed (see the module docstring).

    Args:
        table: The scenario's ``[world]`` table (resolved or not).
        site: The site (corridor, anchors, the robot's told LiDAR mount).
        seed: The scenario seed.
        features: The LiDAR features on the walls (glass and doors keep clear of them).
    """
    w = resolve_world(table)

    def rng(name: str) -> np.random.Generator:
        return np.random.default_rng([seed, WORLD_STREAM, _FIELDS.index(name)])

    def signed(name: str, value: float) -> float:
        return value * _sign(rng(name), w.random_signs) if value else 0.0

    corridor = site.corridor
    x0, length, width = corridor.origin_m, corridor.length_m, corridor.width_m
    anchors = np.array([[a.x, a.y, a.z] for a in site.anchors], dtype=float).reshape(-1, 3)
    if w.anchor_survey_sigma_m:
        sig = float(w.anchor_survey_sigma_m)
        anchors = anchors + rng("anchor_survey_sigma_m").standard_normal(anchors.shape) * (
            np.array([sig, sig, sig / 2.0]))
    for j, a in enumerate(site.anchors):
        off = w.anchor_offsets_m.get(a.id)
        if off is not None:
            anchors[j] += np.array(off, dtype=float)

    bend = math.radians(signed("bend_deg", float(w.bend_deg or 0.0)))
    bend_at = w.bend_at_m
    if bend_at is None:
        bend_at = x0 + length * float(rng("bend_at_m").uniform(1.0 / 3.0, 2.0 / 3.0))

    dock = (0.0, 0.0, 0.0)
    if w.dock_error_m or w.dock_error_deg:
        r = rng("dock_error")
        phi = float(r.uniform(0.0, 2.0 * math.pi))
        m = float(w.dock_error_m or 0.0)
        dock = (m * math.cos(phi), m * math.sin(phi),
                math.radians(float(w.dock_error_deg or 0.0)) * _sign(r, w.random_signs))

    lx, ly, lyaw = w.lidar_pose if w.lidar_pose is not None else site.robot.lidar_pose
    told = (float(lx), float(ly), math.radians(float(lyaw)))
    true = told
    if w.lidar_mount_error_m or w.lidar_mount_error_deg:
        r = rng("lidar_mount_error")
        phi = float(r.uniform(0.0, 2.0 * math.pi))
        m = float(w.lidar_mount_error_m or 0.0)
        true = (told[0] + m * math.cos(phi), told[1] + m * math.sin(phi),
                told[2] + math.radians(float(w.lidar_mount_error_deg or 0.0))
                * _sign(r, w.random_signs))

    # What occupies each wall already: the LiDAR features; glass and doors keep clear.
    taken: dict[str, list[tuple[float, float]]] = {"left": [], "right": []}
    for f in features:
        taken[f.side].append((f.x_m - f.width_m / 2.0, f.x_m + f.width_m / 2.0))
    doors: list[tuple[str, float]] = []
    if w.open_doors:
        r = rng("open_doors")
        half = w.room_width_m / 2.0
        for _ in range(int(w.open_doors)):
            for _try in range(200):
                side = "left" if r.uniform() < 0.5 else "right"
                x = float(r.uniform(x0 + 1.0 + half, x0 + length - 1.0 - half))
                if _spans_free(taken[side], x - half, x + half, 0.3):
                    taken[side].append((x - half, x + half))
                    doors.append((side, x))
                    break
    glass: list[tuple[str, float, float]] = []
    if w.glass_fraction:
        r = rng("glass_fraction")
        panel = float(w.glass_panel_m)
        slots = [(side, x0 + i * panel, x0 + (i + 1) * panel)
                 for side in ("right", "left") for i in range(int(length // panel))]
        free = [sl for sl in slots if _spans_free(taken[sl[0]], sl[1], sl[2], 0.0)]
        want = min(len(free), round(float(w.glass_fraction) * 2.0 * length / panel))
        for i in sorted(r.choice(len(free), size=want, replace=False)) if want else []:
            glass.append(free[int(i)])

    people: list[Person] = []
    if w.people:
        r = rng("people")
        lane = min(0.45, width / 4.0)
        for _ in range(int(w.people)):
            y = lane if r.uniform() < 0.5 else width - lane
            speed = float(w.people_speed_mps) * float(r.uniform(0.85, 1.15))
            xa, xb = x0 + 0.5, x0 + length - 0.5
            people.append(Person(lane_y=y, speed=speed, x0=float(r.uniform(xa, xb)),
                                 direction=_sign(r, True), xa=xa, xb=xb))

    return TrueWorld(
        anchor_xyz=anchors,
        rotation=math.radians(signed("corridor_rotation_deg",
                                     float(w.corridor_rotation_deg or 0.0))),
        pivot=(x0, width / 2.0),
        offset_y=signed("wall_offset_m", float(w.wall_offset_m or 0.0)),
        bend=bend, bend_at=float(bend_at),
        width_error=signed("width_error_m", float(w.width_error_m or 0.0)),
        dock_error=dock, mount_told=told, mount_true=true,
        lidar_dropout=float(w.lidar_dropout or 0.0), dropout_run=float(w.lidar_dropout_run_rays),
        glass=glass, doors=doors, door_width=float(w.door_width_m),
        room_depth=float(w.room_depth_m), room_width=float(w.room_width_m),
        people=people, people_radius=float(w.people_radius_m),
        scale_drift_per_m=signed("odometry_scale_drift_per_100m",
                                 float(w.odometry_scale_drift_per_100m or 0.0)) / 100.0,
        turn_asymmetry=signed("odometry_turn_asymmetry", float(w.odometry_turn_asymmetry or 0.0)),
        track_width=float(w.odometry_track_width_m),
    )


def people_xy(world: TrueWorld, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each person is at times ``t``: two (len(t), people) arrays (site frame)."""
    if not world.people:
        return np.zeros((t.size, 0)), np.zeros((t.size, 0))
    xs = np.stack([p.x_at(t) for p in world.people], axis=1)
    ys = np.broadcast_to(np.array([p.lane_y for p in world.people]), xs.shape)
    wx, wy, _ = world.warp_path(xs.ravel(), ys.ravel(), np.zeros(xs.size))
    return wx.reshape(xs.shape), wy.reshape(xs.shape)


def dropout_mask(world: TrueWorld, n_rays: int, rng: np.random.Generator) -> np.ndarray:
    """Rays lost in runs: a boolean mask over ``n_rays`` consecutive rays (time order).

    Runs start as a Poisson process and last a geometric number of rays of mean
    ``dropout_run``; their expected share of the rays is ``lidar_dropout`` (runs that
    overlap make it a little less).
    """
    lost = np.zeros(n_rays, dtype=bool)
    if not world.lidar_dropout or n_rays == 0:
        return lost
    run = max(1.0, world.dropout_run)
    n = int(rng.poisson(world.lidar_dropout * n_rays / run))
    starts = rng.integers(0, n_rays, size=n)
    lengths = rng.geometric(1.0 / run, size=n)
    edges = np.zeros(n_rays + 1, dtype=np.int64)
    np.add.at(edges, starts, 1)
    np.add.at(edges, np.minimum(starts + lengths, n_rays), -1)
    lost = np.cumsum(edges[:-1]) > 0
    return lost


def cast_people(origins: np.ndarray, angles: np.ndarray, px: np.ndarray, py: np.ndarray,
                radius: float) -> np.ndarray:
    """Distance along each ray to the nearest person's disc (``inf`` when none is hit).

    Args:
        origins: (N, 2) ray origins.
        angles: (N,) ray directions.
        px: (N, P) each person's x at each ray's time.
        py: (N, P) their y.
        radius: A person's radius.
    """
    if px.shape[1] == 0:
        return np.full(angles.shape, np.inf)
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    ox, oy = origins[:, 0:1] - px, origins[:, 1:2] - py
    b = dx * ox + dy * oy
    c = ox * ox + oy * oy - radius * radius
    disc = b * b - c
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    # A sensor inside a disc (a person walking through the robot) sees nothing of it.
    hit = (disc >= 0.0) & (c > 0.0) & (t > 1e-9)
    out: np.ndarray = np.where(hit, t, np.inf).min(axis=1)
    return out
