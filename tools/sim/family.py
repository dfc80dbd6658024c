"""Seeded families of generated corridor scenarios, for evaluating on sites nobody tuned on.

The shipped scenarios are five fixed corridors; a method tuned on them can be right for
the wrong reasons (72 m, four anchors on one wall every 18 m). A *family* draws a whole
scenario from one integer: the corridor (length 40–200 m, width), 2–8 anchors on either
wall at uneven spacing and heights, one zone per anchor (boundaries half-way between
anchors), the drive (start anywhere in the corridor, one leg, one lap or two), the
odometry (scale error, wheel slip, turnaround skids), the scan matcher's corridor
shortening, and per-anchor radio parameters (NLOS rate and bias, an uncalibrated constant
offset, outages). The same index always gives the same scenario; the world seed of the
scenario is the index, so ``evaluate --family corridor --count N --first-seed K`` runs
indices ``K .. K+N-1``.

Which indices the training used is the training's business (``tools.train`` draws from
``TRAIN_BASE`` up); evaluation defaults to indices below it.

The ``perturbed`` family is the ``corridor`` family's members in a world that is not
their site file: each member also draws a ``[world]`` table (``tools.sim.scenario.WorldTable``)
in which every perturbation is on with probability one half, at 0.5–2× its realistic
magnitude (``REALISTIC``), so member N of ``perturbed`` is member N of ``corridor`` plus
survey errors, walls that are off, people and so on.

A scenario spec ``family:NAME:INDEX`` (e.g. ``family:corridor:12``) names one member
wherever a scenario file or name is accepted by ``load_any``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import msgspec
import numpy as np

from shared.config import (
    AnchorConfig,
    CorridorConfig,
    FusionConfig,
    RobotConfig,
    SiteConfig,
    ZoneConfig,
)
from shared.errors import ConfigError
from tools.sim.scenario import (
    REALISTIC,
    AnchorRadio,
    CartographerTable,
    LoadedScenario,
    MotionConfig,
    OdometryConfig,
    Outage,
    RadioConfig,
    ScanMatchingConfig,
    Scenario,
    WorldTable,
    check_scenario,
    load_scenario,
    resolve_world,
)

SPEC_PREFIX = "family:"
"""Prefix of a family member spec: ``family:NAME:INDEX``."""

TRAIN_BASE = 100_000
"""Training draws family members from this index up; evaluation stays below it."""

_STREAM = 0x5EED_FA17
"""Mixed into the generator seed so a family index and a world seed never share a stream."""

_WORLD_STREAM = 0x5EED_3012
"""The ``perturbed`` family's own stream for its ``[world]`` draws (``corridor``'s untouched)."""


def _site(rng: np.random.Generator, name: str) -> tuple[SiteConfig, float]:
    length = float(rng.uniform(40.0, 200.0))
    width = float(rng.uniform(2.0, 4.0))
    n = int(rng.integers(2, 9))
    # Uneven spacing: Dirichlet gaps above a floor, so zones are not slivers.
    margin = float(rng.uniform(2.0, 8.0))
    span = length - 2.0 * margin
    floor = min(4.0, span / (n - 1) / 2.0)
    gaps = floor + rng.dirichlet(np.full(n - 1, 1.5)) * (span - floor * (n - 1))
    xs = margin + np.concatenate([[0.0], np.cumsum(gaps)])
    anchors: list[AnchorConfig] = []
    for i, x in enumerate(xs):
        wall = width - 0.14 if rng.uniform() < 0.5 else 0.14
        anchors.append(AnchorConfig(
            id=f"A{i}", x=round(float(x), 2), y=round(wall, 2),
            z=round(float(rng.uniform(1.5, 2.6)), 2), min_range_m=0.2, max_range_m=60.0,
        ))
    zones: list[ZoneConfig] = []
    for i, a in enumerate(anchors):
        start = None if i == 0 else round((anchors[i - 1].x + a.x) / 2.0, 2)
        end = None if i == n - 1 else round((a.x + anchors[i + 1].x) / 2.0, 2)
        zones.append(ZoneConfig(name=a.id, anchor=a.id, start_m=start, end_m=end))
    site = SiteConfig(
        name=name,
        corridor=CorridorConfig(length_m=round(length, 2), width_m=round(width, 2), axis="x",
                                origin_m=0.0, turnaround_m=4.0),
        anchors=anchors, zones=zones,
        robot=RobotConfig(max_speed_mps=1.5, tag_height_m=0.3),
        fusion=FusionConfig(),
    )
    return site, length


def corridor(index: int) -> Scenario:
    """Member ``index`` of the ``corridor`` family (see the module docstring)."""
    rng = np.random.default_rng([_STREAM, index])
    site, length = _site(rng, f"family-corridor-{index}")
    width = site.corridor.width_m
    # Start anywhere in the first two thirds; the far turnaround near the far end.
    start = float(rng.uniform(1.0, max(1.5, length * 2.0 / 3.0 - 20.0)))
    far = float(rng.uniform(max(start + 20.0, length - 6.0), length - 1.0))
    far = min(far, length - 1.0)
    legs = str(rng.choice(["one way", "out and back", "two laps"], p=[0.15, 0.6, 0.25]))
    motion = MotionConfig(
        start_x_m=round(start, 2), far_x_m=round(far, 2),
        lane_y_m=round(float(rng.uniform(0.6, width - 0.6)), 2),
        cruise_speed_mps=round(float(rng.uniform(0.6, 1.4)), 2), accel_mps2=0.4,
        turn_rate_radps=0.6, laps=2 if legs == "two laps" else 1, one_way=legs == "one way",
    )
    odometry = OdometryConfig(
        scale_error=round(float(rng.uniform(-0.03, 0.03)), 4),
        scale_error_sd=0.01,
        noise_m_per_sqrt_m=round(float(rng.uniform(0.01, 0.03)), 4),
        slip_rate_per_100m=round(float(rng.uniform(0.0, 6.0)), 2),
        slip_duration_s=2.0,
        slip_fraction_mean=round(float(rng.uniform(0.1, 0.4)), 3),
        slip_fraction_sd=0.1,
        turnaround_slip_probability=round(float(rng.uniform(0.3, 1.0)), 2),
        turnaround_brake_fraction_mean=-round(float(rng.uniform(0.1, 0.4)), 3),
        turnaround_brake_fraction_sd=0.1,
        turnaround_launch_fraction_mean=round(float(rng.uniform(0.1, 0.4)), 3),
        turnaround_launch_fraction_sd=0.1,
    )
    scan = ScanMatchingConfig(
        along_gain_mean=round(float(rng.uniform(0.8, 0.97)), 3), along_gain_sd=0.03,
        along_quality=0.0, along_quality_near_ends=0.3,
    )
    duration = 2.0 * (far - start) / motion.cruise_speed_mps * motion.laps
    per: dict[str, AnchorRadio] = {}
    offsets: dict[str, float] = {}
    outages: list[Outage] = []
    for a in site.anchors:
        if rng.uniform() < 0.5:
            per[a.id] = AnchorRadio(
                nlos_fraction=round(float(rng.uniform(0.0, 0.2)), 3),
                nlos_bias_median_m=round(float(rng.uniform(0.1, 0.8)), 3),
                dropout_probability=round(float(rng.uniform(0.0, 0.1)), 3),
            )
        if rng.uniform() < 0.2:
            # An uncalibrated anchor: a constant offset the site file does not know.
            offsets[a.id] = round(float(rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.8)), 2)
        if rng.uniform() < 0.15:
            t0 = float(rng.uniform(0.0, max(duration - 10.0, 1.0)))
            outages.append(Outage(anchor=a.id, start_s=round(t0, 1),
                                  end_s=round(t0 + float(rng.uniform(10.0, 60.0)), 1)))
    radio = RadioConfig(
        los_sigma_m=0.05, offset_sd_m=0.03, offsets_m=offsets,
        nlos_fraction=round(float(rng.uniform(0.02, 0.1)), 3), nlos_mean_duration_s=2.0,
        nlos_bias_median_m=0.3, nlos_bias_shape=0.6, dropout_probability=0.02,
        spike_probability=0.003, max_range_m=60.0, outages=outages, anchors=per,
    )
    return Scenario(
        name="family-corridor",
        description=(
            f"generated corridor #{index}: {length:.0f} m, {len(site.anchors)} anchors, "
            f"{legs} from x = {start:.0f} m"
        ),
        seed=index, pose_rate_hz=20.0, site=site, motion=motion, odometry=odometry,
        scan_matching=scan, radio=radio, cartographer=CartographerTable(),
    )


def perturbed_world(index: int) -> WorldTable:
    """The ``[world]`` of member ``index`` of the ``perturbed`` family.

    Each perturbation of ``REALISTIC`` is on with probability 1/2, at a magnitude drawn
    uniformly in 0.5–2× its realistic one (counts rounded, at least 1); signs and
    directions are drawn per seed as in any ``[world]``.
    """
    rng = np.random.default_rng([_WORLD_STREAM, index])
    fields: dict[str, float | int] = {}
    for name, value in REALISTIC.items():
        on = rng.uniform() < 0.5
        factor = float(rng.uniform(0.5, 2.0))
        if not on:
            fields[name] = type(value)(0)
        elif isinstance(value, int):
            fields[name] = max(1, round(value * factor))
        else:
            fields[name] = round(value * factor, 4)
    return WorldTable(**fields)  # type: ignore[arg-type]


def perturbed(index: int) -> Scenario:
    """Member ``index`` of the ``perturbed`` family: ``corridor(index)`` in a drawn world."""
    s = corridor(index)
    return msgspec.structs.replace(
        s, name="family-perturbed", world=perturbed_world(index),
        description=s.description.replace("generated corridor", "perturbed corridor"))


FAMILIES: dict[str, Callable[[int], Scenario]] = {"corridor": corridor, "perturbed": perturbed}
"""Family name → generator of its member scenarios."""


def generate(family: str, index: int) -> LoadedScenario:
    """Member ``index`` of ``family``, validated like a scenario file.

    Raises:
        ConfigError: unknown family, negative index, or a member that fails validation
            (a generator bug: the message names the member).
    """
    gen = FAMILIES.get(family)
    if gen is None:
        raise ConfigError(f"unknown scenario family {family!r}; one of {sorted(FAMILIES)}")
    if index < 0:
        raise ConfigError(f"family index must be >= 0, got {index}")
    # The checks a scenario file passes (site rules, scenario rules).
    return check_scenario(gen(index), f"{SPEC_PREFIX}{family}:{index}")


def spec(family: str, index: int) -> str:
    """The scenario spec naming one member (``family:NAME:INDEX``)."""
    return f"{SPEC_PREFIX}{family}:{index}"


def is_member_spec(name: str | Path) -> bool:
    """Whether ``name`` is a family member spec (``family:NAME:INDEX``), not a file."""
    return str(name).startswith(SPEC_PREFIX)


def load_any(name: str | Path) -> LoadedScenario:
    """A scenario file, a shipped scenario's name, or a family member spec.

    Raises:
        ConfigError: as ``load_scenario`` / ``generate``, or a malformed spec.
    """
    text = str(name)
    if not is_member_spec(text):
        return load_scenario(name)
    parts = text[len(SPEC_PREFIX):].split(":")
    if len(parts) != 2 or not parts[1].isdigit():
        raise ConfigError(f"bad family spec {text!r}: expected family:NAME:INDEX")
    return generate(parts[0], int(parts[1]))


def describe(loaded: LoadedScenario) -> dict[str, object]:
    """The facts of a member that explain its results (length, anchors, errors)."""
    sc, site = loaded.scenario, loaded.site
    gaps = np.diff([a.x for a in site.anchors])
    return {
        "length_m": site.corridor.length_m,
        "anchors": len(site.anchors),
        "min_gap_m": float(gaps.min()) if gaps.size else math.nan,
        "max_gap_m": float(gaps.max()) if gaps.size else math.nan,
        "start_x_m": sc.motion.start_x_m,
        "far_x_m": sc.motion.far_x_m,
        "laps": sc.motion.laps,
        "one_way": sc.motion.one_way,
        "scale_error": sc.odometry.scale_error,
        "slip_rate_per_100m": sc.odometry.slip_rate_per_100m,
        "offsets_m": dict(sc.radio.offsets_m),
        "outages": len(sc.radio.outages),
        "world": {k: getattr(resolve_world(sc.world), k) for k in REALISTIC
                  if getattr(resolve_world(sc.world), k)},
    }
