"""``run_loop``: the simulator with the real Cartographer library and the real edge and companion.

Loopback, Zenoh peers (scouting off): the companion listens, the live stand-in
(``tools.sim.zenoh_cartographer --cartographer real``: the simulated robot, its tag on a pty,
its wheel odometry and LiDAR, and the real library fed with them and with the companion's
landmark lists) and the edge connect to it, and an observer session here records every
``CompanionStatus`` with its arrival time. The stand-in's fault options
(``--stop-odometry``, ``--clock-step``, ``--swap-scans``) inject the faults on the robot's
side; ``run_loop`` returns the stand-in's final and trace lines, the statuses and the
companion's exit counters, and ``sim_wall_ns`` turns a sim time into the wall clock of the
statuses' arrival.

    python -m tools.faults.realloop [--seed 1] [--scale 2] [--restart-companion T]

runs ``FAULTS`` in one run and a run without them (same seed), and prints each fault's
figures (``fault_figures``: time to detect and recover, counts, error added) and, last,
one JSON object with units in the keys; ``--restart-companion T`` runs a companion crash
at sim time ``T`` instead of ``FAULTS`` (``--sim-s`` long enough for the relay's scale to
be ready first), ``--no-resume`` with the new companion starting fresh instead of resuming
from the state the edge kept (``companion.resume_timeout_s = 0``, the behaviour before
resuming existed).

The observer also listens, and the stand-in connects to it too, so it sees the raw
odometry next to the companion's relayed one (``OdometryProbe``): the jump of the relayed
odometry at a restart is measured against the raw increment across the outage.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from shared import keys  # noqa: E402
from shared.errors import RecordError  # noqa: E402
from shared.records import CompanionStatus, decode  # noqa: E402
from tools.faults.procs import Proc, final_counters, free_port, wait_port  # noqa: E402

ROBOT = "realloop"
SCALE = 2.0
"""Sim seconds per wall second (the real library must keep up on a loaded machine)."""

OPTIONS = 'odometry_scale = "estimate"\nacross = "walls"\n'
"""The site's [fusion] options: the stand-in publishes odometry and scans."""


RESUME_TIMEOUT_S = 6.0
"""``companion.resume_timeout_s`` of the loop's site: the edge and the stand-in reach a
restarted companion by reconnecting to its endpoint (peers), which takes a moment."""


def make_site(path: Path, scale: float = SCALE, resume_timeout_s: float = RESUME_TIMEOUT_S
              ) -> Path:
    """Write the example site with both options on, top speed scaled (the rate check)."""
    text = (REPO / "deploy" / "site.example.toml").read_text()
    if "max_speed_mps = 1.5" not in text or "\n[fusion]\n" not in text:
        raise RuntimeError("deploy/site.example.toml changed: no max_speed_mps = 1.5 or [fusion]")
    text = text.replace("max_speed_mps = 1.5", f"max_speed_mps = {1.5 * scale}")
    lines = []
    for ln in text.splitlines():
        key = ln.split("=")[0].strip()
        # The options are set once, below the [fusion] header.
        if key in ("odometry_scale", "across") and "=" in ln and not ln.lstrip().startswith("#"):
            continue
        lines.append(ln)
    text = "\n".join(lines) + "\n"
    if "\n[companion]\n" not in text:
        raise RuntimeError("deploy/site.example.toml changed: no [companion] table")
    text = text.replace("\n[fusion]\n", f"\n[fusion]\n{OPTIONS}", 1)
    path.write_text(text.replace(
        "\n[companion]\n", f"\n[companion]\nresume_timeout_s = {resume_timeout_s}\n", 1))
    return path


