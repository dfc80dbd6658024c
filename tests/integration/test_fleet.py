"""A fleet of three robots on one router (mutual TLS, an ACL per robot): isolation and a short soak.

The router runs the config ``shared.certs.generate_fleet`` renders (deploy/zenoh-router.json5
with one ACL section per robot); every session below uses a rendered per-robot
config and certificate. Each negative check runs while the legitimate path on the
same subscriber is shown working (positive control), so a check cannot pass
because nothing flows at all.
"""

from __future__ import annotations

import shutil
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from shared import keys
from shared.certs import FleetCerts, fleet_acl, fleet_robots, generate_fleet
from shared.zenoh_session import ZenohOptions, open_session
from tools.faults.procs import free_port
from tools.fleet import TIMING_REASONS, Congestion, FleetRouter, run_fleet, tls_endpoint

zenoh = pytest.importorskip("zenoh")

pytestmark = [
    pytest.mark.integration,
    pytest.mark.timeout(120),
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl"),
]

ROBOTS = ("ra", "rb", "rc")


class Inbox:
    """Payloads a subscriber received."""

    def __init__(self) -> None:
        self.items: list[bytes] = []
        self.lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        with self.lock:
            self.items.append(bytes(sample.payload.to_bytes()))

    def has(self, marker: bytes) -> bool:
        with self.lock:
            return marker in self.items


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[FleetCerts, int]]:
    tmp = tmp_path_factory.mktemp("fleet")
    certs = generate_fleet("fleet-test", tmp / "certs", list(ROBOTS))
    port = free_port()
    router = FleetRouter(certs, port, tmp)
    try:
        yield certs, port
    finally:
        router.stop()
        router.kill()


@pytest.fixture
def open_as(fleet: tuple[FleetCerts, int]) -> Iterator[Callable[[str, str], Any]]:
    certs, port = fleet
    opened: list[Any] = []

    def open_(robot: str, role: str) -> Any:
        s = open_session(ZenohOptions(config_file=str(certs.configs[robot, role]),
                                      connect=(tls_endpoint(port),)))  # fmt: skip
        opened.append(s)
        return s

    yield open_
    for s in reversed(opened):
        s.close()


