"""Behaviour of the range pipeline on synthetic sequences with known faults."""

from __future__ import annotations

import math
import random

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.pipeline import RangePipeline
from edge.protocols.base import Frame, RawRange
from shared.config import load_site
from shared.errors import ConfigError
from shared.records import RangeFlag, decode_range_update, encode
from tests.conftest import SITE_EXAMPLE

from .helpers import DT_NS, NS, feed, make_pipeline

REJECTING = RangeFlag.rejecting()


def noisy(level: float, n: int, sigma: float = 0.05, seed: int = 1) -> list[float]:
    rng = random.Random(seed)
    return [round(level + rng.gauss(0.0, sigma), 2) for _ in range(n)]


def test_first_sample_resets_and_is_accepted() -> None:
    (r,) = feed(make_pipeline(), [5.0])
    assert r.flags == RangeFlag.FILTER_RESET
    assert r.filtered_mm == 5000 and r.raw_mm == 5000
    assert 700 <= r.confidence_pm <= 1000
    assert r.usable


def test_step_is_gated_then_reinitialised_at_the_new_level() -> None:
    p = make_pipeline(max_gated_in_row=5)
    before = feed(p, noisy(10.0, 30))
    assert all(not (r.flags & REJECTING) for r in before)
    after = feed(p, noisy(12.0, 20, seed=2), t0=30 * DT_NS)
    assert [bool(r.flags & RangeFlag.GATED) for r in after[:5]] == [True] * 5
    assert all(r.confidence_pm == 0 for r in after[:5])
    assert after[5].flags & RangeFlag.FILTER_RESET and after[5].usable
    assert abs(after[5].filtered_m - after[5].raw_m) < 1e-3
    # Converged on the new level, and accepted from then on.
    assert all(r.usable for r in after[5:])
    assert abs(after[-1].filtered_m - 12.0) < 0.08


def test_single_spike_is_rejected_and_does_not_move_the_estimate() -> None:
    p = make_pipeline()
    values = noisy(8.0, 40)
    values[25] = 13.0
    out = feed(p, values)
    assert out[25].flags == RangeFlag.GATED and out[25].confidence_pm == 0
    assert out[25].raw_mm == 13000
    assert out[25].filtered_m == pytest.approx(out[24].filtered_m, abs=0.05)
    assert all(r.usable for i, r in enumerate(out) if i != 25)
    assert not any(r.flags & RangeFlag.FILTER_RESET for r in out[1:])


def test_ramp_at_robot_speed_is_tracked_and_not_rate_flagged() -> None:
    p = make_pipeline()
    rng = random.Random(3)
    values = [5.0 + 1.2 * i * 0.1 + rng.gauss(0.0, 0.05) for i in range(100)]
    out = feed(p, values)
    assert all(r.usable for r in out)
    assert not any(r.flags & RangeFlag.RATE for r in out)
    # The filter tracks the ramp; smoothing adds a fraction of a sample of lag.
    assert abs(out[-1].filtered_m - (5.0 + 1.2 * 9.9)) < 0.15


def test_range_rate_beyond_top_speed_is_rate_flagged_with_lower_confidence() -> None:
    p = make_pipeline()
    rng = random.Random(4)
    values = [5.0 + 3.0 * i * 0.1 + rng.gauss(0.0, 0.03) for i in range(60)]
    out = feed(p, values)
    tail = out[30:]
    assert all(r.flags & RangeFlag.RATE for r in tail if r.usable)
    assert all(r.confidence_pm <= 850 for r in tail if r.usable)


def test_stuck_value_is_flagged_after_stuck_s_and_rejected() -> None:
    p = make_pipeline(stuck_s=2.0)
    out = feed(p, [10.0] * 40)  # 4 s of the identical reading at 10 Hz
    stuck = [bool(r.flags & RangeFlag.STUCK) for r in out]
    assert stuck == [False] * 20 + [True] * 20  # from t - first >= 2.0 s
    assert all(r.confidence_pm == 0 and not r.usable for r in out[20:])
    (health,) = [h for h in p.anchor_health(39 * DT_NS) if h.anchor == "A"]
    assert health.state == "stuck"
    # A changing reading ends it.
    (r,) = feed(p, [10.05], t0=40 * DT_NS)
    assert not r.flags & RangeFlag.STUCK
    assert p.anchor_health(40 * DT_NS)[0].state != "stuck"


