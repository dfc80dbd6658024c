"""``python -m tools.carmen run``: one log through the real library, its files and figures."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tools.carmen.errors import LogError
from tools.carmen.options import Slam, overrides_for
from tools.carmen.relations import RelationsResult, Trajectory, evaluate, parse_relations
from tools.carmen.run import (
    Hook,
    ate,
    load_log,
    read_tum,
    run_log,
    summary_json,
    timeline,
    write_map,
    write_tum,
)
from tools.cartographer.conversion import OptionValue

Mode = Literal["baseline", "uwb", "ai"]


def _relations_figures(prefix: str, res: RelationsResult | None) -> dict[str, Any]:
    if res is None:
        return {}
    return {
        f"{prefix}translation_mean_m": res.translation_m.mean,
        f"{prefix}translation_std_m": res.translation_m.std,
        f"{prefix}translation_sq_mean_m2": res.translation_sq_m2.mean,
        f"{prefix}translation_sq_std_m2": res.translation_sq_m2.std,
        f"{prefix}rotation_mean_deg": res.rotation_deg.mean,
        f"{prefix}rotation_std_deg": res.rotation_deg.std,
        f"{prefix}rotation_sq_mean_deg2": res.rotation_sq_deg2.mean,
        f"{prefix}rotation_sq_std_deg2": res.rotation_sq_deg2.std,
        f"{prefix}used": res.used,
        f"{prefix}missing": res.missing,
    }


def _stats(v: np.ndarray) -> dict[str, float]:
    if not v.size:
        return {"mean": math.nan, "std": math.nan, "max": math.nan, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "max": float(v.max()),
            "n": int(v.size)}


def cmd_run(log_path: Path, out: Path, *, relations: Path | None = None,
            slam: Slam = "full", mode: Mode = "baseline", reference: Path | None = None,
            site: str | None = None, sets: dict[str, OptionValue] | None = None,
            scans: int | None = None, seed: int = 0, quiet: bool = False,
            odometry: bool | None = None) -> dict[str, Any]:
    """Run one log; write ``out``'s files; print and return the summary.

    Args:
        log_path: The ``.clf`` log.
        out: Output folder (created).
        relations: The benchmark relations (default: ``<log>.relations`` beside the log).
        slam: ``full`` (loop closure) or ``drift`` (loop-closure sampling off).
        mode: ``baseline`` (no landmarks), ``uwb`` or ``ai`` (the companion's fusion on
            ranges synthesized from ``reference``).
        reference: A TUM trajectory (the ``full`` run's ``optimized.tum``): ATE against it,
            and the truth the ranges are synthesized from.
        site: ``auto`` (anchors placed along the reference) or a site TOML (uwb/ai).
        sets: Extra Cartographer option overrides.
        scans: Only the first this many scans.
        seed: Seed of the synthesized ranges.
        quiet: No progress on stderr.
        odometry: Feed the log's odometry to Cartographer (None: ``run.USE_ODOMETRY``).

    Raises:
        LogError: a missing log, reference or an option that does not fit the mode.
    """
    log = load_log(log_path, scans)
    if relations is None:
        sib = log_path.with_suffix(".relations")
        relations = sib if sib.is_file() else None
    rels = None
    if relations is not None:
        if not relations.is_file():
            raise LogError(f"{relations}: no such relations file")
        rels = parse_relations(relations.read_text(), str(relations))
    ref = read_tum(reference) if reference is not None else None
    overrides = overrides_for(slam, sets, log.name)
    hook: Hook | None = None
    load_state = None
    extra: dict[str, Any] = {}
    if mode != "baseline":
        if ref is None:
            raise LogError(f"--mode {mode} needs --reference (the truth ranges come from it)")
        from tools.carmen.uwb import setup_uwb

        assert reference is not None
        uwb = setup_uwb(log, ref, mode, site or "auto", out, reference.parent / "map.npz",
                        seed=seed, slam=slam)
        hook, load_state = uwb.hook, uwb.load_state
        overrides = {**overrides, **uwb.overrides, **(sets or {})}
        extra = uwb.describe()

    def progress(i: int, n: int) -> None:
        if not quiet:
            print(f"  {log.name}: {i}/{n} inputs", file=sys.stderr, flush=True)

    res = run_log(log, overrides, hook=hook, load_state=load_state,
                  use_landmarks=mode != "baseline", use_odometry=odometry,
                  progress=progress)
    if hook is not None:
        extra.update(getattr(hook, "report", dict)())
    out.mkdir(parents=True, exist_ok=True)
    write_tum(out / "estimate.tum", res.published)
    write_tum(out / "optimized.tum", res.optimized)
    write_tum(out / "nodes.tum", res.nodes)
    from tools.carmen.uwb import save_grid

    save_grid(out / "map.npz", res.grid)
    trajs = {"optimized": res.optimized}
    if ref is not None:
        trajs = {"reference": ref, "optimized": res.optimized, "published": res.published}
    # Drawn in the order the robot went (a late scan's stamp is not where it was).
    tl = timeline(log)
    trajs = {k: tl.to_acquired(v) for k, v in trajs.items()}
    write_map(out / "map.png", res.grid, trajs,
              f"{log.name}  slam={slam}  mode={mode}  ({len(log.scans)} scans)")
    rel_opt = rel_pub = None
    if rels is not None:
        rel_opt = evaluate(rels, Trajectory(res.optimized[:, 0], res.optimized[:, 1:]))
        rel_pub = evaluate(rels, Trajectory(res.published[:, 0], res.published[:, 1:]))
    summary: dict[str, Any] = {
        "log": log.name,
        "slam": slam,
        "mode": mode,
        **_relations_figures("relations_", rel_opt),
        **_relations_figures("published_relations_", rel_pub),
    }
    if ref is not None:
        e_pub = ate(res.published, ref)
        e_opt = ate(res.optimized, ref)
        summary["ate_vs_reference_mean_m"] = float(e_pub.mean()) if e_pub.size else math.nan
        summary["ate_vs_reference"] = _stats(e_pub)
        summary["ate_optimized_vs_reference"] = _stats(e_opt)
    summary.update({
        "scans": len(log.scans),
        "odometry_lines": len(log.odometry),
        "log_duration_s": log.duration_s,
        "wall_time_s": res.wall_s,
        "realtime_factor": log.duration_s / res.wall_s if res.wall_s > 0 else math.inf,
        "nodes": len(res.nodes),
        "optimizations": res.optimizations,
        "local_results": len(res.local),
        "lost_local_results": res.lost_results,
        "reader": {"lines": log.stats.lines, "comments": log.stats.comments,
                   "errors": log.stats.errors, "unknown": log.stats.unknown,
                   "beams_dropped": log.stats.beams_dropped,
                   "first_errors": [f"line {e.line}: {e.reason}" for e in log.errors[:5]]},
        "beam_layout": None if log.layout is None else {
            "angle_min_deg": math.degrees(log.layout.angle_min),
            "increment_deg": math.degrees(log.layout.increment),
            "max_range_m": log.layout.max_range, "reason": log.layout.reason},
        "odometry_source": "ODOM" if log.odometry and not res.extra["retimed"] else "FLASER",
        "use_odometry": res.extra["use_odometry"],
        "retimed": res.extra["retimed"],
        "late_scans": res.extra["late_scans"],
        "bunched_stamps": res.extra["bunched"],
        "overrides": res.overrides,
        **({"uwb": extra} if extra else {}),
    })
    (out / "summary.json").write_bytes(summary_json(summary) + b"\n")
    line = summary_json({k: v for k, v in summary.items()
                         if not isinstance(v, dict) or k == "ate_vs_reference"})
    print(line.decode())
    return summary
