"""The landmark translation weight (paper eq. 4 and §III-G), every factor bounded.

``w = base · c · f_drift · f_distance · f_transition · ai_boost`` with

* ``base``: ``w_base``, or ``w_base_turnaround`` inside a turnaround, in [0, max_weight];
* ``c``: the Smart Anomaly Detector confidence, in [min_factor, 1];
* ``f_drift = 1 − drift / drift_scale_m`` in [min_factor, 1] (high drift, low trust);
* ``f_distance = 1 − distance / distance_scale_m`` in [min_factor, 1], with the measured
  horizontal range as the distance (the observation's own length; UWB error grows with
  it, and unlike the pose it does not carry the drift the landmark is meant to fix);
* ``f_transition = (k + 1) / transition_cycles`` in [min_factor, 1], ``k`` the cycles
  since the last anchor switch (0 on the switch cycle), so the new anchor's first
  sightings enter softly;
* ``ai_boost`` in [ai_boost_min, ai_boost_max] (1 in ``uwb`` mode).

Every factor is finite and non-negative after clamping (a NaN factor input becomes its
most cautious value: the floor, or 1 for ``ai_boost``, its fallback), so the product is
in ``[0, max_weight]`` for any input. How the number acts in Cartographer (a 1/σ on the
tracking-frame translation residual, under a Huber loss of scale 10) is explained in
``companion.fusion``.
"""

from __future__ import annotations

import math

from shared.config import FusionConfig
from shared.records import WeightFactors


def clamp(value: float, lo: float, hi: float) -> float:
    """``value`` limited to ``[lo, hi]``; NaN maps to ``lo`` (the cautious end)."""
    if not value >= lo:  # also true for NaN
        return lo
    return hi if value > hi else value


def transition_factor(cfg: FusionConfig, cycles_since_switch: int) -> float:
    """The ramp after an anchor switch: ``(k + 1) / transition_cycles``, bounded."""
    if cfg.transition_cycles <= 0:
        return 1.0
    return clamp((cycles_since_switch + 1) / cfg.transition_cycles, cfg.min_factor, 1.0)


def compute_weight(
    cfg: FusionConfig,
    *,
    turnaround: bool,
    confidence: float,
    drift_m: float,
    distance_m: float,
    cycles_since_switch: int,
    ai_boost: float,
) -> tuple[float, WeightFactors]:
    """The landmark weight and its factors.

    Args:
        cfg: Fusion tuning (scales, bounds).
        turnaround: Whether the pose is in a turnaround area (raises the base).
        confidence: Anomaly-detector confidence in [0, 1].
        drift_m: Drift (eq. 2) in m.
        distance_m: Measured horizontal range to the anchor in m.
        cycles_since_switch: Cycles since the last anchor switch.
        ai_boost: The predictor's gain (1.0 for the ``uwb`` mode).

    Returns:
        ``(w, factors)`` with ``0 <= w <= cfg.max_weight``.
    """
    lo = cfg.min_factor
    base = clamp(cfg.w_base_turnaround if turnaround else cfg.w_base, 0.0, cfg.max_weight)
    c = clamp(confidence, lo, 1.0)
    f_drift = clamp(1.0 - drift_m / cfg.drift_scale_m, lo, 1.0)
    f_dist = clamp(1.0 - distance_m / cfg.distance_scale_m, lo, 1.0)
    f_trans = transition_factor(cfg, cycles_since_switch)
    boost = 1.0 if math.isnan(ai_boost) else clamp(ai_boost, cfg.ai_boost_min, cfg.ai_boost_max)
    w = clamp(base * c * f_drift * f_dist * f_trans * boost, 0.0, cfg.max_weight)
    return w, WeightFactors(
        base=base, confidence=c, drift=f_drift, distance=f_dist, transition=f_trans,
        ai_boost=boost,
    )