@dataclass
class LoopRun:
    """What one run gave."""

    final: dict[str, Any]
    trace: dict[str, Any]
    statuses: list[tuple[int, CompanionStatus]]
    """(arrival wall ns, status)."""
    counters: dict[str, int]
    companion_log: str = ""
    faults: list[list[Any]] = field(default_factory=list)
    odometry: list[tuple[int, tuple[float, float], tuple[float, float]]] = field(
        default_factory=list)
    """(arrival wall ns, raw xy, relayed xy) of the relayed odometry (``OdometryProbe``)."""

    def sim_wall_ns(self, t_sim: float) -> int:
        """The wall clock (ns) at which the stand-in reached sim time ``t_sim``."""
        return int(self.trace["wall0_ns"] + t_sim / self.trace["time_scale"] * 1e9)

    def fault_t(self, what: str) -> float:
        """Sim time of the first applied fault whose text starts with ``what``."""
        return next(float(t) for t, _, w in self.faults if str(w).startswith(what))

    def fault_wall_ns(self, what: str) -> int:
        """Wall clock (ns) at which the first fault whose text starts with ``what`` began."""
        return next(int(ns) for _, ns, w in self.faults if str(w).startswith(what))

    def first_status(self, after_ns: int, pred: Any) -> int | None:
        """Arrival (wall ns) of the first status after ``after_ns`` with ``pred(status)``."""
        return next((t for t, st in self.statuses if t >= after_ns and pred(st)), None)

    def error_between(self, t0: float, t1: float) -> float:
        """Mean true position error (m) of the published pose over sim times [t0, t1)."""
        import numpy as np

        t = np.asarray(self.trace["t"])
        d = np.asarray(self.trace["est_xy"]) - np.asarray(self.trace["true_xy"])
        m = (t >= t0) & (t < t1)
        return float(np.hypot(d[m, 0], d[m, 1]).mean()) if m.any() else float("nan")


class OdometryProbe:
    """The raw odometry (from the stand-in) and the relayed one (from the companion), by stamp."""

    def __init__(self, session: Any) -> None:
        from companion.ros.bridge import BridgeConfig, plan
        from companion.ros.messages import get_codec

        self.codec = get_codec("jazzy")
        p = plan(BridgeConfig(kind="ros2dds"), self.codec)
        self.lock = threading.Lock()
        self.raw: dict[int, tuple[float, float]] = {}
        self.relayed: list[tuple[int, int, float, float]] = []
        """(arrival wall ns, stamp, x, y)."""
        self.subs = [session.declare_subscriber(p.odom_in_key, self._on_raw),
                     session.declare_subscriber(p.odom_out_key, self._on_relayed)]

    def _on_raw(self, sample: Any) -> None:
        with contextlib.suppress(Exception):
            o = self.codec.decode_odometry(sample.payload.to_bytes())
            with self.lock:
                self.raw[o.stamp_ns] = (o.x, o.y)

    def _on_relayed(self, sample: Any) -> None:
        t = time.time_ns()
        with contextlib.suppress(Exception):
            o = self.codec.decode_odometry(sample.payload.to_bytes())
            with self.lock:
                self.relayed.append((t, o.stamp_ns, o.x, o.y))

    def pairs(self) -> list[tuple[int, tuple[float, float], tuple[float, float]]]:
        """(arrival wall ns, raw xy, relayed xy) of every relayed message matched to its raw one."""
        with self.lock:
            return [(t, self.raw[st], (x, y)) for t, st, x, y in self.relayed if st in self.raw]


class StatusProbe:
    """Every status record of the robot with its arrival wall time."""

    def __init__(self, session: Any, robot: str) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[int, CompanionStatus]] = []
        self.sub = session.declare_subscriber(keys.status(robot), self._on)

    def _on(self, sample: Any) -> None:
        t = time.time_ns()
        with contextlib.suppress(RecordError):
            rec = decode(sample.payload.to_bytes())
            if isinstance(rec, CompanionStatus):
                with self.lock:
                    self.items.append((t, rec))

    def snapshot(self) -> list[tuple[int, CompanionStatus]]:
        with self.lock:
            return list(self.items)


