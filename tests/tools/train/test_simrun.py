"""The expert in the real lockstep loop on a short scenario: labels, features, conversion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.core.features import N_FEATURES
from tests.conftest import REPO
from tools.train.dataset import build_windows
from tools.train.episode import Job
from tools.train.expert import Expert

pytest.importorskip("tools.sim.lockstep", reason="the simulator (tools.sim) is not available")
from tools.train.simrun import simulate

PAPER = REPO / "tools" / "sim" / "scenarios" / "paper-corridor.toml"


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    text = PAPER.read_text()
    site = (REPO / "deploy" / "site.example.toml").as_posix()
    text = text.replace('site_file = "../../../deploy/site.example.toml"', f'site_file = "{site}"')
    text = text.replace('name = "paper-corridor"', 'name = "short"', 1)
    text = text.replace("pose_rate_hz = 20.0", "pose_rate_hz = 20.0\nduration_s = 25.0", 1)
    p = tmp_path_factory.mktemp("sc") / "short.toml"
    p.write_text(text)
    return p


def test_expert_policy_matches_relabelling(short_scenario: Path) -> None:
    e = Expert("t", pose_lo_m=0.0, pose_hi_m=0.2)
    ep = simulate(Job(str(short_scenario), 5, "expert", e))
    assert ep.mode == "expert" and ep.expert == "t" and len(ep) > 400
    assert ep.landmark.sum() > 100
    # The policy (own zone tracker, before the step) and the relabelling (from the status
    # records) agree on every landmark cycle: the boost the fusion applied is the label.
    lab = ep.labels(e)
    assert np.allclose(lab[ep.landmark], ep.boost[ep.landmark], atol=1e-12)
    assert np.isfinite(ep.features[ep.valid]).all() and ep.features.shape[1] == N_FEATURES
    w = build_windows([ep], e, 10)
    assert len(w) == ep.valid.sum() - 9


def test_uwb_episode(short_scenario: Path) -> None:
    ep = simulate(Job(str(short_scenario), 5, "uwb"))
    assert (ep.boost == 1.0).all()
    m = ep.metrics()
    assert 0 <= m["mean_m"] <= m["max_m"] and m["rmse_m"] >= m["mean_m"]


def test_episodes_are_reproducible(short_scenario: Path) -> None:
    e = Expert("t")
    a = simulate(Job(str(short_scenario), 9, "expert", e))
    b = simulate(Job(str(short_scenario), 9, "expert", e))
    assert np.array_equal(a.features, b.features, equal_nan=True)
    assert np.array_equal(a.pose_err, b.pose_err) and np.array_equal(a.boost, b.boost)
