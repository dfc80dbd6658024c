"""``shared.logs.Repeating``: a repeating failure is logged again every period, never silently."""

from __future__ import annotations

import logging

import pytest

from shared.logs import Repeating


def test_repeats_every_period_and_on_change(caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    rep = Repeating(
        logging.getLogger("t"), "source serial:///dev/uwb0", every_s=10, clock=lambda: now[0]
    )
    caplog.set_level(logging.INFO)
    logged = []
    for i in range(60):  # 30 s of a retry every 0.5 s
        now[0] = 0.5 * i
        logged.append(rep.failed("cannot open serial port /dev/uwb0: No such file or directory"))
    assert [i for i, x in enumerate(logged) if x] == [0, 20, 40]
    assert "/dev/uwb0" in caplog.records[-1].getMessage()
    assert "for 20 s, 41 attempts" in caplog.records[-1].getMessage()
    now[0] = 30.2
    assert rep.failed("another reason")  # a new reason is logged at once
    now[0] = 31.0
    rep.cleared("open")
    assert not rep.active
    assert "open after 31.0 s and 61 failed attempts" in caplog.records[-1].getMessage()
