"""``make demo``: the live closed loop on the simulated paper corridor over loopback."""

from __future__ import annotations

import sys


def main() -> int:
    """Run the demo (not built yet: needs the simulator and companion app issues)."""
    print(
        "uwb-carto demo: the live closed loop is not built yet; it lands with the "
        "simulator and companion-app issues.\nFor now: `make test` runs the suite, "
        "`uwb-edge check-config deploy/site.example.toml` validates the example site."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
