"""``make demo``: the live closed loop on the simulated paper corridor over loopback.

Four real processes, time-scaled so the 144 m run takes about a minute:

* ``python -m tools.sim.virtual_cartographer``: the simulated world on a wall clock; it
  drives the virtual tag (a pty writing real DWM1001 ``lec`` lines), publishes ``/tf``
  and feeds the landmarks it receives into its pose graph (engineer F);
* ``uwb-edge run``: the real edge daemon reading the pty, filtering, publishing ranges;
* ``uwb-carto run --mode ai``: the real companion (zones, drift, weight, LandmarkList);
* this process: subscribes to the companion's status records and shows them live.

All on ``tcp/127.0.0.1:<free port>`` with scouting off. Every child runs in its own
process group and is stopped (SIGTERM, then SIGKILL) at the end, on an error and on
Ctrl-C. Prints a drift summary, writes plots to ``--out`` and ends with one JSON line.

Usage: ``python -m tools.demo [--time-scale 3] [--duration S] [--out out/demo]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

REPO = Path(__file__).resolve().parents[1]
SITE = REPO / "deploy" / "site.example.toml"
ROBOT = "demo"


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout: float, alive: Any = None) -> bool:
    """Wait until something listens on ``127.0.0.1:port`` (False on timeout/child death)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if alive is not None and alive.poll() is not None:
            return False
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


class Child:
    """A child process in its own process group, its output in a log file."""

    def __init__(self, name: str, cmd: list[str], logdir: Path, json_lines: bool = False):
        env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
        env.pop("NOTIFY_SOCKET", None)
        self.name = name
        self.log_path = logdir / f"{name}.log"
        self._log: IO[str] = self.log_path.open("w")
        self.lines: list[dict[str, Any]] = []
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if json_lines else self._log,
            stderr=self._log if json_lines else subprocess.STDOUT, text=True,
            start_new_session=True,  # own process group: Ctrl-C in the terminal reaches us only
        )
        self._reader: threading.Thread | None = None
        if json_lines:
            self._reader = threading.Thread(target=self._read, daemon=True)
            self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                self.lines.append(json.loads(line))
            except ValueError:
                self._log.write(line)

    @property
    def pid(self) -> int:
        """Process id (= its process group id)."""
        return self.proc.pid

    def stop(self, timeout: float = 8.0) -> int | None:
        """SIGTERM the group, wait, SIGKILL the group if needed; returns the exit code."""
        rc = self.proc.poll()
        if rc is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                rc = self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                rc = self.proc.wait()
        else:
            # The leader is gone; make sure nothing it started is left in its group.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGKILL)
        if self._reader is not None:
            self._reader.join(2.0)
        if not self._log.closed:
            self._log.close()
        return rc

    def tail(self, n: int = 15) -> str:
        """Last lines of its log."""
        try:
            return "\n".join(self.log_path.read_text().splitlines()[-n:])
        except OSError:
            return ""


class StatusWatcher:
    """Subscribes to the companion's ``CompanionStatus`` records over Zenoh."""

    def __init__(self, endpoint: str) -> None:
        from shared import keys
        from shared.records import decode_status
        from shared.zenoh_session import ZenohOptions, open_session

        self.records: list[Any] = []
        self._decode = decode_status
        self._lock = threading.Lock()
        self.session = open_session(ZenohOptions(mode="peer", connect=(endpoint,),
                                                 scouting=False))
        self._sub = self.session.declare_subscriber(keys.status(ROBOT), self._on)

    def _on(self, sample: Any) -> None:
        try:
            st = self._decode(sample.payload.to_bytes())
        except Exception:  # a bad record must not kill the viewer
            return
        with self._lock:
            self.records.append(st)

    def latest(self) -> Any:
        """The newest status record, or None."""
        with self._lock:
            return self.records[-1] if self.records else None

    def close(self) -> None:
        """Undeclare and close the session."""
        try:
            self._sub.undeclare()
        finally:
            self.session.close()


def _fmt(v: float | None, nd: int = 2) -> str:
    return "  -  " if v is None or not math.isfinite(v) else f"{v:.{nd}f}"


def _progress_line(sim: Child, st: Any) -> str:
    prog = next((o for o in reversed(sim.lines) if o.get("kind") == "progress"), None)
    t = prog["t"] if prog else 0.0
    parts = [f"t {t:6.1f} s"]
    if prog:
        parts.append(f"true x {prog['true_x']:6.2f}  est x {prog['est_x']:6.2f}")
    if st is not None:
        boost = st.factors.ai_boost if st.factors is not None else math.nan
        parts.append(
            f"zone {st.zone or '-':2} anchor {st.anchor or '-':2} drift {_fmt(st.drift_m)} m "
            f"weight {_fmt(st.weight)} boost {_fmt(boost)} ({st.ai_source})"
            + (f" [{st.reason}]" if st.reason else "")
        )
    if prog:
        parts.append(f"lists {prog['lists']} factors {prog['landmark_factors']} "
                     f"opt {prog['optimizations']}")
    return " | ".join(parts)


