"""A fleet on one Zenoh router: N robots (tag, ``uwb-edge run``, ``uwb-carto run``), mTLS + ACL.

Everything runs on loopback with the site's real security: ``shared.certs.generate_fleet``
makes one CA, the router's certificate and config (one ACL section per robot) and,
per robot, edge/companion/ros certificates and configs. A router process
(``python -m tools.fleet router CONFIG ENDPOINT``: a Zenoh session in router mode
from that config; ``zenohd -c CONFIG`` would do the same on a robot) listens on
``tls/localhost:<port>``; every other session is a client of it:

* per robot: a pty virtual DWM1001 tag driven at ``10 Hz × rate_x``, the real
  ``uwb-edge run --zenoh <robot>/edge/zenoh.json5``, the real
  ``uwb-carto run --zenoh <robot>/companion/zenoh.json5 --namespace <robot>``, and
  a fake Cartographer (``/tf`` at ``20 Hz × rate_x`` under ``<robot>/tf``) on a session
  with the robot's ``ros`` certificate in this process.

A congested link (``Congestion``): the edges reach the router through one shaped
relay (``tools.faults.proxy.TcpProxy`` with a ``LinkShape``: a bandwidth cap shared by
the edges, a one-way delay, a small queue), and every ``squeeze_every_s`` the cap falls to
``squeeze_kbps`` for ``squeeze_s`` (a Wi-Fi link fading). The edges publish their
ranges with ``--ranges-congestion`` (``block`` by default: no record dropped, the
backlog waits in the edge's bounded sender buffer; ``drop`` to compare).

A rogue robot (``rogue=True``): a fourth fleet member with its own certificate and ACL
section runs no processes; its edge session publishes well-formed range records (sequence
numbers from ``FORGED_SEQ``) under every other robot's ranges key and under its own. Its
own key's records reaching its own observer is the positive control; any forged
record reaching a robot's observer, or the companion's counters showing restarts or
out-of-order records, would be a leak.

``run_fleet`` returns per-robot figures (range records at the companion, sequence gaps
and edge restarts from its final counters, over its whole run; gaps seen by an
observer session, with the robot's companion certificate, during the measured window
only; record latency at that observer, tag read to arrival, p50/p99/max; landmark lists
and the reasons of the empty ones, from the companion's status; RSS start/end of both
processes) and the router's CPU share and RSS, the relay's bytes and the rogue's count.
A companion that heard another robot's records would count gaps or restarts (two
interleaved sequences); the ACL tests in ``tests/integration/test_fleet.py`` show the
router refusing them.

    python -m tools.fleet soak --robots 3 --seconds 600 --rate-x 10 --congested --rogue

Last line: one JSON object with units in the keys.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from shared import keys  # noqa: E402
from shared.certs import FleetCerts, fleet_robots, generate_fleet  # noqa: E402
from shared.errors import RecordError  # noqa: E402
from shared.records import (  # noqa: E402
    SCHEMA_VERSION,
    AnchorRange,
    CompanionStatus,
    RangeUpdate,
    decode,
    decode_range_update,
    encode,
)
from tools.faults.procs import Proc, ProcStats, final_counters, free_port, wait_port  # noqa: E402
from tools.faults.rig import RangeProbe  # noqa: E402
from tools.faults.tag import NOMINAL_HZ, POSE, TagDriver  # noqa: E402
from tools.virtual_tag import site_toml  # noqa: E402

ROGUE = "rogue"
"""Robot id of the rogue fleet member."""

FORGED_SEQ = 1_000_000_000
"""First sequence number of the rogue's records (tells a leaked one from the real ones)."""

TIMING_REASONS = frozenset({"stale", "edge_stale", "pose_stale"})
"""Empty-list reasons that come from late inputs (load, a squeezed link), not the logic."""


def tls_endpoint(port: int) -> str:
    """The router's endpoint; ``localhost`` is one of its certificate's names."""
    return f"tls/localhost:{port}"


