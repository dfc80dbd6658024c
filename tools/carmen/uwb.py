"""UWB on a real log: anchors placed in the reference map, ranges synthesized, the real loop.

``setup_uwb`` prepares what ``run_log`` needs for ``--mode uwb|ai``:

* **anchors** (``--site auto``): one every ``spacing_m`` (15 m) of path length along the
  reference trajectory, moved to the nearest occupied cell of the reference map (the
  ``map.npz`` beside the reference TUM) and set 0.05 m off that wall towards the path, at
  ``ANCHOR_HEIGHT_M`` (wall-mounted above head height); a candidate nearer than half the
  spacing to an anchor already placed is skipped (the logs revisit their corridors). Or a
  site TOML written by hand (``--site FILE.toml``; its anchors are the truth and are
  surveyed with the same error).
* **ranges**, synthesized from the reference trajectory (the truth here) at the tag's lever
  arm, 10 Hz, with the error model fitted to the development trolley recording
  (``tools.carmen.uwbfit``): a constant per-anchor bias drawn from the fitted biases'
  distribution, Gaussian line-of-sight noise of the fitted spread, the fitted spike and
  dropout rates. Whenever the line of sight crosses an occupied cell of the reference map the
  range is NLOS: a positive bias per NLOS episode (log-normal, the simulator's
  ``RadioConfig`` NLOS model: median 0.3 m, shape 0.6) plus 0.15 m extra spread; an NLOS
  anchor farther than ``NLOS_MAX_RANGE_M`` is not heard (walls absorb the signal).
* **the companion** is given the anchors as surveyed: true positions plus
  N(0, ``survey_sigma_m``) per axis. Its site is ``layout = "open"`` (the nearest anchor in 2D
  owns the zone: these buildings are rings of corridors and rooms, not one corridor) with
  ``fusion.anchors = "all"`` and the recommended real-Cartographer setting
  (the corridor profile, ``companion.cartographer.CORRIDOR``: frozen landmarks from a
  landmark-only pbstream, the fusion's default landmark weights).
* **the loop**, as ``tools.sim.lockstep`` runs it: each range line goes through the real
  ``dwm1001-lec`` parser and ``edge.pipeline.RangePipeline`` into
  ``companion.core.loop.CompanionLoop`` at its stamp; every published pose goes to
  ``CompanionLoop.on_pose``; the LandmarkList it publishes goes to the real library.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import msgspec
import numpy as np
import numpy.typing as npt

from tools.carmen.errors import LogError
from tools.carmen.run import Hook, LogData
from tools.carmen.uwbfit import RangeErrorModel, fit_trolley
from tools.cartographer.conversion import OptionValue, Pose2

SPACING_M: Final = 15.0
ANCHOR_HEIGHT_M: Final = 2.2
"""Wall-mounted anchors sit above head height so people do not block them."""
TAG_HEIGHT_M: Final = 0.5
TAG_OFFSET_M: Final = (0.0, 0.0, 0.0)
"""The tag on the robot's top plate above the base frame (the CARMEN logs' laser pose is the
odometry pose, so base = laser = tracking frame)."""
WALL_SEARCH_M: Final = 4.0
WALL_STANDOFF_M: Final = 0.05
OCCUPIED: Final = 0.65
"""Probability above which a reference-map cell is a wall (Cartographer's hit probability
is 0.55 per hit; settled walls are near 0.9)."""
NLOS_MAX_RANGE_M: Final = 25.0
RATE_HZ: Final = 10.0
NLOS_BIAS_MEDIAN_M: Final = 0.3
NLOS_BIAS_SHAPE: Final = 0.6
NLOS_SIGMA_M: Final = 0.15


class Grid(msgspec.Struct, frozen=True):
    """The reference map as ``map.npz`` stores it (``OccupancyGrid``'s fields)."""

    probability: npt.NDArray[np.float64]
    origin: tuple[float, float]
    resolution: float

    def occupied(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]
                 ) -> npt.NDArray[np.bool_]:
        """True where the cell under (x, y) is a wall (unknown and outside: free)."""
        i = np.floor((x - self.origin[0]) / self.resolution).astype(np.int64)
        j = np.floor((y - self.origin[1]) / self.resolution).astype(np.int64)
        h, w = self.probability.shape
        ok = (i >= 0) & (i < w) & (j >= 0) & (j < h)
        out = np.zeros(x.shape, dtype=bool)
        p = self.probability[j[ok], i[ok]]
        out[ok] = np.nan_to_num(p, nan=0.0) > OCCUPIED
        return out


