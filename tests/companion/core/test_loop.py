"""The sans-I/O companion loop: rate gate, degraded mode, counters, status, notices."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from companion.core.fusion import Pose2D
from companion.core.loop import CompanionLoop, Notice, Published, first_published
from shared.config import with_companion
from shared.records import SCHEMA_VERSION, EdgeHealth, Reason
from tests.companion.helpers import DT, T0, pose, site, stamp, true_range, update

MS = 1_000_000


def fresh(**companion: object) -> CompanionLoop:
    return CompanionLoop(with_companion(site(), **companion))


def feed_range(loop: CompanionLoop, k: int, seq: int, x: float = 10.0) -> list[object]:
    s = loop.site
    return list(loop.on_ranges(update(stamp(k), {"B": true_range(s, "B", x, 1.27)}, seq=seq),
                               stamp(k)))


def cycle(loop: CompanionLoop, k: int, x: float = 10.0) -> Published | None:
    return first_published(loop.on_pose(pose(k, x), stamp(k)))


def test_landmark_once_ranges_flow_and_edge_stale_before() -> None:
    loop = fresh()
    out = cycle(loop, 0)
    assert out is not None and out.landmarks == ()
    assert out.status.reason == Reason.EDGE_STALE and out.status.seq == 1
    feed_range(loop, 1, 1)
    out = cycle(loop, 1)
    assert out is not None and len(out.landmarks) == 1 and out.status.reason is None
    assert out.frame == "base_link" and out.stamp_ns == stamp(1) and out.features is not None
    # no record for longer than companion.edge_timeout_s (0.3 s) on the injected clock
    out = cycle(loop, 8)
    assert out is not None and out.landmarks == () and out.status.reason == "edge_stale"
    assert out.status.anchor is None and out.status.weight == 0.0


def test_edge_lost_when_the_token_goes_and_recovery() -> None:
    loop = fresh()
    loop.on_alive(True, stamp(0))
    feed_range(loop, 0, 1)
    assert cycle(loop, 0).landmarks  # type: ignore[union-attr]
    notices = loop.on_alive(False, stamp(1))
    assert any(isinstance(n, Notice) and "gone" in n.text for n in notices)
    feed_range(loop, 1, 2)
    out = cycle(loop, 1)
    assert out is not None and out.status.reason == "edge_lost" and not out.status.edge_alive
    loop.on_alive(True, stamp(2))
    feed_range(loop, 2, 3)
    out = cycle(loop, 2)
    assert out is not None and out.landmarks and out.status.edge_alive


def test_baseline_is_never_degraded_into_another_reason() -> None:
    loop = fresh(mode="baseline")
    out = cycle(loop, 0)
    assert out is not None and out.status.reason == "baseline"


def test_gaps_counted_once_restart_and_out_of_order_not_gaps() -> None:
    loop = fresh()
    for k, seq in enumerate((1, 2, 5, 6)):
        feed_range(loop, k, seq)
    assert loop.counters()["seq_gaps"] == 2
    # older stamp and lower seq: reordered on the way, rejected
    out = feed_range(loop, 1, 3)
    assert loop.counters()["out_of_order"] == 1
    assert any(isinstance(n, Notice) and "out of order" in n.text for n in out)
    # lower seq but a newer stamp: the edge restarted
    feed_range(loop, 10, 1)
    c = loop.counters()
    assert c["edge_restarts"] == 1 and c["seq_gaps"] == 2 and c["ranges"] == 5
    st = cycle(loop, 10)
    assert st is not None and st.status.seq_gaps == 2 and st.status.out_of_order == 1


def test_rate_gate_on_a_grid_keeps_a_jittery_20_hz() -> None:
    loop = fresh(max_rate_hz=20.0)
    feed_range(loop, 0, 1)
    # /tf at 20 Hz with ±5 ms jitter: every pose runs a cycle (a strict "stamp - last >=
    # period" gate, the old replay's, skipped every one that came a little early)
    ran = 0
    for k in range(40):
        st = T0 + k * DT + (-5 if k % 2 else 5) * MS
        ran += first_published(loop.on_pose(Pose2D(st, 10.0, 1.27, 0.0), st)) is not None
    assert ran == 40
    # 100 Hz poses: one cycle per 50 ms
    loop = fresh(max_rate_hz=20.0)
    ran = 0
    for k in range(100):
        st = T0 + k * 10 * MS
        ran += first_published(loop.on_pose(Pose2D(st, 10.0, 1.27, 0.0), st)) is not None
    assert ran == 21  # 0 ms, then 40, 90, ... 990 ms: the grid with its early tolerance


def test_pose_stall_gives_pose_stale_lists_at_the_cycle_rate() -> None:
    loop = fresh()
    feed_range(loop, 0, 1)
    cycle(loop, 0)
    assert loop.tick(stamp(5)) == []  # 0.25 s: not stalled yet
    outs = [first_published(loop.tick(stamp(0) + t * MS)) for t in range(500, 1000, 10)]
    got = [o for o in outs if o is not None]
    assert 9 <= len(got) <= 11  # at max_rate_hz, not at every tick
    assert all(o.status.reason == "pose_stale" and o.landmarks == () for o in got)


def test_pose_error_and_message_error() -> None:
    loop = CompanionLoop(site())
    pub = first_published(loop.on_pose_error(stamp(0), "no map->odom yet", stamp(0)))
    assert pub is not None and pub.status.reason == "no_pose" and pub.landmarks == ()
    assert loop.counters()["pose_errors"] == 1
    (bad,) = loop.on_pose_message_error("/tf message dropped: junk")
    assert isinstance(bad, Notice) and bad.level == "warning" and bad.text.startswith("/tf")
    assert loop.counters()["tf_errors"] == 1


def test_status_carries_the_loop_fields_once() -> None:
    loop = fresh(clock_tolerance_ms=100.0)
    loop.bridge_text = "ros2dds"
    u = update(stamp(0) - 500 * MS, {"B": 2.0}, seq=1)  # edge clock 0.5 s behind
    out = loop.on_ranges(u, stamp(0))
    assert any(isinstance(n, Notice) and "edge clock" in n.text for n in out)
    pub = cycle(loop, 0)
    assert pub is not None
    st = pub.status
    assert st.bridge == "ros2dds" and not st.clock_ok
    assert st.clock_offset_ms == pytest.approx(500.0)
    assert [p.status.seq for p in filter(None, (cycle(loop, k) for k in (1, 2)))] == [2, 3]


def _run_ids(ids: list[str], seconds: float = 5.0) -> tuple[CompanionLoop, list[object]]:
    """A loop fed ranges under ``ids`` (the tag's ids) and poses at 20 Hz."""
    loop = fresh()
    outs: list[object] = []
    for k in range(round(seconds * 20)):
        rs = {i: true_range(loop.site, "B", 10.0, 1.27) for i in ids}
        outs += loop.on_ranges(update(stamp(k), rs, seq=k), stamp(k))
        outs += loop.on_pose(pose(k, 10.0), stamp(k))
    return loop, outs


def test_ids_that_match_no_anchor_raise_a_site_warning_naming_both_sets() -> None:
    loop, outs = _run_ids(["1A2B", "C0DE"])
    warns = [o for o in outs if isinstance(o, Notice) and "match no anchor" in o.text]
    assert len(warns) == 1 and warns[0].level == "warning"
    text = warns[0].text
    assert "['1A2B', 'C0DE']" in text and "['A', 'B', 'C', 'D']" in text
    assert "set device_id" in text and "no anchor of the site has reported" in text
    pubs = [o for o in outs if isinstance(o, Published)]
    # Not before UNKNOWN_IDS_AFTER_S (3 s), then in every status record.
    assert pubs[40].status.site_warning == ""
    assert pubs[-1].status.site_warning == text
    assert pubs[-1].status.unknown_ids == ("1A2B", "C0DE")
    assert all(not p.landmarks for p in pubs)
    said = loop.summary_warnings()
    assert said[0].startswith("mode uwb published no landmark in 100 cycles (reasons: ")
    assert "unknown_anchor" in said[0] and said[1] == text


def test_records_without_any_site_anchor_raise_a_site_warning_within_seconds() -> None:
    # A site id no device prints (N0): the edge's parser drops every group, so each
    # record a simulated tag's line gives carries no range at all.
    loop, outs = _run_ids([])
    warns = [o for o in outs if isinstance(o, Notice) and o.level == "warning"
             and "none carries a range from an anchor of the site" in o.text]
    assert len(warns) == 1, outs
    assert "['A', 'B', 'C', 'D']" in warns[0].text and "check-config" in warns[0].text
    pubs = [o for o in outs if isinstance(o, Published)]
    first = next(i for i, p in enumerate(pubs) if p.status.site_warning)
    assert 55 <= first <= 65  # UNKNOWN_IDS_AFTER_S (3 s) at 20 Hz, not at the end of the run
    assert pubs[-1].status.site_warning == warns[0].text and pubs[-1].status.unknown_ids == ()
    assert warns[0].text in loop.summary_warnings()
    # A site anchor reporting clears it.
    out = feed_range(loop, 200, 1000)
    assert loop.last_status is not None
    assert any(isinstance(o, Notice) and "the site's anchors arrive" in o.text for o in out)
    assert cycle(loop, 200).status.site_warning == ""  # type: ignore[union-attr]


def test_an_outage_after_site_anchors_reported_is_no_site_warning() -> None:
    loop = fresh()
    for k in range(20):
        feed_range(loop, k, k + 1)
        cycle(loop, k)
    outs: list[object] = []
    for k in range(20, 120):
        outs += loop.on_ranges(update(stamp(k), {}, seq=k + 1), stamp(k))
        outs += loop.on_pose(pose(k, 10.0), stamp(k))
    assert not [o for o in outs if isinstance(o, Notice) and o.level == "warning"]


def _health(seq: int, frames: int, errors: int) -> EdgeHealth:
    return EdgeHealth(SCHEMA_VERSION, stamp(seq), seq, "open", "serial:///dev/uwb0", frames,
                      errors, 0, 0, 0, ())


def test_edge_health_counting_parse_errors_without_records_raises_a_site_warning() -> None:
    # The live edge publishes no record for a frame whose every group failed: only its
    # health says that it reads the tag.
    loop = fresh()
    outs: list[object] = []
    for k in range(120):  # 6 s of poses at 20 Hz, a health record every second
        if k % 20 == 0:
            outs += loop.on_health(_health(k // 20, 10 * k, 40 * k), stamp(k))
        outs += loop.on_pose(pose(k, 10.0), stamp(k))
    warns = [o for o in outs if isinstance(o, Notice) and o.level == "warning"
             and "parses the tag's frames" in o.text]
    assert len(warns) == 1 and "parse errors" in warns[0].text
    assert "['A', 'B', 'C', 'D']" in warns[0].text
    assert loop.last_status is not None and loop.last_status.site_warning == warns[0].text
    out = feed_range(loop, 121, 1)
    assert any(isinstance(o, Notice) and "range records arrive" in o.text for o in out)
    assert cycle(loop, 121).status.site_warning == ""  # type: ignore[union-attr]


def test_edge_health_with_ranges_flowing_or_no_parse_errors_raises_nothing() -> None:
    for errors_per_s in (0, 40):
        loop = fresh()
        outs: list[object] = []
        for k in range(120):
            if k % 20 == 0:
                outs += loop.on_health(_health(k // 20, 10 * k, errors_per_s * k), stamp(k))
            if errors_per_s:
                outs += feed_range(loop, k, k + 1)
            outs += loop.on_pose(pose(k, 10.0), stamp(k))
        assert not [o for o in outs if isinstance(o, Notice) and o.level == "warning"
                    and "parses the tag's frames" in o.text]


def test_known_ids_raise_no_warning() -> None:
    loop, outs = _run_ids(["B"])
    assert not [o for o in outs if isinstance(o, Notice) and o.level == "warning"]
    assert loop.summary_warnings() == []
    assert any(isinstance(o, Published) and o.landmarks for o in outs)


def _drive_with_odometry(loop: CompanionLoop, k_true: float, metres: float) -> list[float]:
    """Drive along the corridor at 1 m/s; the wheels report distance / k_true."""
    s = loop.site
    relayed = []
    for k in range(round(metres / 0.05)):
        x = 0.5 + 0.05 * k  # true (and, here, Cartographer's) along position
        relayed.append(loop.on_odometry((x - 0.5) / k_true, 0.0, 0.0)[0])
        ranges: dict[str, float | None] = {a.id: true_range(s, a.id, x, 1.27) for a in s.anchors}
        loop.on_ranges(update(stamp(k), ranges, seq=k + 1), stamp(k))
        loop.on_pose(pose(k, x), stamp(k))
    return relayed


def test_odometry_relay_learns_the_scale_from_the_cycles_and_rescales_later_motion() -> None:
    loop = CompanionLoop(with_companion(site(odometry_scale="estimate")), mode="uwb")
    assert loop.relay is not None and loop.odometry_scale == 1.0
    relayed = _drive_with_odometry(loop, 1.15, 60.0)
    est = loop.relay.estimator
    assert est.ready and loop.odometry_scale == pytest.approx(1.15, abs=0.01)
    steps = [b - a for a, b in itertools.pairwise(relayed)]
    assert steps[0] == pytest.approx(0.05 / 1.15)  # raw until the estimate is ready
    assert steps[-1] == pytest.approx(0.05, rel=0.01)  # then the true distance
    st = loop.last_status
    assert st is not None and st.odometry_scale == loop.odometry_scale
    assert st.odometry_segments == len(est.segments) >= 2


@pytest.mark.parametrize(("scale", "mode"), [("off", "uwb"), ("estimate", "baseline")])
def test_odometry_passes_through_when_the_relay_is_off(scale: str, mode: str) -> None:
    loop = CompanionLoop(with_companion(site(odometry_scale=scale)), mode=mode)  # type: ignore[arg-type]
    assert loop.relay is None
    relayed = _drive_with_odometry(loop, 1.15, 30.0)
    assert relayed[-1] == pytest.approx((0.5 + 0.05 * 599 - 0.5) / 1.15)
    assert loop.odometry_scale == 1.0


def test_a_non_finite_odometry_pose_is_a_companion_error_and_corrupts_nothing() -> None:
    from companion.errors import CompanionError

    loop = CompanionLoop(with_companion(site(odometry_scale="estimate")), mode="uwb")
    loop.on_odometry(0.0, 0.0, 0.0)
    with pytest.raises(CompanionError, match="not finite"):
        loop.on_odometry(float("inf"), 0.0, 0.0)
    assert loop.on_odometry(0.2, 0.0, 0.0) == (0.2, 0.0, 0.0)


def test_a_self_check_stepping_in_is_warned_once_and_carried_in_the_status() -> None:
    from tests.companion.core.test_wallcheck import _drive

    loop = fresh()  # the example site: both corridor options on
    walls = loop.fusion.walls
    assert walls is not None and loop.relay is not None
    feed_range(loop, 0, 1)
    out = cycle(loop, 0)
    assert out is not None
    st = out.status
    assert (st.walls_check, st.scale_check, st.option_warning) == ("pending", "pending", "")
    rng = np.random.default_rng(1)
    _drive(walls, 0.5, rng)  # a pass at which the walls stand 0.5 m off the site's lines
    outs = loop.on_pose(pose(1, 10.05), stamp(1))
    warnings = [o for o in outs if isinstance(o, Notice) and o.level == "warning"]
    assert len(warnings) == 1 and "across = walls, self-check: the walls" in warnings[0].text
    out = first_published(outs)
    assert out is not None and out.status.walls_check == "corrected"
    assert out.status.walls_offset_m == pytest.approx(0.5, abs=0.05)
    assert out.status.option_warning.startswith("across = walls: the walls are +0.")
    assert "at anchor A" in out.status.option_warning
    # Said once: the next cycles carry the reason without a new warning.
    outs = loop.on_pose(pose(2, 10.1), stamp(2))
    assert not [o for o in outs if isinstance(o, Notice)]
    _drive(walls, 0.0, rng)
    outs = loop.on_pose(pose(3, 10.15), stamp(3))
    assert any(isinstance(o, Notice) and "fits again" in o.text for o in outs)
    out = first_published(outs)
    assert out is not None and out.status.walls_check == "ok" and out.status.option_warning == ""
