"""The real Cartographer in the lockstep loop (skips without `make cartographer`)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]


def test_real_when_not_built_is_exit_2_naming_make_cartographer(tmp_path: Path) -> None:
    # An empty cache: the library and the driver cannot be found there.
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "empty-cache")}
    for args in (["sim", "run", "--cartographer", "real", "--out", str(tmp_path / "o")],
                 ["evaluate", "--cartographer", "real", "--seeds", "1", "--out",
                  str(tmp_path / "e")]):
        p = subprocess.run([sys.executable, "-m", "tools.cli", *args], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        assert "make cartographer" in p.stderr
        assert not (tmp_path / "o" / "summary.json").exists()