def _until(pred: Callable[[], bool], put: Callable[[], None], timeout: float = 8.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        put()
        time.sleep(0.05)
        if pred():
            return True
    return False


def _isolated(put_legit: Callable[[], None], put_forged: Callable[[], None], inbox: Inbox) -> None:
    """The legitimate marker arrives; the forged one, published as long, never does."""

    def both() -> None:
        put_legit()
        put_forged()

    assert _until(lambda: inbox.has(b"legit"), both), "the legitimate path is broken"
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        both()
        time.sleep(0.05)
    assert not inbox.has(b"forged"), "the router let another robot's certificate through"


def test_fleet_acl_names_only_each_robots_own_keys() -> None:
    template = {
        "rules": [
            {"id": "p", "key_exprs": ["uwbcarto/robot1/edge/**", "landmark", "*/landmark/**",
                                      "*/*/landmark/**"]},
            {"id": "g", "key_exprs": ["@ros2_lv/**"]},
        ],
        "subjects": [{"id": "edge"}],
        "policies": [{"id": "e", "rules": ["p", "g"], "subjects": ["edge"]}],
    }  # fmt: skip
    acl = fleet_acl(template, ["ra", "rb"])
    by_id = {r["id"]: r["key_exprs"] for r in acl["rules"]}  # type: ignore[attr-defined]
    assert by_id["p@ra"] == ["*/ra/landmark/**", "ra/landmark", "uwbcarto/ra/edge/**"]
    assert by_id["g"] == ["@ros2_lv/**"]
    assert {"id": "edge@rb", "cert_common_names": ["edge.rb"]} in acl["subjects"]  # type: ignore[operator]
    assert fleet_robots("3") == ["robot1", "robot2", "robot3"]


def test_an_edge_cannot_publish_under_another_robots_keys(open_as: Any) -> None:
    inbox = Inbox()
    open_as("rb", "companion").declare_subscriber(keys.ranges("rb"), inbox)
    legit, forged = open_as("rb", "edge"), open_as("ra", "edge")
    _isolated(lambda: legit.put(keys.ranges("rb"), b"legit"),
              lambda: forged.put(keys.ranges("rb"), b"forged"), inbox)  # fmt: skip


def test_a_companion_cannot_subscribe_to_another_robots_edge(open_as: Any) -> None:
    mine, theirs = Inbox(), Inbox()
    open_as("rb", "companion").declare_subscriber(keys.ranges("rb"), mine)
    open_as("ra", "companion").declare_subscriber(keys.ranges("rb"), theirs)
    edge = open_as("rb", "edge")
    assert _until(lambda: mine.has(b"legit"), lambda: edge.put(keys.ranges("rb"), b"legit"))
    for _ in range(20):
        edge.put(keys.ranges("rb"), b"legit")
        time.sleep(0.05)
    assert not theirs.items, "robot A's companion received robot B's ranges"


def test_a_companion_cannot_publish_another_robots_landmarks(open_as: Any) -> None:
    inbox = Inbox()
    open_as("rb", "ros").declare_subscriber("rb/landmark", inbox)
    legit, forged = open_as("rb", "companion"), open_as("ra", "companion")
    _isolated(lambda: legit.put("rb/landmark", b"legit"),
              lambda: forged.put("rb/landmark", b"forged"), inbox)  # fmt: skip
    # Nor the un-namespaced single-robot key, which no fleet rule allows.
    other = Inbox()
    open_as("rc", "ros").declare_subscriber("landmark", other)
    for _ in range(20):
        forged.put("landmark", b"forged")
        time.sleep(0.05)
    assert not other.items


def test_a_companion_cannot_read_another_robots_pose_and_ros_cannot_forge_it(
    open_as: Any,
) -> None:
    mine, theirs = Inbox(), Inbox()
    open_as("rb", "companion").declare_subscriber("rb/tf", mine)
    open_as("ra", "companion").declare_subscriber("rb/tf", theirs)
    legit, forged = open_as("rb", "ros"), open_as("ra", "ros")
    _isolated(lambda: legit.put("rb/tf", b"legit"), lambda: forged.put("rb/tf", b"forged"), mine)
    assert not theirs.items, "robot A's companion received robot B's /tf"


def _lists_ok(name: str, f: dict[str, Any], min_share: float) -> None:
    """Every empty list was refused for late inputs, never by the loop's logic.

    On a loaded machine (or behind a squeezed link) ranges and poses arrive late, and the
    companion is right to refuse them (``stale``, ``edge_stale``, ``pose_stale``): how many
    such cycles there are depends on the load, not on the code. Any other reason for an
    empty list (``no_range``, ``unknown_anchor``, ``pose_glitch``...) is a fault, even once.
    """
    reasons = f["empty_list_reasons"]
    assert set(reasons) <= TIMING_REASONS, (name, reasons)
    assert f["landmark_nonempty_share"] > min_share, (name, f)


def test_short_soak_of_three_robots_through_one_router(tmp_path: Path) -> None:
    fig = run_fleet(list(ROBOTS), seconds=4.0, rate_x=10.0, sample_s=0.5, work=tmp_path)
    print(f"\nFLEET {fig}")
    assert set(fig["robots"]) == set(ROBOTS)
    for name, f in fig["robots"].items():
        assert f["exit_codes"] == [0, 0], (name, f)
        assert f["edge_restarts"] == 0 and f["out_of_order"] == 0, (name, f)
        assert f["seq_gaps"] == 0 and f["seq_gaps_observer_window"] == 0, (name, f)
        assert f["ranges_at_companion"] > 0, (name, f)
        _lists_ok(name, f, 0.5)
        assert f["rss_growth_edge_mb"] < 5 and f["rss_growth_companion_mb"] < 5, (name, f)
    assert 0 < fig["router_cpu_percent"] < 100


SQUEEZE = Congestion(squeeze_every_s=6.0, squeeze_s=3.0)
"""The edges' shared link: 2 Mbit/s, 20 ms, squeezed to 16 kbit/s for 3 s every 6 s."""


@pytest.mark.timeout(150)
def test_a_squeezed_link_at_10x_gaps_no_record_and_the_rogue_is_refused(tmp_path: Path) -> None:
    """BLOCK: every record of the three robots arrives, late by at most the squeeze."""
    fig = run_fleet(list(ROBOTS), seconds=14.0, rate_x=10.0, sample_s=0.5, work=tmp_path,
                    congestion=SQUEEZE, rogue=True)  # fmt: skip
    print(f"\nFLEET_CONGESTED {fig}")
    assert fig["squeezes"] >= 2 and fig["ranges_congestion"] == "block"
    for name, f in fig["robots"].items():
        assert f["exit_codes"] == [0, 0], (name, f)
        assert f["edge_restarts"] == 0 and f["out_of_order"] == 0, (name, f)
        assert f["seq_gaps"] == 0 and f["seq_gaps_observer_window"] == 0, (name, f)
        assert f["queue_drops"] == 0, (name, f)
        # Every line read in the window arrived, but for those still queued behind the
        # last squeeze when it closed: at most a squeeze's worth (100 records/s) plus 1 s.
        in_flight = 100 * (SQUEEZE.squeeze_s + 1.0)
        assert f["records_observer_window"] + in_flight >= f["tag_lines"], (name, f)
        # Late, not lost: the backlog of a squeeze leaves once the link is back.
        assert 1000 * SQUEEZE.squeeze_s * 0.5 < f["latency_p99_ms"], (name, f)
        assert f["latency_max_ms"] < 1000 * SQUEEZE.squeeze_s + 3000, (name, f)
        _lists_ok(name, f, 0.2)
        assert f["forged_records_received"] == 0, (name, f)
    assert fig["rogue_own_received"] > 0, "the rogue's own records never arrived"
    assert fig["rogue_records_sent"] > 0
    assert fig["rogue_records_refused"] == fig["rogue_records_sent"]