def test_dead_and_never_seen_anchors_in_health() -> None:
    p = make_pipeline(dead_s=3.0)
    feed(p, noisy(5.0, 10))  # A until t = 0.9 s; B never
    a, b = p.anchor_health(int(0.95 * NS))  # rate window (-0.05, 0.95] s: all 10
    assert (a.anchor, a.state, b.anchor, b.state) == ("A", "ok", "B", "never")
    assert a.rate_hz == pytest.approx(10.0) and a.last_age_ms == 50
    assert p.anchor_health(int(0.95 * NS), period_s=0.25)[0].rate_hz == pytest.approx(8.0)
    assert b.last_age_ms == -1
    assert p.anchor_health(int(3.8 * NS))[0].state == "ok"
    a, _ = p.anchor_health(int(3.9 * NS))
    assert a.state == "dead" and a.rate_hz == 0.0 and a.last_age_ms == 3000


def test_nan_inf_negative_are_rejected_without_touching_the_filter() -> None:
    p = make_pipeline()
    ref = make_pipeline()
    good = noisy(6.0, 20)
    feed(p, good)
    feed(ref, good)
    bad = feed(p, [math.nan, math.inf, -math.inf, -0.5], t0=20 * DT_NS)
    assert [r.flags for r in bad] == [RangeFlag.NOT_FINITE] * 3 + [RangeFlag.NEGATIVE]
    assert [r.raw_mm for r in bad] == [None, None, None, -500]
    assert all(r.confidence_pm == 0 and r.filtered_mm is not None for r in bad)
    # The next good sample gives the same result as without the bad ones
    # (they advanced no filter state; the filter predicts over the whole dt).
    (x,) = feed(p, [6.02], t0=24 * DT_NS)
    (y,) = feed(ref, [6.02], t0=24 * DT_NS)
    assert x == y and x.usable


def test_out_of_range_after_calibration() -> None:
    p = make_pipeline()
    out = [p.process_range(i * DT_NS, "A", v) for i, v in enumerate([0.1, 40.5, 0.25, 39.9])]
    assert [r.flags & (RangeFlag.BELOW_MIN | RangeFlag.ABOVE_MAX) for r in out] == [
        RangeFlag.BELOW_MIN, RangeFlag.ABOVE_MAX, 0, 0
    ]
    # B is calibrated (0.934 * r + 0.02): raw 42.8 m is 39.995 m, inside its 40 m limit.
    (b,) = feed(p, [42.8], anchor="B")
    assert b.usable and b.raw_mm == 42800 and b.filtered_mm == round((0.934 * 42.8 + 0.02) * 1000)
    (b2,) = feed(p, [42.9], anchor="B", t0=DT_NS)
    assert b2.flags & RangeFlag.ABOVE_MAX


def test_calibration_applies_scale_and_offset() -> None:
    p = make_pipeline()
    out = feed(p, noisy(10.0, 50, sigma=0.02), anchor="B")
    raw_mean = sum(r.raw_m for r in out) / len(out)
    assert out[-1].filtered_m == pytest.approx(0.934 * raw_mean + 0.02, abs=0.03)
    assert out[0].raw_m == pytest.approx(round(10.0 + random.Random(1).gauss(0, 0.02), 2))


