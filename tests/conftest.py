"""Shared fixtures: repository paths and the hand-out datasets folder."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from shared.config import SiteConfig

REPO = Path(__file__).resolve().parent.parent
DATASETS = REPO.parent / "shared" / "datasets"
SITE_EXAMPLE = REPO / "deploy" / "site.example.toml"


@pytest.fixture
def datasets() -> Path:
    """The real recordings folder; skips the test when it is absent."""
    if not DATASETS.is_dir():
        pytest.skip(f"datasets folder not present beside the repository ({DATASETS.name})")
    return DATASETS


def real_cartographer_built() -> bool:
    """Whether the real Cartographer library and its driver are built (``make cartographer``)."""
    try:
        from tools.sim.library_backend import require

        require()
    except Exception:  # any failure to load it means: not usable here
        return False
    return True


needs_real_cartographer = pytest.mark.skipif(
    not real_cartographer_built(),
    reason="the real Cartographer is not built (run `make cartographer`)")
"""Skips a test that needs the built library, saying how to build it."""


SHORT_SCENARIO = f'''name = "short"
description = "36 m out and back, biased odometry"
site_file = "{SITE_EXAMPLE.as_posix()}"
[motion]
far_x_m = 36.0
[odometry]
scale_error = -0.13
scale_error_sd = 0.0
[[lidar.features]]
kind = "recess"
x_m = 12.0
'''
"""A shorter run (36 m out and back, anchors B and A) with the paper corridor's biased
odometry, so Cartographer alone drifts measurably within a test's time budget."""


CORRIDOR_OPTIONS = ("odometry_scale", "across")
"""The example site's two corridor options, on in the file as shipped."""


def site_text_without_options(text: str | None = None) -> str:
    """The example site's text with its corridor options at their code defaults (off).

    Tests that set the options themselves, or that need a site without their set-up
    (no odometry or scans in a bag, an open layout), start from this.
    """
    text = SITE_EXAMPLE.read_text() if text is None else text
    lines = [f"# {ln}" if ln.split("=")[0].strip() in CORRIDOR_OPTIONS and "=" in ln
             and not ln.lstrip().startswith("#") else ln for ln in text.splitlines()]
    return "\n".join(lines) + "\n"


def site_without_options() -> SiteConfig:
    """The example site, decoded, with its corridor options off."""
    from shared.config import parse_site

    return parse_site(site_text_without_options(), str(SITE_EXAMPLE))
