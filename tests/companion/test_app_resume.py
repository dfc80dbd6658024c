"""The app's resume state on loopback Zenoh: published at ~1 Hz and on stop, asked for at start."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest

from companion.app import AppConfig, CompanionApp
from companion.core.loop import CompanionLoop
from companion.ros.bridge import BridgeConfig
from shared import keys
from shared import records as r
from shared.config import load_site, with_companion
from tests.companion.ros.loopback import wait_for
from tests.companion.test_app import ROBOT, World
from tests.conftest import SITE_EXAMPLE

KEY = keys.resume_state(ROBOT)


@pytest.fixture
def world() -> Iterator[World]:
    w = World()
    yield w
    w.close()


def relay_site(**companion: Any) -> Any:
    site = with_companion(load_site(SITE_EXAMPLE), mode="uwb", discover_timeout_s=0.2,
                          **companion)
    return msgspec.structs.replace(
        site, fusion=msgspec.structs.replace(site.fusion, odometry_scale="estimate"))


def answer_with(w: World, data: bytes | None) -> None:
    """The edge's queryable answers ``data`` (None: it does not answer at all)."""
    w._resume_q.undeclare()
    if data is None:
        return

    def on_query(q: Any) -> None:
        q.reply(KEY, data)

    w._resume_q = w.edge.declare_queryable(KEY, on_query)
    time.sleep(0.2)


def test_the_state_is_published_about_once_a_second_and_once_more_on_stop(world: World) -> None:
    got: list[r.ResumeState] = []
    lock = threading.Lock()

    def on_state(s: Any) -> None:
        with lock:
            got.append(r.decode_resume_state(s.payload.to_bytes()))

    world.handles.append(world.edge.declare_subscriber(KEY, on_state))
    app = CompanionApp(world.comp, relay_site(), AppConfig(robot=ROBOT, bridge=BridgeConfig()))
    app.start()
    try:
        assert wait_for(lambda: len(got) >= 2, timeout=4.0)
        with lock:
            a, b = got[0], got[1]
        assert 0.8e9 <= b.stamp_ns - a.stamp_ns <= 1.5e9 and b.seq == a.seq + 1
        assert a.robot == ROBOT and a.relay is None  # no odometry yet: nothing to resume
    finally:
        with lock:
            n = len(got)
        app.stop()
    assert wait_for(lambda: len(got) == n + 1, timeout=2.0)  # the last one, on stop
    assert app.counters()["resume_published"] == len(got)


def test_the_app_resumes_from_the_edges_answer(world: World) -> None:
    site = relay_site()
    old = CompanionLoop(site)
    assert old.relay is not None
    old.on_odometry(1.0, 2.0, 0.3)
    old.on_odometry(2.0, 2.5, 0.3)
    answer_with(world, r.encode(old.resume_state(ROBOT, time.time_ns())))
    app = CompanionApp(world.comp, site, AppConfig(robot=ROBOT, bridge=BridgeConfig()))
    app.start()
    try:
        c = app.counters()
        assert c["resumed"] == 1 and c["resume_refused"] == 0 and c["resume_bad"] == 0
        assert app.loop.relay is not None and app.loop.relay.state() == old.relay.state()
    finally:
        app.stop()


@pytest.mark.parametrize("answer", [b"\x93garbage", None])
def test_a_bad_or_missing_answer_starts_fresh_never_fatal(world: World,
                                                          answer: bytes | None) -> None:
    answer_with(world, answer)
    app = CompanionApp(world.comp, relay_site(resume_timeout_s=0.6),
                       AppConfig(robot=ROBOT, bridge=BridgeConfig()))
    t0 = time.monotonic()
    app.start()
    took = time.monotonic() - t0
    try:
        c = app.counters()
        assert c["resumed"] == 0 and c["resume_bad"] == (1 if answer else 0)
        assert app.loop.relay is not None and not app.loop.relay.started
        if answer is None:  # nobody answers: asked again until the timeout
            assert 0.5 <= took < 3.0
    finally:
        app.stop()
