"""Resuming after a companion restart: the core objects' state()/restore() and the loop's rules."""

from __future__ import annotations

import math

import msgspec
import pytest

from companion.core.drift import SideTracker
from companion.core.loop import CompanionLoop
from companion.core.odomscale import OdometryRelay, ScaleEstimator, Segment
from companion.core.rangebias import RangeBias
from companion.core.rangeside import RangeSide
from companion.core.zones import ZoneTracker
from shared import records as r
from shared.config import load_site
from tests.conftest import SITE_EXAMPLE

# Three agreeing segments (ScaleConfig.min_segments): the scale is ready, ~1.099.
SEGMENTS = [Segment("A", 1.1, 10.0, 100, 0.01), Segment("B", 1.1, 10.0, 100, 0.01),
            Segment("C", 1.1, 10.0, 100, 0.01)]


def raw_path(n: int) -> list[tuple[float, float, float]]:
    """A raw odometry path with turns: 5 cm steps, heading swinging ±0.6 rad."""
    out, x, y = [], 3.0, -1.0
    for i in range(n):
        yaw = math.remainder(0.4 + 0.6 * math.sin(i / 40.0), math.tau)
        x, y = x + 0.05 * math.cos(yaw), y + 0.05 * math.sin(yaw)
        out.append((x, y, yaw))
    return out


def through_the_wire(state: r.RelayOdometryState) -> r.RelayOdometryState:
    """The state as a restarted companion gets it: encoded, decoded and checked."""
    rec = r.ResumeState(r.SCHEMA_VERSION, r.RESUME_FORMAT, "bot", 1, 1, state, None)
    back = r.decode_resume_state(r.encode(rec)).relay
    assert back is not None
    return back


def ready_relay() -> OdometryRelay:
    relay = OdometryRelay()
    relay.estimator.segments[:] = SEGMENTS
    assert relay.estimator.ready and relay.estimator.scale > 1.09
    return relay


@pytest.mark.parametrize("gap", [0, 37])
def test_a_restored_relay_continues_the_relayed_trajectory(gap: int) -> None:
    # One relay runs the whole path; another runs the first part, its state goes through
    # the wire into a third (the restarted companion), which misses `gap` poses (the
    # outage) and relays the rest: the relayed poses are the same.
    path = raw_path(400)
    whole = ready_relay()
    expected = [whole.relay(*p) for p in path]
    first = ready_relay()
    for p in path[:200]:
        first.relay(*p)
    state = first.state()
    assert state is not None and state.out != state.raw  # scaled: relayed ≠ raw
    resumed = OdometryRelay()
    resumed.restore(through_the_wire(state))
    assert resumed.estimator.scale == pytest.approx(whole.estimator.scale, abs=0)
    got = [resumed.relay(*p) for p in path[200 + gap:]]
    for g, e in zip(got, expected[200 + gap:], strict=True):
        assert g == pytest.approx(e, abs=1e-9)


def test_a_fresh_relay_jumps_where_a_restored_one_does_not() -> None:
    # The failure the restore removes: a new relay passes the first pose through, so the
    # relayed trajectory jumps by (scale - 1) x the distance travelled.
    path = raw_path(300)
    old = ready_relay()
    for p in path[:250]:
        old.relay(*p)
    last = old.relay(*path[250])
    fresh = ready_relay()
    jump = math.dist(fresh.relay(*path[251])[:2], last[:2])
    assert jump > 0.5  # ~0.1 x 12.5 m
    resumed = OdometryRelay()
    state = old.state()
    assert state is not None
    resumed.restore(state)
    assert math.dist(resumed.relay(*path[251])[:2], last[:2]) < 0.06  # one 5 cm step x 1.1


def test_restore_refuses_a_relay_that_has_relayed() -> None:
    relay = ready_relay()
    relay.relay(0.0, 0.0, 0.0)
    state = relay.state()
    assert state is not None
    with pytest.raises(ValueError, match="fresh"):
        relay.restore(state)
    assert OdometryRelay().state() is None  # no pose yet: nothing to resume


def _segment_samples(est: ScaleEstimator, d0: float, d1: float, k: float,
                     anchor: str = "A") -> None:
    d = d0
    while d < d1:
        est.add(d, 0.0, anchor, 3.0 + k * (d - d0))
        d += 0.05


def test_the_estimator_goes_on_with_its_open_segment() -> None:
    # A segment interrupted by the restart is finished by the resumed estimator as the
    # uninterrupted one finishes it: same segments, same scale.
    whole = ScaleEstimator()
    _segment_samples(whole, 0.0, 12.0, 1.08)
    whole.finish()
    part = ScaleEstimator()
    _segment_samples(part, 0.0, 6.0, 1.08)
    state = part.state()
    assert state.open is not None and len(state.open.travel_m) > 100
    resumed = ScaleEstimator()
    resumed.restore(msgspec.msgpack.decode(msgspec.msgpack.encode(state), type=r.ScaleState))
    d = 6.0
    while d < 12.0:  # the samples the uninterrupted one got after 6 m
        resumed.add(d, 0.0, "A", 3.0 + 1.08 * d)
        d += 0.05
    resumed.finish()
    assert len(whole.segments) == 1
    assert resumed.segments[0].k == pytest.approx(whole.segments[0].k, abs=1e-6)
    assert resumed.estimate == pytest.approx(whole.estimate, abs=1e-6)