def run_loop(
    work: Path,
    sim_s: float = 40.0,
    seed: int = 1,
    scale: float = SCALE,
    sim_args: tuple[str, ...] = (),
    timeout_s: float | None = None,
    restart_companion_at: float | None = None,
    resume: bool = True,
) -> LoopRun:
    """Companion, stand-in (real library) and edge on loopback for ``sim_s`` sim seconds.

    ``restart_companion_at``: once the stand-in reports that sim time, the companion is
    killed (SIGKILL: a crash) and started again on the same port; the fault is listed as
    ``companion killed`` / ``companion started`` with wall clock times. ``resume``: the
    companion asks the edge for the last state at start (``RESUME_TIMEOUT_S``); False:
    ``companion.resume_timeout_s = 0``, it starts fresh.

    Raises:
        RuntimeError: a process failed (its log in the message).
    """
    from shared.zenoh_session import ZenohOptions, open_session

    work.mkdir(parents=True, exist_ok=True)
    site = make_site(work / "site.toml", scale, RESUME_TIMEOUT_S if resume else 0.0)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    obs_ep = f"tcp/127.0.0.1:{free_port()}"
    link = work / "uwb0"
    procs: list[Proc] = []
    obs = None
    try:
        comp_cmd = [sys.executable, "-m", "companion.cli", "run", "--site", str(site),
                    "--mode", "uwb", "--bridge", "ros2dds", "--robot", ROBOT, "--listen", ep,
                    "--no-scouting"]  # fmt: skip
        comp = Proc("companion", comp_cmd, work)
        procs.append(comp)
        if not wait_port(port, 30.0):
            raise RuntimeError("companion did not listen:\n" + comp.output())
        obs = open_session(ZenohOptions(mode="peer", connect=(ep,), listen=(obs_ep,),
                                        scouting=False))
        probe = StatusProbe(obs, ROBOT)
        odo = OdometryProbe(obs)
        sim = Proc("sim", [
            sys.executable, "-m", "tools.sim.zenoh_cartographer", "--scenario", "paper-corridor",
            "--site", str(site), "--seed", str(seed), "--connect", ep, "--connect", obs_ep,
            "--tag", str(link),
            "--time-scale", str(scale), "--duration", str(sim_s), "--cartographer", "real",
            *sim_args,
        ], work, json_lines=True)  # fmt: skip
        procs.append(sim)
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not link.exists() and sim.alive():
            time.sleep(0.05)
        if not link.exists():
            raise RuntimeError("no tag pty:\n" + sim.output())
        edge = Proc("edge", [
            sys.executable, "-m", "edge.cli", "run", "--site", str(site),
            "--source", f"serial://{link}?baud=115200&protocol=dwm1001-lec&listen_s=0.3",
            "--robot", ROBOT, "--connect", ep, "--mode", "peer", "--no-scouting",
        ], work)  # fmt: skip
        procs.append(edge)
        extra: list[list[Any]] = []
        if restart_companion_at is not None:
            t_now = 0.0
            end = time.monotonic() + (timeout_s or sim_s / scale + 90.0)
            while sim.alive() and time.monotonic() < end:
                with sim.lock:
                    t_now = max((float(o["t"]) for o in sim.lines
                                 if o.get("kind") == "progress"), default=0.0)
                if t_now >= restart_companion_at:
                    break
                time.sleep(0.02)
            extra.append([t_now, time.time_ns(), "companion killed"])
            comp.proc.kill()
            comp.proc.wait()
            old_log = comp.output()
            comp = Proc("companion2", comp_cmd, work)
            procs.append(comp)
            extra.append([t_now, time.time_ns(), "companion started"])
        code = sim.proc.wait(timeout_s or sim_s / scale + 90.0)
        if code != 0:
            raise RuntimeError(f"stand-in exit {code}:\n{sim.output()[-3000:]}")
        with sim.lock:
            lines = list(sim.lines)
        final = next((o for o in lines if o.get("kind") == "final"), None)
        trace = next((o for o in lines if o.get("kind") == "trace"), None)
        if final is None or trace is None:
            raise RuntimeError(f"no final line:\n{sim.output()[-3000:]}")
        statuses = probe.snapshot()
        edge.stop()
        comp.stop()
        out = comp.output()
        if restart_companion_at is not None:
            out = old_log + "\n--- restarted\n" + out
        faults = sorted(list(final.get("faults", [])) + extra, key=lambda f: int(f[1]))
        return LoopRun(final, trace, statuses, final_counters(out), out, faults, odo.pairs())
    finally:
        for p in procs:
            p.kill()
        if obs is not None:
            with contextlib.suppress(Exception):
                obs.close()  # type: ignore[no-untyped-call]


