"""Whether the corridor's walls stand where the site says: the wall fit checked against UWB.

Why. ``fusion.across = "walls"`` (``companion.core.walls``) takes the robot's across position
from the side walls *at the site's across coordinates*. In a building whose corridor is
rotated against the surveyed axis, bent, or shifted, that position is off by however far
the real wall is from the site's line there, and the landmark bearings built on it pull the
pose the wrong way. Nothing the LiDAR and the pose see alone tells a rotated corridor from
a start heading that is off (both make the walls lean by the same angle in the map frame),
so the reference is the radio.

The pass check. At an anchor's closest approach the range measures the robot's across
distance to the anchor, whatever the pose's along error: with the robot's across position
``y_i − e`` (``y_i`` the walls' across position at each sample, ``e`` how far the walls are
from the site's lines there), ``r_i = sqrt((a − y_i + e)² + (k·(s_i − s0))² + dz²)`` (``a``
the anchor's across coordinate, ``s_i`` the along coordinate, ``s0`` the closest approach,
``k`` the along scale, which is off before the odometry scale is known, ``dz`` the anchor's
height above the tag). The slant range is fitted, not the horizontal one: its noise is the
radio's whatever the geometry, so one RMS limit fits every anchor. The along coordinate is
the pose's own increments without its jumps (an optimization that moves the pose mid-pass
would bend the pass's shape). One pass (samples within ``window_m`` of the anchor, on both
sides of it) is fitted for ``(e, s0, k)`` by Gauss-Newton with one round of outlier
rejection (NLOS, spikes); a poor fit (``max_rms_m``) decides nothing.

What it does with ``e``. An offset beyond ``off_m`` by two standard errors makes the check
``corrected``: the walls are taken to stand ``e`` from the site's lines and the fix is moved
by it (``correction_m``), updated at every later decisive pass, until a pass within
``on_m`` (sure to ``max_sigma_m``) puts it back to ``ok`` with no correction; the
hysteresis keeps one noisy pass from toggling it. The walls are corrected rather than
dropped because the pose's own across position, which dropping them would fall back to,
was measured to be worse than walls half a metre off on the real library; between two
anchors a bend or a rotation still leaves the correction up to (angle × anchor spacing)
behind.

Pure and deterministic: no clocks, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["PassFit", "WallCheck", "WallCheckConfig", "WallState", "fit_pass"]

WallState = Literal["pending", "ok", "corrected"]


@dataclass(frozen=True)
class WallCheckConfig:
    """Knobs of the wall check.

    Attributes:
        window_m: A pass takes the samples within this along distance of the anchor.
        min_samples: Samples a pass needs (after outlier rejection).
        min_side_m: ... reaching at least this far on each side of the anchor.
        max_samples: A pass is judged at this many samples (a robot parked by an
            anchor must not grow memory).
        min_across_m: Anchors nearer the robot's across position than this are not
            used (the range hardly changes with the across position there).
        max_rms_m: A pass whose fit leaves more RMS residual decides nothing.
        max_sigma_m: A pass less sure of ``e`` than this (1 sigma) can only start or
            update a correction (beyond ``off_m`` by two sigma), never end one.
        off_m: A pass with ``|e|`` beyond this (by two sigma) corrects the walls by ``e``.
        on_m: A pass with ``|e|`` at most this ends the correction.
    """

    window_m: float = 4.0
    min_samples: int = 20
    min_side_m: float = 1.0
    max_samples: int = 1200
    min_across_m: float = 0.5
    max_rms_m: float = 0.07
    max_sigma_m: float = 0.08
    off_m: float = 0.25
    on_m: float = 0.12


@dataclass(frozen=True)
class PassFit:
    """One pass's fit.

    Attributes:
        anchor: The anchor passed.
        offset_m: ``e``: how far across the walls are from the site's lines (m; positive:
            the walls say the robot is at a larger across coordinate than it is).
        sigma_m: Standard error of ``offset_m``.
        rms_m: RMS residual of the fit (m).
        samples: Samples kept.
        decisive: Whether the fit is good enough to decide on (two-sided, within
            ``max_rms_m``, a plausible along scale); how sure it is is ``sigma_m``.
    """

    anchor: str
    offset_m: float
    sigma_m: float
    rms_m: float
    samples: int
    decisive: bool


def _solve(s: np.ndarray, d: np.ndarray, sign: np.ndarray, r: np.ndarray, dz2: float,
           s0: float) -> tuple[float, float, float, np.ndarray, np.ndarray]:
    """Gauss-Newton for (e, s0, k): the walls' offset, the closest approach, the along scale."""
    e, k = 0.0, 1.0
    jac = np.zeros((s.size, 3))

    def model() -> np.ndarray:
        """The residuals at (e, s0, k); fills ``jac`` there."""
        c = d + sign * e  # the across distance to the anchor with the walls off by e
        u = s - s0
        rho = np.maximum(np.sqrt(c * c + (k * u) ** 2 + dz2), 1e-6)
        jac[:, 0] = c * sign / rho
        jac[:, 1] = -k * k * u / rho
        jac[:, 2] = k * u * u / rho
        out: np.ndarray = r - rho
        return out

    res = model()
    for _ in range(10):
        step, *_ = np.linalg.lstsq(jac, res, rcond=None)
        e, s0, k = e + float(step[0]), s0 + float(step[1]), k + float(step[2])
        res = model()
        if float(np.max(np.abs(step))) < 1e-5:
            break
    return e, s0, k, res, jac


