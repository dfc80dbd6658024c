"""Training on generated corridors: member specs, names and cache keys (tools.train)."""

from __future__ import annotations

import pytest

from tools.sim.family import TRAIN_BASE, generate
from tools.train.episode import Job
from tools.train.train import family_members, parse_args


def test_training_members_start_at_train_base() -> None:
    specs = family_members("corridor", 3)
    assert specs == [f"family:corridor:{TRAIN_BASE + i}" for i in range(3)]
    assert family_members("", 0) == []
    with pytest.raises(ValueError, match="family name"):
        family_members("", 2)
    with pytest.raises(ValueError, match=">= 0"):
        family_members("corridor", -1)


def test_cli_keeps_member_specs_and_checks_the_count() -> None:
    cfg = parse_args(["--scenario", "family:corridor:100007", "--family", "corridor",
                      "--family-count", "2"])
    assert cfg.scenarios == ["family:corridor:100007"]
    assert (cfg.family, cfg.family_count) == ("corridor", 2)
    with pytest.raises(SystemExit):
        parse_args(["--family-count", "2"])


def test_member_cache_key_names_the_member_and_changes_with_it() -> None:
    a = Job(f"family:corridor:{TRAIN_BASE}", 1, "uwb").key()
    b = Job(f"family:corridor:{TRAIN_BASE + 1}", 1, "uwb").key()
    assert a.startswith(f"family-corridor-{TRAIN_BASE}-uwb-1-")
    assert a != b
    # The member a spec names is a real generated corridor.
    assert generate("corridor", TRAIN_BASE).site.anchors
