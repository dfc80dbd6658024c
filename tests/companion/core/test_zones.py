"""Zone tracking: adjacency, cooldown (halved in turnarounds), hysteresis, glitches."""

from __future__ import annotations

import itertools
import logging

import pytest

from companion.core.zones import ZoneMap, ZoneTracker
from tests.companion.helpers import site, with_corridor


def names(tracker: ZoneTracker, xs: list[float]) -> list[str]:
    return [tracker.update(x).zone.name for x in xs]


def test_zone_map_locates_paper_zones() -> None:
    zm = ZoneMap(site())
    assert [zm.locate(x).name for x in (-3.0, 0.0, 17.99, 18.0, 35.9, 36.0, 53.9, 54.0, 99.0)] == [
        "B", "B", "B", "A", "A", "C", "C", "D", "D"
    ]
    assert zm.in_turnaround(1.0) and zm.in_turnaround(-2.0) and zm.in_turnaround(68.5)
    assert not zm.in_turnaround(4.0) and not zm.in_turnaround(30.0) and not zm.in_turnaround(67.9)


def test_axis_y_uses_y() -> None:
    zm = ZoneMap(with_corridor(site(), axis="y"))
    assert zm.along(1.0, 40.0) == 40.0


def test_first_update_sets_zone_without_cooldown() -> None:
    t = ZoneTracker(site())
    st = t.update(40.0)
    assert st.zone.name == "C" and st.switched and st.cycles_since_switch == 0
    assert st.switches == 0


def test_adjacent_transition_after_cooldown() -> None:
    t = ZoneTracker(site())
    t.update(10.0)
    states = [t.update(18.5) for _ in range(25)]
    switched_at = [i + 1 for i, s in enumerate(states) if s.switched]
    assert switched_at == [20]  # 20 cycles after the initial zone
    assert states[-1].zone.name == "A" and states[-1].switches == 1


def test_oscillation_within_hysteresis_never_switches() -> None:
    t = ZoneTracker(site())
    names(t, [17.0] * 30)
    seq = [18.0 + (0.2 if k % 2 else -0.2) for k in range(400)]  # ±0.2 m at the boundary
    assert set(names(t, seq)) == {"B"}


def test_oscillation_beyond_hysteresis_switches_at_most_once_per_cooldown() -> None:
    t = ZoneTracker(site())
    names(t, [17.0] * 30)
    states = [t.update(18.0 + (0.6 if k % 2 else -0.6)) for k in range(400)]
    sw = [k for k, s in enumerate(states) if s.switched]
    assert len(sw) >= 5  # it does follow the pose...
    assert all(b - a >= 20 for a, b in itertools.pairwise(sw))  # ...but never faster


def test_paper_rule_without_spatial_margin_still_rate_limited() -> None:
    t = ZoneTracker(site(zone_hysteresis_m=0.0))
    names(t, [17.0] * 30)
    states = [t.update(18.0 + (0.01 if k % 2 else -0.01)) for k in range(200)]
    sw = [k for k, s in enumerate(states) if s.switched]
    assert 5 <= len(sw) <= 11
    assert all(b - a >= 20 for a, b in itertools.pairwise(sw))


@pytest.mark.parametrize(("turnaround_m", "expected"), [(4.0, 20), (20.0, 10)])
def test_cooldown_halved_in_turnaround(turnaround_m: float, expected: int) -> None:
    # With a 20 m turnaround the B/A boundary at 18 m lies inside it.
    s = with_corridor(site(), turnaround_m=turnaround_m)
    t = ZoneTracker(s)
    t.update(10.0)
    states = [t.update(18.5) for _ in range(30)]
    first = next(i + 1 for i, st in enumerate(states) if st.switched)
    assert first == expected
    assert states[0].cooldown == expected
    assert states[0].turnaround is (turnaround_m > 18.5)


def test_jump_b_to_c_rejected_logged_and_counted(caplog: pytest.LogCaptureFixture) -> None:
    t = ZoneTracker(site())
    names(t, [10.0] * 30)
    with caplog.at_level(logging.WARNING, logger="companion.core.zones"):
        st = t.update(40.0)
    assert st.zone.name == "B" and st.located.name == "C"
    assert st.glitch and st.glitches == 1 and not st.switched
    assert any("B -> C" in r.getMessage() for r in caplog.records)
    back = t.update(10.1)
    assert back.zone.name == "B" and not back.glitch and back.glitches == 1
    t.update(45.0)
    assert t.update(10.0).glitches == 2


def test_persistent_jump_accepted_as_relocalisation() -> None:
    t = ZoneTracker(site(zone_jump_accept_cycles=40))
    names(t, [10.0] * 30)
    states = [t.update(40.0) for _ in range(40)]
    assert all(s.glitch for s in states[:39]) and states[39].switched
    assert states[39].zone.name == "C" and not states[39].glitch and states[39].glitches == 1


def test_out_and_back_visits_zones_in_order() -> None:
    t = ZoneTracker(site())
    xs = [k * 0.05 for k in range(1441)] + [72.0 - k * 0.05 for k in range(1441)]
    seen: list[str] = []
    for x in xs:
        z = t.update(x).zone.name
        if not seen or seen[-1] != z:
            seen.append(z)
    assert seen == ["B", "A", "C", "D", "C", "A", "B"]
