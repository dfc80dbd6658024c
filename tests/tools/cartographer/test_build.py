"""``tools/cartographer/build.sh`` refuses a missing or wrong archive with a clear error."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

from tests.conftest import REPO

BUILD = REPO / "tools" / "cartographer" / "build.sh"


def _run(tarball: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "XDG_CACHE_HOME": str(tmp_path),
           "UWB_CARTO_TARBALL": str(tarball)}
    return subprocess.run(["bash", str(BUILD), "lib"], env=env, capture_output=True, text=True,
                          timeout=60, check=False)


def test_missing_archive_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "cartographer-877157a0.tar.gz"
    res = _run(missing, tmp_path)
    assert res.returncode != 0
    assert str(missing) in res.stderr and "not found" in res.stderr
    assert not (tmp_path / "uwb-carto").exists()


def test_wrong_archive_is_refused(tmp_path: Path) -> None:
    fake = tmp_path / "cartographer-877157a0.tar.gz"
    fake.write_bytes(b"not the archive")
    res = _run(fake, tmp_path)
    assert res.returncode != 0
    assert hashlib.sha256(b"not the archive").hexdigest() in res.stderr
    assert "expected c5f4152c" in res.stderr
    assert not (tmp_path / "uwb-carto").exists()


def test_unknown_step(tmp_path: Path) -> None:
    res = subprocess.run(["bash", str(BUILD), "everything"], capture_output=True, text=True,
                         timeout=60, check=False, env={"PATH": "/usr/bin:/bin",
                                                       "HOME": str(tmp_path)})
    assert res.returncode != 0
    assert "unknown step" in res.stderr
