"""The edge keeps the companion's resume state and answers queries with it (edge.resume)."""

from __future__ import annotations

import time
from typing import Any

import msgspec
import pytest

from edge.resume import ResumeStore
from shared import keys
from shared import records as r
from tests.companion.ros.loopback import connect_opts, free_port, listen_opts, wait_for


def state(robot: str = "bot", stamp: int = 10, seq: int = 1) -> r.ResumeState:
    return r.ResumeState(
        r.SCHEMA_VERSION, r.RESUME_FORMAT, robot, stamp, seq,
        r.RelayOdometryState((1.0, 0.0, 0.0), (1.2, 0.0, 0.0), 1.0, r.ScaleState((), 0)),
        None)


def test_the_store_keeps_the_latest_valid_state() -> None:
    store = ResumeStore("bot")
    assert store.answer() is None and store.stamp_ns == 0
    a, b = r.encode(state(stamp=10)), r.encode(state(stamp=20, seq=2))
    assert store.offer(a) is None and store.answer() == a
    assert store.offer(b) is None and store.answer() == b and store.stamp_ns == 20
    # by arrival, not by stamp: a companion whose clock stepped back is still kept
    c = r.encode(state(stamp=5, seq=3))
    assert store.offer(c) is None and store.answer() == c
    assert (store.accepted, store.refused) == (3, 0)


@pytest.mark.parametrize(("data", "why"), [
    (b"\x00garbage", "undecodable"),
    (r.encode(state(robot="other")), "robot 'other'"),
    (r.encode(r.EdgeHealth(r.SCHEMA_VERSION, 1, 0, "open", "x", 0, 0, 0, 0, 0, ())),
     "undecodable"),
    (r.encode(msgspec.structs.replace(state(), format=r.RESUME_FORMAT + 1)), "format"),
    (b"\x95" * 600_000, "more than"),
])
def test_the_store_refuses_bad_or_foreign_bytes_and_keeps_what_it_had(
        data: bytes, why: str) -> None:
    store = ResumeStore("bot")
    good = r.encode(state())
    store.offer(good)
    refusal = store.offer(data)
    assert refusal is not None and why in refusal and why in store.last_refusal
    assert store.answer() == good and store.refused == 1


def test_the_edge_publisher_answers_the_app_with_the_state_it_kept() -> None:
    # The real edge shell (ZenohPublisher) and a companion session on loopback: the
    # published state is kept, a garbage one is refused without harm, and a query gets
    # the kept state back; before any state the edge answers that it has none.
    from edge.daemon import ZenohPublisher
    from shared.zenoh_session import open_session

    port = free_port()
    comp: Any = open_session(listen_opts(port))
    pub = ZenohPublisher(connect_opts(port), "bot")
    key = keys.resume_state("bot")
    try:
        time.sleep(0.3)

        def replies() -> list[Any]:
            return list(comp.get(key, timeout=1.0))

        assert wait_for(lambda: len(replies()) == 1, timeout=5.0)
        first = replies()[0]
        assert first.ok is None and b"no resume state" in first.err.payload.to_bytes()
        want = r.encode(state(stamp=42))
        assert wait_for(lambda: comp.put(key, want) or pub.resume.accepted > 0, timeout=5.0)
        comp.put(key, b"\x01not a state")
        assert wait_for(lambda: pub.resume.refused == 1, timeout=5.0)
        got = [x.ok.payload.to_bytes() for x in replies() if x.ok is not None]
        assert got == [want]
        assert r.decode_resume_state(got[0]).stamp_ns == 42
    finally:
        pub.close()
        comp.close()
