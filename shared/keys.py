"""Zenoh key expressions of the project, in one place, parameterised by robot id."""

from __future__ import annotations

import re
from typing import Final

from shared.errors import KeyExprError

PREFIX: Final = "uwbcarto"
_ROBOT_RE: Final = re.compile(r"^[A-Za-z0-9_\-.]+$")


def check_robot(robot: str) -> str:
    """Return ``robot`` if it is a valid single key chunk, else raise ``KeyExprError``.

    A robot id becomes one chunk of every key, so it must not contain ``/`` or
    the Zenoh wildcard/special characters ``* $ ? #``.
    """
    if not _ROBOT_RE.fullmatch(robot):
        raise KeyExprError(
            f"robot id {robot!r} is not a valid key chunk: use letters, digits, '_', '-', '.'"
        )
    return robot


def ranges(robot: str) -> str:
    """Key of the edge's range records."""
    return f"{PREFIX}/{check_robot(robot)}/edge/ranges"


def health(robot: str) -> str:
    """Key of the edge's 1 Hz health records."""
    return f"{PREFIX}/{check_robot(robot)}/edge/health"


def edge_alive(robot: str) -> str:
    """Liveliness token key held by a running edge daemon."""
    return f"{PREFIX}/{check_robot(robot)}/edge/alive"


def status(robot: str) -> str:
    """Key of the companion's per-cycle status records."""
    return f"{PREFIX}/{check_robot(robot)}/companion/status"


def companion_alive(robot: str) -> str:
    """Liveliness token key held by a running companion."""
    return f"{PREFIX}/{check_robot(robot)}/companion/alive"


def resume_state(robot: str) -> str:
    """Key of the companion's ``ResumeState`` (about 1 Hz).

    The companion publishes on it; the robot's edge daemon subscribes, keeps the latest and
    answers queries on the same key, which a companion started again asks at start.
    """
    return f"{PREFIX}/{check_robot(robot)}/companion/state"


def sim_truth(robot: str) -> str:
    """Key of the simulator's true pose (``geometry_msgs/PoseStamped`` CDR, site frame).

    Only a simulator publishes here; ``uwb-carto view`` and ``record`` show and keep it.
    """
    return f"{PREFIX}/{check_robot(robot)}/sim/truth"