@dataclass
class Congestion:
    """The edges' shared link to the router (all rates in kbit/s).

    Attributes:
        rate_kbps: Cap of the link, both directions, shared by every edge.
        delay_ms: One-way delay added to every byte.
        squeeze_every_s: Period of the squeezes (0: none).
        squeeze_s: How long each squeeze lasts.
        squeeze_kbps: The cap during a squeeze.
        queue_bytes: The relay's own queue per connection and direction.
        edge_sndbuf: The edges' TLS socket send buffer (bytes; 0: the kernel's). On
            loopback the kernel sizes it for loopback's 64 KB segments and grows it to
            hundreds of kB, a buffer no radio link in front of it would keep filled; a
            small one lets the link's congestion reach Zenoh's queue as on a real link.
    """

    rate_kbps: float = 2000.0
    delay_ms: float = 20.0
    squeeze_every_s: float = 10.0
    squeeze_s: float = 5.0
    squeeze_kbps: float = 16.0
    queue_bytes: int = 8192
    edge_sndbuf: int = 16384

    def __post_init__(self) -> None:
        if self.rate_kbps <= 0 or self.delay_ms < 0 or self.squeeze_kbps < 0:
            raise ValueError("congestion: rate must be > 0, delay and squeeze rate >= 0")
        if self.squeeze_every_s < 0 or not 0 <= self.squeeze_s <= self.squeeze_every_s:
            raise ValueError("congestion: need 0 <= squeeze_s <= squeeze_every_s")
        if self.queue_bytes < 1 or self.edge_sndbuf < 0:
            raise ValueError("congestion: queue_bytes must be >= 1, edge_sndbuf >= 0")


def _edge_config(path: Path, sndbuf: int) -> Path:
    """A copy of an edge's Zenoh config with its TLS send buffer set (JSON, beside it)."""
    import zenoh

    conf = zenoh.Config.from_file(str(path))
    conf.insert_json5("transport/link/tls/so_sndbuf", str(sndbuf))
    out = path.with_name("zenoh-congested.json5")
    out.write_text(str(conf))
    return out


class SqueezedLink:
    """The shaped relay in front of the router and the thread that squeezes it."""

    def __init__(self, router_port: int, c: Congestion) -> None:
        from tools.faults.proxy import LinkShape, TcpProxy

        self.c = c
        shape = LinkShape(c.rate_kbps * 125.0, c.delay_ms / 1000.0, c.queue_bytes)
        self.proxy = TcpProxy(free_port(), router_port, shape).start()
        self.port = self.proxy.listen_port
        self.squeezes = 0
        self.squeezed_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="squeeze", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        c = self.c
        if c.squeeze_every_s <= 0 or c.squeeze_s <= 0:
            return
        while not self._stop.wait(c.squeeze_every_s - c.squeeze_s):
            self.proxy.set_rate(c.squeeze_kbps * 125.0)
            self.squeezes += 1
            t0 = time.monotonic()
            self._stop.wait(c.squeeze_s)
            self.proxy.set_rate(c.rate_kbps * 125.0)
            self.squeezed_s += time.monotonic() - t0

    def bytes_up(self) -> int:
        """Bytes the relay passed edge -> router."""
        return self.proxy.up.sent

    def close(self) -> None:
        """Stop squeezing and close the relay."""
        self._stop.set()
        self._thread.join(2.0)
        self.proxy.close()


