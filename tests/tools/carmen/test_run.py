import json
import math
from pathlib import Path

import numpy as np
import pytest

from tools.carmen.reader import ReaderStats, Scan
from tools.carmen.run import LogData, ate, inputs, optimized_at_scans, read_tum, write_tum
from tools.carmen.uwb import Grid, line_of_sight_blocked, place_anchors, synthesize
from tools.carmen.uwbfit import RangeErrorModel, fit_errors

DATA = Path(__file__).resolve().parents[3] / ".." / "shared" / "datasets" / "carmen"


def _scan(t: float, odom: tuple[float, float, float]) -> Scan:
    return Scan(t, 1, np.zeros((0, 2)), 0, 0, odom, odom, "FLASER")


def test_inputs_flaser_odometry_before_its_scan_and_repeats_dropped() -> None:
    log = LogData("x", None, [_scan(1.0, (0, 0, 0)), _scan(1.0, (0, 0, 0)),
                              _scan(2.0, (1, 0, 0))], [], [], ReaderStats())
    kinds = [(t, k) for t, _o, k, _p in inputs(log)]
    assert kinds == [(1.0, 0), (1.0, 1), (1.0, 1), (2.0, 0), (2.0, 1)]


def test_optimized_at_scans_uses_the_nearest_node_correction() -> None:
    local = np.array([[0.0, 0, 0, 0], [1.0, 1, 0, 0], [2.0, 2, 0, 0]])
    # One node at t=1 whose global pose is its local pose turned by 90 deg about the origin.
    ng = np.array([[1.0, 0.0, 1.0, math.pi / 2]])
    nl = np.array([[1.0, 1.0, 0.0, 0.0]])
    out = optimized_at_scans(local, ng, nl)
    np.testing.assert_allclose(out[:, 1:3], [[0, 0], [0, 1], [0, 2]], atol=1e-12)


def test_tum_round_trip_and_ate(tmp_path: Path) -> None:
    tr = np.array([[10.0, 1.0, 2.0, 0.3], [10.2, 1.5, 2.5, -3.0]])
    write_tum(tmp_path / "a.tum", tr)
    back = read_tum(tmp_path / "a.tum")
    np.testing.assert_allclose(back, tr, atol=1e-6)
    shifted = tr.copy()
    shifted[:, 1] += 0.25
    e = ate(shifted, np.vstack([tr, [[99.0, 0, 0, 0]]]))
    np.testing.assert_allclose(e, [0.25, 0.25])


def _box_grid() -> Grid:
    # A 10 x 4 m corridor with walls on all sides and a wall across it at x = 5.
    res = 0.1
    p = np.zeros((40, 100))
    p[0, :] = p[-1, :] = 0.9
    p[:, 0] = p[:, -1] = 0.9
    p[5:35, 50] = 0.9
    return Grid(p, (0.0, 0.0), res)


def test_line_of_sight_and_anchor_placement() -> None:
    g = _box_grid()
    tag = np.array([[2.0, 2.0], [7.0, 2.0]])
    blocked = line_of_sight_blocked(g, tag, (8.0, 3.9, 2.0))
    assert blocked.tolist() == [True, False]
    ref = np.column_stack([np.arange(80) * 0.1, 1.0 + np.arange(80) * 0.1 * 0,
                           np.full(80, 1.0), np.zeros(80)])
    anchors = place_anchors(ref, g, spacing_m=3.0)
    assert anchors and all(a[2] > 1.5 for a in anchors)
    for ax, ay, _ in anchors:  # on a wall face, inside the corridor
        assert 0.0 < ay < 4.0 and 0.0 < ax < 10.0
        near = min(abs(ay - 0.05), abs(ay - 3.95), abs(ax - 0.05), abs(ax - 5.0))
        assert near < 0.2


