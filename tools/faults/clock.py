"""``ClockStep``: step the wall clock of a process under test (``clockshift/sitecustomize``)."""

from __future__ import annotations

import os
from pathlib import Path

from tools.faults.procs import REPO

HOOK_DIR = Path(__file__).resolve().parent / "clockshift"
"""Directory holding the ``sitecustomize`` hook (first on the process's PYTHONPATH)."""


class ClockStep:
    """The offset file the hook reads, and the environment that enables it.

    Args:
        path: Offset file (created with offset 0).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.set(0.0)

    def env(self) -> dict[str, str]:
        """Environment for ``Proc``: the hook first on PYTHONPATH, then the repository."""
        return {"PYTHONPATH": f"{HOOK_DIR}{os.pathsep}{REPO}",
                "UWB_FAULT_CLOCK_FILE": str(self.path)}

    def set(self, offset_s: float) -> None:
        """Step the process's wall clock to real time + ``offset_s`` (atomically)."""
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(str(round(offset_s * 1e9)))
        tmp.replace(self.path)
