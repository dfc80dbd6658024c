"""PNG figures of an evaluation: true error + drift over time with events, corridor map, errors."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

COLORS = {"baseline": "#d62728", "uwb": "#1f77b4", "ai": "#2ca02c", "smoother": "#9467bd",
          "truth": "#000000", "dead reckoning": "#d62728", "pose graph": "#2ca02c"}
# uwb is drawn wide and pale under ai so both stay visible when they coincide (ai without a
# model falls back to ai_boost 1, i.e. exactly uwb).
WIDTH = {"baseline": 1.1, "uwb": 2.6, "ai": 1.0}
ALPHA = {"baseline": 1.0, "uwb": 0.55, "ai": 1.0}
LABELS = {"baseline": "Baseline (Cartographer)", "uwb": "UWB-Enhanced", "ai": "Proposed (ai)",
          "smoother": "reference smoother"}


# Empty-list reasons, one colour each (the same in every figure).
REASON_COLORS = {"stale": "#ff9896", "no_range": "#c49c94", "invalid": "#f7b6d2",
                 "low_confidence": "#dbdb8d", "ambiguous_geometry": "#9edae5",
                 "degenerate_geometry": "#c5b0d5", "edge_stale": "#ffbb78",
                 "edge_lost": "#d62728", "pose_glitch": "#aec7e8", "baseline": "#dddddd",
                 "pose_stale": "#bcbd22", "no_pose": "#7f7f7f", "ai_refused": "#98df8a",
                 "range_step": "#ff7f0e"}


def runs_of(t: np.ndarray, labels: np.ndarray) -> list[tuple[float, float, str]]:
    """``(start, end, label)`` of each run of equal non-empty labels (end = next sample)."""
    out: list[tuple[float, float, str]] = []
    n = len(labels)
    i = 0
    while i < n:
        j = i
        while j + 1 < n and labels[j + 1] == labels[i]:
            j += 1
        if labels[i]:
            out.append((float(t[i]), float(t[min(j + 1, n - 1)]), str(labels[i])))
        i = j + 1
    return out


def switches(t: np.ndarray, anchor: np.ndarray) -> list[tuple[float, str, str]]:
    """``(time, from, to)`` of each change of the anchor used (empty cycles skipped)."""
    out: list[tuple[float, str, str]] = []
    last = ""
    for ti, a in zip(t, anchor, strict=True):
        if a and a != last:
            if last:
                out.append((float(ti), last, str(a)))
            last = str(a)
    return out


def mark_events(axes: Sequence[Any], t: np.ndarray, anchor: np.ndarray | None = None,
                reason: np.ndarray | None = None, opt_t: np.ndarray | None = None,
                shade: Any = None, min_span_s: float = 0.5) -> list[Any]:
    """Mark a run's events on every axes of a figure.

    Anchor switches are dotted lines (labelled on the first axes), empty-list periods are
    shaded by reason on ``shade`` (or the last axes), optimizations are ticks on the first.
    Returns legend handles for the reasons shown.
    """
    import matplotlib.patches as mpatches

    handles: list[Any] = []
    if anchor is not None:
        top = axes[0]
        for ts, a, b in switches(t, anchor):
            for ax in axes:
                ax.axvline(ts, color="#555555", ls=":", lw=0.8, zorder=1)
            top.annotate(f"{a}→{b}", (ts, 1.0), xycoords=("data", "axes fraction"),
                         fontsize=7, ha="center", va="bottom", color="#333333")
    if reason is not None:
        ax = shade if shade is not None else axes[-1]
        seen: set[str] = set()
        for t0, t1, why in runs_of(t, reason):
            if t1 - t0 < min_span_s:
                continue
            col = REASON_COLORS.get(why, "#cccccc")
            ax.axvspan(t0, t1, color=col, alpha=0.6, lw=0, zorder=0)
            if why not in seen:
                seen.add(why)
                handles.append(mpatches.Patch(color=col, alpha=0.6, label=f"empty: {why}"))
    if opt_t is not None and len(opt_t):
        ax = axes[0]
        ax.plot(opt_t, np.zeros(len(opt_t)), "|", color="#9467bd", ms=9, mew=1.2,
                transform=ax.get_xaxis_transform(), clip_on=False,
                label=f"optimization ({len(opt_t)})")
    return handles


def drift_figure(job: Any, path: Path, title: str = "") -> Path:
    """One run: the true 2D error the summary reports, its split, drift and events.

    Panels: the true 2D error (the summary's ``error``) of each variant and the reference
    smoother; its along/across split; drift (eq. 2, paper Fig. 4); the ai weight with
    empty-list periods, anchor switches and optimizations marked.

    Args:
        job: A ``tools.evaluate.corridor.JobResult`` with arrays kept.
        path: PNG to write.
        title: Figure title.
    """
    runs = job.runs
    fig, axes = plt.subplots(4, 1, figsize=(11, 11), sharex=True,
                             gridspec_kw={"height_ratios": [2.2, 1.4, 1.4, 1]})
    ax = axes[0]
    have = [m for m in ("baseline", "uwb", "ai") if m in runs and runs[m].arrays is not None]
    for m in have:
        a = runs[m].arrays
        e = a["error"]
        ax.plot(a["t"], e, color=COLORS[m], lw=WIDTH[m], alpha=ALPHA[m],
                label=f"{LABELS[m]}: mean {np.nanmean(e):.2f} m, max {np.nanmax(e):.2f} m")
    if job.smoother_xy is not None and have:
        a = runs[have[0]].arrays
        se = np.hypot(*(job.smoother_xy - a["true_xy"]).T)
        ax.plot(a["t"], se, color=COLORS["smoother"], lw=0.9, ls="--",
                label=f"{LABELS['smoother']}: mean {np.nanmean(se):.2f} m")
    ax.set_ylabel("true 2D error (m)")
    ax.set_ylim(bottom=0)
    ax.set_title(title or f"{job.scenario_name}, seed {job.seed}: true position error "
                 "(the summary's error), events of the Proposed run", pad=14)
    ax.grid(alpha=0.3)
    ax2 = axes[1]
    for m in have:
        a = runs[m].arrays
        d = a["est_xy"] - a["true_xy"]
        ax2.plot(a["t"], d[:, 0], color=COLORS[m], lw=WIDTH[m] * 0.8, alpha=ALPHA[m])
        ax2.plot(a["t"], d[:, 1], color=COLORS[m], lw=0.8, ls="--", alpha=ALPHA[m])
    ax2.axhline(0, color="k", lw=0.6)
    ax2.set_ylabel("error (m)")
    ax2.set_title("split: along the corridor (x, solid) and across (y, dashed), estimate − "
                  "truth", fontsize=9)
    ax2.grid(alpha=0.3)
    ax3 = axes[2]
    for m in have:
        a = runs[m].arrays
        ax3.plot(a["t"], a["drift"], color=COLORS[m], lw=WIDTH[m] * 0.8, alpha=ALPHA[m],
                 label=LABELS[m])
    ax3.set_ylabel("drift (m)")
    ax3.set_ylim(bottom=0)
    ax3.set_title("drift (eq. 2): what the companion measures against the range, not the "
                  "true error (paper Fig. 4)", fontsize=9)
    ax3.grid(alpha=0.3)
    ax4 = axes[3]
    ref = "ai" if "ai" in have else (have[-1] if have else None)
    handles: list[Any] = []
    if ref is not None:
        a = runs[ref].arrays
        ax4.plot(a["t"], a["weight"], color=COLORS[ref], lw=0.8, label=f"{LABELS[ref]} weight")
        ax4.set_title(f"{LABELS[ref]}: landmark weight; shaded: empty lists by reason; "
                      "dotted: anchor switches; ticks along the top panel's axis: "
                      "optimizations", fontsize=9)
        handles = mark_events(axes, a["t"], a.get("anchor"), a.get("reason"),
                              a.get("opt_t"), shade=ax4)
    ax4.set_ylabel("weight")
    ax4.set_xlabel("time (s)")
    ax4.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    if handles:
        ax4.legend(handles=handles, loc="upper right", fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _corridor(ax: Any, site: dict[str, Any]) -> None:
    from matplotlib.patches import Rectangle

    c = site["corridor"]
    x0, length, width = c["origin_m"], c["length_m"], c["width_m"]
    ax.add_patch(Rectangle((x0, 0), length, width, fill=True, fc="#f2f2f2", ec="#555555",
                               lw=1.2, zorder=0))
    for z in site["zones"]:
        for edge in (z["start_m"],):
            if edge is not None:
                ax.axvline(edge, color="#888888", ls="--", lw=0.8, zorder=1)
        lo = z["start_m"] if z["start_m"] is not None else x0
        hi = z["end_m"] if z["end_m"] is not None else x0 + length
        ax.text((lo + hi) / 2, width + 0.15, f"zone {z['name']}", ha="center", va="bottom",
                fontsize=8, color="#555555")
    for a in site["anchors"]:
        ax.plot(a["x"], a["y"], marker="^", color="#ff7f0e", ms=10, mec="k", zorder=5)
        ax.text(a["x"] + 0.6, a["y"], a["id"], fontsize=9, va="center", weight="bold", zorder=5)


def map_figure(job: Any, path: Path) -> Path:
    """Top view of the corridor (y stretched) with anchors, zones and the trajectories.

    The out and the back leg are drawn in separate panels (they overlap in a corridor);
    the bottom panel shows the along-corridor error, where the drift lives.
    """
    runs = job.runs
    site = job.site
    ref = next(iter(runs.values())).arrays
    t, true_xy = ref["t"], ref["true_xy"]
    turn = int(np.argmax(true_xy[:, 0]))
    fig, axes = plt.subplots(3, 1, figsize=(12, 8.5),
                             gridspec_kw={"height_ratios": [1, 1, 1.3]})
    legs = ((axes[0], slice(0, turn + 1), "out"), (axes[1], slice(turn, None), "back"))
    for ax, sl, leg in legs:
        _corridor(ax, site)
        ax.plot(true_xy[sl, 0], true_xy[sl, 1], color=COLORS["truth"], lw=1.6,
                label="truth" if leg == "out" else None)
        for m in ("baseline", "uwb", "ai"):
            if m in runs and runs[m].arrays is not None:
                e = runs[m].arrays["est_xy"]
                ax.plot(e[sl, 0], e[sl, 1], color=COLORS[m], lw=WIDTH[m], alpha=ALPHA[m],
                        label=LABELS[m] if leg == "out" else None)
                # Every 10 s a line joins the estimate (dot) to where the robot really was.
                idx = np.arange(sl.start or 0, (sl.stop or len(t)) - 1, 200)
                for i in idx:
                    ax.plot([true_xy[i, 0], e[i, 0]], [true_xy[i, 1], e[i, 1]],
                            color=COLORS[m], lw=1.0, alpha=0.8)
                ax.plot(e[idx, 0], e[idx, 1], "o", color=COLORS[m], ms=3.5)
        if job.smoother_xy is not None:
            s = job.smoother_xy
            ax.plot(s[sl, 0], s[sl, 1], color=COLORS["smoother"], lw=0.9, ls="--",
                    label=LABELS["smoother"] if leg == "out" else None)
        c = site["corridor"]
        ax.set_xlim(c["origin_m"] - 3, c["origin_m"] + c["length_m"] + 3)
        ax.set_ylim(-0.8, c["width_m"] + 0.8)
        ax.set_ylabel("y (m)")
        ax.set_title(f"{leg} leg (top view, y stretched; every 10 s a line joins the "
                     "estimate (dot) to the truth)", fontsize=9)
    ax = axes[2]
    for m in ("baseline", "uwb", "ai"):
        if m in runs and runs[m].arrays is not None:
            a = runs[m].arrays
            ax.plot(a["t"], a["est_xy"][:, 0] - a["true_xy"][:, 0], color=COLORS[m],
                    lw=WIDTH[m], alpha=ALPHA[m])
    if job.smoother_xy is not None:
        ax.plot(t, job.smoother_xy[:, 0] - true_xy[:, 0], color=COLORS["smoother"], lw=0.9,
                ls="--")
    ax.axvline(t[turn], color="#888888", ls=":", lw=0.8)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("x error (m)")
    ax.set_title("along-corridor error (estimate − truth); dotted: far turnaround", fontsize=9)
    ax.grid(alpha=0.3)
    fig.suptitle(f"{job.scenario_name}, seed {job.seed}: estimated vs true trajectory")
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.legend(loc="upper center", bbox_to_anchor=(0.5, 0.955), ncol=6, fontsize=8,
               frameon=False)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def error_figure(jobs: Sequence[Any], path: Path, title: str = "") -> Path:
    """Distribution of the true position error over all cycles of all seeds: histogram + CDF."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    series: dict[str, np.ndarray] = {}
    for m in ("baseline", "uwb", "ai"):
        vals = [j.runs[m].arrays["error"] for j in jobs
                if m in j.runs and j.runs[m].arrays is not None]
        if vals:
            series[LABELS[m]] = np.concatenate(vals)
    sm = [np.hypot(*(j.smoother_xy - j.runs[next(iter(j.runs))].arrays["true_xy"]).T)
          for j in jobs if j.smoother_xy is not None]
    if sm:
        series[LABELS["smoother"]] = np.concatenate(sm)
    colors = {LABELS[k]: COLORS[k] for k in LABELS}
    widths = {LABELS[k]: WIDTH.get(k, 1.4) + 0.4 for k in LABELS}
    alphas = {LABELS[k]: ALPHA.get(k, 1.0) for k in LABELS}
    top = max((np.nanpercentile(v, 99.5) for v in series.values()), default=1.0)
    bins = np.linspace(0, max(top, 0.1), 60)
    lo = 1e-3
    for name, v in series.items():
        v = v[np.isfinite(v)]
        label = f"{name} (median {np.median(v):.2f} m, p95 {np.percentile(v, 95):.2f} m)"
        # The smoother's spike near 0 would flatten the others: it is in the CDF only.
        if name != LABELS["smoother"]:
            w = np.full(v.size, 1.0 / max(v.size, 1))
            ax1.hist(v, bins=bins, weights=w, histtype="step", lw=widths[name],
                     alpha=alphas[name], color=colors[name], label=label)
        xs = np.sort(np.maximum(v, lo))
        ax2.plot(xs, np.arange(1, xs.size + 1) / xs.size, color=colors[name], lw=widths[name],
                 alpha=alphas[name], label=label)
    ax1.set_xlabel("true position error (m)")
    ax1.set_ylabel("fraction of cycles per bin")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.set_xscale("log")
    ax2.set_xlim(lo, None)
    ax2.set_xlabel("true position error (m, log)")
    ax2.set_ylabel("fraction of cycles ≤ error")
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=7, loc="upper left")
    fig.suptitle(title or f"true error distribution over {len(jobs)} run(s), all cycles")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def scenario_figures(jobs: Sequence[Any], out: Path) -> list[Path]:
    """Fig. 4, map and error distribution for one scenario's jobs (first seed for the first two)."""
    out.mkdir(parents=True, exist_ok=True)
    first = jobs[0]
    name = first.scenario_name
    paths = [drift_figure(first, out / f"{name}-drift.png"),
             map_figure(first, out / f"{name}-map.png"),
             error_figure(jobs, out / f"{name}-error.png",
                          f"{name}: true error over {len(jobs)} seed(s), all cycles")]
    return paths


