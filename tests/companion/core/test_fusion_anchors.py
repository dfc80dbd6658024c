"""``fusion.anchors`` (zone unchanged, all: one entry per usable anchor) and open-site fusion."""

from __future__ import annotations

import hashlib
import math

import msgspec
import pytest

from companion.core.fusion import FusionCycle, FusionOutput, Pose2D
from companion.core.loop import CompanionLoop, first_published
from shared.config import SiteConfig
from shared.records import RangeFlag
from tests.companion.core.test_zones import open_site
from tests.companion.helpers import pose, site, stamp, true_range, update


def _rounded(v: object) -> object:
    # 9 significant digits: the digest pins the algorithm, not the last ulp of a libm.
    if isinstance(v, float):
        return v if not math.isfinite(v) else float(f"{v:.9g}")
    if isinstance(v, (list, tuple)):
        return [_rounded(x) for x in v]
    if isinstance(v, dict):
        return {k: _rounded(x) for k, x in v.items()}
    return v


def drive(mode: str = "uwb", **fusion: object) -> list[FusionOutput]:
    """80 s out to 70 m and back on the example site: every anchor reports at 10 Hz.

    The pose over-reports travel and is pulled back every 15 s (global optimizations),
    A drops out for 3 s, C carries an NLOS-like +0.8 m for 2 s, confidences dip.
    """
    s = site(**fusion)
    fc = FusionCycle(s, mode)  # type: ignore[arg-type]
    out: list[FusionOutput] = []
    x_true, v, drift = 1.0, 1.0, 0.0
    for k in range(1600):
        x_true += v * 0.05
        if x_true > 70.0:
            v = -1.0
        drift += 0.004 * v
        if k % 300 == 299:
            drift *= 0.3
        y = 1.27 + 0.05 * math.sin(k / 37.0)
        if k % 2 == 0:
            rs: dict[str, float | None] = {}
            for j, a in enumerate(("B", "A", "C", "D")):
                if 400 <= k < 460 and a == "A":
                    continue
                noise = 0.03 * math.sin(k * 0.7 + j)
                bias = 0.8 if (900 <= k < 940 and a == "C") else 0.0
                rs[a] = true_range(s, a, x_true, y) + noise + bias
            fc.on_ranges(update(stamp(k) - 20_000_000, rs, seq=k // 2,
                                confidence_pm=800 if k % 50 < 5 else 950))
        out.append(fc.step(Pose2D(stamp(k), x_true + drift, y + 0.02,
                                  0.0 if v > 0 else math.pi)))
    return out


# Status fields added after the pinned commit, at the values the fusion cycle leaves them
# (the loop sets them): dropped so the digest still pins the algorithm's output.
# odometry_scale, odometry_segments, walls_check, walls_offset_m (NaN), scale_check,
# option_warning.
_LATER_STATUS_DEFAULTS = [1.0, 0, "", "nan", "", ""]


def _pinned(o: FusionOutput) -> object:
    b = msgspec.to_builtins(o)
    st = b["status"]
    later = ["nan" if isinstance(v, float) and math.isnan(v) else v
             for v in st[-len(_LATER_STATUS_DEFAULTS):]]
    assert later == _LATER_STATUS_DEFAULTS
    b["status"] = st[: -len(_LATER_STATUS_DEFAULTS)]
    return b


_PAPER_WEIGHTS = {"weight": {"base": 10.0, "base_turnaround": 15.0, "max": 100.0}}


def digest(outputs: list[FusionOutput]) -> str:
    blob = msgspec.json.encode([_rounded(_pinned(o)) for o in outputs])
    return hashlib.sha256(blob).hexdigest()[:16]


@pytest.mark.parametrize(
    ("mode", "fusion", "expected"),
    [
        # Digests of the fusion before fusion.anchors existed (commit e519c41), at that
        # commit's landmark weights (the paper's; the defaults now suit the corridor profile).
        ("uwb", {**_PAPER_WEIGHTS}, "48741d2d8f479d28"),
        ("ai", {"drift": {"factor": "consistency"}, **_PAPER_WEIGHTS}, "76b8e7995a31c777"),
    ],
)
def test_zone_mode_output_is_what_it_was(mode: str, fusion: dict[str, object],
                                         expected: str) -> None:
    assert digest(drive(mode, **fusion)) == expected


