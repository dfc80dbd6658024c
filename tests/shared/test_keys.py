"""Zenoh keys are pinned and robot ids are validated."""

import pytest

from shared import keys
from shared.errors import KeyExprError


def test_keys_pinned() -> None:
    assert keys.ranges("bot1") == "uwbcarto/bot1/edge/ranges"
    assert keys.health("bot1") == "uwbcarto/bot1/edge/health"
    assert keys.status("bot1") == "uwbcarto/bot1/companion/status"
    assert keys.edge_alive("bot1") == "uwbcarto/bot1/edge/alive"
    assert keys.resume_state("bot1") == "uwbcarto/bot1/companion/state"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x$y", "q?", "#"])
def test_bad_robot_ids(bad: str) -> None:
    with pytest.raises(KeyExprError):
        keys.ranges(bad)
