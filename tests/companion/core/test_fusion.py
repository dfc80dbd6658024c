"""The fusion cycle: anchor selection, reasons, landmark geometry, modes, determinism."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.features import FEATURE_NAMES
from companion.core.fusion import FusionCycle, FusionOutput, Pose2D
from shared.config import AiConfig, AnchorConfig, FusionConfig
from shared.records import RangeFlag, RangeUpdate
from tests.companion.helpers import pose, site, stamp, true_range, two_head_onnx, update


def run_one(
    mode: str = "uwb", x: float = 10.0, r: float | str | None = "true", age_ms: int = 10,
    **kw: object,
) -> object:
    s = site()
    fc = FusionCycle(s, mode)  # type: ignore[arg-type]
    rng = true_range(s, "B", x, 1.27) if r == "true" else r
    fc.on_ranges(update(stamp(0) - age_ms * 1_000_000, {"B": rng}, **kw))  # type: ignore[arg-type]
    return fc.step(pose(0, x))


def test_fresh_range_gives_one_landmark() -> None:
    out = run_one()
    assert len(out.landmarks) == 1  # type: ignore[attr-defined]
    lm = out.landmarks[0]  # type: ignore[attr-defined]
    st_ = out.status  # type: ignore[attr-defined]
    assert lm.id == "B" and lm.rotation_weight == 0.0 and lm.translation_weight == st_.weight
    assert st_.reason is None and st_.anchor == "B" and st_.zone == "B" and st_.landmarks == 1
    assert st_.drift_m == pytest.approx(0.0, abs=1e-3)
    assert st_.range_age_ms == 10 and st_.factors is not None and st_.ai_source == "off"


@pytest.mark.parametrize(
    ("kw", "reason"),
    [
        ({"age_ms": 600}, "stale"),
        ({"age_ms": -600}, "stale"),  # far ahead of the pose: not time-aligned either
        ({"flags": int(RangeFlag.GATED)}, "invalid"),
        ({"r": None}, "invalid"),
        ({"r": -1.0}, "invalid"),  # an unflagged negative range is still no range
        ({"confidence_pm": 500}, "low_confidence"),
        ({"flags": int(RangeFlag.UNKNOWN_ANCHOR)}, "unknown_anchor"),
    ],
)
def test_unusable_range_gives_empty_list_with_reason(kw: dict[str, object], reason: str) -> None:
    out = run_one(**kw)  # type: ignore[arg-type]
    assert out.landmarks == ()  # type: ignore[attr-defined]
    st_ = out.status  # type: ignore[attr-defined]
    assert st_.reason == reason and st_.anchor is None and st_.weight == 0.0
    assert st_.factors is None and st_.landmarks == 0
    assert out.features is not None  # type: ignore[attr-defined]


def test_low_confidence_still_measures_drift() -> None:
    out = run_one(confidence_pm=500, r=7.0)
    assert not math.isnan(out.status.drift_m)  # type: ignore[attr-defined]


def test_no_range_and_unknown_device() -> None:
    s = site()
    fc = FusionCycle(s, "uwb")
    assert fc.step(pose(0, 10.0)).status.reason == "no_range"
    fc.on_ranges(update(stamp(1), {"9F2A": 4.0}))
    assert fc.step(pose(1, 10.0)).status.reason == "unknown_anchor"
    # other anchors' ranges do not stand in for the zone's anchor
    fc.on_ranges(update(stamp(2), {"A": 17.0}))
    assert fc.step(pose(30, 10.0)).status.reason == "no_range"


def test_device_id_maps_to_site_id() -> None:
    s = site()
    anchors = [
        msgspec.structs.replace(a, device_id="022E") if a.id == "B" else a for a in s.anchors
    ]
    s = msgspec.structs.replace(s, anchors=anchors)
    fc = FusionCycle(s, "uwb")
    fc.on_ranges(update(stamp(0), {"022E": true_range(s, "B", 10.0, 1.27)}))
    out = fc.step(pose(0, 10.0))
    assert out.landmarks[0].id == "B"


def test_older_update_does_not_replace_newer() -> None:
    s = site()
    fc = FusionCycle(s, "uwb")
    fc.on_ranges(update(stamp(0), {"B": 5.0}))
    fc.on_ranges(update(stamp(0) - 300_000_000, {"B": 9.0}))
    assert fc.step(pose(0, 10.0)).status.horizontal_range_m == pytest.approx(
        math.sqrt(5.0**2 - 1.7**2), abs=1e-3
    )


def test_horizontal_range_correction() -> None:
    s = site()
    a = s.anchor("B")
    assert a is not None
    slant = 3.0
    out = run_one(r=slant)
    dz = a.z - s.robot.tag_height_m
    assert out.status.horizontal_range_m == pytest.approx(math.sqrt(slant**2 - dz**2))  # type: ignore[attr-defined]
    lm = out.landmarks[0]  # type: ignore[attr-defined]
    assert lm.z == pytest.approx(dz)
    assert math.sqrt(lm.x**2 + lm.y**2 + lm.z**2) == pytest.approx(slant, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.0, 17.5), st.floats(0.2, 2.3), st.floats(-math.pi, math.pi), st.floats(1.75, 30.0)
)
def test_landmark_horizontal_length_is_measured_horizontal_range(
    x: float, y: float, yaw: float, slant: float
) -> None:
    # The geometry guard would refuse poses near the anchor; this checks the entry itself.
    s = site(geometry={"guard": False})
    a = s.anchor("B")
    assert a is not None
    fc = FusionCycle(s, "uwb")
    fc.on_ranges(update(stamp(0), {"B": slant}))
    out = fc.step(Pose2D(stamp(0), x, y, yaw))
    r_h = math.sqrt((round(slant * 1000) / 1000) ** 2 - (a.z - s.robot.tag_height_m) ** 2)
    (lm,) = out.landmarks
    assert math.hypot(lm.x, lm.y) == pytest.approx(r_h, rel=1e-9, abs=1e-9)
    # direction: the predicted bearing, i.e. R(yaw) * p points from the pose to the anchor
    mx = math.cos(yaw) * lm.x - math.sin(yaw) * lm.y
    my = math.sin(yaw) * lm.x + math.cos(yaw) * lm.y
    dx, dy = a.x - x, a.y - y
    assert mx * dy - my * dx == pytest.approx(0.0, abs=1e-6 * max(1.0, r_h))
    assert mx * dx + my * dy > 0


def test_degenerate_geometry_under_anchor() -> None:
    s = site()
    fc = FusionCycle(s, "uwb")
    fc.on_ranges(update(stamp(0), {"B": 1.71}))
    out = fc.step(Pose2D(stamp(0), 9.0, 2.4, 0.0))
    assert out.landmarks == () and out.status.reason == "degenerate_geometry"


def test_baseline_mode_no_landmarks_but_drift_and_features() -> None:
    out = run_one(mode="baseline", r=8.0)
    assert out.landmarks == ()  # type: ignore[attr-defined]
    assert out.status.reason == "baseline" and not math.isnan(out.status.drift_m)  # type: ignore[attr-defined]
    assert out.features is not None and len(out.features) == len(FEATURE_NAMES)  # type: ignore[attr-defined]


def test_boost_override_only_in_ai_mode() -> None:
    s = site()
    with pytest.raises(ValueError, match="ai"):
        FusionCycle(s, "uwb").step(pose(0, 10.0), boost_override=1.5)
    fc = FusionCycle(s, "ai")
    fc.on_ranges(update(stamp(0), {"B": true_range(s, "B", 10.0, 1.27)}))
    out = fc.step(pose(0, 10.0), boost_override=7.0)
    assert out.status.ai_source == "override" and out.status.factors is not None
    assert out.status.factors.ai_boost == s.fusion.ai.boost_max
    out = fc.step(pose(1, 10.0))
    assert out.status.ai_source == "fallback:no_model" and out.status.factors is not None
    assert out.status.factors.ai_boost == 1.0


def test_bad_and_out_of_order_poses_rejected_without_state_change() -> None:
    s = site()
    fc = FusionCycle(s, "uwb")
    fc.on_ranges(update(stamp(5), {"B": 5.0}))
    first = fc.step(pose(5, 10.0))
    bad = fc.step(Pose2D(stamp(6), math.nan, 1.0, 0.0))
    assert bad.status.reason == "bad_pose" and bad.features is None and bad.landmarks == ()
    old = fc.step(pose(4, 10.0))
    assert old.status.reason == "pose_out_of_order" and old.features is None
    nxt = fc.step(pose(6, 10.0))
    assert nxt.status.cycles_since_switch == first.status.cycles_since_switch + 1
    assert nxt.status.seq == 0  # numbered by the loop that publishes it (companion.core.loop)


def test_pose_glitch_suppresses_landmark() -> None:
    s = site()
    fc = FusionCycle(s, "uwb")
    for k in range(30):
        fc.on_ranges(update(stamp(k), {"B": 5.0, "C": 5.0}))
        fc.step(pose(k, 10.0))
    out = fc.step(pose(30, 45.0))
    assert out.landmarks == () and out.status.reason == "pose_glitch"
    assert out.status.zone == "B" and out.status.zone_glitches == 1


def test_switch_restarts_transition_ramp() -> None:
    s = site()
    fc = FusionCycle(s, "uwb")
    factors = []
    for k in range(80):
        x = 15.0 + 0.1 * k
        fc.on_ranges(update(stamp(k), {a: true_range(s, a, x, 1.27) for a in ("B", "A")}))
        out = fc.step(pose(k, x))
        f = out.status.factors
        factors.append((out.status.zone, f.transition if f else None))
    first_a = next(i for i, (z, _) in enumerate(factors) if z == "A")
    assert factors[first_a][1] == pytest.approx(0.1)
    assert factors[first_a + 9][1] == 1.0
    assert out.status.anchor_switches == 1


def test_invalid_config_rejected() -> None:
    with pytest.raises(ValueError, match="mode"):
        FusionCycle(site(), "fancy")  # type: ignore[arg-type]


def _recorded_sequence(n: int = 1500) -> list[bytes]:
    """A drive with noise, dropouts, spikes, a stale gap and a pose glitch, as wire bytes."""
    from shared.records import encode

    s = site()
    rng = np.random.default_rng(7)
    rec: list[bytes] = []
    for k in range(n):
        x = min(k * 0.05, 70.0) + rng.normal(0, 0.02)
        if k == 400:
            x += 40.0  # glitch: zone A -> D
        y = 1.27 + rng.normal(0, 0.02)
        rs: dict[str, float | None] = {}
        for a in s.anchors:
            r = true_range(s, a.id, x, y) + rng.normal(0, 0.05)
            if rng.random() < 0.02:
                r += 3.0
            rs[a.id] = None if rng.random() < 0.03 else r
        if not 700 <= k < 720:  # outage -> stale
            rec.append(b"R" + encode(update(stamp(k) - 7_000_000, rs, seq=k)))
        rec.append(b"P" + msgspec.msgpack.encode(Pose2D(stamp(k), x, y, 0.01 * math.sin(k))))
    return rec


def _replay(rec: list[bytes], mode: str, predictor: object = None) -> list[bytes]:
    from shared.records import decode_range_update

    fc = FusionCycle(site(), mode, predictor)  # type: ignore[arg-type]
    outs = []
    for item in rec:
        if item[:1] == b"R":
            fc.on_ranges(decode_range_update(item[1:]))
        else:
            p = msgspec.msgpack.decode(item[1:], type=Pose2D)
            outs.append(msgspec.msgpack.encode(fc.step(p)))
    return outs


def test_replay_twice_identical(tmp_path: object) -> None:
    from companion.predictor import open_predictor
    from tools.bench.companion_cycle import lstm_onnx

    rec = _recorded_sequence()
    model = lstm_onnx()
    # The test model's statistics are not these features.
    raw = FusionConfig(ai=AiConfig(max_abs_z=0.0))
    a = _replay(rec, "ai", open_predictor(model, raw))
    b = _replay(rec, "ai", open_predictor(model, raw))
    assert a == b
    assert _replay(rec, "uwb") == _replay(rec, "uwb")
    decoded = [msgspec.msgpack.decode(o, type=FusionOutput) for o in a]
    reasons = {d.status.reason for d in decoded}
    assert {None, "stale", "pose_glitch"} <= reasons
    assert any(d.status.ai_source == "model" for d in decoded)
    assert sum(len(d.landmarks) for d in decoded) > 1000


def test_rangeupdate_type_is_the_wire_record() -> None:
    assert RangeUpdate.__struct_config__.tag == "r"
    assert isinstance(site().anchors[0], AnchorConfig)


def test_unknown_ids_are_bounded() -> None:
    fc = FusionCycle(site(), "uwb")
    for i in range(500):
        fc.on_ranges(update(stamp(0), {f"X{i}": 3.0}))
    assert len(fc._unknown) <= 32
    assert fc.step(pose(0, 10.0)).status.reason == "unknown_anchor"


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-10, 90),  # x
            st.floats(-2, 5),  # y
            st.floats(-7, 7),  # yaw
            st.one_of(st.none(), st.floats(-5, 200)),
            st.integers(0, 1000),  # confidence per-mille
            st.sampled_from([0, int(RangeFlag.UNSTABLE), int(RangeFlag.GATED)]),
            st.integers(1, 30_000_000_000),  # gap to the next pose (ns)
            st.integers(-800, 800),  # range age (ms)
        ),
        min_size=1,
        max_size=40,
    ),
    st.sampled_from(["uwb", "ai"]),
)
def test_cycle_outputs_stay_bounded_for_any_inputs(steps: list[tuple], mode: str) -> None:  # type: ignore[type-arg]
    s = site()
    fc = FusionCycle(s, mode)  # type: ignore[arg-type]
    t = stamp(0)
    for x, y, yaw, r, conf, flags, gap, age in steps:
        t += gap
        zone = fc._zones.map.locate(x).anchor
        fc.on_ranges(update(t - age * 1_000_000, {zone: r}, confidence_pm=conf, flags=flags))
        out = fc.step(Pose2D(t, x, y, yaw))
        w = out.status.weight
        assert math.isfinite(w) and 0.0 <= w <= s.fusion.weight.max
        assert len(out.landmarks) == out.status.landmarks <= 1
        for lm in out.landmarks:
            assert lm.translation_weight == w and lm.rotation_weight == 0.0
            assert all(math.isfinite(v) for v in (lm.x, lm.y, lm.z))
        assert out.features is not None and all(math.isfinite(v) for v in out.features)


def drive(
    fc: FusionCycle, s: object, truth: list[float], est: list[float], k0: int = 0
) -> list[FusionOutput]:
    """Feed exact ranges of the true track and step the fusion with the estimated one."""
    outs = []
    for i, (xt, xe) in enumerate(zip(truth, est, strict=True)):
        k = k0 + i
        fc.on_ranges(update(stamp(k), {"B": true_range(s, "B", xt, 1.27)}, seq=k))  # type: ignore[arg-type]
        outs.append(fc.step(pose(k, xe)))
    return outs


def shortened_track(n: int) -> tuple[list[float], list[float]]:
    """Truth at 0.1 m/cycle from x = 2; the estimate sees 85 % of the motion (lags)."""
    truth = [2.0 + 0.1 * i for i in range(n)]
    return truth, [2.0 + 0.085 * 0.1 * i * 10 for i in range(n)]


def test_far_from_the_anchor_the_geometry_guard_changes_nothing() -> None:
    s = site()
    out = drive(FusionCycle(s, "uwb"), s, [3.0, 3.05], [3.0, 3.05])[-1]
    assert out.status.factors is not None and out.status.factors.geometry == 1.0
    off = site(geometry={"guard": False})
    ref = drive(FusionCycle(off, "uwb"), off, [3.0, 3.05], [3.0, 3.05])[-1]
    assert out.status.weight == ref.status.weight and out.landmarks == ref.landmarks


def test_range_allowing_either_side_is_refused_as_ambiguous() -> None:
    # The pose is 0.2 m before anchor B (x = 9); the range puts the robot 2 m from it
    # along the corridor: at 7 or at 11, equally far from the pose.
    s = site()
    fc = FusionCycle(s, "uwb")
    fc.on_ranges(update(stamp(0), {"B": true_range(s, "B", 11.0, 1.27)}))
    out = fc.step(pose(0, 8.8))
    assert out.landmarks == () and out.status.reason == "ambiguous_geometry"
    assert out.status.factors is not None and out.status.factors.geometry == 0.0
    assert out.status.weight == 0.0


def test_mirror_case_pose_side_weight_ramps_down() -> None:
    # Paper bearing (side = pose): the estimate lags and is still before the anchor while
    # the robot is already past it; the guard must take the weight down there.
    s = site(side={"source": "pose"})
    truth, est = shortened_track(80)
    outs = drive(FusionCycle(s, "uwb"), s, truth, est)
    mirror = [
        o for o, xt, xe in zip(outs, truth, est, strict=True) if xe < 9.0 - 0.1 and xt > 9.3
    ]
    assert mirror
    for o in mirror:
        g = 0.0 if o.status.factors is None else o.status.factors.geometry
        assert g < 1.0
        assert o.status.reason in (None, "ambiguous_geometry")
    assert any(o.status.reason == "ambiguous_geometry" for o in mirror)
    # far from the anchor, before and after, the guard is fully open
    far = [o for o, xe in zip(outs, est, strict=True) if abs(xe - 9.0) > 3.0]
    assert far and all(
        o.status.factors is not None and o.status.factors.geometry == 1.0 for o in far
    )


def test_mirror_case_tracked_side_points_the_bearing_the_right_way() -> None:
    # With the side tracked from the earlier (well-conditioned) fixes the same situation
    # gives a landmark that says "the anchor is behind me": the truth is past it.
    s = site(side={"source": "tracked"})
    truth, est = shortened_track(90)
    outs = drive(FusionCycle(s, "uwb"), s, truth, est)
    flipped = 0
    for o, xt, xe in zip(outs, truth, est, strict=True):
        if not o.landmarks:
            continue
        (lm,) = o.landmarks
        # yaw 0: tracking x is map x; the bearing's along sign must match the truth's
        assert lm.x * (9.0 - xt) >= -1e-9 or abs(xt - 9.0) < 0.6, (xt, xe, lm)
        if xe < 9.0 and xt > 9.0:
            flipped += 1
            assert lm.x < 0.0
            assert math.hypot(lm.x, lm.y) == pytest.approx(o.status.horizontal_range_m)
    assert flipped > 0


def test_custom_zone_selector_is_used() -> None:
    # A non-corridor site passes its own selector; the cycle must consult it, not a
    # private default (the Plaza evaluation relies on this).
    from companion.core.zones import ZoneState, ZoneTracker

    s = site()

    class Spy:
        def __init__(self) -> None:
            self.inner = ZoneTracker(s)
            self.calls = 0

        @property
        def current(self):  # type: ignore[no-untyped-def]
            return self.inner.current

        def update_xy(self, x: float, y: float) -> ZoneState:
            self.calls += 1
            return self.inner.update_xy(x, y)

    spy = Spy()
    fc = FusionCycle(s, "uwb", zones=spy)
    fc.on_ranges(update(stamp(0) - 10_000_000, {"B": true_range(s, "B", 10.0, 1.27)}))
    out = fc.step(pose(0, 10.0))
    assert spy.calls == 1
    assert [lm.id for lm in out.landmarks] == ["B"]


def test_across_from_the_walls_replaces_the_pose_across_in_the_bearing() -> None:
    # The pose has drifted 0.5 m across (y 1.77); the walls in the scan say 1.27 m.
    from companion.core.fusion import landmark_observation
    from tests.companion.core.test_walls import _scan

    def entry(across: str, scan: bool, scan_age_ms: int = 0, check_off: bool = False
              ) -> object:
        s = site(across=across)
        fc = FusionCycle(s, "uwb")
        if check_off:  # the wall check found the walls 0.5 m off the site's lines
            from tests.companion.core.test_wallcheck import _drive

            assert fc.walls is not None
            _drive(fc.walls, 0.5, np.random.default_rng(2))
            assert fc.walls.state == "corrected"
        fc.on_ranges(update(stamp(1) - 10_000_000, {"B": true_range(s, "B", 14.0, 1.27)}))
        fc.step(pose(0, 13.95, 1.77))  # the scan is turned with the latest pose's heading
        if scan:
            fc.on_scan(stamp(1) - scan_age_ms * 1_000_000,
                       _scan(1.27, 0.0, np.random.default_rng(0)))
        out = fc.step(pose(1, 14.0, 1.77))
        assert len(out.landmarks) == 1
        return out.landmarks[0]

    s = site()
    b = s.anchor("B")
    assert b is not None
    walls = entry("walls", True)
    lm_pose = entry("pose", True)  # the paper's rule ignores the scan
    stale = entry("walls", True, scan_age_ms=900)  # older than range.max_age_s
    checked_off = entry("walls", True, check_off=True)
    r_h = math.hypot(b.x - 14.0, b.y - 1.27)
    want = landmark_observation(b, Pose2D(stamp(1), 14.0, 1.27, 0.0), s.robot.tag_height_m,
                                r_h, walls.translation_weight, 0.05)  # type: ignore[attr-defined]
    assert want is not None
    assert walls.y == pytest.approx(want.y, abs=0.03)  # type: ignore[attr-defined]
    assert abs(lm_pose.y - walls.y) > 0.3  # type: ignore[attr-defined]
    assert stale.y == pytest.approx(lm_pose.y)  # type: ignore[attr-defined]
    # Corrected: the bearing starts where the walls, moved by the offset found, say.
    fixed = landmark_observation(b, Pose2D(stamp(1), 14.0, 1.27 - 0.5, 0.0),
                                 s.robot.tag_height_m, r_h,
                                 walls.translation_weight, 0.05)  # type: ignore[attr-defined]
    assert fixed is not None
    assert checked_off.y == pytest.approx(fixed.y, abs=0.06)  # type: ignore[attr-defined]
    assert abs(checked_off.y - walls.y) > 0.2  # type: ignore[attr-defined]


def test_a_scan_before_any_pose_or_with_across_pose_is_not_used() -> None:
    from companion.core.loop import CompanionLoop
    from tests.companion.core.test_walls import _scan

    scan = _scan(1.27, 0.0, np.random.default_rng(0))
    fc = FusionCycle(site(across="walls"), "uwb")
    assert fc.on_scan(stamp(0), scan) is None  # no heading to turn it with yet
    fc.step(pose(0, 14.0))
    assert fc.on_scan(stamp(0), scan) is not None and fc.wall_fixes == 1
    # The loop decides whether scans are taken: across = "walls", and not in baseline.
    for s, mode, wanted in ((site(across="pose"), "uwb", False),
                            (site(across="walls"), "baseline", False),
                            (site(across="walls"), "ai", True)):
        loop = CompanionLoop(s, mode=mode)  # type: ignore[arg-type]
        assert loop.wants_scans is wanted
        loop.on_pose(pose(0, 14.0), stamp(0))
        loop.on_scan(stamp(0), scan)
        assert loop.fusion.wall_fixes == int(wanted)


# ------------------------------------------------------------ ai mode: refusing a range
def _ai_run(
    model: bytes | None,
    n: int = 12,
    *,
    boost: float | None = None,
    refuse: bool | None = None,
    **fusion: object,
) -> list[FusionOutput]:
    """``n`` cycles in zone B with a true range each cycle, ai mode with ``model``."""
    from companion.predictor import open_predictor

    # The constant models ignore their input: no out-of-range guard.
    ai = {"max_abs_z": 0.0} | dict(fusion.pop("ai", {}))  # type: ignore[call-overload]
    s = site(ai=ai, **fusion)
    fc = FusionCycle(s, "ai", None if model is None else open_predictor(model, s.fusion))
    out = []
    for k in range(n):
        x = 10.0 + 0.05 * k
        fc.on_ranges(update(stamp(k), {"B": true_range(s, "B", x, 1.27)}))
        out.append(fc.step(pose(k, x), boost_override=boost, refuse_override=refuse))
    return out


def test_refuse_head_above_the_threshold_drops_the_zone_landmark() -> None:
    from tools.bench.companion_cycle import linear_onnx

    W = site().fusion.ai.window
    one = _ai_run(linear_onnx(np.zeros((W, len(FEATURE_NAMES)), np.float32), 1.5))
    refused = _ai_run(two_head_onnx(1.5, 0.9))
    kept = _ai_run(two_head_onnx(1.5, 0.9), ai={"refuse_above": 0.95})
    # Short history (no prediction): nothing refused, as without the head.
    assert all(o.landmarks and o.status.reason is None for o in refused[: W - 1])
    for o, r, k in zip(one[W - 1:], refused[W - 1:], kept[W - 1:], strict=True):
        assert o.landmarks and o.status.ai_source == "model"
        assert r.landmarks == () and r.status.reason == "ai_refused"
        assert r.status.anchor is None and r.status.weight == 0.0 and r.status.landmarks == 0
        assert r.status.factors is not None and r.status.factors.ai_boost == 1.5
        # Everything but the list is the cycle's as before.
        assert r.features == o.features and r.status.drift_m == o.status.drift_m
        assert r.status.ai_source == "model" and r.status.zone == o.status.zone
        assert k == o  # below the threshold: exactly the one-output model's cycle


def test_refuse_above_one_never_refuses() -> None:
    # The refuse head says 7.0, clipped to 1.0.
    outs = _ai_run(two_head_onnx(1.5, 7.0), ai={"refuse_above": 1.0})
    assert all(o.landmarks and o.status.reason is None for o in outs)


def test_refuse_override() -> None:
    s = site()
    with pytest.raises(ValueError, match="refuse_override needs mode 'ai'"):
        FusionCycle(s, "uwb").step(pose(0, 10.0), refuse_override=True)
    with pytest.raises(ValueError, match="refuse_override needs mode 'ai'"):
        FusionCycle(s, "baseline").step(pose(0, 10.0), refuse_override=False)
    # No model: True refuses every cycle, ai_boost from the (fallback) predictor.
    outs = _ai_run(None, refuse=True)
    assert all(o.landmarks == () and o.status.reason == "ai_refused" for o in outs)
    assert outs[-1].status.ai_source == "fallback:no_model"
    # False beats a refusing head; a boost override alone replaces the head too.
    for kept in (_ai_run(two_head_onnx(1.5, 0.9), refuse=False),
                 _ai_run(two_head_onnx(1.5, 0.9), boost=1.2)):
        assert all(o.landmarks and o.status.reason is None for o in kept)
    both = _ai_run(None, boost=1.2, refuse=True)[-1]
    assert both.status.reason == "ai_refused" and both.status.ai_source == "override"
    assert both.status.factors is not None and both.status.factors.ai_boost == 1.2


def test_refusal_keeps_the_other_anchors_entries() -> None:
    s = site(anchors="all")
    x = 20.0  # zone A; B and C in range too
    ranges = {a: true_range(s, a, x, 1.27) for a in ("B", "A", "C")}
    outs = []
    for refuse in (False, True):
        fc = FusionCycle(s, "ai")
        fc.on_ranges(update(stamp(0), ranges))
        outs.append(fc.step(pose(0, x), refuse_override=refuse))
    kept, refused = outs
    assert [lm.id for lm in kept.landmarks] == ["A", "B", "C"]
    assert [lm.id for lm in refused.landmarks] == ["B", "C"]
    assert refused.landmarks == kept.landmarks[1:]
    assert refused.status.anchor in ("B", "C") and refused.status.landmarks == 2


def _step_run(guard_m: float, bias: float, n_bias: int = 20,
              hold_s: float = 10.0) -> list[FusionOutput]:
    """Standing 10 m from B with exact ranges, then ``bias`` m added for ``n_bias`` cycles."""
    s = site(step_guard={"m": guard_m, "hold_s": hold_s})
    fc = FusionCycle(s, "uwb")
    r = true_range(s, "B", 10.0, 1.27)
    outs = []
    for k in range(60):
        b = bias if 20 <= k < 20 + n_bias else 0.0
        fc.on_ranges(update(stamp(k), {"B": r + b}, seq=k))
        outs.append(fc.step(pose(k, 10.0)))
    return outs


def test_step_guard_refuses_an_nlos_step_and_lets_the_range_back() -> None:
    outs = _step_run(0.5, 2.0)
    assert all(o.landmarks for o in outs[:20])
    assert all(o.landmarks == () and o.status.reason == "range_step" for o in outs[21:40])
    assert all(o.landmarks for o in outs[42:])  # the bias went: fused again
    # Off (the default): the same step is fused at full weight, as the edge passes it.
    off = _step_run(0.0, 2.0)
    assert all(o.landmarks for o in off[21:40])
    assert all(o.status.reason is None for o in off)
    # A shorter range is never an NLOS bias: let through. It becomes the reference, so
    # the return to the true level reads as a step up: refused, for at most the hold.
    short = _step_run(0.5, -2.0, hold_s=0.5)
    assert all(o.landmarks for o in short[:40])
    assert short[40].status.reason == "range_step" and all(o.landmarks for o in short[51:])
    # A step that lasts past step_guard.hold_s re-anchors: the guard never locks an anchor out.
    long = _step_run(0.5, 2.0, n_bias=40, hold_s=1.0)
    assert long[25].landmarks == () and all(o.landmarks for o in long[45:])


def test_step_guard_is_off_in_baseline_and_rejects_a_negative_threshold() -> None:
    s = site(step_guard={"m": 0.5})
    fc = FusionCycle(s, "baseline")
    assert fc.step(pose(0, 10.0)).status.reason == "baseline"
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"step_guard": {"m": -1.0}}, FusionConfig)