def save_grid(path: Path, grid: Any) -> None:
    """Store an occupancy grid as ``.npz`` (probability, origin, resolution)."""
    np.savez_compressed(path, probability=np.asarray(grid.probability, dtype=np.float32),
                        origin=np.asarray(grid.origin, dtype=np.float64),
                        resolution=np.float64(grid.resolution))


def load_grid(path: Path) -> Grid:
    """The grid ``save_grid`` wrote.

    Raises:
        LogError: missing or not such a file.
    """
    if not path.is_file():
        raise LogError(f"{path}: no reference map (run --slam full first; it writes map.npz "
                       "beside optimized.tum)")
    with np.load(path) as d:
        try:
            return Grid(np.asarray(d["probability"], dtype=np.float64),
                        (float(d["origin"][0]), float(d["origin"][1])),
                        float(d["resolution"]))
        except KeyError as err:
            raise LogError(f"{path}: not a map file ({err})") from err


def place_anchors(ref: npt.NDArray[np.float64], grid: Grid, spacing_m: float = SPACING_M
                  ) -> list[tuple[float, float, float]]:
    """Anchors every ``spacing_m`` of path along ``ref`` (t, x, y, yaw), on the nearest wall."""
    xy = ref[:, 1:3]
    seg = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    occ = np.nan_to_num(grid.probability, nan=0.0) > OCCUPIED
    jj, ii = np.nonzero(occ)
    cx = grid.origin[0] + (ii + 0.5) * grid.resolution
    cy = grid.origin[1] + (jj + 0.5) * grid.resolution
    out: list[tuple[float, float, float]] = []
    target = 0.0
    while target <= s[-1] and cx.size:
        k = int(np.searchsorted(s, target))
        k = min(k, len(xy) - 1)
        px, py = float(xy[k, 0]), float(xy[k, 1])
        target += spacing_m
        d = np.hypot(cx - px, cy - py)
        m = int(np.argmin(d))
        if d[m] > WALL_SEARCH_M:
            continue
        wx, wy = float(cx[m]), float(cy[m])
        # On the wall's face towards the path, not inside it.
        back = max(float(d[m]), 1e-6)
        ax = wx + (px - wx) / back * min(WALL_STANDOFF_M + grid.resolution / 2, back)
        ay = wy + (py - wy) / back * min(WALL_STANDOFF_M + grid.resolution / 2, back)
        if any(math.hypot(ax - o[0], ay - o[1]) < spacing_m / 2 for o in out):
            continue
        out.append((ax, ay, ANCHOR_HEIGHT_M))
    return out


def line_of_sight_blocked(grid: Grid, tag: npt.NDArray[np.float64],
                          anchor: tuple[float, float, float]) -> npt.NDArray[np.bool_]:
    """Per tag position (N, 2): does the segment to the anchor cross a wall cell?

    The last ``2 x WALL_STANDOFF_M + resolution`` at the anchor are not checked (the anchor
    is mounted on a wall).
    """
    ax, ay = anchor[0], anchor[1]
    dx, dy = ax - tag[:, 0], ay - tag[:, 1]
    dist = np.hypot(dx, dy)
    n = int(np.ceil(float(dist.max(initial=0.0)) / (grid.resolution * 0.5))) + 1
    f = np.linspace(0.0, 1.0, n)
    skip = (2 * WALL_STANDOFF_M + grid.resolution) / np.maximum(dist, 1e-6)
    xs = tag[:, 0:1] + dx[:, None] * f[None, :]
    ys = tag[:, 1:2] + dy[:, None] * f[None, :]
    occ = grid.occupied(xs, ys) & (f[None, :] < 1.0 - skip[:, None])
    return np.asarray(occ.any(axis=1))