def ranges_figure(panels: Sequence[dict[str, Any]], path: Path, title: str,
                  zoom_s: float | None = None, rejecting: int = 0) -> Path:
    """Raw vs filtered ranges of real recordings, with the edge's flags marked.

    Each panel dict has ``name``, ``t`` (s), ``raw``, ``filt`` (NaN where none), ``flags``
    (``RangeFlag`` bits), ``conf`` and optionally ``truth`` and ``ylim``. Rejected samples
    (any ``rejecting`` bit) are red crosses, samples kept with confidence below 0.9 orange
    dots. With ``zoom_s`` a second column shows that many seconds around the middle.
    """
    from shared.records import RangeFlag

    cols = 2 if zoom_s else 1
    fig, axes = plt.subplots(len(panels), cols, figsize=(7.5 * cols, 2.6 * len(panels) + 0.8),
                             squeeze=False, sharex="col",
                             gridspec_kw={"width_ratios": [2, 1]} if cols == 2 else None)
    for row, p in zip(axes, panels, strict=True):
        t, raw, filt = p["t"], p["raw"], p["filt"]
        flags, conf = np.asarray(p["flags"]), np.asarray(p["conf"])
        rej = (flags & rejecting) != 0
        low = ~rej & (conf < 0.9)
        counts = {f.name.lower(): int(((flags & f.value) != 0).sum())
                  for f in RangeFlag if f.value and f.name and ((flags & f.value) != 0).any()}
        for c, ax in enumerate(row):
            if c == 1 and zoom_s:
                mid = float(t[len(t) // 2])
                ax.set_xlim(mid - zoom_s / 2, mid + zoom_s / 2)
                win = np.abs(t - mid) <= zoom_s / 2
                vals = np.concatenate([np.asarray(v)[win] for v in (filt, p.get("truth"))
                                       if v is not None])
                vals = vals[np.isfinite(vals)]
                if vals.size:  # the zoom's y range follows the data in its window
                    ax.set_ylim(float(vals.min()) - 0.4, float(vals.max()) + 0.4)
            if p.get("truth") is not None:
                ax.plot(t, p["truth"], color="k", lw=1.0, label="true distance", zorder=2)
            ax.plot(t, raw, ".", color="#999999", ms=2.0, label="raw", zorder=1)
            ax.plot(t, filt, color="#1f77b4", lw=1.0, label="filtered (edge)", zorder=3)
            ax.plot(t[rej], raw[rej], "x", color="#d62728", ms=4, mew=1.0,
                    label=f"rejected ({int(rej.sum())})", zorder=4)
            ax.plot(t[low], raw[low], "o", color="#ff7f0e", ms=2.5,
                    label=f"kept, confidence < 0.9 ({int(low.sum())})", zorder=4)
            if p.get("ylim") is not None and not (c == 1 and zoom_s):
                ax.set_ylim(*p["ylim"])
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(f"{p['name']} (m)")
                flag_text = ", ".join(f"{k} {v}" for k, v in counts.items()) or "none"
                ax.set_title(f"{p['name']}: {len(t)} ranges; flags: {flag_text}", fontsize=8,
                             loc="left")
                ax.legend(fontsize=7, loc="upper right", ncol=2, markerscale=2)
            else:
                ax.set_title(f"zoom: {zoom_s:g} s", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
