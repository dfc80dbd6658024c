"""Landmark weight (eq. 4): factor values, bounds under arbitrary inputs."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.weights import clamp, compute_weight, transition_factor
from shared.config import FusionConfig

CFG = FusionConfig()


def w(**kw: object) -> tuple[float, object]:
    args: dict[str, object] = {
        "turnaround": False, "confidence": 1.0, "drift_m": 0.0, "distance_m": 0.0,
        "cycles_since_switch": 100, "ai_boost": 1.0,
    }
    args.update(kw)
    return compute_weight(CFG, **args)  # type: ignore[arg-type]


def test_paper_example() -> None:
    weight, f = w(confidence=0.9, drift_m=1.0, distance_m=5.0)
    assert weight == pytest.approx(10.0 * 0.9 * 0.8 * 0.75)
    assert f.base == 10.0 and f.drift == pytest.approx(0.8) and f.distance == pytest.approx(0.75)
    assert f.transition == 1.0 and f.ai_boost == 1.0


def test_turnaround_raises_base() -> None:
    assert w(turnaround=True)[0] == CFG.w_base_turnaround


def test_transition_ramp() -> None:
    assert [transition_factor(CFG, k) for k in (0, 4, 9, 50)] == [
        pytest.approx(0.1), pytest.approx(0.5), 1.0, 1.0
    ]


def test_factors_floor_and_boost_clip() -> None:
    weight, f = w(drift_m=50.0, distance_m=100.0, ai_boost=9.0)
    assert f.drift == CFG.min_factor and f.distance == CFG.min_factor
    assert f.ai_boost == CFG.ai_boost_max
    assert weight == pytest.approx(10.0 * CFG.min_factor**2 * 2.0)
    assert w(ai_boost=0.0)[1].ai_boost == CFG.ai_boost_min
    assert w(ai_boost=math.nan)[1].ai_boost == 1.0


def test_clamp_nan_is_low() -> None:
    assert clamp(math.nan, 0.1, 1.0) == 0.1


def test_max_weight_caps_product() -> None:
    cfg = FusionConfig(w_base=90.0, max_weight=100.0)
    weight, _ = compute_weight(
        cfg, turnaround=False, confidence=1.0, drift_m=0.0, distance_m=0.0,
        cycles_since_switch=99, ai_boost=2.0,
    )
    assert weight == 100.0


any_float = st.floats(allow_nan=True, allow_infinity=True)


@given(
    st.booleans(), any_float, any_float, any_float, st.integers(-10, 10_000), any_float,
    st.floats(0, 1000), st.floats(0, 1000), st.floats(0, 1), st.floats(1, 500),
)
def test_weight_never_leaves_bounds(
    turnaround: bool, conf: float, drift: float, dist: float, k: int, boost: float,
    w_base: float, w_turn: float, min_factor: float, max_weight: float,
) -> None:
    cfg = FusionConfig(
        w_base=w_base, w_base_turnaround=w_turn, min_factor=min_factor, max_weight=max_weight
    )
    weight, f = compute_weight(
        cfg, turnaround=turnaround, confidence=conf, drift_m=drift, distance_m=dist,
        cycles_since_switch=k, ai_boost=boost,
    )
    assert math.isfinite(weight) and 0.0 <= weight <= max_weight
    for v in (f.confidence, f.drift, f.distance, f.transition):
        assert min_factor <= v <= 1.0
    assert cfg.ai_boost_min <= f.ai_boost <= cfg.ai_boost_max
    assert 0.0 <= f.base <= max_weight
    product = f.base * f.confidence * f.drift * f.distance * f.transition * f.ai_boost
    assert weight == pytest.approx(min(product, max_weight))