@dataclass
class RangeTrace:
    """Synthesized tag updates.

    Attributes:
        t: Measurement times (s, log clock).
        measured: (N, anchors) printed range (m), NaN when absent.
        true: (N, anchors) true 3D range (m).
        nlos: (N, anchors) line of sight blocked.
        bias: Per-anchor constant bias drawn (m).
    """

    t: npt.NDArray[np.float64]
    measured: npt.NDArray[np.float64]
    true: npt.NDArray[np.float64]
    nlos: npt.NDArray[np.bool_]
    bias: npt.NDArray[np.float64]


def synthesize(ref: npt.NDArray[np.float64], anchors: list[tuple[float, float, float]],
               grid: Grid, model: RangeErrorModel, rng: np.random.Generator,
               t0: float, t1: float) -> RangeTrace:
    """Ranges from the reference trajectory to the true anchors (module docstring)."""
    t = np.arange(t0, t1, 1.0 / RATE_HZ)
    x = np.interp(t, ref[:, 0], ref[:, 1])
    y = np.interp(t, ref[:, 0], ref[:, 2])
    th = np.interp(t, ref[:, 0], np.unwrap(ref[:, 3]))
    ox, oy, _ = TAG_OFFSET_M
    tx, ty = x + np.cos(th) * ox - np.sin(th) * oy, y + np.sin(th) * ox + np.cos(th) * oy
    tag = np.column_stack([tx, ty])
    a = np.asarray(anchors, dtype=np.float64).reshape(-1, 3)
    n, m = t.size, len(a)
    true = np.sqrt((tx[:, None] - a[None, :, 0]) ** 2 + (ty[:, None] - a[None, :, 1]) ** 2
                   + (TAG_HEIGHT_M - a[None, :, 2]) ** 2)
    nlos = np.zeros((n, m), dtype=bool)
    for j in range(m):
        nlos[:, j] = line_of_sight_blocked(grid, tag, anchors[j])
    bias = model.bias_mean_m + model.bias_sd_m * rng.standard_normal(m)
    err = bias[None, :] + model.los_sigma_m * rng.standard_normal((n, m))
    for j in range(m):
        col = nlos[:, j]
        if not col.any():
            continue
        # One bias per NLOS episode (a run of blocked samples), as the simulator draws it.
        starts = np.flatnonzero(col & ~np.concatenate([[False], col[:-1]]))
        ep = np.cumsum(np.isin(np.arange(n), starts)) - 1
        eb = NLOS_BIAS_MEDIAN_M * np.exp(NLOS_BIAS_SHAPE * rng.standard_normal(len(starts)))
        err[col, j] += eb[ep[col]] + NLOS_SIGMA_M * rng.standard_normal(int(col.sum()))
    spike = rng.uniform(size=(n, m)) < model.spike_probability
    if spike.any():
        mag = rng.uniform(1.0, 8.0, size=int(spike.sum()))
        err[spike] = np.where(rng.uniform(size=mag.size) < 0.5, -mag, mag)
    meas = np.round((true + err) / 0.01) * 0.01
    present = rng.uniform(size=(n, m)) >= model.dropout_probability
    present &= true <= 60.0
    present &= ~(nlos & (true > NLOS_MAX_RANGE_M))
    return RangeTrace(t, np.where(present, meas, math.nan), true, nlos, bias)