def test_synthesized_ranges_follow_the_model() -> None:
    g = _box_grid()
    t = np.arange(0.0, 200.0, 0.2)
    ref = np.column_stack([t, 1.0 + 3.0 * (1 + np.sin(t / 10)), np.full(t.size, 2.0),
                           np.zeros(t.size)])
    model = RangeErrorModel(0.2, 0.0, 0.1, 0.0, 0.0, 1, "test")
    tr = synthesize(ref, [(2.0, 3.9, 2.2), (8.0, 3.9, 2.2)], g, model,
                    np.random.default_rng(1), 0.0, 199.0)
    err = tr.measured - tr.true
    los = ~tr.nlos & np.isfinite(err)
    assert np.median(err[los]) == pytest.approx(0.2, abs=0.02)
    assert 1.4826 * np.median(np.abs(err[los] - np.median(err[los]))) == pytest.approx(
        0.1, abs=0.02)
    nl = tr.nlos & np.isfinite(err)
    assert nl.any() and np.median(err[nl]) > 0.35  # NLOS adds a positive bias


def test_fit_errors_recovers_bias_and_spread() -> None:
    rng = np.random.default_rng(0)
    bias = np.array([0.1, 0.2, 0.3])
    e = bias[None, :] + 0.05 * rng.standard_normal((5000, 3))
    present = np.ones(e.shape, dtype=bool)
    present[:50, 0] = False
    e[~present] = np.nan
    m = fit_errors(e, present, "test")
    assert m.bias_mean_m == pytest.approx(0.2, abs=0.005)
    assert m.bias_sd_m == pytest.approx(np.std(bias), abs=0.005)
    assert m.los_sigma_m == pytest.approx(0.05, abs=0.005)
    assert m.dropout_probability == pytest.approx(50 / 15000)


def test_cli_help_is_fast_and_registered() -> None:
    from typer.testing import CliRunner

    from tools.cli import app

    res = CliRunner().invoke(app, ["carmen", "run", "--help"])
    assert res.exit_code == 0 and "--relations" in res.output and "--slam" in res.output


