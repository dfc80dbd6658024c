"""Table I on simulated scenarios: baseline, uwb, ai and the reference smoother, many seeds.

Every (scenario, seed) job generates one world (truth, odometry, radio) and runs the three
fusion modes on it in lockstep (``tools.sim.lockstep.run_episode``: real parser, real edge
pipeline, real fusion, virtual Cartographer), plus the non-causal reference smoother. Jobs
run in a process pool; each returns small per-cycle arrays and the run summaries, and
writes its TUM trajectories into ``OUT/runs/<scenario>/<tag>/seed<N>/``.

Python API::

    from tools.evaluate.corridor import Settings, evaluate
    result = evaluate(["paper-corridor"], seeds=10, settings=Settings(), out=Path("out/eval"))
    print(format_table(result))      # the paper's Table I shape, both metrics
    result["scenarios"]["paper-corridor"]["variants"]["ai"]["error"]["mean"]["mean"]
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import math
import os
import subprocess
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

MODES: tuple[str, ...] = ("baseline", "uwb", "ai")
METRICS: tuple[str, ...] = ("mean", "std", "max", "rmse")
SCHEMA = "uwbcarto.evaluate/1"
REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Settings:
    """Cartographer/fusion settings of one evaluation (None = the scenario's own).

    Attributes:
        frozen: Landmarks frozen at the surveyed positions (Cartographer: loaded from a
            pbstream) instead of free variables.
        optimize_every: Cartographer's ``optimize_every_n_nodes``.
        weight_scale: Multiplies ``fusion.weight.base``, ``base_turnaround`` and ``max``
            (the overall trust in UWB against the pose graph).
        model: ONNX drift predictor for ``ai`` (None: the shipped one; a missing file
            makes ``ai`` fall back to ai_boost 1.0, which the result records).
        cartographer: ``virtual`` (the GTSAM model) or ``real`` (the library with
            simulated LiDAR, ``tools.sim.library_backend``).
        overrides: ``real`` only: Cartographer option overrides as (Lua path, value) pairs.
        fusion: ``FusionConfig`` fields replaced in every site, as ``(name, value)``
            pairs, a name as ``shared.config.replace_fusion`` takes it (e.g.
            ``(("side.source", "pose"),)`` for the paper's bearing side), so a
            before/after comparison is one flag, not two checkouts.
        world: ``[world]`` fields replaced in every scenario, as ``(name, value)`` pairs
            (``tools.sim.scenario.with_world``; e.g. ``(("realistic", True),)``).
        pace: ``real`` only: the library paced at this multiple of real time (None: the
            scenario's ``cartographer.pace``, normally instant).
    """

    frozen: bool | None = None
    optimize_every: int | None = None
    weight_scale: float = 1.0
    model: str | None = None
    cartographer: str = "virtual"
    overrides: tuple[tuple[str, float | int | bool | str], ...] = ()
    fusion: tuple[tuple[str, Any], ...] = ()
    world: tuple[tuple[str, Any], ...] = ()
    pace: float | None = None

    def tag(self) -> str:
        """A short directory-safe name of these settings."""
        parts = [
            "frozen" if self.frozen else ("free" if self.frozen is False else "scn"),
            f"n{self.optimize_every}" if self.optimize_every else "nscn",
            f"w{self.weight_scale:g}",
        ] + [f"{k}={v}" for k, v in self.fusion]
        if self.cartographer != "virtual":
            parts.append(self.cartographer)
        if self.overrides:
            parts.append(hashlib.sha256(repr(self.overrides).encode()).hexdigest()[:8])
        if self.world:
            parts.append("world" + hashlib.sha256(repr(self.world).encode()).hexdigest()[:8])
        if self.pace:
            parts.append(f"pace{self.pace:g}")
        return "-".join(parts)


@dataclass(frozen=True)
class Job:
    """One (scenario, seed, settings) unit of work for a worker process."""

    scenario: str
    seed: int
    settings: Settings
    modes: tuple[str, ...] = MODES
    smoother: bool = True
    out: str | None = None
    keep_arrays: bool = True


@dataclass
class RunResult:
    """What a worker returns for one mode of one job (small and picklable).

    Attributes:
        mode: ``baseline``, ``uwb`` or ``ai``.
        summary: ``tools.sim.lockstep.Summary`` as plain data.
        ai_sources: Count of each ``CompanionStatus.ai_source`` over the run's cycles.
        arrays: Per-cycle ``t``, ``drift``, ``error``, ``est_xy``, ``true_xy``, ``weight``,
            ``boost`` (None when not kept).
    """

    mode: str
    summary: dict[str, Any]
    ai_sources: dict[str, int]
    arrays: dict[str, np.ndarray] | None


@dataclass
class JobResult:
    """All modes of one job plus the smoother."""

    scenario: str
    scenario_name: str
    seed: int
    settings: Settings
    runs: dict[str, RunResult] = field(default_factory=dict)
    smoother_error: dict[str, float] | None = None
    smoother_zone_error: dict[str, float] | None = None
    smoother_xy: np.ndarray | None = None
    smoother_t: np.ndarray | None = None
    site: dict[str, Any] | None = None
    wall_time_s: float = 0.0


def _scaled(loaded: Any, scale: float) -> Any:
    if scale == 1.0:
        return loaded
    fu = loaded.site.fusion
    w = fu.weight
    fu = msgspec.structs.replace(fu, weight=msgspec.structs.replace(
        w, base=w.base * scale, base_turnaround=w.base_turnaround * scale, max=w.max * scale))
    site = msgspec.structs.replace(loaded.site, fusion=fu)
    return msgspec.structs.replace(loaded, site=site)


def _predictor(site: Any, model: str | None) -> Any:
    from companion.predictor import load_predictor

    return load_predictor(site.fusion, model)


def model_info(model: str | None) -> dict[str, Any]:
    """Which drift predictor ``ai`` uses: path, existence, sha256 prefix."""
    from companion.predictor import MODEL_PATH

    p = Path(model) if model else MODEL_PATH
    info: dict[str, Any] = {"path": os.path.relpath(p, REPO) if p.is_absolute() else str(p),
                            "exists": p.is_file(), "sha256": None}
    if p.is_file():
        info["sha256"] = hashlib.sha256(p.read_bytes()).hexdigest()[:16]
    return info


def run_job(job: Job) -> JobResult:
    """Run every mode of one job on one shared world (and the smoother)."""
    from tools.sim.family import load_any
    from tools.sim.lockstep import make_world, run_episode
    from tools.sim.metrics import position_errors, stats, write_tum
    from tools.sim.scenario import with_fusion, with_overrides, with_world

    w0 = time.perf_counter()
    st = job.settings
    loaded = with_overrides(
        load_any(job.scenario), seed=job.seed, frozen=st.frozen,
        optimize_every=st.optimize_every, pace=st.pace,
    )
    loaded = with_world(loaded, **dict(st.world))
    loaded = _scaled(with_fusion(loaded, st.fusion), st.weight_scale)
    world = make_world(loaded)
    site = loaded.site
    res = JobResult(job.scenario, loaded.scenario.name, job.seed, st)
    res.site = {
        "corridor": {"length_m": site.corridor.length_m, "width_m": site.corridor.width_m,
                     "origin_m": site.corridor.origin_m},
        "anchors": [{"id": a.id, "x": a.x, "y": a.y, "z": a.z} for a in site.anchors],
        "zones": [{"name": z.name, "start_m": z.start_m, "end_m": z.end_m} for z in site.zones],
    }
    out = Path(job.out) / loaded.scenario.name / st.tag() / f"seed{job.seed}" if job.out else None
    for k, mode in enumerate(job.modes):
        pred = _predictor(site, st.model) if mode == "ai" else None
        ep = run_episode(loaded, mode, world=world, predictor=pred,  # type: ignore[arg-type]
                         with_smoother=job.smoother and k == 0,
                         cartographer=st.cartographer,  # type: ignore[arg-type]
                         overrides=dict(st.overrides) or None)
        a = ep.arrays()
        summ = msgspec.to_builtins(ep.summary())
        sources: dict[str, int] = {}
        for r in ep.records:
            sources[r.status.ai_source] = sources.get(r.status.ai_source, 0) + 1
        keep = {key: a[key] for key in ("t", "drift", "error", "est_xy", "true_xy", "weight",
                                        "boost")} if job.keep_arrays else None
        if keep is not None:
            # For the plots: anchor switches, why lists were empty, when Cartographer optimized.
            keep["anchor"] = np.array([r.status.anchor or "" for r in ep.records])
            keep["reason"] = np.array([r.status.reason or "" for r in ep.records])
            with contextlib.suppress(AttributeError):  # the real backend keeps no log
                keep["opt_t"] = np.array([o.t for o in ep.optimizations])
        res.runs[mode] = RunResult(mode, summ, sources, keep)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            # Site frame (the survey frame the truth and anchors are in) and
            # Cartographer's map frame (the start pose): evo_ape works on either pair.
            write_tum(out / f"{mode}.tum", a["t"], a["est_xy"][:, 0], a["est_xy"][:, 1],
                      a["est_yaw"])
            write_tum(out / f"{mode}_map.tum", a["t"], a["est_map_xy"][:, 0],
                      a["est_map_xy"][:, 1], a["est_map_yaw"])
            if k == 0:
                write_tum(out / "truth.tum", a["t"], a["true_xy"][:, 0], a["true_xy"][:, 1],
                          a["true_yaw"])
                write_tum(out / "truth_map.tum", a["t"], a["true_map_xy"][:, 0],
                          a["true_map_xy"][:, 1], a["true_map_yaw"])
        if ep.smoother is not None:
            sxy = ep.smoother.at(a["t"])
            s = stats(position_errors(sxy, a["true_xy"]))
            res.smoother_error = {"mean": s.mean, "std": s.std, "max": s.max, "rmse": s.rmse}
            if ep.smoother_zone is not None:
                sz = stats(position_errors(ep.smoother_zone.at(a["t"]), a["true_xy"]))
                res.smoother_zone_error = {"mean": sz.mean, "std": sz.std, "max": sz.max,
                                           "rmse": sz.rmse}
            res.smoother_xy = sxy if job.keep_arrays else None
            res.smoother_t = a["t"]
            if out is not None:
                sm = ep.smoother
                write_tum(out / "smoother.tum", sm.t, sm.x, sm.y, sm.yaw)
    res.wall_time_s = time.perf_counter() - w0
    return res


def run_jobs(jobs: Sequence[Job], n_jobs: int = 2, progress: bool = True,
             desc: str = "evaluate") -> list[JobResult]:
    """Run jobs in a process pool (``n_jobs`` workers) with a tqdm progress bar."""
    from tqdm import tqdm

    results: list[JobResult] = []
    bar = tqdm(total=len(jobs), desc=desc, unit="run", disable=not progress, leave=True)
    try:
        if n_jobs <= 1 or len(jobs) <= 1:
            for j in jobs:
                results.append(run_job(j))
                bar.update(1)
        else:
            from tools.parallel import pool

            # Each worker imports gtsam and numpy once, for its 8 runs.
            with pool(min(n_jobs, len(jobs)), maxtasksperchild=8) as workers:
                for r in workers.imap_unordered(run_job, jobs):
                    results.append(r)
                    bar.update(1)
    finally:
        bar.close()
    order = {(j.scenario, j.seed, j.settings): i for i, j in enumerate(jobs)}
    results.sort(key=lambda r: order[(r.scenario, r.seed, r.settings)])
    return results


# --- aggregation ------------------------------------------------------------------------


def _ms(values: Iterable[float]) -> dict[str, float]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()),
            "max": float(v.max()), "n": int(v.size)}


def _red(base: float, other: float) -> float:
    return 100.0 * (base - other) / base if base > 0 else math.nan


def aggregate(results: Sequence[JobResult]) -> dict[str, Any]:
    """Per scenario: per-variant metrics (mean/std over seeds), reductions, smoother ratios."""
    by: dict[str, list[JobResult]] = {}
    for r in results:
        by.setdefault(r.scenario_name, []).append(r)
    out: dict[str, Any] = {}
    for name, rs in by.items():
        modes = [m for m in MODES if all(m in r.runs for r in rs)]
        variants: dict[str, Any] = {}
        for m in modes:
            v: dict[str, Any] = {}
            for metric in ("drift", "error"):
                v[metric] = {k: _ms(r.runs[m].summary[metric][k] for r in rs) for k in METRICS}
            v["final_error_m"] = _ms(r.runs[m].summary["final_error_m"] for r in rs)
            v["landmarks_sent"] = _ms(r.runs[m].summary["landmarks_sent"] for r in rs)
            v["optimizations"] = _ms(r.runs[m].summary["optimizations"] for r in rs)
            src: dict[str, int] = {}
            for r in rs:
                for s, c in r.runs[m].ai_sources.items():
                    src[s] = src.get(s, 0) + c
            v["ai_sources"] = src
            v["per_seed"] = [{"seed": r.seed, "drift": r.runs[m].summary["drift"],
                              "error": r.runs[m].summary["error"]} for r in rs]
            variants[m] = v
        sm = [r.smoother_error for r in rs if r.smoother_error is not None]
        smoother = {k: _ms(s[k] for s in sm) for k in METRICS} if sm else None
        sz = [r.smoother_zone_error for r in rs if r.smoother_zone_error is not None]
        smoother_zone = {k: _ms(s[k] for s in sz) for k in METRICS} if sz else None
        # The references must be floors: per run, below every causal mode's mean error.
        floor_violations = [
            {"seed": r.seed, "mode": m, "reference": ref}
            for r in rs for m in modes
            for ref, e in (("all", r.smoother_error), ("zone", r.smoother_zone_error))
            if e is not None and e["mean"] > r.runs[m].summary["error"]["mean"]
        ]
        reductions: dict[str, Any] = {}
        pairs = [(a, b) for a, b in (("uwb", "baseline"), ("ai", "baseline"), ("ai", "uwb"))
                 if a in variants and b in variants]
        for a, b in pairs:
            key = f"{a}_vs_{b}"
            reductions[key] = {
                f"{metric}_{k}": _ms(
                    _red(r.runs[b].summary[metric][k], r.runs[a].summary[metric][k]) for r in rs
                )
                for metric in ("drift", "error") for k in METRICS
            }
        ratio: dict[str, Any] = {}
        if sm:
            for m in modes:
                ratio[m] = {
                    k: _ms(r.runs[m].summary["error"][k] / r.smoother_error[k]
                           for r in rs if r.smoother_error and r.smoother_error[k] > 0)
                    for k in ("mean", "rmse")
                }
        never_worse: dict[str, Any] = {}
        if "baseline" in variants:
            for m in (m for m in modes if m != "baseline"):
                never_worse[m] = worse_than_baseline(rs, m)
        s0 = rs[0].runs[modes[0]].summary if modes else {}
        out[name] = {
            "source": rs[0].scenario, "seeds": [r.seed for r in rs],
            "frozen_landmarks": s0.get("frozen_landmarks"),
            "optimize_every_n_nodes": s0.get("optimize_every_n_nodes"),
            "settings": asdict(rs[0].settings), "variants": variants,
            "smoother": smoother, "reductions_pct": reductions, "ratio_to_smoother": ratio,
            "vs_baseline": never_worse, "smoother_zone": smoother_zone,
            "floor_violations": floor_violations,
            "job_wall_time_s": _ms(r.wall_time_s for r in rs),
        }
    return out


def worse_than_baseline(rs: Sequence[JobResult], mode: str, tol: float = 1e-9) -> dict[str, Any]:
    """Per seed, ``mode``'s mean and max true error against the baseline's on the same world.

    Returns:
        ``worst_mean_ratio`` / ``worst_max_ratio`` (largest per-seed ratio to baseline, and
        its seed), ``worse_seeds`` (seeds where the mean or the max exceeds baseline's) and
        ``n`` (seeds compared).
    """
    worst_mean, worst_max = (-math.inf, -1), (-math.inf, -1)
    worse: list[int] = []
    for r in rs:
        b, o = r.runs["baseline"].summary["error"], r.runs[mode].summary["error"]
        rm = o["mean"] / b["mean"] if b["mean"] > 0 else math.inf
        rx = o["max"] / b["max"] if b["max"] > 0 else math.inf
        worst_mean = max(worst_mean, (rm, r.seed))
        worst_max = max(worst_max, (rx, r.seed))
        if o["mean"] > b["mean"] + tol or o["max"] > b["max"] + tol:
            worse.append(r.seed)
    return {"worst_mean_ratio": worst_mean[0], "worst_mean_seed": worst_mean[1],
            "worst_max_ratio": worst_max[0], "worst_max_seed": worst_max[1],
            "worse_seeds": worse, "n": len(rs)}


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, text=True,
                              capture_output=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def _git_dirty() -> list[str]:
    # Uncommitted changes in the code the figures depend on (the work tree is shared).
    try:
        out = subprocess.run(
            ["git", "status", "--porcelain", "--", "companion", "edge", "shared", "tools/sim",
             "tools/evaluate", "deploy"], cwd=REPO, text=True, capture_output=True, timeout=5,
            check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [ln[3:] for ln in out.splitlines() if ln.strip()]


def _upstream(kind: str) -> str | None:
    if kind != "real":
        return None
    from tools.sim.library_backend import upstream_commit

    return upstream_commit()


def seed_list(seeds: int, first: int = 0) -> list[int]:
    """Seeds ``first .. first + seeds - 1``."""
    if seeds < 1:
        raise ValueError("--seeds must be >= 1")
    return list(range(first, first + seeds))


def evaluate(
    scenarios: Sequence[str], seeds: int, settings: Settings, out: Path | None,
    n_jobs: int = 2, progress: bool = True, first_seed: int = 0, command: str = "",
    family: str | None = None, count: int = 0,
) -> tuple[dict[str, Any], list[JobResult]]:
    """Run the full evaluation; returns the JSON-able document and the raw job results.

    With ``family``, ``count`` generated members ``first_seed ..`` of that family
    (``tools.sim.family``) are evaluated too, each with its index as the seed; they are
    aggregated as one scenario (``family-<name>``) whose "seeds" are the member indices.
    """
    from tools.sim.family import spec

    w0 = time.perf_counter()
    runs_dir = str(out / "runs") if out is not None else None
    jobs = [Job(sc, s, settings, out=runs_dir) for sc in scenarios
            for s in seed_list(seeds, first_seed)]
    if family is not None:
        jobs += [Job(spec(family, i), i, settings, out=runs_dir)
                 for i in seed_list(count, first_seed)]
    results = run_jobs(jobs, n_jobs, progress)
    doc = {
        "schema": SCHEMA,
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": command,
        "git_commit": _git_commit(),
        "git_dirty": _git_dirty(),
        "model": model_info(settings.model),
        "settings": asdict(settings),
        "cartographer": settings.cartographer,
        "upstream_commit": _upstream(settings.cartographer),
        "jobs": n_jobs,
        "wall_time_s": time.perf_counter() - w0,
        "scenarios": aggregate(results),
    }
    return doc, results


# --- sweep -----------------------------------------------------------------------------


def sweep_settings(cadences: Sequence[int], frozen: Sequence[bool],
                   weights: Sequence[float], model: str | None,
                   cartographer: str = "virtual",
                   overrides: tuple[tuple[str, float | int | bool | str], ...] = ()) -> (
        list[Settings]):
    """The grid cadence × free/frozen × weight scale."""
    return [Settings(frozen=f, optimize_every=c, weight_scale=w, model=model,
                     cartographer=cartographer, overrides=overrides)
            for c in cadences for f in frozen for w in weights]


def sweep(
    scenarios: Sequence[str], seeds: int, grid: Sequence[Settings], mode: str = "ai",
    n_jobs: int = 2, progress: bool = True, first_seed: int = 0,
) -> list[dict[str, Any]]:
    """Run ``mode`` for every grid point and seed; rows sorted best (lowest mean error) first."""
    jobs = [Job(sc, s, st, modes=(mode,), smoother=False, keep_arrays=False)
            for st in grid for sc in scenarios for s in seed_list(seeds, first_seed)]
    results = run_jobs(jobs, n_jobs, progress, desc="sweep")
    rows: list[dict[str, Any]] = []
    for st in grid:
        rs = [r for r in results if r.settings == st]
        err = [r.runs[mode].summary["error"] for r in rs]
        drift = [r.runs[mode].summary["drift"] for r in rs]
        rows.append({
            "frozen": bool(st.frozen), "optimize_every_n_nodes": st.optimize_every,
            "weight_scale": st.weight_scale, "mode": mode, "scenarios": list(scenarios),
            "seeds": seeds,
            "error_mean": _ms(e["mean"] for e in err), "error_max": _ms(e["max"] for e in err),
            "error_rmse": _ms(e["rmse"] for e in err),
            "drift_mean": _ms(d["mean"] for d in drift),
            # Worst seed: a setting that is good on average but runs away on one seed is
            # not a safe recommendation.
            "worst_seed_error_mean": max((e["mean"] for e in err), default=math.nan),
        })
    rows.sort(key=lambda r: (r["error_mean"]["mean"]))
    return rows


# --- formatting ------------------------------------------------------------------------


def _f(x: float, nd: int = 2) -> str:
    return "  —  " if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def _pm(d: dict[str, float], nd: int = 2) -> str:
    return f"{_f(d['mean'], nd)} ± {_f(d['std'], nd)}"


PAPER_TABLE_I = {  # m: the paper's Table I (drift, eq. 2)
    "baseline": {"mean": 4.15, "std": 2.84, "max": 10.36, "rmse": 5.03},
    "uwb": {"mean": 1.26, "std": 1.60, "max": 6.11, "rmse": 2.05},
    "ai": {"mean": 0.60, "std": 0.47, "max": 2.31, "rmse": 0.76},
}


def format_table(doc: dict[str, Any], paper: bool = True) -> str:
    """The result as text tables in the shape of the paper's Table I (value ± spread)."""
    lines: list[str] = []
    model = doc.get("model", {})
    for name, sc in doc["scenarios"].items():
        v = sc["variants"]
        modes = [m for m in MODES if m in v]
        st = sc["settings"]
        kind = st.get("cartographer", "virtual")
        lines.append(
            f"\n== {name}: {len(sc['seeds'])} seeds ({sc['seeds'][0]}..{sc['seeds'][-1]}), "
            f"{kind} Cartographer"
            + (f" (upstream {doc.get('upstream_commit')}, overrides "
               f"{dict(st.get('overrides') or ())})" if kind == "real" else "")
            + f", landmarks {'frozen' if sc['frozen_landmarks'] else 'free'}"
            f", optimize_every_n_nodes {sc['optimize_every_n_nodes']}, "
            f"weight scale {st['weight_scale']:g} =="
        )
        if "ai" in v:
            src = v["ai"]["ai_sources"]
            total = sum(src.values()) or 1
            srcs = ", ".join(f"{k} {100 * c / total:.0f}%" for k, c in sorted(src.items()))
            ident = f"sha256 {model.get('sha256')}" if model.get("exists") else "MISSING"
            lines.append(f"ai model: {model.get('path')} ({ident}); "
                         f"ai_source over cycles: {srcs}")
        hdr = f"{'metric (m), mean ± sd over seeds':34}" + "".join(f"{m:>17}" for m in modes)
        if sc["smoother"]:
            hdr += f"{'smoother':>17}"
        if paper and name == "paper-corridor":
            hdr += "   paper B / U / P"
        lines.append(hdr)
        for metric, label in (("drift", "drift (eq. 2)"), ("error", "true error")):
            for k in METRICS:
                row = f"{label + ' ' + k:34}" + "".join(
                    f"{_pm(v[m][metric][k]):>17}" for m in modes)
                if sc["smoother"]:
                    row += f"{(_pm(sc['smoother'][k], 3) if metric == 'error' else ''):>17}"
                if paper and name == "paper-corridor" and metric == "drift":
                    row += "   " + " / ".join(f"{PAPER_TABLE_I[m][k]:.2f}" for m in MODES)
                lines.append(row)
        lines.append("reductions (%, per seed, mean ± sd):")
        for key, red in sc["reductions_pct"].items():
            lines.append(
                f"  {key:16} drift mean {_pm(red['drift_mean'], 1):>14}  drift RMSE "
                f"{_pm(red['drift_rmse'], 1):>14}  error mean {_pm(red['error_mean'], 1):>14}"
                f"  error RMSE {_pm(red['error_rmse'], 1):>14}"
            )
        if paper and name == "paper-corridor":
            lines.append("  paper: uwb vs baseline drift mean 69.6 %, ai vs baseline 85.5 % "
                         "(RMSE 84.8 %), ai vs uwb 52.4 %")
        for m, nw in sc.get("vs_baseline", {}).items():
            lines.append(
                f"{m} vs baseline per seed: worst mean ratio {_f(nw['worst_mean_ratio'])} "
                f"(seed {nw['worst_mean_seed']}), worst max ratio {_f(nw['worst_max_ratio'])} "
                f"(seed {nw['worst_max_seed']}); worse in mean or max on "
                f"{len(nw['worse_seeds'])}/{nw['n']} seeds {nw['worse_seeds'][:12]}")
        if sc.get("smoother_zone"):
            fv = sc.get("floor_violations", [])
            lines.append(
                f"reference smoother, all anchors {_pm(sc['smoother']['mean'], 3)} m, zone anchor "
                f"only {_pm(sc['smoother_zone']['mean'], 3)} m; runs where a causal mode is below "
                f"a reference: {len(fv)}")
        if sc["ratio_to_smoother"]:
            lines.append("true error / reference smoother (per seed): " + ", ".join(
                f"{m} mean {_pm(r['mean'], 1)}x" for m, r in sc["ratio_to_smoother"].items()))
    lines.append(f"\nwall time {doc['wall_time_s']:.1f} s with {doc['jobs']} worker(s)")
    if doc.get("git_dirty"):
        lines.append("note: uncommitted changes in the work tree were part of this run: "
                     + ", ".join(doc["git_dirty"]))
    return "\n".join(lines)


def format_sweep(rows: Sequence[dict[str, Any]], top: int | None = None) -> str:
    """Sweep rows as a table, best first, with a one-line recommendation."""
    lines = [f"{'landmarks':>9} {'n_nodes':>7} {'w scale':>7} | {'error mean':>14} "
             f"{'worst seed':>10} {'error max':>12} {'drift mean':>14}"]
    for r in rows[:top] if top else rows:
        lines.append(
            f"{'frozen' if r['frozen'] else 'free':>9} {r['optimize_every_n_nodes']:>7} "
            f"{r['weight_scale']:>7g} | {_pm(r['error_mean']):>14} "
            f"{_f(r['worst_seed_error_mean']):>10} {_pm(r['error_max']):>12} "
            f"{_pm(r['drift_mean']):>14}"
        )
    if rows:
        b = rows[0]
        free = [r for r in rows if not r["frozen"]]
        lines.append(
            f"best: {'frozen' if b['frozen'] else 'free'} landmarks, optimize_every_n_nodes "
            f"{b['optimize_every_n_nodes']}, weight scale {b['weight_scale']:g} "
            f"(mean true error {_f(b['error_mean']['mean'])} m)"
        )
        if free and b["frozen"]:
            f0 = free[0]
            lines.append(
                f"best with free landmarks: optimize_every_n_nodes {f0['optimize_every_n_nodes']}"
                f", weight scale {f0['weight_scale']:g} ({_f(f0['error_mean']['mean'])} m)"
            )
    return "\n".join(lines)

