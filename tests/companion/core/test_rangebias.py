"""Per-anchor range offsets from pass minima (companion.core.rangebias)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.rangebias import RangeBias

H = math.hypot(1.3, 0.8)  # across 1.3 m, anchor 0.8 m above the tag


def _pass(rb: RangeBias, xs: np.ndarray, bias: float, scale: float = 1.0, noise: float = 0.0,
          seed: int = 0, anchor: str = "B", anchor_x: float = 20.0) -> list[object]:
    # The pose reports scale × truth; the range carries a constant offset plus noise.
    rng = np.random.default_rng(seed)
    fits = []
    for x in xs:
        r = math.sqrt((x - anchor_x) ** 2 + H * H) + bias + noise * rng.standard_normal()
        f = rb.add(anchor, scale * x, r, H)
        if f is not None:
            fits.append(f)
    return fits


@pytest.mark.parametrize("bias", [-0.44, 0.0, 0.6])
def test_one_pass_recovers_the_offset_whatever_the_scale(bias: float) -> None:
    rb = RangeBias(prior_passes=0.0)
    fits = _pass(rb, np.arange(10.0, 30.0, 0.05), bias, scale=0.87, noise=0.03)
    assert len(fits) == 1
    assert rb.bias("B") == pytest.approx(bias, abs=0.05)
    assert rb.passes("B") == (1, 0)


def test_the_prior_shrinks_a_single_pass_and_more_passes_converge() -> None:
    rb = RangeBias(prior_passes=1.0)
    _pass(rb, np.arange(10.0, 30.0, 0.05), 0.5)
    assert rb.bias("B") == pytest.approx(0.25, abs=0.03)  # one pass against a prior of one
    _pass(rb, np.arange(30.0, 10.0, -0.05), 0.5)  # the way back is a second pass
    _pass(rb, np.arange(10.0, 30.0, 0.05), 0.5)
    assert rb.passes("B") == (3, 0)
    assert rb.bias("B") == pytest.approx(0.375, abs=0.03)


def test_no_estimate_before_the_robot_is_past_the_minimum() -> None:
    rb = RangeBias()
    assert _pass(rb, np.arange(10.0, 20.5, 0.05), 0.5) == []
    assert rb.bias("B") == 0.0 and rb.passes("B") == (0, 0)
    assert rb.bias("unknown") == 0.0


def test_a_turn_at_the_anchor_is_not_a_pass() -> None:
    rb = RangeBias()
    # Drive to abeam, turn round there and go back: the range never shows a minimum with
    # samples on both sides of it in one direction of travel.
    _pass(rb, np.arange(10.0, 20.0, 0.05), 0.5)
    assert _pass(rb, np.arange(20.0, 10.0, -0.05), 0.5) == []
    assert rb.passes("B") == (0, 0)


def test_an_nlos_episode_during_the_pass_is_dropped() -> None:
    rb = RangeBias()
    xs = np.arange(10.0, 30.0, 0.05)
    for x in xs:
        r = math.sqrt((x - 20.0) ** 2 + H * H)
        if 19.0 < x < 21.5:
            r += 0.8  # a body blocks the anchor right at the pass
        rb.add("B", x, r, H)
    assert rb.passes("B") == (0, 1)
    assert rb.bias("B") == 0.0


def test_bad_samples_and_bad_settings() -> None:
    rb = RangeBias()
    assert rb.add("B", math.nan, 3.0, H) is None
    assert rb.add("B", 1.0, math.inf, H) is None
    assert rb.passes("B") == (0, 0)
    with pytest.raises(ValueError, match="window_m"):
        RangeBias(window_m=1.0, min_side_m=2.0)


def test_anchors_are_independent() -> None:
    rb = RangeBias(prior_passes=0.0)
    _pass(rb, np.arange(10.0, 30.0, 0.05), 0.4, anchor="B")
    _pass(rb, np.arange(10.0, 30.0, 0.05), -0.3, anchor="C", anchor_x=15.0)
    assert rb.bias("B") == pytest.approx(0.4, abs=0.02)
    assert rb.bias("C") == pytest.approx(-0.3, abs=0.02)


def _drive_past_b(mode: str) -> list[float]:
    from companion.core.fusion import FusionCycle
    from tests.companion.helpers import pose, site, stamp, true_range, update

    s = site(range_bias=mode)
    a = s.anchor("B")
    assert a is not None
    fc = FusionCycle(s, "uwb")
    dz = a.z - s.robot.tag_height_m
    errors = []
    for k, x in enumerate(np.arange(3.0, 16.0, 0.05)):
        fc.on_ranges(update(stamp(k), {"B": true_range(s, "B", x, 1.27) + 0.5}, seq=k))
        out = fc.step(pose(k, float(x)))
        true_h = math.sqrt(true_range(s, "B", x, 1.27) ** 2 - dz * dz)
        errors.append(out.status.horizontal_range_m - true_h)
    return errors


def test_the_fusion_removes_an_anchor_offset_after_one_pass() -> None:
    off = _drive_past_b("off")
    est = _drive_past_b("estimate")
    # Before the pass the estimate has nothing and both are the same.
    assert est[:100] == pytest.approx(off[:100])
    # Well past the anchor, the offset is halved (one pass against a prior of one pass)
    # with the estimate, and left as it is without.
    assert off[-1] == pytest.approx(0.5, abs=0.02)
    assert est[-1] == pytest.approx(0.25, abs=0.05)
