"""Plot helpers: runs of empty-list reasons, anchor switches, and the demo's max explanation."""

import numpy as np

from tools.demo import explain_max, max_sentence
from tools.evaluate.plots import runs_of, switches


def test_runs_of_labels_and_switches_skip_empty_cycles() -> None:
    t = np.arange(8.0)
    reason = np.array(["", "stale", "stale", "", "invalid", "", "", "stale"])
    assert runs_of(t, reason) == [(1.0, 3.0, "stale"), (4.0, 5.0, "invalid"),
                                  (7.0, 7.0, "stale")]
    anchor = np.array(["B", "B", "", "B", "A", "", "A", "C"])
    # An empty cycle between two B cycles is no switch; B->A and A->C are.
    assert switches(t, anchor) == [(4.0, "B", "A"), (7.0, "A", "C")]


def test_max_is_explained_with_the_optimizations_and_the_companion_state() -> None:
    t = np.round(np.arange(0, 10, 0.1), 1)
    true_xy = np.stack([t * 0.5, np.zeros_like(t)], axis=1)
    est = true_xy.copy()
    est[50:70, 0] -= np.linspace(0, 1.0, 20)  # error builds from 5 s to 6.9 s
    trace = {"t": t.tolist(), "true_xy": true_xy.tolist(), "est_xy": est.tolist(),
             "optimizations": [[2.0, 0.1], [7.0, 1.0]], "wall0_ns": 0, "time_scale": 1.0}
    st = {"t": t, "zone": np.array(["A"] * 100), "anchor": np.array(["A"] * 60 + [""] * 40),
          "reason": np.array([""] * 60 + ["stale"] * 40)}
    m = explain_max(trace, st)
    assert m is not None
    assert m["t_s"] == 6.9 and m["along_m"] == -1.0 and m["across_m"] == 0.0
    assert m["since_optimization_s"] == 4.9 and m["next_optimization_s"] == 0.1
    assert m["next_correction_m"] == 1.0 and m["reason"] == "stale"
    assert m["empty_for_s"] == 0.9 and abs(m["moved_since_optimization_m"] - 2.45) < 0.01
    text = max_sentence(m)
    assert "6.9 s" in text and "no landmark for 0.9 s (stale" in text
    assert m["built_from_s"] == 5.9 and "right after" not in text


def test_ranges_figure_marks_rejected_and_low_confidence(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from shared.records import RangeFlag
    from tools.evaluate.plots import ranges_figure

    t = np.arange(0, 20, 0.1)
    truth = 5 + np.sin(t / 3)
    raw = truth + 0.05 * np.cos(7 * t)
    raw[50] = 12.0
    flags = np.zeros(t.size, dtype=int)
    flags[50] = int(RangeFlag.GATED)
    conf = np.full(t.size, 0.97)
    conf[80:85] = 0.75
    p = ranges_figure([{"name": "A", "t": t, "raw": raw, "filt": truth, "flags": flags,
                        "conf": conf, "truth": truth}], tmp_path / "r.png", "test", zoom_s=5.0,
                      rejecting=int(RangeFlag.rejecting()))
    assert p.stat().st_size > 20_000


def test_real_datasets_write_their_range_plots(datasets, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tools.evaluate import realdata

    doc = realdata.evaluate_hanyang(datasets, tmp_path, held_out=False)
    assert (tmp_path / "hanyang-LOS.png").stat().st_size > 50_000
    assert doc["LOS"]["figure"].endswith("hanyang-LOS.png") and "panels" not in doc["LOS"]
