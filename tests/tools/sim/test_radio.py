"""The radio model's statistics match its configuration; its lines parse with the real parser."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from edge.protocols import get_parser
from edge.protocols.base import Frame
from tools.sim.radio import simulate_radio
from tools.sim.scenario import RadioConfig, load_scenario
from tools.sim.world import Truth


def _static_truth(duration_s: float, x: float = 30.0) -> Truth:
    t = np.arange(0.0, duration_s, 0.05)
    n = t.size
    z = np.zeros(n)
    return Truth(t, np.full(n, x), np.full(n, 1.27), z, z, z, z.astype(np.int8),
                 np.full(n, -1, dtype=np.int16))


def _run(radio: RadioConfig, duration_s: float = 2000.0, seed: int = 3):  # type: ignore[no-untyped-def]
    base = load_scenario("paper-corridor")
    sc = msgspec.structs.replace(base.scenario, radio=radio)
    loaded = msgspec.structs.replace(base, scenario=sc)
    return simulate_radio(loaded, _static_truth(duration_s), np.random.default_rng(seed))


def test_los_noise_and_offsets() -> None:
    cfg = RadioConfig(los_sigma_m=0.05, offset_sd_m=0.0, offsets_m={"A": 0.12}, nlos_fraction=0.0,
                      dropout_probability=0.0, spike_probability=0.0)
    tr = _run(cfg)
    err = tr.error
    n = err.shape[0]
    assert np.isfinite(err).all()
    # Quantisation to 1 cm adds 0.01²/12 to the variance.
    expected = math.sqrt(0.05**2 + 0.01**2 / 12)
    for j, a in enumerate(tr.anchors):
        sd = err[:, j].std()
        assert abs(sd - expected) < 4 * expected / math.sqrt(2 * n)
        want = 0.12 if a == "A" else 0.0
        assert abs(err[:, j].mean() - want) < 4 * expected / math.sqrt(n)


def test_nlos_fraction_duration_and_positive_bias() -> None:
    cfg = RadioConfig(los_sigma_m=0.05, offset_sd_m=0.0, nlos_fraction=0.2,
                      nlos_mean_duration_s=1.0, nlos_bias_median_m=0.5, nlos_bias_shape=0.6,
                      nlos_sigma_m=0.0, dropout_probability=0.0, spike_probability=0.0)
    tr = _run(cfg)
    n = tr.nlos.size
    # A Markov chain's samples are correlated: inflate the binomial variance.
    p_exit = 1.0 / (cfg.nlos_mean_duration_s * cfg.update_rate_hz)
    p_enter = p_exit * 0.2 / 0.8
    rho = 1.0 - p_exit - p_enter
    se = math.sqrt(0.2 * 0.8 / n * (1 + rho) / (1 - rho))
    assert abs(tr.nlos.mean() - 0.2) < 4 * se
    # Mean episode length in updates ≈ 1 / p_exit.
    col = tr.nlos[:, 0].astype(int)
    starts = np.flatnonzero(np.diff(col) == 1)
    ends = np.flatnonzero(np.diff(col) == -1)
    lengths = (ends[ends > starts[0]][: len(starts) - 1] - starts[: len(starts) - 1])
    assert abs(lengths.mean() - 1.0 / p_exit) < 0.15 / p_exit
    bias = tr.error[tr.nlos]
    los = tr.error[~tr.nlos]
    assert abs(los.mean()) < 0.01
    assert bias.mean() > 0.4 and np.median(bias) == pytest.approx(0.5, abs=0.08)
    # Heavy tail: log-normal mean exceeds the median.
    assert bias.mean() > np.median(bias)


def test_dropout_and_spike_rates() -> None:
    cfg = RadioConfig(los_sigma_m=0.05, offset_sd_m=0.0, nlos_fraction=0.0,
                      dropout_probability=0.1, spike_probability=0.02, spike_min_m=2.0,
                      spike_max_m=5.0)
    tr = _run(cfg, duration_s=1000.0)
    n = tr.measured.size
    missing = np.isnan(tr.measured).mean()
    assert abs(missing - 0.1) < 4 * math.sqrt(0.09 / n)
    assert abs(tr.spike.mean() - 0.02) < 4 * math.sqrt(0.02 * 0.98 / n)
    big = np.abs(tr.error[tr.spike & np.isfinite(tr.measured)])
    assert big.min() >= 2.0 - 0.01 and big.max() <= 5.0 + 0.01


def test_outage_window_and_radio_range() -> None:
    from tools.sim.scenario import Outage

    cfg = RadioConfig(outages=[Outage("C", 10.0, 20.0)], max_range_m=40.0, dropout_probability=0.0)
    tr = _run(cfg, duration_s=30.0)
    j = tr.anchors.index("C")
    inside = (tr.t >= 10.0) & (tr.t < 20.0)
    assert np.isnan(tr.measured[inside, j]).all()
    assert np.isfinite(tr.measured[~inside, j]).all()
    far = tr.true_range > 40.0
    assert np.isnan(tr.measured[far]).all()


def test_lines_go_through_the_real_parser() -> None:
    tr = _run(RadioConfig(), duration_s=20.0)
    parser = get_parser("dwm1001-lec")
    events = parser.feed(b"".join(tr.lines))
    frames = [e for e in events if isinstance(e, Frame)]
    assert len(frames) == sum(1 for ln in tr.lines if ln)
    k = next(i for i, ln in enumerate(tr.lines) if ln)
    got = {r.anchor: r.range_m for r in frames[0].ranges}
    for j, dev in enumerate(tr.device_ids):
        if math.isfinite(tr.measured[k, j]):
            assert got[dev] == pytest.approx(tr.measured[k, j], abs=1e-9)
