"""Wheel-odometry scale from the ranges, and its relay (companion.core.odomscale)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.odomscale import OdometryRelay, ScaleConfig, ScaleEstimator, scale_increment

ACROSS = 1.2


def _drive(est: ScaleEstimator, x0: float, x1: float, k_true: float, anchors: dict[str, float],
           travel0: float = 0.0, noise: float = 0.0, seed: int = 0, yaw: float = 0.0,
           nlos: tuple[float, float] | None = None) -> float:
    """Drive from x0 to x1 (true, m); the wheels report distance / k_true. Returns travel."""
    rng = np.random.default_rng(seed)
    step = 0.05 if x1 > x0 else -0.05
    travel = travel0
    for x in np.arange(x0, x1, step):
        travel += abs(step) / k_true
        anchor = min(anchors, key=lambda a: abs(anchors[a] - x))  # the zone's anchor
        along = abs(x - anchors[anchor]) + noise * rng.standard_normal()
        if nlos is not None and nlos[0] <= x <= nlos[1]:
            along += 0.8  # an NLOS episode: a biased range, not a scale
        r_h = math.hypot(along, ACROSS)
        est.add(travel, yaw, anchor, math.sqrt(r_h * r_h - ACROSS * ACROSS))
    return travel


ANCHORS = {"B": 9.0, "A": 27.0, "C": 45.0, "D": 63.0}


@pytest.mark.parametrize("k_true", [1.15, 1.0, 0.9])
def test_the_scale_is_recovered_from_segments_whatever_the_pose(k_true: float) -> None:
    est = ScaleEstimator()
    _drive(est, 0.0, 72.0, k_true, ANCHORS, noise=0.03)
    est.finish()
    # Zones of 18 m around anchors 18 m apart: two segments per anchor, minus the first
    # half-zone start and the end beyond D.
    assert len(est.segments) >= 6
    assert est.ready
    assert est.estimate == pytest.approx(k_true, abs=0.01)
    assert {s.anchor for s in est.segments} == set(ANCHORS)


def test_no_segment_no_scale_and_the_prior_holds_one_segment_back() -> None:
    est = ScaleEstimator()
    assert est.estimate == 1.0 and est.scale == 1.0 and not est.ready
    _drive(est, 0.0, 7.0, 1.15, {"B": 9.0} | {"far": 1e6})  # approaching B only
    est.finish()
    assert len(est.segments) == 1
    assert not est.ready  # min_segments = 3
    assert est.scale == 1.0
    assert 1.0 < est.estimate < 1.15  # shrunk toward the prior


def test_segments_that_disagree_are_not_applied_until_more_agree() -> None:
    # NLOS-biased early segments (k 0.87, 0.92, 0.76 where the truth is 1.0, measured on
    # heavy-nlos): their spread holds the relay back until agreeing segments outvote them.
    est = ScaleEstimator()
    travel = 0.0
    for k in (0.87, 0.92, 0.76):
        travel = _drive(est, 11.0, 18.0, k, {"B": 9.0}, travel0=travel + 5.0)
        est.finish()
    assert len(est.segments) == 3 and est.spread > est.config.max_spread
    assert not est.ready and est.scale == 1.0
    for _ in range(6):
        travel = _drive(est, 11.0, 18.0, 1.0, {"B": 9.0}, travel0=travel + 5.0)
        est.finish()
    assert est.ready and est.spread <= est.config.max_spread
    assert est.scale == pytest.approx(1.0, abs=0.01)


def test_a_short_or_near_anchor_stretch_is_not_a_segment() -> None:
    est = ScaleEstimator()
    _drive(est, 8.0, 10.5, 1.15, {"B": 9.0})  # never 2 m from the anchor
    _drive(est, 11.5, 14.0, 1.15, {"B": 9.0})  # 2.5 m < min_span_m
    est.finish()
    assert est.segments == []


def test_nlos_samples_are_rejected_inside_a_segment() -> None:
    est = ScaleEstimator()
    _drive(est, 11.0, 18.0, 1.15, {"B": 9.0}, noise=0.02, nlos=(14.0, 14.6))
    est.finish()
    assert len(est.segments) == 1
    seg = est.segments[0]
    assert seg.k == pytest.approx(1.15, abs=0.01)
    assert seg.samples < 140  # the biased samples were dropped


def test_a_turn_or_an_anchor_change_cuts_the_segment() -> None:
    est = ScaleEstimator()
    travel = _drive(est, 11.0, 18.0, 1.15, {"B": 9.0}, yaw=0.0)
    # Turned round (heading changed by pi) and straight back: a new segment.
    _drive(est, 18.0, 11.0, 1.15, {"B": 9.0}, travel0=travel, yaw=math.pi)
    est.finish()
    assert len(est.segments) == 2
    assert all(s.k == pytest.approx(1.15, abs=0.01) for s in est.segments)


def test_an_outlying_segment_is_left_out_once_three_are_in() -> None:
    est = ScaleEstimator(ScaleConfig(sigma_segment=0.02))
    _drive(est, 0.0, 72.0, 1.10, ANCHORS)
    est.finish()
    n = len(est.segments)
    travel = 200.0
    _drive(est, 11.0, 18.0, 1.40, {"B": 9.0}, travel0=travel)  # a slipping stretch
    est.finish()
    assert len(est.segments) == n + 1
    assert est.estimate == pytest.approx(1.10, abs=0.005)


def test_an_implausible_slope_is_rejected() -> None:
    est = ScaleEstimator()
    _drive(est, 11.0, 30.0, 2.5, {"B": 9.0})  # 7.6 m of reported travel
    est.finish()
    assert est.segments == [] and est.rejected == 1


def test_scale_increment_scales_translation_in_the_body_frame_only() -> None:
    prev, cur = (1.0, 2.0, math.pi / 2), (1.0, 3.0, math.pi / 2 + 0.1)  # 1 m forward
    out = scale_increment(prev, cur, (10.0, 0.0, 0.0), 1.2)  # relayed pose heads along +x
    assert out[0] == pytest.approx(11.2) and out[1] == pytest.approx(0.0, abs=1e-12)
    assert out[2] == pytest.approx(0.1)


def test_the_relay_passes_through_until_ready_then_rescales_later_motion_only() -> None:
    relay = OdometryRelay()
    xs = np.arange(0.0, 80.0, 0.05)
    outs = []
    for i, x in enumerate(xs):
        out = relay.relay(float(x), 0.0, 0.0)
        outs.append(out[0])
        if i == 0:
            continue
        true_x = x * 1.15  # what the robot really travelled
        anchor = min(ANCHORS, key=lambda a: abs(ANCHORS[a] - true_x))
        relay.estimator.add(relay.travel_m, relay.yaw, anchor, abs(true_x - ANCHORS[anchor]))
    assert relay.travel_m == pytest.approx(xs[-1])
    first = next(i for i in range(1, len(outs)) if outs[i] - outs[i - 1] > 0.051)
    assert outs[first - 1] == pytest.approx(xs[first - 1])  # untouched before the estimate
    steps = np.diff(outs[first:])
    assert np.all(np.abs(steps) < 0.06)  # continuous: no jump when the scale changes
    assert steps[-1] == pytest.approx(0.05 * 1.15, rel=0.01)


def test_the_relay_refuses_a_non_finite_pose() -> None:
    relay = OdometryRelay()
    relay.relay(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="not finite"):
        relay.relay(math.nan, 0.0, 0.0)
    assert relay.relay(0.1, 0.0, 0.0) == (0.1, 0.0, 0.0)  # the bad pose corrupted nothing


def _segment(est: ScaleEstimator, k: float, travel: float) -> float:
    travel = _drive(est, 11.0, 18.0, k, {"B": 9.0}, travel0=travel + 5.0)
    est.finish()
    return travel


def test_the_check_says_pending_ok_hold_and_off_with_the_reason() -> None:
    est = ScaleEstimator()
    assert est.check == "pending" and est.reason == ""
    travel = 0.0
    for _ in range(3):
        travel = _segment(est, 1.1, travel)
    assert est.check == "ok" and est.reason == "" and est.scale == pytest.approx(1.1, abs=0.01)
    held = est.scale
    # The odometry stops fitting one scale: segments now disagree (slips, a changing load).
    for k in (0.95, 1.25, 0.85, 1.2, 0.9, 1.3):
        travel = _segment(est, k, travel)
    assert est.check == "hold" and est.scale == held  # neither followed nor dropped to 1
    assert f"holds the last agreed scale {held:.4f}" in est.reason and "0.950" in est.reason
    # Agreeing segments again: the latest window rules, the check clears.
    for _ in range(est.config.window):
        travel = _segment(est, 1.05, travel)
    assert est.check == "ok" and est.reason == ""
    assert est.scale == pytest.approx(1.05, abs=0.01)


def test_segments_that_never_agree_leave_the_scale_at_one() -> None:
    est = ScaleEstimator()
    travel = 0.0
    for k in (0.95, 1.25, 0.85, 1.2, 0.9, 1.3, 1.0, 1.15):
        travel = _segment(est, k, travel)
    assert est.check == "off" and est.scale == 1.0
    assert "the relay applies 1" in est.reason


def test_a_drifting_scale_is_followed_by_the_latest_segments() -> None:
    est = ScaleEstimator()
    travel = 0.0
    ks = np.linspace(1.00, 1.10, 16)  # 10 % over the run: wear, load
    for k in ks:
        travel = _segment(est, float(k), travel)
    # All sixteen would give ~1.05; the window's eight give the recent ~1.08.
    window = ks[-est.config.window:]
    assert est.scale == pytest.approx(float(np.mean(window)), abs=0.01)
    assert est.scale > float(np.mean(ks)) + 0.015
