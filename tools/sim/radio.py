"""UWB radio model: ranges from the true 3D geometry, with realistic errors, as DWM1001 lines.

Per anchor and update: true 3D range (tag height vs anchor height) + a constant
per-anchor offset + line-of-sight Gaussian noise; NLOS episodes (a two-state
Markov chain per anchor with the configured long-run fraction and mean
duration) add a positive heavy-tailed (log-normal) bias drawn per episode plus
extra noise; spikes replace the error with a large one of random sign; dropouts,
outage windows and the radio range remove the anchor from the update. The
printed value is quantised to the device's resolution (centimetres for
``lec``). Each update becomes one real ``lec`` line so the real parser reads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.config import SiteConfig
from tools.sim.scenario import LoadedScenario, RadioConfig, true_world, world_is_site
from tools.sim.world import EPOCH_NS, Truth


@dataclass(frozen=True)
class RadioTrace:
    """Every simulated tag update of a run, with its ground truth.

    Arrays are (updates × anchors) in the order of ``anchors``.

    Attributes:
        anchors: Site anchor ids, column order.
        device_ids: The id the tag prints for each anchor.
        t: Measurement time of each update (s from the start).
        stamp_ns: Arrival stamp of each line (epoch ns; measurement time + latency).
        true_range: True 3D range (m).
        measured: Printed range (m), NaN when the anchor is absent from the update.
        nlos: Whether the anchor was in an NLOS episode.
        spike: Whether the value is a spike.
        offsets: The constant per-anchor offsets (m).
        lines: One ``lec`` line per update (b"" when no anchor was heard).
    """

    anchors: tuple[str, ...]
    device_ids: tuple[str, ...]
    t: np.ndarray
    stamp_ns: np.ndarray
    true_range: np.ndarray
    measured: np.ndarray
    nlos: np.ndarray
    spike: np.ndarray
    offsets: np.ndarray
    lines: list[bytes]

    @property
    def error(self) -> np.ndarray:
        """Measured minus true range (NaN where absent)."""
        err: np.ndarray = self.measured - self.true_range
        return err


def tag_positions(
    truth: Truth, t: np.ndarray, tag_height: float,
    tag_offset: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """The tag's 3D position at times ``t`` (linear interpolation of the truth).

    ``tag_offset`` is the tag's horizontal lever arm in the tracking frame
    (``robot.tag_offset_m`` x, y); ``tag_height`` its height above the floor.
    """
    x = np.interp(t, truth.t, truth.x)
    y = np.interp(t, truth.t, truth.y)
    ox, oy = tag_offset
    if ox or oy:
        th = np.interp(t, truth.t, np.unwrap(truth.yaw))
        x, y = x + np.cos(th) * ox - np.sin(th) * oy, y + np.sin(th) * ox + np.cos(th) * oy
    return np.stack([x, y, np.full_like(x, tag_height)], axis=1)


def true_ranges(site: SiteConfig, tag_xyz: np.ndarray,
                anchor_xyz: np.ndarray | None = None) -> np.ndarray:
    """True 3D tag-to-anchor ranges, (N × anchors).

    ``anchor_xyz`` (anchors × 3) is where the anchors really stand (``true_anchor_xyz``);
    None: at the site's surveyed positions.
    """
    a = np.array([[an.x, an.y, an.z] for an in site.anchors]) if anchor_xyz is None \
        else anchor_xyz
    r: np.ndarray = np.linalg.norm(tag_xyz[:, None, :] - a[None, :, :], axis=2)
    return r


def true_anchor_xyz(loaded: LoadedScenario) -> np.ndarray | None:
    """Where the anchors really stand (the ``[world]``'s survey error); None: as surveyed."""
    if world_is_site(loaded.scenario.world):
        return None
    return true_world(loaded).anchor_xyz


def _nlos_states(n: int, cfg: RadioConfig, rng: np.random.Generator) -> np.ndarray:
    """Per-update NLOS episode ids for one anchor (-1 = LOS), a two-state Markov chain."""
    f = cfg.nlos_fraction
    out = np.full(n, -1, dtype=np.int64)
    if f <= 0.0 or n == 0:
        return out
    mean_len = max(1.0, cfg.nlos_mean_duration_s * cfg.update_rate_hz)
    p_exit = 1.0 / mean_len
    p_enter = min(1.0, p_exit * f / (1.0 - f))
    u = rng.uniform(size=n)
    state = rng.uniform() < f
    episode = 0
    for k in range(n):
        if state:
            out[k] = episode
            if u[k] < p_exit:
                state = False
                episode += 1
        elif u[k] < p_enter:
            state = True
            out[k] = episode
    return out


def format_lec(
    device_ids: list[str], anchor_xyz: list[tuple[float, float, float]], ranges: list[float]
) -> bytes:
    """One DWM1001 shell ``lec`` line: ``DIST,n,AN0,id,x,y,z,d,...`` (metres, 2 decimals)."""
    parts = [f"DIST,{len(ranges)}"]
    for i, (dev, (x, y, z), d) in enumerate(zip(device_ids, anchor_xyz, ranges, strict=True)):
        parts.append(f"AN{i},{dev},{x:.2f},{y:.2f},{z:.2f},{d:.2f}")
    return (",".join(parts) + "\r\n").encode("ascii")


def simulate_radio(loaded: LoadedScenario, truth: Truth, rng: np.random.Generator) -> RadioTrace:
    """All tag updates of a run (see the module docstring)."""
    site, cfg = loaded.site, loaded.scenario.radio
    ids = tuple(a.id for a in site.anchors)
    # What the tag prints: the scenario's radio.device_ids, else the site's mapping; a
    # site without the device_id the tag uses is a site mistake the companion must catch.
    devs = tuple(cfg.device_ids.get(a.id) or a.device_id or a.id for a in site.anchors)
    n_anchor = len(ids)
    period = 1.0 / cfg.update_rate_hz
    t_end = float(truth.t[-1])
    t = np.arange(0.0, t_end + 1e-9, period)
    n = t.size
    tag = tag_positions(truth, t, site.robot.tag_height_m, site.robot.tag_offset_m[:2])
    # The radio measures to the anchors where they stand; the lines print the configured
    # (surveyed) positions, as the anchors were set up with them.
    true_r = true_ranges(site, tag, true_anchor_xyz(loaded))

    # Per-anchor models (radio.anchors); the draws are the same as with one shared model,
    # so a scenario without per-anchor parameters keeps its worlds.
    own = [cfg.for_anchor(a) for a in ids]
    offsets = np.array([
        cfg.offset_sd_m * rng.standard_normal() + cfg.offsets_m.get(a, 0.0) for a in ids
    ])
    los = np.array([c.los_sigma_m for c in own])
    err = offsets[None, :] + los[None, :] * rng.standard_normal((n, n_anchor))
    nlos = np.zeros((n, n_anchor), dtype=bool)
    for j in range(n_anchor):
        cj = own[j]
        ep = _nlos_states(n, cj, rng)
        in_ep = ep >= 0
        nlos[:, j] = in_ep
        if in_ep.any():
            n_ep = int(ep.max()) + 1
            bias = cj.nlos_bias_median_m * np.exp(cj.nlos_bias_shape * rng.standard_normal(n_ep))
            err[in_ep, j] += bias[ep[in_ep]] + cj.nlos_sigma_m * rng.standard_normal(
                int(in_ep.sum())
            )
    spike = rng.uniform(size=(n, n_anchor)) < cfg.spike_probability
    if spike.any():
        mag = rng.uniform(cfg.spike_min_m, cfg.spike_max_m, size=int(spike.sum()))
        sign = np.where(rng.uniform(size=mag.size) < 0.5, -1.0, 1.0)
        err[spike] = sign * mag
    measured = true_r + err
    measured = np.round(measured / cfg.quantum_m) * cfg.quantum_m
    drop = np.array([c.dropout_probability for c in own])
    present = rng.uniform(size=(n, n_anchor)) >= drop[None, :]
    present &= true_r <= cfg.max_range_m
    for out in cfg.outages:
        j = ids.index(out.anchor)
        present[(t >= out.start_s) & (t < out.end_s), j] = False
    measured = np.where(present, measured, math.nan)

    xyz = [(a.x, a.y, a.z) for a in site.anchors]
    lines: list[bytes] = []
    for k in range(n):
        cols = np.flatnonzero(present[k])
        if cols.size == 0:
            lines.append(b"")
            continue
        lines.append(
            format_lec([devs[j] for j in cols], [xyz[j] for j in cols],
                       [float(measured[k, j]) for j in cols])
        )
    stamp = EPOCH_NS + np.round((t + cfg.latency_s) * 1e9).astype(np.int64)
    return RadioTrace(ids, devs, t, stamp, true_r, measured, nlos, spike, offsets, lines)
