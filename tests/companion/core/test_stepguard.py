"""The NLOS step guard: longer-than-plausible range steps refused, everything else let through."""

from __future__ import annotations

import pytest

from companion.core.stepguard import StepGuard

S = 1_000_000_000


def test_a_step_up_is_refused_a_step_down_and_slow_drift_are_not() -> None:
    g = StepGuard(step_m=0.5, rate_mps=0.2, hold_s=10.0)
    assert not g.check("A", 0, 0.1)  # the first range sets the reference
    assert not g.check("A", S // 10, 0.15)
    assert g.check("A", 2 * S // 10, 2.1)  # NLOS onset: +2 m in 0.1 s
    assert g.check("A", 3 * S // 10, 2.0)  # still the old reference
    assert not g.check("A", 4 * S // 10, 0.2)  # the bias went: back within the allowance
    assert not g.check("A", 5 * S // 10, -1.5)  # shorter never refused (NLOS cannot shorten)
    # Slow pose drift: 0.15 m/s against a 0.2 m/s allowance never trips the guard.
    inn = -1.5
    for k in range(6, 200):
        inn += 0.015
        assert not g.check("A", k * S // 10, inn)
    assert g.refusals == 2
    # Anchors are independent.
    assert not g.check("B", 0, 3.0)


def test_the_allowance_grows_with_time_since_the_reference() -> None:
    g = StepGuard(step_m=0.5, rate_mps=0.2, hold_s=10.0)
    assert not g.check("A", 0, 0.0)
    assert g.check("A", 1 * S, 0.71)  # 0.5 + 0.2 · 1 s = 0.7
    assert not g.check("A", 2 * S, 0.89)  # 0.5 + 0.2 · 2 s = 0.9


def test_a_refusal_lasts_at_most_hold_s_then_the_range_re_anchors() -> None:
    g = StepGuard(step_m=0.3, rate_mps=0.0, hold_s=2.0)
    assert not g.check("A", 0, 0.0)
    refused = [g.check("A", k * S // 10, 1.0) for k in range(1, 40)]
    assert all(refused[:20]) and not refused[20]  # 2.1 s after the reference: re-anchored
    assert not any(refused[21:])  # the new level is the reference now
    g.reset()
    assert not g.check("A", 100 * S, 5.0)  # forgotten


def test_bad_thresholds_are_rejected() -> None:
    for kw in ({"step_m": 0.0, "rate_mps": 0.1, "hold_s": 1.0},
               {"step_m": 0.5, "rate_mps": -0.1, "hold_s": 1.0},
               {"step_m": 0.5, "rate_mps": 0.1, "hold_s": -1.0}):
        with pytest.raises(ValueError, match="step guard"):
            StepGuard(**kw)