class Rogue:
    """A fleet member publishing forged range records under the other robots' keys."""

    def __init__(self, certs: FleetCerts, ep: str, victims: list[str], hz: float) -> None:
        from shared.zenoh_session import ZenohOptions, open_session

        self.victims = victims
        self.period = 1.0 / hz
        self.sent = 0
        """Forged records put under another robot's key."""
        self.own_received = 0
        """Its records under its own key that its own observer got (positive control)."""
        self.edge = open_session(ZenohOptions(
            config_file=str(certs.configs[ROGUE, "edge"]), connect=(ep,)))  # fmt: skip
        self.obs = open_session(ZenohOptions(
            config_file=str(certs.configs[ROGUE, "companion"]), connect=(ep,)))  # fmt: skip
        self.obs.declare_subscriber(keys.ranges(ROGUE), self._on_own)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _on_own(self, sample: Any) -> None:
        self.own_received += 1

    def start(self) -> None:
        """Begin publishing."""
        self._thread = threading.Thread(target=self._run, name="rogue", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        i = 0
        while not self._stop.wait(self.period):
            rec = RangeUpdate(SCHEMA_VERSION, time.time_ns(), FORGED_SEQ + i,
                              (AnchorRange("A", 2000, 2000, 1000),))  # fmt: skip
            data = encode(rec)
            for v in self.victims:
                self.edge.put(keys.ranges(v), data)
                self.sent += 1
            self.edge.put(keys.ranges(ROGUE), data)
            i += 1

    def close(self) -> None:
        """Stop publishing and close both sessions."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        for s in (self.edge, self.obs):
            with contextlib.suppress(Exception):
                s.close()  # type: ignore[no-untyped-call]


class FleetRouter(Proc):
    """The router process (a Zenoh router session from the fleet's router config)."""

    def __init__(self, certs: FleetCerts, port: int, log_dir: Path) -> None:
        cmd = [sys.executable, "-m", "tools.fleet", "router", str(certs.router_config),
               tls_endpoint(port)]  # fmt: skip
        super().__init__("router", cmd, log_dir)
        if not wait_port(port, 20.0):
            raise RuntimeError("router did not listen:\n" + self.output())


class Robot:
    """One robot of the fleet: tag, edge, companion, fake Cartographer."""

    def __init__(
        self,
        name: str,
        certs: FleetCerts,
        port: int,
        work: Path,
        rate_x: float,
        edge_port: int | None = None,
        ranges_congestion: str = "block",
        edge_sndbuf: int = 0,
        send_buffer: int | None = None,
    ) -> None:
        from shared.zenoh_session import ZenohOptions, open_session
        from tools.faults.fake_cartographer import FakeCartographer

        self.name = name
        self.dir = work / name
        self.dir.mkdir(parents=True, exist_ok=True)
        site = self.dir / "site.toml"
        site.write_text(site_toml())
        ep = tls_endpoint(port)
        self.tag = TagDriver(self.dir / "uwb0", rate_hz=NOMINAL_HZ * rate_x, pose=POSE)
        self.ros = open_session(ZenohOptions(
            config_file=str(certs.configs[name, "ros"]), connect=(ep,)))  # fmt: skip
        self.carto = FakeCartographer(self.ros, POSE, 20.0 * rate_x, keep=100, namespace=name)
        # An observer with the robot's companion certificate (the ACL lets only it
        # read the robot's ranges): sequence accounting with arrival times.
        self.probe = RangeProbe()
        self.lock = threading.Lock()
        self.latency_ms: list[float] | None = None  # a list while measuring
        self.forged = 0
        self.reasons: dict[str, int] | None = None
        self.obs = open_session(ZenohOptions(
            config_file=str(certs.configs[name, "companion"]), connect=(ep,)))  # fmt: skip
        self.obs.declare_subscriber(keys.ranges(name), self._on_range)
        self.obs.declare_subscriber(keys.status(name), self._on_status)
        self.tag.start()
        self.companion = Proc(f"{name}-companion", [
            sys.executable, "-m", "companion.cli", "run", "--site", str(site), "--mode", "uwb",
            "--bridge", "ros2dds", "--namespace", name, "--robot", name,
            "--zenoh", str(certs.configs[name, "companion"]), "--connect", ep,
        ], work)  # fmt: skip
        edge_conf = certs.configs[name, "edge"]
        if edge_sndbuf:
            edge_conf = _edge_config(edge_conf, edge_sndbuf)
        self.edge = Proc(f"{name}-edge", [
            sys.executable, "-m", "edge.cli", "run", "--site", str(site),
            "--source", self.tag.source_url(), "--robot", name,
            "--zenoh", str(edge_conf), "--connect", tls_endpoint(edge_port or port),
            "--ranges-congestion", ranges_congestion,
            *(["--send-buffer", str(send_buffer)] if send_buffer else []),
        ], work)  # fmt: skip

    def _on_range(self, sample: Any) -> None:
        arrival_ns = time.time_ns()
        with contextlib.suppress(RecordError):
            rec = decode_range_update(sample.payload.to_bytes())
            if rec.seq >= FORGED_SEQ:
                with self.lock:
                    self.forged += 1
                return
            self.probe.add(time.monotonic(), rec.seq, rec.stamp_ns)
            with self.lock:
                if self.latency_ms is not None:
                    self.latency_ms.append((arrival_ns - rec.stamp_ns) / 1e6)

    def _on_status(self, sample: Any) -> None:
        with contextlib.suppress(RecordError):
            st = decode(sample.payload.to_bytes())
            if isinstance(st, CompanionStatus) and st.landmarks == 0:
                with self.lock:
                    if self.reasons is not None:
                        key = st.reason or "none"
                        self.reasons[key] = self.reasons.get(key, 0) + 1

    def measure(self) -> None:
        """Start collecting latencies and empty-list reasons (the measured window)."""
        with self.lock:
            self.latency_ms = []
            self.reasons = {}

    def window(self) -> tuple[list[float], dict[str, int], int]:
        """The window's latencies, empty-list reasons and forged records seen."""
        with self.lock:
            return list(self.latency_ms or []), dict(self.reasons or {}), self.forged

    def stop(self) -> dict[str, Any]:
        """Stop edge and companion (SIGTERM), close the rest; the companion's counters."""
        self.tag.pause()
        edge_code = self.edge.stop()
        comp_code = self.companion.stop()
        self.carto.close()
        with contextlib.suppress(Exception):
            self.ros.close()  # type: ignore[no-untyped-call]
            self.obs.close()  # type: ignore[no-untyped-call]
        self.tag.stop()
        return {"exit_codes": [edge_code, comp_code], **final_counters(self.companion.output())}

    def kill(self) -> None:
        """Hard stop of whatever still runs (idempotent)."""
        for p in (self.edge, self.companion):
            p.kill()
        with contextlib.suppress(Exception):
            self.carto.close()
            self.ros.close()  # type: ignore[no-untyped-call]
            self.obs.close()  # type: ignore[no-untyped-call]
        self.tag.stop()


def _med(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    ys = sorted(xs)
    return ys[min(len(ys) - 1, int(q * len(ys)))]


def run_fleet(
    robots: int | list[str],
    seconds: float,
    rate_x: float = 10.0,
    sample_s: float = 1.0,
    work: Path | None = None,
    progress: bool = False,
    congestion: Congestion | None = None,
    ranges_congestion: str = "block",
    rogue: bool = False,
    rogue_hz: float = 20.0,
    send_buffer: int | None = None,
) -> dict[str, Any]:
    """Start the fleet, wait until every Cartographer gets landmarks, measure, stop.

    Args:
        robots: How many robots, or their ids.
        seconds: Measured window (after the warm-up).
        rate_x: Tag and /tf rate multiplier.
        sample_s: RSS sampling period.
        work: Keep certificates and logs here (default: a temporary folder).
        progress: Print a line every tenth of the window.
        congestion: Put the edges behind a squeezed link (None: straight to the router).
        ranges_congestion: The edges' policy for range records (``block`` or ``drop``).
        rogue: Add the rogue fleet member (forged records during the window).
        rogue_hz: The rogue's record rate per key.
        send_buffer: The edges' ``--send-buffer`` (None: the daemon's default).

    Returns:
        ``{"robots": {name: figures}, "router_cpu_percent", "router_rss_mb", ...}``.
    """
    names = fleet_robots(str(robots) if isinstance(robots, int) else ",".join(robots))
    if rogue and ROGUE in names:
        raise ValueError(f"robot id {ROGUE!r} is the rogue's")
    with tempfile.TemporaryDirectory(prefix="uwb-fleet-") as td:
        base = work or Path(td)
        certs = generate_fleet("fleet-soak", base / "certs", names + ([ROGUE] if rogue else []))
        port = free_port()
        router = FleetRouter(certs, port, base)
        fleet: list[Robot] = []
        link: SqueezedLink | None = None
        bad: Rogue | None = None
        try:
            link = SqueezedLink(port, congestion) if congestion is not None else None
            edge_port = link.port if link is not None else None
            sndbuf = congestion.edge_sndbuf if congestion is not None else 0
            fleet = [Robot(n, certs, port, base, rate_x, edge_port, ranges_congestion, sndbuf,
                           send_buffer) for n in names]  # fmt: skip
            deadline = time.monotonic() + 60.0 + 10.0 * len(names)
            for r in fleet:
                while r.carto.nonempty_total == 0:
                    for p in (r.edge, r.companion, router):
                        if not p.alive():
                            raise RuntimeError(f"{p.name} exited:\n{p.output()}")
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"{r.name}: no landmarks:\n{r.companion.output()}")
                    time.sleep(0.1)
            warm = min(30.0, max(1.0, 0.1 * seconds))
            time.sleep(warm)
            stats = {r.name: (ProcStats(r.edge.pid), ProcStats(r.companion.pid)) for r in fleet}
            rstat = ProcStats(router.pid)
            rss: dict[str, tuple[list[float], list[float]]] = {n: ([], []) for n in names}
            base_counts = {r.name: (r.tag.lines_written, r.carto.lists_total,
                                    r.carto.nonempty_total, r.probe.gaps,
                                    r.probe.received) for r in fleet}  # fmt: skip
            for r in fleet:
                r.measure()
            if rogue:
                bad = Rogue(certs, tls_endpoint(port), names, rogue_hz)
                bad.start()
            bytes0 = link.bytes_up() if link is not None else 0
            t0 = time.monotonic()
            next_p = t0
            while (now := time.monotonic()) < t0 + seconds:
                for n, (e, c) in stats.items():
                    rss[n][0].append(e.rss_mb())
                    rss[n][1].append(c.rss_mb())
                if progress and now >= next_p:
                    next_p += max(seconds / 10.0, sample_s)
                    per = "  ".join(
                        f"{n}: rss {v[0][-1]:.0f}/{v[1][-1]:.0f} MB" for n, v in rss.items()
                    )
                    print(f"t={now - t0:6.0f} s  router CPU {rstat.cpu_percent():.1f} %  {per}",
                          flush=True)  # fmt: skip
                time.sleep(min(sample_s, max(0.0, t0 + seconds - time.monotonic())))
            elapsed = time.monotonic() - t0
            router_cpu = rstat.cpu_percent()
            router_rss = rstat.rss_mb()
            link_kbps = ((link.bytes_up() - bytes0) / 125.0 / elapsed) if link else 0.0
            if bad is not None:
                bad.close()
            time.sleep(1.0)  # records still queued behind a squeeze reach the observers
            out: dict[str, Any] = {}
            for r in fleet:
                lat, reasons, forged = r.window()
                e, c = stats[r.name]
                cpu_e, cpu_c = e.cpu_percent(), c.cpu_percent()
                lines0, lists0, nonempty0, gaps0, rec0 = base_counts[r.name]
                window_gaps = r.probe.gaps - gaps0
                window_records = r.probe.received - rec0
                lines = r.tag.lines_written - lines0
                lists = r.carto.lists_total - lists0
                nonempty = r.carto.nonempty_total - nonempty0
                counters = r.stop()
                re_, rc_ = rss[r.name]
                out[r.name] = {
                    "tag_lines": lines,
                    "ranges_at_companion": counters.get("ranges", -1),
                    "seq_gaps": counters.get("seq_gaps", -1),
                    "seq_gaps_observer_window": window_gaps,
                    "records_observer_window": window_records,
                    "edge_restarts": counters.get("edge_restarts", -1),
                    "out_of_order": counters.get("out_of_order", -1),
                    "decode_errors": counters.get("decode_errors", -1),
                    "landmark_lists": lists,
                    "landmark_nonempty_share": round(nonempty / lists, 4) if lists else 0.0,
                    "empty_list_reasons": reasons,
                    "latency_p50_ms": round(_pct(lat, 0.5), 2),
                    "latency_p99_ms": round(_pct(lat, 0.99), 2),
                    "latency_max_ms": round(max(lat), 2) if lat else float("nan"),
                    "queue_drops": counters.get("queue_drops", -1),
                    "pose_shed": counters.get("pose_shed", -1),
                    "forged_records_received": forged,
                    "rss_edge_start_mb": round(_med(re_[:3]), 2),
                    "rss_growth_edge_mb": round(_med(re_[-3:]) - _med(re_[:3]), 3),
                    "rss_companion_start_mb": round(_med(rc_[:3]), 2),
                    "rss_growth_companion_mb": round(_med(rc_[-3:]) - _med(rc_[:3]), 3),
                    "cpu_edge_percent": round(cpu_e, 2),
                    "cpu_companion_percent": round(cpu_c, 2),
                    "exit_codes": counters["exit_codes"],
                }
        finally:
            if bad is not None:
                bad.close()
            for r in fleet:
                r.kill()
            if link is not None:
                link.close()
            router.stop()
            router.kill()
    return {
        "robots_n": len(names),
        "seconds": round(elapsed, 1),
        "rate_x": rate_x,
        "warmup_s": warm,
        "ranges_congestion": ranges_congestion,
        "send_buffer": send_buffer,
        "congestion": asdict(congestion) if congestion is not None else None,
        "squeezes": link.squeezes if link is not None else 0,
        "squeezed_s": round(link.squeezed_s, 1) if link is not None else 0.0,
        "link_up_kbps": round(link_kbps, 1),
        "rogue_records_sent": bad.sent if bad is not None else 0,
        "rogue_own_received": bad.own_received if bad is not None else 0,
        "rogue_records_refused": (bad.sent - sum(f["forged_records_received"]
                                                 for f in out.values())) if bad else 0,
        "router_cpu_percent": round(router_cpu, 2),
        "router_rss_mb": round(router_rss, 1),
        "robots": out,
    }


def _router_main(config: str, endpoint: str) -> int:
    from shared.zenoh_session import ZenohOptions, open_session

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_session(ZenohOptions(config_file=config, listen=(endpoint,)))
    print(f"router listening on {endpoint}", flush=True)
    with contextlib.suppress(KeyboardInterrupt):
        stop.wait()
    session.close()  # type: ignore[no-untyped-call]
    return 0


def main(argv: list[str] | None = None) -> int:
    """``router CONFIG ENDPOINT`` or ``soak --robots N --seconds S --rate-x X``."""
    p = argparse.ArgumentParser(prog="python -m tools.fleet", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("router", help="run a Zenoh router from a config until SIGTERM")
    r.add_argument("config")
    r.add_argument("endpoint")
    s = sub.add_parser("soak", help="run the fleet and print its figures")
    s.add_argument("--robots", default="3", help="N or a comma-separated list of robot ids")
    s.add_argument("--seconds", type=float, default=60.0)
    s.add_argument("--rate-x", type=float, default=10.0)
    s.add_argument("--sample-s", type=float, default=1.0)
    s.add_argument("--logs", type=Path, default=None, help="keep the processes' logs here")
    d = Congestion()
    s.add_argument("--congested", action="store_true",
                   help="put the edges behind one shaped, periodically squeezed link")
    s.add_argument("--link-kbps", type=float, default=d.rate_kbps, help="link cap (kbit/s)")
    s.add_argument("--delay-ms", type=float, default=d.delay_ms, help="one-way delay (ms)")
    s.add_argument("--squeeze-every-s", type=float, default=d.squeeze_every_s)
    s.add_argument("--squeeze-s", type=float, default=d.squeeze_s)
    s.add_argument("--squeeze-kbps", type=float, default=d.squeeze_kbps)
    s.add_argument("--edge-sndbuf", type=int, default=d.edge_sndbuf,
                   help="the edges' socket send buffer under --congested (bytes, 0: kernel's)")
    s.add_argument("--ranges-congestion", choices=("block", "drop"), default="block",
                   help="the edges' policy for range records")
    s.add_argument("--send-buffer", type=int, default=None,
                   help="the edges' --send-buffer (records; default: the daemon's)")
    s.add_argument("--rogue", action="store_true",
                   help="add a rogue fleet member forging the others' range records")
    args = p.parse_args(argv)
    if args.cmd == "router":
        return _router_main(args.config, args.endpoint)
    if args.seconds <= 0 or args.rate_x <= 0:
        p.error("--seconds and --rate-x must be > 0")
    robots = fleet_robots(args.robots)
    try:
        cong = Congestion(args.link_kbps, args.delay_ms, args.squeeze_every_s, args.squeeze_s,
                          args.squeeze_kbps, edge_sndbuf=args.edge_sndbuf,
                          ) if args.congested else None  # fmt: skip
    except ValueError as err:
        p.error(str(err))
    fig = run_fleet(robots, args.seconds, args.rate_x, args.sample_s, args.logs, progress=True,
                    congestion=cong, ranges_congestion=args.ranges_congestion,
                    rogue=args.rogue, send_buffer=args.send_buffer)  # fmt: skip
    for name, f in fig["robots"].items():
        print(f"{name}: {f['ranges_at_companion']} records, gaps {f['seq_gaps']} (observer "
              f"{f['seq_gaps_observer_window']}), restarts {f['edge_restarts']}, latency p50 "
              f"{f['latency_p50_ms']} ms p99 {f['latency_p99_ms']} ms, empty lists "
              f"{f['empty_list_reasons']}, RSS growth edge {f['rss_growth_edge_mb']} MB "
              f"companion {f['rss_growth_companion_mb']} MB")  # fmt: skip
    if cong is not None:
        print(f"link: {fig['squeezes']} squeezes, {fig['link_up_kbps']} kbit/s edge->router")
    if args.rogue:
        print(f"rogue: {fig['rogue_records_refused']} of {fig['rogue_records_sent']} forged "
              f"records refused; its own key: {fig['rogue_own_received']} received")
    print(f"router CPU {fig['router_cpu_percent']} % of one core, RSS {fig['router_rss_mb']} MB")
    print(json.dumps(fig, sort_keys=True))
    ok = all(f["seq_gaps"] == 0 and f["edge_restarts"] == 0 and f["seq_gaps_observer_window"] == 0
             and f["forged_records_received"] == 0 for f in fig["robots"].values())
    return 0 if ok else 1


if __name__ == "__main__":
    from tools.boundary import run_main

    raise SystemExit(run_main("python -m tools.fleet", main))