FAULTS = ("--stop-odometry", "6:2", "--swap-scans", "10", "--swap-scans", "11",
          "--clock-step", "14:3", "--clock-step", "17:-3")
"""The robot-side faults of one run (sim s): odometry silent 6-8, two scan pairs swapped at
10 and 11, the robot's clock 3 s ahead from 14 and back at 17."""

FAULT_SIM_S = 24.0
"""Sim seconds of a fault run (the faults above, then 7 s to recover)."""


def _s(a: int | None, b: int) -> float | None:
    return None if a is None else round((a - b) / 1e9, 3)


def fault_figures(run: LoopRun, base: LoopRun | None = None, window_s: float = 6.0
                  ) -> dict[str, Any]:
    """Each fault's figures: time to detect and to recover (wall s), counts, error added.

    ``error_added_m`` is the mean true error over ``window_s`` sim seconds from the fault,
    minus the same window of ``base`` (a run without faults, same seed); None without one.
    """
    def added(t0: float) -> float | None:
        if base is None:
            return None
        return round(run.error_between(t0, t0 + window_s) - base.error_between(t0, t0 + window_s),
                     3)

    c = run.counters
    out: dict[str, Any] = {}
    if any(str(w).startswith("odometry stopped") for _, _, w in run.faults):
        stop = run.fault_wall_ns("odometry stopped")
        resume = run.fault_wall_ns("odometry resumed")
        said = run.first_status(stop, lambda s: s.reason == "odom_stale")
        back = run.first_status(resume, lambda s: s.reason != "odom_stale")
        land = run.first_status(resume, lambda s: s.landmarks > 0)
        out["odometry_stop"] = {
            "detect_s": _s(said, stop), "recover_s": _s(back, resume),
            "landmark_again_s": _s(land, resume),
            "odom_stale_cycles": c.get("odom_stale_cycles", -1),
            "error_added_m": added(run.fault_t("odometry stopped"))}
    if any(str(w).startswith("scans swapped") for _, _, w in run.faults):
        n = sum(1 for _, _, w in run.faults if str(w).startswith("scans swapped"))
        out["scans_out_of_order"] = {
            "swapped": n, "refused": c.get("scan_out_of_order", -1),
            "wall_fixes": c.get("wall_fixes", -1),
            "error_added_m": added(run.fault_t("scans swapped"))}
    steps = [(t, ns, str(w)) for t, ns, w in run.faults if str(w).startswith("clock step")]
    if steps:
        last = steps[-1][1]
        land = run.first_status(last, lambda s: s.landmarks > 0)
        out["clock_step"] = {
            "steps": [w for _, _, w in steps], "counted": c.get("clock_steps", -1),
            "landmark_again_after_last_s": _s(land, last),
            "error_added_m": added(float(steps[0][0]))}
    if any(str(w) == "companion killed" for _, _, w in run.faults):
        killed = run.fault_wall_ns("companion killed")
        started = run.fault_wall_ns("companion started")
        before = [st for t, st in run.statuses if t < killed and st.landmarks > 0]
        land = run.first_status(started, lambda s: s.landmarks > 0)
        after = [st for t, st in run.statuses if t >= started and st.landmarks > 0]
        k = before[-1].odometry_scale if before else 1.0
        od_before = [o for o in run.odometry if o[0] < killed]
        od_after = [o for o in run.odometry if o[0] >= started]
        jump = offset = odo_again = None
        if od_before and od_after:
            (_, ra, oa), (tb, rb, ob) = od_before[-1], od_after[0]
            # The relayed pose the old relay would have published for the raw pose rb: the
            # scale in force times the raw increment across the outage (headings equal).
            jump = round(math.dist(ob, (oa[0] + k * (rb[0] - ra[0]),
                                        oa[1] + k * (rb[1] - ra[1]))), 4)
            offset = round(math.dist(oa, ra), 3)
            odo_again = _s(tb, started)
        c_new = final_counters(run.companion_log.rsplit("--- restarted", 1)[-1])
        out["companion_restart"] = {
            "landmark_again_s": _s(land, started), "outage_s": _s(land, killed),
            "odometry_again_s": odo_again,
            "odometry_scale_before": round(before[-1].odometry_scale, 4) if before else None,
            "odometry_scale_after": round(after[0].odometry_scale, 4) if after else None,
            "resumed": c_new.get("resumed", -1),
            "relayed_jump_m": jump, "relayed_minus_raw_before_m": offset,
            "relayed_odometry_refused_by_cartographer": run.final["odometry_relayed_bad"],
            "error_added_m": added(run.fault_t("companion killed"))}
    out["run"] = {
        "cycle_errors": c.get("cycle_errors", -1), "seq_gaps": c.get("seq_gaps", -1),
        "error_mean_m": round(float(run.final["error_mean_m"]), 3),
        "error_mean_m_without_faults": (round(float(base.final["error_mean_m"]), 3)
                                        if base is not None else None),
        "lists": run.final["lists"], "landmark_factors": run.final["landmark_factors"]}
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the faults (and a run without them, same seed); print the figures."""
    import tempfile

    p = argparse.ArgumentParser(prog="python -m tools.faults.realloop",
                                description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--scale", type=float, default=SCALE, help="sim seconds per wall second")
    p.add_argument("--no-baseline", action="store_true", help="skip the run without faults")
    p.add_argument("--restart-companion", type=float, default=None, metavar="T",
                   help="instead of FAULTS: kill the companion at sim time T, start it again")
    p.add_argument("--sim-s", type=float, default=FAULT_SIM_S, metavar="S",
                   help="sim seconds of each run")
    p.add_argument("--no-resume", action="store_true",
                   help="the restarted companion starts fresh (companion.resume_timeout_s = 0)")
    p.add_argument("--logs", type=Path, default=None, help="keep the processes' logs here")
    args = p.parse_args(argv)
    if args.scale <= 0:
        p.error("--scale must be > 0")
    if args.sim_s <= 0:
        p.error("--sim-s must be > 0")
    with tempfile.TemporaryDirectory(prefix="uwb-realloop-") as td:
        work = args.logs or Path(td)
        base = None if args.no_baseline else run_loop(
            work / "base", args.sim_s, args.seed, args.scale)
        if args.restart_companion is not None:
            run = run_loop(work / "faults", args.sim_s, args.seed, args.scale,
                           restart_companion_at=args.restart_companion,
                           resume=not args.no_resume)
        else:
            run = run_loop(work / "faults", args.sim_s, args.seed, args.scale, FAULTS)
    fig = fault_figures(run, base)
    for name, f in fig.items():
        print(f"{name}: {f}")
    print(json.dumps({"seed": args.seed, "time_scale": args.scale, "sim_s": args.sim_s,
                      "resume": not args.no_resume, **fig}, sort_keys=True))
    return 0


if __name__ == "__main__":
    from tools.boundary import run_main

    raise SystemExit(run_main("python -m tools.faults.realloop", main))