def test_short_mit_excerpt_through_the_real_library(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from tools.cartographer import available

    log = DATA / "mit-csail" / "mit-csail.clf"
    if not log.is_file():
        pytest.skip(f"dataset absent: {log}")
    if not available():
        pytest.skip("the real Cartographer is not built (make cartographer)")
    from tools.carmen.commands import cmd_run

    summary = cmd_run(log, tmp_path, slam="full", scans=200, quiet=True)
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["scans"] == 200 and last["relations_used"] > 0
    for f in ("estimate.tum", "optimized.tum", "map.png", "summary.json", "map.npz"):
        assert (tmp_path / f).is_file()
    assert summary["lost_local_results"] == 0
    assert summary["local_results"] >= 195
    # Local SLAM on real scans: the relations inside the excerpt within a few cm.
    assert last["relations_translation_mean_m"] < 0.1
    assert last["relations_rotation_mean_deg"] < 2.0


def test_settings() -> None:
    from tools.carmen.options import overrides_for

    full = overrides_for("full")
    drift = overrides_for("drift", {"POSE_GRAPH.optimize_every_n_nodes": 7})
    assert full["TRAJECTORY_BUILDER_2D.use_online_correlative_scan_matching"] is True
    assert full["POSE_GRAPH.optimization_problem.odometry_rotation_weight"] == 0.0
    assert "POSE_GRAPH.constraint_builder.sampling_ratio" not in full
    assert drift["POSE_GRAPH.constraint_builder.sampling_ratio"] == 0.0
    assert drift["POSE_GRAPH.optimize_every_n_nodes"] == 7
    mit = overrides_for("full", log="mit-csail")
    key = "TRAJECTORY_BUILDER_2D.real_time_correlative_scan_matcher.angular_search_window"
    assert key in mit and key not in full


def test_bunched_stamps_are_spread_and_odometry_follows_the_scans() -> None:
    from tools.carmen.run import bunched, timeline

    t = np.repeat(np.arange(50) * 0.2, 2) + np.tile([0.0, 0.0008], 50)  # pairs 0.8 ms apart
    t = np.asarray(t, dtype=np.float64)
    scans = [_scan(float(v), (0.05 * i, 0.0, 0.0)) for i, v in enumerate(t)]
    log = LogData("x", None, scans, [], [], ReaderStats())
    assert bunched(t) and not bunched(np.arange(100, dtype=np.float64) * 0.2)
    tl = timeline(log)
    assert tl.bunched and tl.late == 0 and list(tl.order) == list(range(100))
    ft = tl.feed
    d = np.diff(ft)
    assert (d > 0).all() and np.percentile(d, 5) > 0.05  # bursts spread out
    assert abs(ft[50] - t[50]) < 0.3
    feed = inputs(log, tl)
    odo = [(tt, p) for tt, _o, k, p in feed if k == 0]
    assert len(odo) == len(scans) and [tt for tt, _ in odo] == list(ft)
    np.testing.assert_array_equal(tl.stamp_of(ft), t)  # reported at the scans' own stamps


def _straight(n: int, step: float = 0.06) -> list[tuple[float, float, float]]:
    return [(step * i, 0.0, 0.0) for i in range(n)]


def test_a_late_scan_is_put_back_where_its_odometry_belongs() -> None:
    from tools.carmen.run import acquisition_order

    poses = _straight(40)
    # Scan 20 was taken between scans 15 and 16 but stamped after scan 19 (arrived late).
    late = (0.06 * 15.5, 0.0, 0.0)
    seq = [*poses[:20], late, *poses[20:]]
    order, moved = acquisition_order(seq)
    assert moved == [20]
    assert order[:16] == list(range(16)) and order[16] == 20 and order[17] == 16
    assert sorted(order) == list(range(41))


def test_turning_on_the_spot_with_late_scans_interleaved() -> None:
    from tools.carmen.run import acquisition_order

    th = [math.radians(5.0 * i) for i in range(30)]
    # Two scans from 10 scans back arrive between younger ones (the intel log's -46/+51 deg).
    seq = ([(0.0, 0.0, a) for a in th[:20]] + [(0.0, 0.0, th[10] + 0.01)]
           + [(0.0, 0.0, th[20])] + [(0.0, 0.0, th[11] + 0.01)]
           + [(0.0, 0.0, a) for a in th[21:]])
    order, moved = acquisition_order(seq)
    assert moved == [20, 22]
    assert order.index(20) == order.index(10) + 1 and order.index(22) == order.index(11) + 1
    turns = np.diff(np.unwrap([seq[i][2] for i in order]))
    assert np.all(turns > -1e-9) and np.all(np.degrees(turns) < 5.01)


def test_a_robot_that_turns_round_or_jumps_is_not_reordered() -> None:
    from tools.carmen.run import acquisition_order

    # Forward 2 m, then back along the same line: each backward pose lies on the path, but
    # the path does not come back to where it turned.
    fwd = _straight(34)
    back = [(x, 0.0, 0.0) for x, _, _ in reversed(fwd[:-1])]
    order, moved = acquisition_order(fwd + back)
    assert moved == [] and order == list(range(len(fwd) + len(back)))
    # A dropped stretch (a step of 0.5 m) and heading bursts of a stale odometry are in order.
    poses = _straight(20) + [(1.14 + 0.5 + 0.06 * i, 0.0, 0.0) for i in range(20)]
    poses += [(poses[-1][0], 0.0, math.radians(40.0 * (i // 3))) for i in range(12)]
    order, moved = acquisition_order(poses)
    assert moved == [] and order == list(range(len(poses)))


def test_timeline_of_a_late_scan_and_the_trajectory_in_acquisition_time() -> None:
    from tools.carmen.run import timeline

    t = np.arange(40, dtype=np.float64) * 0.2
    poses = _straight(40)
    seq = [*poses[:20], (0.06 * 15.5, 0.0, 0.0), *poses[20:]]
    stamps = [*t[:20], 3.85, *t[20:]]  # the late one stamped just after 3.8
    log = LogData("x", None, [_scan(s, p) for s, p in zip(stamps, seq, strict=True)], [], [],
                  ReaderStats())
    tl = timeline(log)
    assert tl.late == 1 and not tl.bunched and tl.retimed
    k = list(tl.order).index(20)
    assert tl.stamps[k] == 3.85  # reported at its own stamp
    assert 3.0 < tl.acquired[k] < 3.2  # fed between the scans it was taken between
    assert (np.diff(tl.feed) > 0).all()
    np.testing.assert_array_equal(tl.stamp_of(tl.feed), tl.stamps)
    # The feed: odometry from each scan's line, scans in acquisition order.
    feed = inputs(log, tl)
    scans = [p for _t, _o, kind, p in feed if kind == 1]
    assert [s.odom for s in scans] == [seq[i] for i in tl.order]  # type: ignore[union-attr]
    # A trajectory keyed by stamps (a TUM), on the acquisition time axis: x increases.
    traj = np.column_stack([stamps, [p[0] for p in seq], np.zeros(41), np.zeros(41)])
    acq = tl.to_acquired(traj)
    assert (np.diff(acq[:, 0]) > 0).all() and (np.diff(acq[:, 1]) > 0).all()


def test_run_outputs_are_keyed_by_the_scans_own_stamps() -> None:
    from tools.cartographer import available

    if not available():
        pytest.skip("the real Cartographer is not built (make cartographer)")
    from tools.carmen.options import overrides_for
    from tools.carmen.run import run_log

    # A corridor 4 m wide seen by a 1 deg laser; the robot drives along it; one scan late.
    n = 60
    xs = 0.05 * np.arange(n)
    ang = np.radians(np.arange(-90, 90, 1.0))

    def cloud(x: float) -> np.ndarray:
        pts = []
        for a in ang:
            c, s = math.cos(a), math.sin(a)
            r = min(2.0 / abs(s) if abs(s) > 1e-6 else 1e9, (10.0 - x) / c if c > 1e-6 else 1e9)
            if r < 30:
                pts.append((r * c, r * s))
        return np.asarray(pts)

    order = [*list(range(30)), 25, *list(range(30, n))]
    stamps = [0.2 * i for i in range(30)] + [5.85] + [0.2 * i for i in range(30, n)]
    scans = [Scan(float(s), 1, cloud(float(xs[i])), 180, 0, (float(xs[i]), 0.0, 0.0),
                  (float(xs[i]), 0.0, 0.0), "FLASER") for s, i in zip(stamps, order, strict=True)]
    log = LogData("x", None, scans, [], [], ReaderStats())
    res = run_log(log, overrides_for("full"))
    assert res.extra["late_scans"] == 1
    for arr in (res.published, res.local, res.optimized):
        assert (np.diff(arr[:, 0]) >= 0).all()
        assert set(np.round(arr[:, 0], 6)) <= set(np.round(stamps, 6))
    late = res.optimized[np.argmin(np.abs(res.optimized[:, 0] - 5.85))]
    assert abs(late[1] - xs[25]) < 0.1  # the late scan's pose is its own, not its stamp's


def test_predicted_turn_error_follows_the_extrapolators_rule() -> None:
    from tools.carmen.run import predicted_turn_error_deg

    # Turning 5 deg per scan: evenly fed, the last interval's rate predicts every turn; a
    # burst (two scans 1 ms apart after 0.4 s) makes the prediction 400x too large.
    scans = [_scan(0.2 * i, (0.0, 0.0, math.radians(5.0 * i))) for i in range(6)]
    log = LogData("x", None, scans, [], [], ReaderStats())
    even = predicted_turn_error_deg(log, range(6), [0.2 * i for i in range(6)])
    np.testing.assert_allclose(even, 0.0, atol=1e-9)
    burst = predicted_turn_error_deg(log, range(6), [0.0, 0.2, 0.201, 0.6, 0.8, 1.0])
    assert burst[1] == pytest.approx(5.0 * 0.399 / 0.001 - 5.0)  # scan 3, after the burst