def fit_pass(anchor: str, s: np.ndarray, across: np.ndarray, anchor_along_m: float,
             anchor_across_m: float, dz_m: float, r: np.ndarray,
             config: WallCheckConfig | None = None) -> PassFit | None:
    """Fit one pass of an anchor for the walls' offset (module docstring).

    Args:
        anchor: The anchor's id.
        s: (n,) the pose's along coordinate at each sample (site frame, m).
        across: (n,) the tag's across coordinate from the walls at each sample.
        anchor_along_m: The anchor's along coordinate (the fit's start for ``s0``).
        anchor_across_m: The anchor's across coordinate.
        dz_m: The anchor's height above the tag.
        r: (n,) measured slant ranges.
        config: The knobs.

    Returns:
        The fit, or None when the samples cannot make one (too few, one side only).
    """
    cfg = config or WallCheckConfig()
    ok = np.isfinite(s) & np.isfinite(across) & np.isfinite(r)
    s, across, r = s[ok], across[ok], r[ok]
    dz2 = dz_m * dz_m
    rel = s - anchor_along_m
    if s.size < cfg.min_samples or rel.min() > -cfg.min_side_m or rel.max() < cfg.min_side_m:
        return None
    d = np.abs(anchor_across_m - across)
    sign = np.sign(anchor_across_m - across)
    e, s0, k, res, _ = _solve(s, d, sign, r, dz2, anchor_along_m)
    mad = float(np.median(np.abs(res - np.median(res))))
    keep = np.abs(res - np.median(res)) <= max(3.0 * 1.4826 * mad, 0.05)
    if int(keep.sum()) < cfg.min_samples:
        return PassFit(anchor, e, math.inf, float(np.sqrt(np.mean(res**2))), int(keep.sum()),
                       False)
    s, d, sign, r = s[keep], d[keep], sign[keep], r[keep]
    e, s0, k, res, jac = _solve(s, d, sign, r, dz2, s0)
    rms = float(np.sqrt(np.mean(res**2)))
    jtj = jac.T @ jac
    try:
        cov = np.linalg.inv(jtj) * max(rms, 0.02) ** 2
        sigma = float(math.sqrt(max(cov[0, 0], 0.0)))
    except np.linalg.LinAlgError:
        sigma = math.inf
    rel = s - s0
    two_sided = rel.min() <= -cfg.min_side_m and rel.max() >= cfg.min_side_m
    decisive = (two_sided and rms <= cfg.max_rms_m and math.isfinite(e) and math.isfinite(sigma)
                and 0.6 <= k <= 1.6)
    return PassFit(anchor, e, sigma, rms, int(s.size), decisive)


