"""The pipeline on real recordings (development files only; skipped without datasets)."""

from __future__ import annotations

from pathlib import Path

from shared.config import EdgeFilterConfig
from tools.evaluate import edge_realdata


def test_trolley_fast_filter_removes_noise_with_little_lag(datasets: Path) -> None:
    # Three anchor-tag pairs (a0-t1, a1-t0, a4-t1) keep this test short; the tool runs all 24.
    res = edge_realdata.evaluate_trolley(datasets, EdgeFilterConfig(), pairs=[1, 3, 13])
    for r in res["pairs"]:
        assert r.accepted > 0.98
        assert r.filt_jitter < 0.5 * r.raw_jitter
        assert r.filt_jitter < r.scalar_jitter
        assert r.filt_sigma <= r.raw_sigma + 0.005
        assert 0.0 <= r.filt_lag_s - r.raw_lag_s < 0.05
        # The README's figures: bias -0.05..+0.46 m, robust σ 0.08..0.33 m.
        assert -0.06 < r.raw_bias < 0.47 and 0.05 < r.raw_sigma < 0.34


def test_walker_stuck_and_wild_readings_are_flagged(datasets: Path) -> None:
    res = edge_realdata.evaluate_walker(datasets, EdgeFilterConfig())
    o = res["overall"]
    assert o["stuck"] > 2000  # blockingbeacon b3d: one value for the whole run
    assert o["stuck_flagged_fraction"] > 0.95
    assert o["extreme"] > 20 and o["extreme_rejected"] == o["extreme"]
    assert o["b1d_min_m"] < -280 and o["b1d_max_m"] > 230
    assert o["wild_rejected_fraction"] > 0.7
    assert o["false_rejection_fraction"] < 0.03
    assert sum(r["false_stuck"] for r in res["rows"]) == 0
