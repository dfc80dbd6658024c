"""Drift (eq. 2) with the horizontal range, and the least-squares drift velocity (eq. 3)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.core.drift import DriftVelocity, SideTracker, compute_drift, horizontal_range


def test_horizontal_range_removes_height_difference() -> None:
    assert horizontal_range(5.0, 3.0) == (4.0, False)
    assert horizontal_range(5.0, -3.0) == (4.0, False)
    r_h, clamped = horizontal_range(1.0, 1.7)  # shorter than the height difference
    assert r_h == 0.0 and clamped
    assert horizontal_range(1.7, 1.7) == (0.0, False)


def test_drift_uses_point_on_line_from_anchor() -> None:
    d = compute_drift(0.0, 0.0, 3.0, 4.0, 4.0)
    assert d.distance_m == 5.0
    assert d.drift_m == pytest.approx(1.0)
    assert (d.uwb_x, d.uwb_y) == (pytest.approx(2.4), pytest.approx(3.2))
    # eq. 2 literally: |P_carto - P_uwb|
    assert math.hypot(3.0 - d.uwb_x, 4.0 - d.uwb_y) == pytest.approx(d.drift_m)


def test_drift_pose_on_anchor_is_the_range() -> None:
    d = compute_drift(1.0, 2.0, 1.0, 2.0, 0.7)
    assert d.drift_m == 0.7 and math.isnan(d.uwb_x)


def test_slant_vs_horizontal_matters() -> None:
    # Anchor 1.7 m above the tag, robot 2 m away horizontally: the slant range alone
    # would report 0.62 m of drift for a perfect pose.
    slant = math.hypot(2.0, 1.7)
    r_h, _ = horizontal_range(slant, 1.7)
    assert compute_drift(0.0, 0.0, 2.0, 0.0, r_h).drift_m == pytest.approx(0.0, abs=1e-12)
    assert compute_drift(0.0, 0.0, 2.0, 0.0, slant).drift_m == pytest.approx(0.6249, abs=1e-3)


def test_velocity_needs_two_samples() -> None:
    v = DriftVelocity(10)
    assert v.value == 0.0
    v.add(0, 1.0)
    assert v.value == 0.0


def test_velocity_exact_on_uneven_spacing() -> None:
    v = DriftVelocity(10)
    for t_s in (0.0, 0.05, 0.07, 0.2, 0.21, 0.5):
        v.add(round(t_s * 1e9), 0.3 + 0.8 * t_s)
    assert v.value == pytest.approx(0.8, rel=1e-9)


def test_velocity_window_keeps_last_n() -> None:
    v = DriftVelocity(3)
    for k, d in enumerate([0.0, 0.0, 0.0, 1.0, 2.0, 3.0]):
        v.add(k * 1_000_000_000, d)
    assert len(v) == 3 and v.value == pytest.approx(1.0)


def test_velocity_duplicate_backwards_span_nan() -> None:
    v = DriftVelocity(10, max_span_s=1.0)
    v.add(0, 0.0)
    v.add(100_000_000, 5.0)
    v.add(100_000_000, 0.1)  # same stamp replaces
    assert v.value == pytest.approx(1.0)
    v.add(200_000_000, math.nan)  # ignored
    assert len(v) == 2
    v.add(50_000_000, 0.0)  # time went backwards: restart
    assert len(v) == 1
    v.add(5_000_000_000, 1.0)  # 4.95 s later: the old sample leaves the span
    assert len(v) == 1 and v.value == 0.0
    v.reset()
    assert len(v) == 0


def test_velocity_rejects_bad_window() -> None:
    with pytest.raises(ValueError, match="window"):
        DriftVelocity(1)


@given(
    st.lists(st.integers(1, 200), min_size=2, max_size=12),
    st.floats(-5, 5),
    st.floats(-3, 3),
)
def test_velocity_recovers_linear_trend(gaps_ms: list[int], a: float, b: float) -> None:
    v = DriftVelocity(len(gaps_ms) + 1)
    t = 1_700_000_000_000_000_000  # epoch stamps: no precision loss
    v.add(t, a)
    for g in gaps_ms:
        t += g * 1_000_000
        v.add(t, a + b * (t - 1_700_000_000_000_000_000) * 1e-9)
    assert v.value == pytest.approx(b, abs=1e-6)


def test_least_squares_beats_endpoint_on_noise() -> None:
    import numpy as np

    rng = np.random.default_rng(0)
    ls, ep = [], []
    for _ in range(300):
        v = DriftVelocity(10)
        ds = rng.normal(0, 0.05, 10)
        for k, d in enumerate(ds):
            v.add(k * 50_000_000, float(d))
        ls.append(v.value)
        ep.append((ds[-1] - ds[0]) / 0.45)
    assert np.std(ls) < 0.8 * np.std(ep)


def test_side_tracker_carries_the_last_fix_and_grows_its_uncertainty() -> None:
    tr = SideTracker(u0_m=0.3, drift_rate=0.2)
    p = tr.advance(2.0)
    assert p.along_m == 2.0 and p.uncertainty_m == 0.3  # the map starts at the robot
    tr.fix(2.0, 2.5)  # the fix says the robot is 0.5 m further than the pose
    p = tr.advance(3.0, max_step_m=2.0)
    assert p.along_m == pytest.approx(3.5) and p.uncertainty_m == pytest.approx(0.3 + 0.2)
    # a pose jump beyond what the robot can move (an optimization) counts in full
    p = tr.advance(5.0, max_step_m=0.5)
    assert p.uncertainty_m == pytest.approx(0.5 + 0.2 * 0.5 + 1.5)
    assert p.along_m == pytest.approx(5.5)
    tr.fix(5.0, 5.0)
    assert tr.advance(5.0).uncertainty_m == 0.3 and tr.offset_m == 0.0
    assert tr.advance(math.nan).uncertainty_m == 0.3  # a bad pose changes nothing
