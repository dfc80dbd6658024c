"""Episodes, windows and splits (synthetic episodes, no simulator)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.core.features import N_FEATURES
from tools.train.dataset import (
    build_windows,
    episode_windows,
    norm_stats,
    split_seeds,
)
from tools.train.episode import Episode
from tools.train.expert import Expert


def synthetic(n: int = 40, seed: int = 0) -> Episode:
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(n, N_FEATURES)).astype(np.float32)
    feats[:, 0] = np.arange(n)  # row id, to check the windows
    valid = np.ones(n, bool)
    valid[[i for i in (5, 17) if i < n]] = False
    feats[~valid] = np.nan
    rerr = rng.normal(scale=0.3, size=n)
    rerr[::7] = np.nan
    return Episode(
        scenario="syn",
        seed=seed,
        mode="uwb",
        expert=None,
        features=feats,
        valid=valid,
        landmark=rng.random(n) > 0.2,
        pose_err_along=rng.normal(scale=1.0, size=n),
        pose_err=np.abs(rng.normal(scale=1.0, size=n)),
        range_err=rerr,
        turnaround=np.zeros(n, bool),
        cycles_since_switch=np.arange(n, dtype=np.int64),
        boost=np.ones(n),
    )


def test_windows_skip_unpushed_rows_and_label_last() -> None:
    ep = synthetic()
    labels = np.arange(len(ep), dtype=np.float64)
    x, y, w = episode_windows(ep, labels, 10)
    pushed = np.flatnonzero(ep.valid)
    assert len(y) == len(pushed) - 9
    assert np.isfinite(x).all()
    for i in range(len(y)):
        ids = x[i, :, 0].astype(int)
        assert list(ids) == list(pushed[i : i + 10])  # consecutive pushed rows
        assert y[i] == ids[-1]  # labelled at the newest row
        assert w[i] == (1.0 if ep.landmark[ids[-1]] else pytest.approx(0.1))


def test_short_episode_gives_no_windows() -> None:
    ep = synthetic(n=8)
    x, y, _ = episode_windows(ep, np.ones(8), 10)
    assert x.shape == (0, 10, N_FEATURES) and len(y) == 0


def test_build_windows_labels_with_the_expert_and_strides() -> None:
    eps = [synthetic(seed=1), synthetic(seed=2)]
    e = Expert("t")
    full = build_windows(eps, e, 10)
    half = build_windows(eps, e, 10, stride=2)
    assert len(half) == sum((len(np.flatnonzero(p.valid)) - 9 + 1) // 2 for p in eps)
    assert set(full.episode.tolist()) == {0, 1}
    assert ((full.y >= 0.3) & (full.y <= 2.0)).all()
    assert np.allclose(full.y[full.episode == 0][:5], eps[0].labels(e)[np.flatnonzero(
        eps[0].valid)[9:14]])


def test_norm_stats_floor() -> None:
    x = np.zeros((4, 10, N_FEATURES), np.float32)
    x[..., 1] = np.arange(4)[:, None]
    mean, std = norm_stats(x)
    assert len(mean) == len(std) == N_FEATURES
    assert std[0] == pytest.approx(1e-3) and std[1] == pytest.approx(np.std(np.arange(4)))
    assert mean[1] == pytest.approx(1.5)


def test_splits_disjoint() -> None:
    s = [set(split_seeds(k, 50)) for k in ("train", "val", "test")]  # type: ignore[arg-type]
    assert not (s[0] & s[1]) and not (s[0] & s[2]) and not (s[1] & s[2])
    with pytest.raises(ValueError):
        split_seeds("train", 1000)


def test_save_load_roundtrip(tmp_path: Path) -> None:
    ep = synthetic()
    ep.expert = "paper"
    ep.save(tmp_path / "e.npz")
    back = Episode.load(tmp_path / "e.npz")
    assert back.scenario == "syn" and back.seed == 0 and back.expert == "paper"
    assert np.array_equal(back.features, ep.features, equal_nan=True)
    assert np.array_equal(back.range_err, ep.range_err, equal_nan=True)
    assert back.metrics() == ep.metrics()
