"""Benchmark of the real Cartographer fed one paper-corridor run (odometry + simulated LiDAR).

Generates the scenario's truth, wheel odometry (at the pose rate) and LiDAR scans
(``tools.sim.lidar``), then feeds them in time order to ``tools.cartographer.RealCartographer``
(the options the scenario's site deploys: ``companion.cartographer.options_of`` plus the
scenario's ``[cartographer]`` table, as the simulator's real backend runs it; ``--profile
defaults`` for Cartographer's own; no IMU, deterministic: each call waits for the pose graph) and
reports the wall time, the real-time factor (simulated s per wall s; target ≥ 5), the process'
peak RSS, and the published pose's mean/max error against the truth. ``--repeat 2`` feeds the
same input twice and reports the largest difference between the two published trajectories.

Run: ``.venv/bin/python tools/bench/carto_real.py [--seed N] [--repeat 2]`` after
``make cartographer`` (without it: prints "skipped" and exits 0). The last line is a JSON
object with units in its key names.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tools.cartographer import RealCartographer, available, extension_path
from tools.sim.lidar import simulate_lidar
from tools.sim.lockstep import make_world
from tools.sim.scenario import load_scenario, with_overrides


def feed_once(t: np.ndarray, odo: np.ndarray, scans: list[tuple[float, np.ndarray, np.ndarray]],
              overrides: dict[str, bool | int | float | str]) -> tuple[float, np.ndarray]:
    """Feed one run; returns (wall s, published poses (S, 4): t, x, y, yaw after each scan)."""
    carto = RealCartographer(overrides)
    events = [(float(t[k]), 0, k) for k in range(len(t))] + [
        (s[0], 1, i) for i, s in enumerate(scans)]
    events.sort()
    out = []
    t0 = time.perf_counter()
    for ts, kind, i in events:
        if kind == 0:
            carto.add_odometry(ts, float(odo[i, 0]), float(odo[i, 1]), float(odo[i, 2]))
        else:
            _, pts, offs = scans[i]
            carto.add_scan(ts, pts, offs)
            pose = carto.published_pose()
            if pose is not None:
                out.append((ts, *pose))
    wall = time.perf_counter() - t0
    return wall, np.array(out)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="paper-corridor")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--profile", choices=("site", "defaults"), default="site",
                    help="site: the options the scenario's site deploys (default); "
                         "defaults: Cartographer's own")
    args = ap.parse_args(argv)
    if not available():
        print(f"skipped: real Cartographer not built ({extension_path()}); run make cartographer")
        print(json.dumps({"skipped": True}))
        return 0
    loaded = with_overrides(load_scenario(args.scenario), seed=args.seed)
    world = make_world(loaded)
    truth, od = world.truth, world.odometry
    lidar = simulate_lidar(loaded, truth, np.random.default_rng(args.seed + 1000))
    scans = [lidar.scan(i) for i in range(lidar.count)]
    odo = np.column_stack([od.x, od.y, od.yaw])
    sim_s = float(truth.t[-1])
    # Peak RSS before any Cartographer exists: Python, numpy and the simulated scans.
    rss_before_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    overrides: dict[str, bool | int | float | str] = {}
    if args.profile == "site":
        from companion.cartographer import options_of
        from tools.sim.library_backend import scenario_options

        overrides = {**options_of(loaded.site), **scenario_options(loaded)}
    walls, runs = [], []
    for _ in range(max(1, args.repeat)):
        wall, pub = feed_once(truth.t, odo, scans, overrides)
        walls.append(wall)
        runs.append(pub)
    pub = runs[0]
    ex = np.interp(pub[:, 0], truth.t, truth.x) - pub[:, 1]
    ey = np.interp(pub[:, 0], truth.t, truth.y) - pub[:, 2]
    err = np.hypot(ex, ey)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    repeat_diff = (max(float(np.max(np.abs(r[:, 1:] - pub[:, 1:]))) for r in runs[1:])
                   if len(runs) > 1 and all(r.shape == pub.shape for r in runs[1:]) else None)
    print(f"scenario {args.scenario} seed {args.seed}, profile {args.profile}: "
          f"{sim_s:.1f} s simulated, "
          f"{len(truth.t)} odometry samples, {len(scans)} scans "
          f"({lidar.points.shape[0] / max(1, len(scans)):.0f} returns/scan)")
    print(f"wall {min(walls):.2f} s (runs: {', '.join(f'{w:.2f}' for w in walls)}), "
          f"real-time factor {sim_s / min(walls):.1f}x, peak RSS {rss_mb:.0f} MB "
          f"({rss_before_mb:.0f} MB before Cartographer was created)")
    print(f"published pose error: mean {err.mean():.3f} m, max {err.max():.3f} m")
    if len(runs) > 1:
        print(f"same input twice: max |difference| of published poses {repeat_diff}")
    print(json.dumps({
        "scenario": args.scenario, "seed": args.seed, "profile": args.profile, "sim_s": sim_s,
        "wall_s": min(walls), "realtime_factor": sim_s / min(walls), "peak_rss_mb": rss_mb,
        "peak_rss_before_carto_mb": rss_before_mb,
        "mean_error_m": float(err.mean()), "max_error_m": float(err.max()),
        "repeat_max_diff_m_rad": repeat_diff,
    }))
    return 0


if __name__ == "__main__":
    from tools.boundary import run_main

    raise SystemExit(run_main("python -m tools.bench.carto_real", main))