class WallCheck:
    """The wall fit's self-check: ``correction_m`` says how far to move the wall fix.

    Args:
        config: The knobs.

    Attributes:
        state: ``pending`` (no pass decided yet), ``ok`` (the walls stand where the site
            says) or ``corrected`` (they do not: the fix is moved by ``correction_m``).
        reason: Why the walls are corrected ("" while they are not).
        correction_m: How far across the walls are taken to stand from the site's lines.
        last: The last pass that decided, None before one.
        passes: Passes that decided so far.
        changes: Times the state went between ``ok`` and ``corrected``.
    """

    def __init__(self, config: WallCheckConfig | None = None) -> None:
        self.config = config or WallCheckConfig()
        self.state: WallState = "pending"
        self.reason = ""
        self.correction_m = 0.0
        self.last: PassFit | None = None
        self.passes = 0
        self.changes = 0
        self._anchor: str | None = None
        self._geom = (0.0, 0.0, 0.0)  # the pass's anchor along, across, height above the tag
        self._s: list[float] = []
        self._y: list[float] = []
        self._r: list[float] = []
        self._shift = 0.0

    def _set(self, state: WallState, reason: str) -> None:
        if (state == "corrected") != (self.state == "corrected"):
            self.changes += 1
        self.state, self.reason = state, reason

    # ------------------------------------------------------------------ ranges
    def add_range(self, anchor: str, along_m: float, anchor_along_m: float,
                  anchor_across_m: float, dz_m: float, across_m: float, r: float,
                  smooth_along_m: float | None = None) -> PassFit | None:
        """One cycle's range to the zone anchor with the walls' across position.

        Args:
            anchor: The anchor's id.
            along_m: The tag's along coordinate from the pose (site frame).
            anchor_along_m: The anchor's along coordinate.
            anchor_across_m: The anchor's across coordinate.
            dz_m: The anchor's height above the tag.
            across_m: The tag's across coordinate from the walls (this cycle's fix).
            r: The measured slant range.
            smooth_along_m: The along coordinate without the pose's jumps (its own
                increments, as ``companion.core.rangeside`` keeps it), fitted instead of
                ``along_m`` when given: an optimization that moves the pose mid-pass would
                otherwise bend the pass's shape. ``along_m`` still picks the pass.

        Returns:
            The pass's fit when this sample closed one, else None.
        """
        cfg = self.config
        fit = None
        inside = abs(along_m - anchor_along_m) <= cfg.window_m
        if anchor != self._anchor or not inside:
            fit = self._close()
        if not inside or abs(anchor_across_m - across_m) < cfg.min_across_m:
            return fit
        if len(self._s) >= cfg.max_samples:  # parked by the anchor: judge what is in
            fit = self._close()
        smooth = along_m if smooth_along_m is None else smooth_along_m
        if not self._s:
            self._anchor, self._geom = anchor, (anchor_along_m, anchor_across_m, dz_m)
            # The smooth coordinate shares the pose's origin at the pass's first sample.
            self._shift = along_m - smooth
        self._s.append(smooth + self._shift)
        self._y.append(across_m)
        self._r.append(r)
        return fit

    def _close(self) -> PassFit | None:
        anchor, (a_along, a_across, dz) = self._anchor, self._geom
        s, y, r = np.asarray(self._s), np.asarray(self._y), np.asarray(self._r)
        self._anchor, self._s, self._y, self._r = None, [], [], []
        if anchor is None:
            return None
        fit = fit_pass(anchor, s, y, a_along, a_across, dz, r, self.config)
        if fit is not None and fit.decisive:
            self._decide(fit)
        return fit

    def _decide(self, fit: PassFit) -> None:
        """Move the state on one decisive pass (module docstring)."""
        cfg = self.config
        e, sigma = fit.offset_m, fit.sigma_m
        # Corrected on a confident excess (a wall far off makes the fit less sure, not
        # less telling); back to ok only on a sure small offset.
        beyond = abs(e) - 2.0 * sigma > cfg.off_m
        fine = abs(e) <= cfg.on_m and sigma <= cfg.max_sigma_m
        if fine or (not beyond and sigma <= cfg.max_sigma_m and self.state != "corrected"):
            self.correction_m = 0.0
            self._set("ok", "")
        elif beyond or sigma <= cfg.max_sigma_m:  # a sure pass while corrected follows
            self.correction_m = e
            self._set("corrected", f"the walls are {e:+.2f} m across from the site's at "
                                   f"anchor {fit.anchor}: the wall fix is moved by that")
        else:
            return  # unsure: nothing decided
        self.passes += 1
        self.last = fit