def _plots(out: Path, records: Sequence[Any], progress: Sequence[dict[str, Any]],
           scale: float) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    paths: list[Path] = []
    if records:
        t0 = records[0].stamp_ns
        t = np.array([(r.stamp_ns - t0) / 1e9 * scale for r in records])
        drift = np.array([r.drift_m for r in records], dtype=float)
        weight = np.array([r.weight for r in records], dtype=float)
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        a1.plot(t, drift, lw=1.0, color="#2ca02c", label="drift (eq. 2), companion status")
        if progress:
            tp = np.array([p["t"] for p in progress])
            ex = np.array([p["est_x"] - p["true_x"] for p in progress])
            a1.plot(tp, np.abs(ex), lw=1.0, ls=":", color="k", label="|x error| vs truth (1 Hz)")
        a1.set_ylabel("m")
        a1.grid(alpha=0.3)
        a1.legend(fontsize=8)
        a1.set_title(f"live demo (time-scaled x{scale:g}): drift the companion measured")
        a2.plot(t, weight, lw=0.8, color="#1f77b4")
        a2.set_ylabel("landmark weight")
        a2.set_xlabel("simulated time (s)")
        a2.grid(alpha=0.3)
        fig.tight_layout()
        p = out / "demo-drift.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def run_demo(args: argparse.Namespace) -> dict[str, Any]:
    """Start everything, show progress, stop everything; returns the summary."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="uwbcarto-demo-"))
    scale = float(args.time_scale)
    # Time runs `scale` x faster for the real programs: their rate check must see a robot
    # `scale` x faster (as the live integration test does).
    text = SITE.read_text()
    site = tmp / "site.toml"
    site.write_text(text.replace("max_speed_mps = 1.5", f"max_speed_mps = {1.5 * scale}"))
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    link = tmp / "uwb0"
    py = sys.executable
    children: list[Child] = []
    watcher: StatusWatcher | None = None
    stop = threading.Event()
    summary: dict[str, Any] = {"kind": "demo", "ok": False, "logs": str(tmp)}

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"demo: loopback {ep}, scouting off, time x{scale:g}; landmarks "
              f"{'free' if args.free else 'frozen'}, optimize_every_n_nodes "
              f"{args.optimize_every}; logs in {tmp}")
        comp_cmd = [py, "-m", "companion.cli", "run", "--site", str(site), "--mode", args.mode,
                    "--bridge", "ros2dds", "--robot", ROBOT, "--listen", ep, "--no-scouting"]
        if args.record:
            comp_cmd += ["--record", str(Path(args.record).resolve())]
        children.append(Child("companion", comp_cmd, tmp))
        if not wait_port(port, 30.0, children[0].proc):
            raise RuntimeError("the companion did not start:\n" + children[0].tail())
        watcher = StatusWatcher(ep)
        if args.view:
            # The viewer follows the live loop beside it (a window, or the web viewer).
            view_cmd = [py, "-m", "companion.cli", "view", "--site", str(site), "--robot", ROBOT,
                        "--connect", ep, "--no-scouting"]
            if args.view == "web":
                view_cmd += ["--web", "--web-port", str(args.web_port), "--grpc-port",
                             str(free_port())]
            children.append(Child("view", view_cmd, tmp))
            print(f"demo: viewer started ({args.view}); its log: {tmp / 'view.log'}")
        sim_cmd = [py, "-m", "tools.sim.virtual_cartographer", "--scenario", args.scenario,
                   "--seed", str(args.seed), "--connect", ep, "--tag", str(link),
                   "--time-scale", str(scale), "--robot", ROBOT]
        if args.duration:
            sim_cmd += ["--duration", str(args.duration)]
        if args.optimize_every:
            sim_cmd += ["--optimize-every", str(args.optimize_every)]
        if not args.free:
            sim_cmd += ["--frozen"]
        if args.cartographer != "virtual":
            sim_cmd += ["--cartographer", args.cartographer]
        sim = Child("virtual_cartographer", sim_cmd, tmp, json_lines=True)
        children.append(sim)
        end = time.monotonic() + 30.0
        while not link.exists() and time.monotonic() < end and sim.proc.poll() is None:
            time.sleep(0.05)
        if not link.exists():
            raise RuntimeError("the virtual tag did not appear:\n" + sim.tail())
        edge_cmd = [py, "-m", "edge.cli", "run", "--site", str(site), "--source",
                    f"serial://{link}?baud=115200&protocol=dwm1001-lec&listen_s=0.3",
                    "--robot", ROBOT, "--connect", ep, "--mode", "peer", "--no-scouting"]
        children.append(Child("edge", edge_cmd, tmp))
        tty = sys.stdout.isatty()
        last = 0.0
        while sim.proc.poll() is None and not stop.is_set():
            time.sleep(0.1)
            now = time.monotonic()
            if tty and now - last >= 0.25:
                print("\r" + _progress_line(sim, watcher.latest())[:200].ljust(200), end="",
                      flush=True)
                last = now
            elif not tty and now - last >= args.print_every:
                print(_progress_line(sim, watcher.latest()), flush=True)
                last = now
        if tty:
            print()
        if stop.is_set():
            print("demo: interrupted, stopping the processes")
        final = next((o for o in sim.lines if o.get("kind") == "final"), None)
        records = list(watcher.records)
        progress = [o for o in sim.lines if o.get("kind") == "progress"]
        drift = [r.drift_m for r in records if math.isfinite(r.drift_m)]
        sources: dict[str, int] = {}
        for r in records:
            sources[r.ai_source] = sources.get(r.ai_source, 0) + 1
        summary.update({
            "interrupted": stop.is_set(),
            "status_records": len(records),
            "landmark_cycles": sum(1 for r in records if r.landmarks),
            "anchors_used": sorted({r.anchor for r in records if r.anchor}),
            "ai_sources": sources,
            "drift_mean_m": sum(drift) / len(drift) if drift else None,
            "drift_max_m": max(drift) if drift else None,
            "drift_rmse_m": math.sqrt(sum(d * d for d in drift) / len(drift)) if drift else None,
            "virtual_cartographer": final,
        })
        figs = _plots(out, records, progress, scale)
        summary["figures"] = [str(p) for p in figs]
        summary["ok"] = bool(final) and not stop.is_set()
    finally:
        if watcher is not None:
            # Closing must not hide the real error.
            with contextlib.suppress(Exception):
                watcher.close()
        # Stop in reverse order: edge first (it writes to the pty the sim owns), sim, companion.
        codes = {}
        for c in reversed(children):
            codes[c.name] = c.stop()
        summary["exit_codes"] = codes
        summary["pids"] = [c.pid for c in children]
        for s, h in old.items():
            signal.signal(s, h)
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo and print its summary."""
    p = argparse.ArgumentParser(description="live closed loop on the simulated paper corridor")
    p.add_argument("--scenario", default="paper-corridor")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mode", choices=("baseline", "uwb", "ai"), default="ai")
    p.add_argument("--time-scale", type=float, default=3.0, help="sim seconds per wall second")
    p.add_argument("--duration", type=float, default=0.0, help="sim seconds (0: whole run)")
    # Defaults: the settings the evaluation sweep recommends (tools/evaluate/README.md);
    # --free --optimize-every 90 gives Cartographer's own defaults.
    p.add_argument("--optimize-every", type=int, default=10,
                   help="Cartographer optimize_every_n_nodes (default 10; Cartographer's is 90)")
    p.add_argument("--free", action="store_true",
                   help="free landmarks (Cartographer's default) instead of frozen ones")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--cartographer", choices=("virtual", "real"), default="virtual",
                   help="virtual pose graph (default) or the real library with simulated LiDAR "
                        "(needs `make cartographer`)")
    p.add_argument("--view", nargs="?", const="window", choices=("window", "web"), default=None,
                   help="open uwb-carto view beside the loop (a Rerun window, or 'web')")
    p.add_argument("--web-port", type=int, default=9090, help="--view web: viewer port")
    p.add_argument("--record", default=None, help="the companion also records to this MCAP")
    p.add_argument("--print-every", type=float, default=2.0,
                   help="seconds between progress lines when not on a terminal")
    args = p.parse_args(argv)
    if args.time_scale <= 0:
        p.error("--time-scale must be > 0")
    if args.cartographer == "real":
        from tools.sim.real_backend import NotBuiltError, require

        try:
            require()
        except NotBuiltError as err:
            print(f"demo: error: {err}", file=sys.stderr)
            return 2
    t0 = time.monotonic()
    try:
        s = run_demo(args)
    except RuntimeError as err:
        print(f"demo: failed: {err}", file=sys.stderr)
        return 1
    s["wall_time_s"] = round(time.monotonic() - t0, 1)
    f = s.get("virtual_cartographer") or {}
    print("\n== demo summary ==")
    print(f"status records {s['status_records']}, cycles with a landmark "
          f"{s['landmark_cycles']}, anchors used {s['anchors_used']}, ai_source {s['ai_sources']}")
    print(f"drift (eq. 2, as the companion measured it): mean {_fmt(s['drift_mean_m'])} m, "
          f"max {_fmt(s['drift_max_m'])} m, RMSE {_fmt(s['drift_rmse_m'])} m")
    if f:
        print(f"true error of the published pose: mean {_fmt(f.get('error_mean_m'))} m, "
              f"max {_fmt(f.get('error_max_m'))} m; landmark factors in the pose graph "
              f"{f.get('landmark_factors')}, optimizations {f.get('optimizations')}")
    for fig in s.get("figures", []):
        print(f"plot: {fig}")
    print(f"logs: {s['logs']}; wall time {s['wall_time_s']} s")
    print("the full evaluation (lockstep, 10 seeds, Table I + plots; add --frozen "
          "--optimize-every 10 for the demo's settings):\n"
          "  .venv/bin/uwb-carto-dev evaluate --scenario paper-corridor --seeds 10 --out out/eval")
    print(json.dumps(s, default=str))
    return 0 if s["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