def test_time_backwards_is_rejected_and_leaves_state_untouched() -> None:
    p = make_pipeline()
    ref = make_pipeline()
    vals = noisy(7.0, 10)
    feed(p, vals)
    feed(ref, vals)
    back = p.process_range(5 * DT_NS, "A", 7.5)
    assert back.flags == RangeFlag.TIME_BACKWARDS and back.confidence_pm == 0
    assert back.raw_mm == 7500
    (x,) = feed(p, [7.03], t0=10 * DT_NS)
    (y,) = feed(ref, [7.03], t0=10 * DT_NS)
    assert x == y
    assert p.anchor_health(10 * DT_NS)[0].rejected == 1


def test_equal_stamp_is_accepted() -> None:
    p = make_pipeline()
    feed(p, noisy(7.0, 10))
    r = p.process_range(9 * DT_NS, "A", 7.01)
    assert r.usable and not r.flags & RangeFlag.TIME_BACKWARDS


def test_long_gap_resets_the_filter() -> None:
    p = make_pipeline(reset_gap_s=2.0)
    feed(p, noisy(7.0, 10))
    (r,) = feed(p, [9.0], t0=9 * DT_NS + int(2.5 * NS))
    assert r.flags & RangeFlag.FILTER_RESET and r.usable and r.filtered_mm == 9000
    (r2,) = feed(p, [9.02], t0=9 * DT_NS + int(2.6 * NS))
    assert not r2.flags & RangeFlag.FILTER_RESET


def test_gap_shorter_than_reset_is_bridged() -> None:
    p = make_pipeline(reset_gap_s=2.0)
    feed(p, noisy(7.0, 10))
    (r,) = feed(p, [7.01], t0=9 * DT_NS + int(1.5 * NS))
    assert not r.flags & RangeFlag.FILTER_RESET and r.usable


def test_alternating_readings_are_unstable() -> None:
    p = make_pipeline()
    out = feed(p, [10.0 + (0.3 if i % 2 else -0.3) for i in range(40)])
    tail = [r for r in out[15:] if r.usable]
    assert tail and all(r.flags & RangeFlag.UNSTABLE for r in tail)
    assert max(r.confidence_pm for r in tail) <= 850
    # A clean stream has high confidence.
    clean = feed(make_pipeline(), noisy(10.0, 40, sigma=0.03))
    assert min(r.confidence_pm for r in clean[5:]) >= 900


def test_unknown_and_device_ids() -> None:
    p = make_pipeline()
    f = Frame("csv", (RawRange("022E", 3.0, rx_power_dbm=-78.45), RawRange("BEEF", 4.0)))
    u = p.process(123, f)
    a, unk = u.ranges
    assert a.anchor == "A" and a.usable and a.rx_power_cdbm == -7845
    assert unk.anchor == "BEEF" and unk.flags == RangeFlag.UNKNOWN_ANCHOR
    assert unk.raw_mm == 4000 and unk.filtered_mm is None and unk.confidence_pm == 0
    assert p.unknown_ranges == 1


def test_process_assigns_consecutive_seq_and_keeps_order() -> None:
    p = make_pipeline()
    frame = Frame("csv", (RawRange("B", 5.0), RawRange("A", 4.0)))
    seqs = [p.process(i * DT_NS, frame).seq for i in range(5)]
    assert seqs == [0, 1, 2, 3, 4]
    assert [r.anchor for r in p.process(5 * DT_NS, frame).ranges] == ["B", "A"]
    assert p.next_seq == 6
    assert p.process(6 * DT_NS, Frame("csv", ())).ranges == ()


def test_huge_values_still_encode() -> None:
    p = make_pipeline()
    u = p.process(0, Frame("csv", (RawRange("A", 1e300, rx_power_dbm=-1e300),)))
    (r,) = u.ranges
    assert r.flags & RangeFlag.ABOVE_MAX and r.raw_mm == 2**31 - 1
    assert decode_range_update(encode(u)) == u


def test_filterpy_impl_gives_the_same_output() -> None:
    values = [*noisy(6.0, 30), 12.0, *noisy(6.2, 30, seed=5)]
    fast = feed(make_pipeline(), values)
    ref = feed(make_pipeline(kalman_impl="filterpy"), values)
    assert [(r.flags, r.filtered_mm, r.confidence_pm) for r in fast] == [
        (r.flags, r.filtered_mm, r.confidence_pm) for r in ref
    ]