def test_all_mode_each_anchor_its_own_entry_and_weight() -> None:
    s = site(anchors="all")
    fc = FusionCycle(s, "uwb")
    x = 20.0  # zone A; B, A, C in range, D stale, nothing from an unknown id
    fc.on_ranges(update(stamp(0) - 900_000_000, {"D": true_range(s, "D", x, 1.27)}))
    fc.on_ranges(update(stamp(0) - 10_000_000, {a: true_range(s, a, x, 1.27)
                                                for a in ("B", "A", "C")}, seq=1))
    out = fc.step(pose(0, x))
    ids = [lm.id for lm in out.landmarks]
    assert ids == ["A", "B", "C"]  # the zone's anchor first, then site order
    st = out.status
    assert st.landmarks == 3 and st.anchor == "A" and st.zone == "A" and st.reason is None
    # Each entry is its anchor's measured horizontal range along its own bearing ...
    for lm in out.landmarks:
        a = s.anchor(lm.id)
        assert a is not None
        r_h = math.hypot(a.x - x, a.y - 1.27)
        assert math.hypot(lm.x, lm.y) == pytest.approx(r_h, abs=2e-3)
        assert lm.z == pytest.approx(a.z - s.robot.tag_height_m)
    # ... and its own weight: same confidence, drift (true ranges) and ramp, so the
    # weights differ only by the distance factor 1 - r_h / distance_scale_m.
    f = s.fusion
    w = {lm.id: lm.translation_weight for lm in out.landmarks}
    fd = {}
    for aid in w:
        a = s.anchor(aid)
        assert a is not None
        fd[aid] = max(f.weight.min_factor,
                      1.0 - math.hypot(a.x - x, a.y - 1.27) / f.weight.distance_scale_m)
    assert w["B"] / w["A"] == pytest.approx(fd["B"] / fd["A"], rel=1e-3)
    assert w["C"] / w["A"] == pytest.approx(fd["C"] / fd["A"], rel=1e-3)
    assert st.weight == w["A"]


def test_all_mode_skips_unusable_anchors() -> None:
    s = site(anchors="all")
    fc = FusionCycle(s, "uwb")
    x = 20.0
    fc.on_ranges(update(stamp(0) - 10_000_000, {"A": true_range(s, "A", x, 1.27)}))
    fc.on_ranges(update(stamp(0) - 10_000_000, {"B": true_range(s, "B", x, 1.27)}, seq=1,
                        flags=int(RangeFlag.GATED)))
    fc.on_ranges(update(stamp(0) - 10_000_000, {"C": true_range(s, "C", x, 1.27)}, seq=2,
                        confidence_pm=500))
    fc.on_ranges(update(stamp(0) - 900_000_000, {"D": true_range(s, "D", x, 1.27)}, seq=3))
    out = fc.step(pose(0, x))
    assert [lm.id for lm in out.landmarks] == ["A"] and out.status.landmarks == 1


def test_all_mode_uses_others_when_the_zone_anchor_is_unusable() -> None:
    s = site(anchors="all")
    fc = FusionCycle(s, "uwb")
    x = 20.0  # zone A, but only B and C report
    fc.on_ranges(update(stamp(0) - 10_000_000, {a: true_range(s, a, x, 1.27)
                                                for a in ("B", "C")}))
    out = fc.step(pose(0, x))
    st = out.status
    assert sorted(lm.id for lm in out.landmarks) == ["B", "C"] and st.reason is None
    heaviest = max(out.landmarks, key=lambda lm: lm.translation_weight)
    assert st.zone == "A" and st.anchor == heaviest.id and st.landmarks == 2
    assert st.weight == heaviest.translation_weight
    # Zone mode gives nothing here, as the paper does.
    z = FusionCycle(site(), "uwb")
    z.on_ranges(update(stamp(0) - 10_000_000, {a: true_range(s, a, x, 1.27) for a in ("B", "C")}))
    zo = z.step(pose(0, x))
    assert zo.landmarks == () and zo.status.reason == "no_range"
    # Baseline stays empty in either anchor mode.
    b = FusionCycle(s, "baseline")
    b.on_ranges(update(stamp(0) - 10_000_000, {"A": true_range(s, "A", x, 1.27)}))
    assert b.step(pose(0, x)).landmarks == ()


def _weights(fc: FusionCycle, s: SiteConfig, k: int, x: float, ids: tuple[str, ...],
             boost: float | None = None) -> dict[str, float]:
    fc.on_ranges(update(stamp(k) - 10_000_000, {a: true_range(s, a, x, 1.27) for a in ids},
                        seq=k))
    out = fc.step(pose(k, x), boost_override=boost)
    return {lm.id: lm.translation_weight for lm in out.landmarks}


def test_all_mode_ramp_is_per_anchor_from_its_first_sighting() -> None:
    s = site(anchors="all", weight={"transition_cycles": 10})
    fc = FusionCycle(s, "uwb")
    x = 10.0  # zone B throughout
    for k in range(15):
        w = _weights(fc, s, k, x, ("B",))
    full_b = w["B"]
    w = _weights(fc, s, 15, x, ("B", "A"))
    assert w["B"] == pytest.approx(full_b)
    # A's first sighting enters at the ramp's first step, 1/10.
    ramp = [w["A"]]
    for k in range(16, 26):
        ramp.append(_weights(fc, s, k, x, ("B", "A"))["A"])
    assert ramp[0] == pytest.approx(ramp[-1] / 10, rel=1e-3)
    assert ramp[9] == pytest.approx(ramp[-1], rel=1e-6)
    # Away for longer than the cooldown (20 cycles): a new first sighting, ramp again.
    for k in range(26, 60):
        _weights(fc, s, k, x, ("B",))
    assert _weights(fc, s, 60, x, ("B", "A"))["A"] == pytest.approx(ramp[0], rel=1e-3)


