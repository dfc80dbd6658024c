"""Shared fixtures: repository paths and the hand-out datasets folder."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DATASETS = REPO.parent / "shared" / "datasets"
SITE_EXAMPLE = REPO / "deploy" / "site.example.toml"


@pytest.fixture
def datasets() -> Path:
    """The real recordings folder; skips the test when it is absent."""
    if not DATASETS.is_dir():
        pytest.skip(f"datasets folder not present beside the repository ({DATASETS.name})")
    return DATASETS
