"""The pure half of ``uwb-carto view``: records in, entity items out."""

import itertools
import math
from pathlib import Path

import msgspec
import pytest

from companion.recording.record import iter_bag, range_update_from_json, status_from_json
from companion.view.model import (
    FACTOR_NAMES,
    Arrows,
    Clear,
    Lines,
    Points,
    Scalar,
    Text,
    ViewError,
    ViewModel,
    read_tum,
)
from shared.records import WeightFactors
from tests.companion.helpers import site
from tests.companion.view.run_bag import CODEC, make_bag


def _frames(bag: Path) -> tuple[ViewModel, list]:
    m = ViewModel(site())
    frames = [m.layout_frame()]
    for topic, _t, raw in iter_bag(bag, CODEC):
        if topic == "/uwbcarto/status":
            frames.append(m.on_status("r1", status_from_json(CODEC.decode_string(raw))))
        elif topic == "/uwbcarto/ranges":
            frames.append(m.on_ranges("r1", range_update_from_json(CODEC.decode_string(raw))))
        elif topic == "/tf":
            m.on_tf("r1", CODEC.decode_tf(raw))
        elif topic == "/landmark":
            m.on_landmarks("r1", CODEC.decode_landmark_list(raw))
    return m, frames


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[ViewModel, list]:
    return _frames(make_bag(tmp_path_factory.mktemp("bag") / "run.mcap", seconds=10.0))


def test_layout_is_static_and_names_the_documented_paths() -> None:
    f = ViewModel(site()).layout_frame()
    assert f.stamp_ns is None
    assert f.paths() == {"world/site/outline", "world/site/zones", "world/anchors",
                         "world/site/turnarounds"}
    anchors = next(i for i in f.items if i.path == "world/anchors")
    assert isinstance(anchors, Points) and anchors.labels == ("B", "A", "C", "D")


def test_a_recorded_run_gives_pose_trail_circle_ray_and_every_series(recorded) -> None:
    _m, frames = recorded
    paths = set().union(*(f.paths() for f in frames))
    for p in ("world/robots/r1/pose", "world/robots/r1/trail", "world/robots/r1/range",
              "world/robots/r1/landmark", "world/robots/r1/active_anchor", "plots/r1/drift",
              "plots/r1/drift_velocity", "plots/r1/weight", "plots/r1/factors",
              "plots/r1/ai_boost", "plots/r1/landmark", "plots/r1/reason",
              "plots/r1/ranges/A", "plots/r1/confidence/A"):
        assert p in paths, p
    items = [i for f in frames for i in f.items]
    # With /tf the pose has a heading (an arrow) and the ray is the published entry.
    poses = [i for i in items if i.path == "world/robots/r1/pose"]
    heads = [i for i in items if i.path == "world/robots/r1/heading"]
    assert poses and all(isinstance(p, Points) for p in poses)
    assert len(heads) == len(poses) and all(isinstance(h, Arrows) for h in heads)
    rays = [i for i in items if i.path == "world/robots/r1/landmark" and isinstance(i, Lines)]
    assert rays and all("from status" not in i.labels[0] for i in rays)
    factors = [i for i in items if i.path == "plots/r1/factors"]
    assert factors and all(isinstance(f, Scalar) and isinstance(f.value, tuple)
                           and len(f.value) == len(FACTOR_NAMES) for f in factors)
    # Reasons and switches are logged when they change, not every cycle.
    texts = [i.text for i in items if isinstance(i, Text)]
    assert texts and all(a != b for a, b in itertools.pairwise(texts))
    assert len(texts) < len(frames) / 10


def test_ray_endpoint_lies_on_the_range_circle(recorded) -> None:
    _m, frames = recorded
    checked = 0
    for f in frames:
        by = {i.path: i for i in f.items}
        ray, circ = by.get("world/robots/r1/landmark"), by.get("world/robots/r1/range")
        if isinstance(ray, Lines) and isinstance(circ, Lines):
            (_, end), c = ray.strips[0], circ.strips[0]
            cx = sum(p[0] for p in c[:-1]) / (len(c) - 1)
            cy = sum(p[1] for p in c[:-1]) / (len(c) - 1)
            r = math.dist(c[0], (cx, cy))
            # The observed anchor is at the measured range from the robot, the circle is
            # that range around the surveyed anchor: the ray ends at most 2 r from it.
            assert math.dist(end, (cx, cy)) <= 2 * r + 1e-6
            checked += 1
    assert checked > 50


def test_empty_list_clears_the_ray_and_says_why() -> None:
    from tests.companion.view.test_scene import status

    m = ViewModel(site())
    f = m.on_status("r", status(landmarks=0, anchor=None, reason="stale", weight=0.0))
    by = {i.path: i for i in f.items}
    assert isinstance(by["world/robots/r/landmark"], Clear)
    assert isinstance(by["plots/r/reason"], Text) and "stale" in by["plots/r/reason"].text
    assert by["plots/r/landmark"] == Scalar("plots/r/landmark", 0.0)
    # Same reason again: no new text.
    f2 = m.on_status("r", status(stamp_ns=2, landmarks=0, anchor=None, reason="stale"))
    assert "plots/r/reason" not in f2.paths()


def test_factors_and_truth_error() -> None:
    from tests.companion.view.test_scene import status

    m = ViewModel(site())
    m.on_truth("r", 1, 20.5, 1.27)
    st = msgspec.structs.replace(status(), factors=WeightFactors(10, 0.9, 0.8, 0.7, 1.0, 1.3))
    by = {i.path: i for i in m.on_status("r", st).items}
    assert by["plots/r/factors"].value == (10, 0.9, 0.8, 0.7, 1.0, 1.3, 1.0)
    assert by["plots/r/ai_boost"].value == 1.3
    assert math.isclose(by["plots/r/error"].value, 0.5)


def test_tum_reader_and_its_errors() -> None:
    assert read_tum("# t x y z qx qy qz qw\n1 2 3 0 0 0 0 1\n") == [(1.0, 2.0, 3.0)]
    with pytest.raises(ViewError, match="line 1: expected 8"):
        read_tum("1 2 3\n")
    with pytest.raises(ViewError, match="not numbers"):
        read_tum("a b c d e f g h\n")


@pytest.mark.parametrize("mod", ["view/scene", "view/model"])
def test_scene_and_view_model_are_pure(mod: str) -> None:
    from tests.companion.core.test_purity import FORBIDDEN, imported

    assert not imported(mod, top_level_only=False) & (FORBIDDEN | {"rerun"})


def test_status_before_its_list_still_gets_the_exact_ray(tmp_path: Path) -> None:
    # Live, status and LandmarkList come on different keys, in either order.
    bag = make_bag(tmp_path / "o.mcap", seconds=3.0)
    msgs = list(iter_bag(bag, CODEC))
    m = ViewModel(site())
    rays: list[Lines] = []
    held = None
    for topic, _t, raw in msgs:
        if topic == "/tf":
            m.on_tf("r", CODEC.decode_tf(raw))
        elif topic == "/landmark":
            held = CODEC.decode_landmark_list(raw)  # deliver it after its status
        elif topic == "/uwbcarto/status":
            f = m.on_status("r", status_from_json(CODEC.decode_string(raw)))
            rays += [i for i in f.items if isinstance(i, Lines) and i.path.endswith("landmark")]
            if held is not None:
                g = m.on_landmarks("r", held)
                if g is not None:
                    rays += [i for i in g.items if isinstance(i, Lines)]
                held = None
    exact = [r for r in rays if "from status" not in r.labels[0]]
    assert len(exact) > 20 and len(exact) >= len(rays) - 2