def test_all_mode_ai_boost_weights_only_the_zone_anchor() -> None:
    s = site(anchors="all")
    u, a = FusionCycle(s, "uwb"), FusionCycle(s, "ai")
    for k in range(12):
        wu = _weights(u, s, k, 10.0, ("B", "A"))
        wa = _weights(a, s, k, 10.0, ("B", "A"), boost=2.0)
    assert wa["B"] == pytest.approx(2.0 * wu["B"]) and wa["A"] == pytest.approx(wu["A"])


def test_all_mode_equals_zone_mode_when_only_the_zone_anchor_reports() -> None:
    for anchors in ("zone", "all"):
        s = site(anchors=anchors)
        fc = FusionCycle(s, "uwb")
        outs = []
        for k in range(200):
            x = 2.0 + 0.05 * k  # stays in zone B (x < 18)
            fc.on_ranges(update(stamp(k) - 10_000_000, {"B": true_range(s, "B", x, 1.27)},
                                seq=k))
            outs.append(fc.step(pose(k, x)))
        if anchors == "zone":
            ref = outs
    assert [o.landmarks for o in outs] == [o.landmarks for o in ref]
    assert [o.status for o in outs] == [o.status for o in ref]


def test_loop_status_counts_every_entry() -> None:
    s = site(anchors="all")
    loop = CompanionLoop(s, mode="uwb")
    x = 20.0
    loop.on_ranges(update(stamp(0) - 10_000_000, {a: true_range(s, a, x, 1.27)
                                                  for a in ("B", "A", "C")}), stamp(0))
    pub = first_published(loop.on_pose(pose(0, x), stamp(0)))
    assert pub is not None and len(pub.landmarks) == 3 and pub.status.landmarks == 3


# --- open sites: nearest-anchor zone, the pose's bearing -------------------------------


def _open_ranges(s: SiteConfig, x: float, y: float) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for a in s.anchors:
        out[a.id] = math.sqrt((a.x - x) ** 2 + (a.y - y) ** 2 + (a.z - s.robot.tag_height_m) ** 2)
    return out


def test_open_site_fusion_uses_the_nearest_anchor_and_the_pose_bearing() -> None:
    s = open_site(cooldown=0, hysteresis=1.0)
    fc = FusionCycle(s, "uwb")
    # Pose 1 m off the truth: the entry points at the anchor from the pose, at the range.
    fc.on_ranges(update(stamp(0) - 10_000_000, _open_ranges(s, 11.0, 12.0)))
    out = fc.step(Pose2D(stamp(0), 12.0, 12.0, 0.5))
    st = out.status
    assert st.zone == "zc" and st.anchor == "c" and [lm.id for lm in out.landmarks] == ["c"]
    assert not st.turnaround and st.factors is not None and st.factors.geometry == 1.0
    lm = out.landmarks[0]
    c, sn = math.cos(0.5), math.sin(0.5)
    bx, by = c * (10.0 - 12.0) + sn * 3.0, -sn * (10.0 - 12.0) + c * 3.0
    r_h = math.hypot(10.0 - 11.0, 15.0 - 12.0)
    assert lm.x == pytest.approx(bx / math.hypot(bx, by) * r_h, abs=2e-3)
    assert lm.y == pytest.approx(by / math.hypot(bx, by) * r_h, abs=2e-3)
    # Driving to b hands the zone over; with anchors = "all" every anchor is an entry.
    for k, xx in enumerate((14.0, 17.0, 19.0), start=1):
        fc.on_ranges(update(stamp(k) - 10_000_000, _open_ranges(s, xx, 1.0), seq=k))
        out = fc.step(Pose2D(stamp(k), xx, 1.0, 0.0))
    assert out.status.zone == "zb" and out.status.anchor_switches == 1
    s_all = msgspec.structs.replace(s, fusion=msgspec.structs.replace(s.fusion, anchors="all"))
    fa = FusionCycle(s_all, "uwb")
    fa.on_ranges(update(stamp(0) - 10_000_000, _open_ranges(s, 19.0, 1.0)))
    out = fa.step(Pose2D(stamp(0), 19.0, 1.0, 0.0))
    assert [lm.id for lm in out.landmarks] == ["b", "a", "c"] and out.status.landmarks == 3
    assert out.status.frame_check in ("pending", "ok")


def test_marker_label_counts_the_other_entries() -> None:
    from companion.ros.markers import cycle_markers
    from companion.view.scene import cycle_view, site_layout
    from tests.companion.view.test_scene import status

    lay = site_layout(site())
    one = {m.ns: m for m in cycle_markers(lay, cycle_view(lay, status()))}
    three = {m.ns: m for m in cycle_markers(lay, cycle_view(lay, status(landmarks=3)))}
    assert one["observation_label"].text == "A w 8.00"
    assert three["observation_label"].text == "A w 8.00 (+2 anchors)"