@pytest.mark.parametrize(
    ("field", "value"),
    [("gate_sigma", 0.0), ("range_sigma_m", -1.0), ("stability_window", 1),
     ("min_confidence", 1.5), ("inconsistent_sigma", 1.0), ("dead_s", math.nan)],
)
def test_bad_tuning_is_a_config_error(field: str, value: float) -> None:
    # The rules live in shared.config's Structs: the decode of the site file rejects it.
    from shared.config import parse_site

    lines = [x for x in SITE_EXAMPLE.read_text().splitlines() if not x.startswith(f"{field} =")]
    text = "\n".join(lines).replace("[edge]\n", f"[edge]\n{field} = {value}\n")
    with pytest.raises(ConfigError, match=r"site\.toml.*" + ("" if field == "inconsistent_sigma"
                                                              else rf"\$\.edge\.{field}")):
        parse_site(text, "site.toml")


def test_example_site_builds() -> None:
    p = RangePipeline(load_site(SITE_EXAMPLE))
    assert [h.anchor for h in p.anchor_health(0)] == ["B", "A", "C", "D"]


sample = st.tuples(
    st.integers(-2 * DT_NS, 30 * DT_NS),  # stamp step, may go backwards or jump a gap
    st.sampled_from(["A", "B", "022E", "ZZ"]),
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(-1.0, 50.0),
        st.sampled_from([10.0, 10.0, 10.0, 0.0, -0.0]),
    ),
)


@settings(max_examples=150, deadline=None)
@given(frames=st.lists(st.lists(sample, max_size=5), max_size=40))
def test_every_input_appears_and_confidence_is_bounded(
    frames: list[list[tuple[int, str, float]]],
) -> None:
    p = make_pipeline()
    t = 0
    for seq, items in enumerate(frames):
        if items:
            t = max(0, t + items[0][0])
        frame = Frame("csv", tuple(RawRange(a, v) for _, a, v in items))
        u = p.process(t, frame)
        assert u.seq == seq and len(u.ranges) == len(items)
        for r, (_, a, v) in zip(u.ranges, items, strict=True):
            assert r.anchor == {"022E": "A"}.get(a, a)
            if r.flags & REJECTING:
                assert r.confidence_pm == 0
            else:
                assert 700 <= r.confidence_pm <= 1000
                assert r.filtered_mm is not None
            assert (r.raw_mm is None) == (not math.isfinite(v))
        assert msgspec.msgpack.decode(encode(u)) is not None
    for h in p.anchor_health(t):
        assert h.state in {"ok", "stuck", "dead", "never", "rejecting"}


def test_scattered_burst_is_not_taken_for_a_step() -> None:
    p = make_pipeline(max_gated_in_row=5)
    feed(p, noisy(10.0, 30))
    burst = feed(p, [15.0, 18.0, 13.0, 16.5, 14.0, 17.0, 15.5, 13.5], t0=30 * DT_NS)
    assert all(r.flags == RangeFlag.GATED for r in burst)
    back = feed(p, noisy(10.0, 5, seed=9), t0=38 * DT_NS)
    assert all(r.usable and not r.flags & RangeFlag.FILTER_RESET for r in back)


def test_gating_longer_than_reset_gap_reinitialises() -> None:
    p = make_pipeline(max_gated_in_row=5, reset_gap_s=2.0)
    feed(p, noisy(10.0, 30))
    wild = [15.0 + 3.0 * (i % 2) for i in range(30)]  # never a consistent level
    out = feed(p, wild, t0=30 * DT_NS)
    first_reset = next(i for i, r in enumerate(out) if r.flags & RangeFlag.FILTER_RESET)
    # 0.1 s steps: the first sample more than 2 s after the last update (t = 2.9 s).
    assert first_reset == 20
    assert all(r.flags == RangeFlag.GATED for r in out[:20])