def _site_toml(path: Path) -> list[tuple[float, float, float]]:
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise LogError(f"{path}: {err}") from err
    try:
        return [(float(a["x"]), float(a["y"]), float(a.get("z", ANCHOR_HEIGHT_M)))
                for a in doc["anchors"]]
    except (KeyError, TypeError, ValueError) as err:
        raise LogError(f"{path}: anchors need x, y (z): {err}") from err


def make_site(anchors_surveyed: list[tuple[float, float, float]],
              ref: npt.NDArray[np.float64], name: str) -> Any:
    """The companion's site: open layout, every anchor, the recommended weights."""
    from shared.config import (
        AnchorConfig,
        CorridorConfig,
        FusionConfig,
        RobotConfig,
        SiteConfig,
        ZoneConfig,
    )

    ids = [f"{k + 1:04X}" for k in range(len(anchors_surveyed))]
    xs = [p[0] for p in anchors_surveyed] + list(ref[:, 1])
    ys = [p[1] for p in anchors_surveyed] + list(ref[:, 2])
    base = FusionConfig()
    # The default weights are the corridor profile's (the drift setting's pose graph).
    fusion = msgspec.structs.replace(base, anchors="all")
    return SiteConfig(
        name=f"carmen-{name}",
        corridor=CorridorConfig(length_m=max(max(xs) - min(xs), 1.0),
                                width_m=max(max(ys) - min(ys), 1.0), axis="x",
                                origin_m=min(xs), across_origin_m=min(ys)),
        anchors=[AnchorConfig(id=i, x=p[0], y=p[1], z=p[2])
                 for i, p in zip(ids, anchors_surveyed, strict=True)],
        zones=[ZoneConfig(name=i, anchor=i) for i in ids],
        robot=RobotConfig(tag_height_m=TAG_HEIGHT_M, tag_offset_m=TAG_OFFSET_M),
        fusion=fusion,
        layout="open",
    )


class UwbHook(Hook):
    """Feeds the synthesized lines through the edge into the companion, landmarks back."""

    def __init__(self, site: Any, trace: RangeTrace, mode: str, predictor: Any) -> None:
        """Set up the real parser, pipeline and companion loop."""
        from companion.core.loop import CompanionLoop
        from edge.pipeline import RangePipeline
        from edge.protocols import get_parser
        from tools.sim.radio import format_lec

        self.site = site
        self.trace = trace
        self.parser = get_parser("dwm1001-lec")
        self.pipeline = RangePipeline(site)
        self.loop = CompanionLoop(site, predictor, mode=mode)  # type: ignore[arg-type]
        ids = [a.id for a in site.anchors]
        xyz = [(a.x, a.y, a.z) for a in site.anchors]
        self.lines: list[bytes] = []
        for k in range(trace.t.size):
            cols = np.flatnonzero(np.isfinite(trace.measured[k]))
            self.lines.append(b"" if cols.size == 0 else format_lec(
                [ids[j] for j in cols], [xyz[j] for j in cols],
                [float(trace.measured[k, j]) for j in cols]))
        self._u = 0
        self.sent = 0
        self.entries = 0
        self.reasons: dict[str, int] = {}

    def before(self, t: float, carto: Any) -> None:
        """Deliver every tag line measured by ``t`` (arrival = measurement time)."""
        from edge.protocols.base import Frame

        tr = self.trace
        while self._u < tr.t.size and tr.t[self._u] <= t:
            stamp = round(float(tr.t[self._u]) * 1e9)
            line = self.lines[self._u]
            if line:
                for ev in self.parser.feed(line):
                    if isinstance(ev, Frame):
                        self.loop.on_ranges(self.pipeline.process(stamp, ev), stamp)
            self._u += 1

    def odometry(self, t: float, pose: Pose2) -> Pose2:
        """The raw odometry goes to the companion too (its relay is off here)."""
        self.loop.on_odometry(*pose)
        return pose

    def published(self, t: float, pose: Pose2, carto: Any, feed_t: float) -> None:
        """The companion's cycle on the published pose; its landmarks to the library."""
        from companion.core.fusion import Pose2D
        from companion.core.loop import first_published
        from tools.cartographer.conversion import LandmarkObservationData

        stamp = round(t * 1e9)
        out = first_published(self.loop.on_pose(Pose2D(stamp, *pose), stamp))
        if out is None:
            return
        key = out.status.reason or "landmark"
        self.reasons[key] = self.reasons.get(key, 0) + 1
        if out.landmarks:
            self.sent += 1
            self.entries += len(out.landmarks)
            carto.add_landmarks(feed_t, [
                LandmarkObservationData(id=lm.id, translation=(lm.x, lm.y, lm.z),
                                        rotation=(1.0, 0.0, 0.0, 0.0),
                                        translation_weight=lm.translation_weight,
                                        rotation_weight=0.0)
                for lm in out.landmarks])

    def report(self) -> dict[str, Any]:
        """What the loop did, for the summary."""
        return {"landmark_lists_sent": self.sent, "landmark_entries": self.entries,
                "reasons": dict(sorted(self.reasons.items(), key=lambda kv: -kv[1]))}


