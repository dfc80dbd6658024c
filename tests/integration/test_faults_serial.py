"""Serial faults with the real processes: unplug/replug, a tag stopping mid-line, a 10× flood.

Each test runs the real ``uwb-edge run`` on D's pty virtual tag and the real
``uwb-carto run`` with a fake Cartographer (``tools.faults.rig.Rig``) on loopback, then
measures what the system did, how long it took to recover and what was lost, and
prints one ``FAULT {...}`` JSON line (the figures in ``tools/faults/README.md``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest

from tools.faults.procs import final_counters
from tools.faults.rig import Rig

pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(45)]


def report(name: str, **fig: Any) -> None:
    """Print the measured figures of one fault as a JSON line."""
    print("FAULT " + json.dumps({"fault": name, **fig}, sort_keys=True))


def test_unplug_replug_end_to_end(tmp_path: Path) -> None:
    with Rig(tmp_path) as rig:
        rig.start()
        time.sleep(1.0)
        assert rig.carto.seen(time.monotonic() - 0.5)[-1].ids == ("A",)
        lines_before = rig.tag.lines_written
        t_unplug = time.monotonic()
        rig.tag.tag.unplug()
        t_empty = rig.carto.first(t_unplug, nonempty=False, timeout=2.0)
        assert t_empty is not None, rig.logs()
        t_stale = rig.first_status(t_unplug, lambda s: s.reason == "edge_stale", 2.0)
        assert t_stale is not None
        t_reopen = rig.wait(
            lambda: next((t for t, h in rig.healths(t_unplug) if h.source_state == "reopening"),
                         None), 3.0)
        assert t_reopen is not None, "the loss is reported in the edge's health"
        time.sleep(max(0.0, t_unplug + 1.5 - time.monotonic()))
        missed = rig.tag.not_streaming
        assert rig.edge is not None and rig.edge.alive(), "the edge survives the unplug"
        t_replug = time.monotonic()
        rig.tag.tag.replug()  # a power-cycled module: back in TLV mode
        t_back = rig.carto.first(t_replug, nonempty=True, timeout=5.0)
        assert t_back is not None, rig.logs()
        seq_after = rig.ranges.since(t_replug)
        time.sleep(0.5)
        h = rig.last_health()
        st = rig.last_status()
        assert h is not None and st is not None
        assert h.reopen_count == 1 and h.source_state == "open"
        assert rig.ranges.restarts == 0 and rig.ranges.gaps == 0, "same process, no wire loss"
        assert st.seq_gaps == 0 and st.decode_errors == 0
        assert t_back - t_replug < 2.5
        rig.tag.pause()
        code, final = rig.stop_edge()
        assert code == 0 and final is not None
        # lines written into the pty but not yet read when the cable was pulled are lost
        lost_in_pty = rig.tag.lines_written - final.frames
        assert 0 <= lost_in_pty <= 2, (rig.tag.lines_written, final.frames)
        report(
            "serial unplug/replug",
            degrade_s=round(t_empty - t_unplug, 3),
            health_reopening_s=round(t_reopen - t_unplug, 3),
            recover_after_replug_s=round(t_back - t_replug, 3),
            first_range_after_replug_s=round(seq_after[0][0] - t_replug, 3),
            tag_lines_not_sent_while_unplugged=missed,
            lines_before=lines_before,
            lines_lost_in_pty_at_unplug=lost_in_pty,
            wire_gaps=rig.ranges.gaps,
        )


def test_tag_stops_mid_line_then_resumes(tmp_path: Path) -> None:
    """A hiccup shorter than the silence timeout: the partial line costs one frame."""
    with Rig(tmp_path) as rig:
        rig.start()
        time.sleep(1.0)
        h0 = rig.last_health()
        assert h0 is not None
        t_stop = time.monotonic()  # the last whole line was written just before
        part = rig.tag.stop_mid_line(30)
        t_empty = rig.carto.first(t_stop, nonempty=False, timeout=2.0)
        assert t_empty is not None
        time.sleep(1.0)
        lines_paused = rig.tag.lines_written
        t_resume = time.monotonic()
        rig.tag.resume()
        t_back = rig.carto.first(t_resume, nonempty=True, timeout=3.0)
        assert t_back is not None, rig.logs()
        time.sleep(0.5)
        rig.tag.pause()
        code, h = rig.stop_edge()
        assert code == 0 and h is not None
        new_lines = rig.tag.lines_written - lines_paused
        parse_errors = h.parse_errors - h0.parse_errors
        assert h.reopen_count == 0
        lost = rig.tag.lines_written - h.frames
        assert lost <= 1, "at most the line glued to the partial one is lost"
        assert parse_errors <= 2
        assert rig.ranges.gaps == 0
        report(
            "tag stops mid-line, resumes after 1 s (< idle_s)",
            partial_bytes=len(part),
            degrade_s=round(t_empty - t_stop, 3),
            recover_after_resume_s=round(t_back - t_resume, 3),
            parse_errors=parse_errors,
            frames_lost=lost,
            lines_after_resume=new_lines,
        )


def test_tag_stops_mid_line_and_resets(tmp_path: Path) -> None:
    """A brown-out mid-line: the module comes back silent in TLV mode; the edge must notice."""
    with Rig(tmp_path) as rig:  # the shipped unit's URL: default idle_s (5 s)
        rig.start()
        time.sleep(1.0)
        rig.tag.stop_mid_line(30)
        rig.tag.tag.reset()
        t_stop = time.monotonic()
        rig.tag.resume()  # the driver writes again, but a TLV-mode tag prints nothing
        t_lost = rig.wait(
            lambda: next((t for t, h in rig.healths(t_stop) if h.source_state != "open"), None),
            9.0,
        )
        assert t_lost is not None, "silence longer than idle_s is a loss: " + rig.logs()
        t_back = rig.carto.first(t_stop, nonempty=True, timeout=5.0)
        assert t_back is not None, rig.logs()
        time.sleep(1.3)
        h = rig.last_health()
        assert h is not None and h.source_state == "open" and h.reopen_count == 1
        assert rig.tag.tag.commands[-1] == "lec" and rig.tag.tag.streaming
        assert rig.ranges.gaps == 0
        report(
            "tag stops mid-line and resets to TLV mode",
            detected_silence_s=round(t_lost - t_stop, 3),
            landmarks_back_s=round(t_back - t_stop, 3),
            reopen_count=h.reopen_count,
            frames_lost_while_silent=rig.tag.not_streaming,
            parse_errors=h.parse_errors,
        )


def test_flood_at_10x_rate(tmp_path: Path) -> None:
    with Rig(tmp_path) as rig:
        rig.start()
        time.sleep(0.5)
        h0 = rig.last_health()
        n0 = rig.ranges.received
        lines0 = rig.tag.lines_written
        t0 = time.monotonic()
        rig.tag.set_rate(100.0)
        time.sleep(3.0)
        st = rig.statuses(time.monotonic() - 0.3)
        rig.tag.set_rate(10.0)
        t1 = time.monotonic()
        time.sleep(0.5)
        rig.tag.pause()
        code, h = rig.stop_edge()
        assert code == 0 and h0 is not None and h is not None
        got = rig.ranges.received - n0
        lines = rig.tag.lines_written - lines0
        assert st and max(s.range_rate_hz for _, s in st) > 70, [s.range_rate_hz for _, s in st]
        assert all(s.landmarks == 1 for _, s in st), [s.reason for _, s in st]
        assert rig.ranges.gaps == 0 and h.queue_drops == 0 and h.parse_errors == 0
        assert h.frames == rig.tag.lines_written and rig.ranges.received == h.frames
        last = rig.last_status()
        assert last is not None and last.seq_gaps == 0
        assert rig.companion is not None
        assert rig.companion.stop() == 0
        c = final_counters(rig.companion.output())
        assert c["queue_drops"] == 0 and c["decode_errors"] == 0 and c["cycle_errors"] == 0
        report(
            "tag flooding at 10x (100 lines/s for 3 s)",
            lines_written=lines,
            records_received=got,
            observed_rate_hz=round(lines / (t1 - t0), 1),
            companion_range_rate_hz=round(max(s.range_rate_hz for _, s in st), 1),
            wire_gaps=rig.ranges.gaps,
            edge_queue_drops=h.queue_drops,
            companion_queue_drops=c["queue_drops"],
            landmark_share=1.0,
        )


def test_backlog_burst_of_1000_lines(tmp_path: Path) -> None:
    """A tag (or USB hub) dumping a backlog: 1000 lines as fast as the pty takes them.

    The edge must read, parse and publish every line. Zenoh's ``DROP`` congestion
    control may drop records when the subscriber cannot keep up (it happened under the
    full suite's CPU load); every such loss must then be visible as a sequence gap.
    """
    with Rig(tmp_path) as rig:
        rig.start()
        time.sleep(0.5)
        rig.tag.pause()
        time.sleep(0.3)
        n0, gaps0, seq0 = rig.ranges.received, rig.ranges.gaps, rig.ranges.last_seq
        assert seq0 is not None
        lines0 = rig.tag.lines_written
        took = rig.tag.burst(1000)
        t_end = time.monotonic()
        rig.wait(lambda: rig.ranges.last_seq == seq0 + 1000, 5.0)
        t_done = time.monotonic()
        code, h = rig.stop_edge()
        assert code == 0 and h is not None
        got = rig.ranges.received - n0
        gaps = rig.ranges.gaps - gaps0
        tail = h.last_range_seq - (rig.ranges.last_seq or 0)
        assert h.frames == lines0 + 1000 and h.queue_drops == 0 and h.parse_errors == 0
        assert h.last_range_seq == seq0 + 1000, "the edge published every line"
        assert got + gaps + tail == 1000, "every record arrived or shows as a gap"
        report(
            "backlog burst: 1000 lines back to back",
            write_s=round(took, 3),
            lines_per_s=round(1000 / took),
            delivered_after_s=round(t_done - t_end, 3),
            records_received=got,
            dropped_by_zenoh=gaps + tail,
            edge_queue_drops=h.queue_drops,
        )