def test_side_rangeside_bias_and_zone_round_trip() -> None:
    site = load_site(SITE_EXAMPLE)
    side = SideTracker(0.5, 0.05)
    side.advance(3.0)
    side.fix(3.0, 3.4)
    side.advance(5.0)
    other = SideTracker(0.5, 0.05)
    other.restore(side.state())
    assert other.advance(6.0) == side.advance(6.0)
    rs = RangeSide()
    for i in range(30):
        rs.advance(i * 0.05)
        rs.add("A", 4.0 - i * 0.05)
    fitted = rs.estimate("A", 3.0)
    assert fitted.side == -1 and not fitted.held
    rs2 = RangeSide()
    rs2.restore(rs.state())
    assert rs2.along_m == rs.along_m
    # No samples carried: the side is held (the robot is within the hold distance).
    held = rs2.estimate("A", 3.0)
    assert (held.side, held.slope, held.held) == (-1, fitted.slope, True)
    bias = RangeBias()
    bias.restore((r.BiasAnchor("A", (0.2, 0.3), 1),))
    assert bias.bias("A") == pytest.approx(0.5 / 3) and bias.passes("A") == (2, 1)
    assert RangeBias().bias("A") == 0.0
    zt = ZoneTracker(site)
    zt.update(1.0)
    for _ in range(5):
        zt.update(1.2)
    st = zt.state()
    assert st is not None and st.since == 5
    zt2 = ZoneTracker(site)
    assert zt2.restore(st) and zt2.state() == st
    assert not ZoneTracker(site).restore(msgspec.structs.replace(st, zone="nowhere"))


def relay_site() -> object:
    site = load_site(SITE_EXAMPLE)
    return msgspec.structs.replace(
        site, fusion=msgspec.structs.replace(site.fusion, odometry_scale="estimate"))


def test_the_loop_resumes_from_a_saved_state_and_says_so() -> None:
    site = relay_site()
    old = CompanionLoop(site)  # type: ignore[arg-type]
    assert old.relay is not None
    old.relay.estimator.segments[:] = SEGMENTS
    for p in raw_path(100):
        old.on_odometry(*p)
    now = 5_000_000_000_000
    state = r.decode_resume_state(r.encode(old.resume_state("bot", now)))
    new = CompanionLoop(site)  # type: ignore[arg-type]
    notice = new.restore(state, "bot", now + 2_000_000_000)
    assert notice.level == "info" and "2.0 s ago" in notice.text and "1.09" in notice.text
    assert new.odometry_scale == old.odometry_scale and new.counters()["resumed"] == 1
    nxt = raw_path(101)[-1]
    assert new.on_odometry(*nxt) == pytest.approx(old.on_odometry(*nxt), abs=1e-12)


@pytest.mark.parametrize(("robot", "age_s", "why"), [
    ("other", 1.0, "robot 'bot'"),
    ("bot", 31.0, "31.0 s old"),
    ("bot", -40.0, "ahead of this clock"),
])
def test_the_loop_refuses_a_foreign_or_stale_state(robot: str, age_s: float, why: str) -> None:
    site = relay_site()
    old = CompanionLoop(site)  # type: ignore[arg-type]
    old.on_odometry(1.0, 2.0, 0.3)
    now = 5_000_000_000_000
    state = old.resume_state("bot", now)
    new = CompanionLoop(site)  # type: ignore[arg-type]
    notice = new.restore(state, robot, now + round(age_s * 1e9))
    assert notice.level == "warning" and why in notice.text and "starting fresh" in notice.text
    assert new.counters()["resume_refused"] == 1 and new.counters()["resumed"] == 0
    assert new.relay is not None and not new.relay.started
    assert new.on_odometry(7.0, 8.0, 0.1) == (7.0, 8.0, 0.1)  # fresh: passed through


def test_the_loop_refuses_a_state_once_it_has_run() -> None:
    site = relay_site()
    old = CompanionLoop(site)  # type: ignore[arg-type]
    old.on_odometry(1.0, 2.0, 0.3)
    state = old.resume_state("bot", 10)
    running = CompanionLoop(site)  # type: ignore[arg-type]
    running.on_odometry(0.0, 0.0, 0.0)
    notice = running.restore(state, "bot", 10)
    assert notice.level == "warning" and "run already" in notice.text


def test_a_held_scale_is_resumed_held() -> None:
    relay = ready_relay()
    held = relay.estimator.scale
    # Segments that disagree after the estimate was applied: the scale is held.
    relay.estimator.segments.extend([Segment("D", 0.95, 10.0, 100, 0.01),
                                     Segment("A", 1.3, 10.0, 100, 0.01),
                                     Segment("B", 0.9, 10.0, 100, 0.01)])
    assert relay.estimator.check == "hold" and relay.estimator.scale == held
    relay.relay(0.0, 0.0, 0.0)
    new = OdometryRelay()
    new.restore(through_the_wire(relay.state()))  # type: ignore[arg-type]
    assert new.estimator.check == "hold" and new.estimator.scale == held