@dataclass
class UwbSetup:
    """What ``run_log`` takes for a UWB run, and what to report about it."""

    hook: UwbHook
    load_state: Path
    overrides: dict[str, OptionValue]
    info: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        """The setup for the summary."""
        return self.info


def setup_uwb(log: LogData, ref: npt.NDArray[np.float64], mode: str, site: str, out: Path,
              reference_map: Path, *, seed: int = 0, slam: str = "drift",
              survey_sigma_m: float = 0.05, datasets: Path | None = None) -> UwbSetup:
    """Anchors, ranges, site, pbstream and the hook of a ``uwb``/``ai`` run.

    Raises:
        LogError: no reference map, a bad site file, or the UWB fit data absent.
    """
    from companion.ros.pbstream import write_site_pbstream
    from tools.carmen.run import timeline

    # The reference is keyed by scan stamps; the ranges follow the robot in acquisition time.
    ref = timeline(log).to_acquired(ref)
    grid = load_grid(reference_map)
    rng = np.random.default_rng([seed, 0x55574221])
    anchors = place_anchors(ref, grid) if site == "auto" else _site_toml(Path(site))
    if not anchors:
        raise LogError("no anchor could be placed (empty reference map?)")
    surveyed = [(x + survey_sigma_m * float(rng.standard_normal()),
                 y + survey_sigma_m * float(rng.standard_normal()),
                 z + survey_sigma_m * float(rng.standard_normal())) for x, y, z in anchors]
    model = fit_trolley(datasets)
    trace = synthesize(ref, anchors, grid, model, rng, log.scans[0].t - 1.0,
                       log.scans[-1].t + 0.5)
    cfg = make_site(surveyed, ref, log.name)
    predictor = None
    if mode == "ai":
        from companion.predictor import load_predictor

        predictor = load_predictor(cfg.fusion)
    out.mkdir(parents=True, exist_ok=True)
    pb = out / "anchors.pbstream"
    write_site_pbstream(cfg, pb)
    (out / "anchors.json").write_bytes(msgspec.json.encode(
        {"true": anchors, "surveyed": surveyed}))
    err = trace.measured - trace.true
    info = {
        "anchors": len(anchors),
        "spacing_m": SPACING_M,
        "survey_sigma_m": survey_sigma_m,
        "error_model": msgspec.structs.asdict(model),
        "nlos_fraction": float(np.mean(trace.nlos[np.isfinite(trace.measured)])),
        "heard_fraction": float(np.mean(np.isfinite(trace.measured))),
        "range_error_median_m": float(np.nanmedian(err)),
        "mode": mode,
        "slam": slam,
    }
    return UwbSetup(UwbHook(cfg, trace, mode, predictor), pb, {}, info)

