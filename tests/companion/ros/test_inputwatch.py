"""``StampWatch`` (order, clock steps, silence) and ``header_stamp_ns``."""

import pytest

from companion.errors import RosMessageError
from companion.ros.inputwatch import StampWatch, header_stamp_ns
from companion.ros.messages import LaserScan, Odometry, get_codec

MS = 1_000_000
S = 1_000_000_000


def test_a_message_overtaken_on_the_way_is_refused_and_the_stream_goes_on() -> None:
    w = StampWatch(timeout_ns=500 * MS)
    t0 = 1_000 * S
    for i in range(5):
        assert w.on_message(t0 + 100 * MS * i, t0 + 100 * MS * i + 2 * MS) == "ok"
    # scans 5 and 6 swapped: 6 first, then 5 (older, 3 ms later)
    assert w.on_message(t0 + 600 * MS, t0 + 602 * MS) == "ok"
    assert w.on_message(t0 + 500 * MS, t0 + 605 * MS) == "out_of_order"
    assert w.on_message(t0 + 600 * MS, t0 + 606 * MS) == "out_of_order"  # a duplicate
    assert w.on_message(t0 + 700 * MS, t0 + 702 * MS) == "ok"
    assert (w.received, w.out_of_order, w.clock_steps) == (7, 2, 0)


@pytest.mark.parametrize("step_s", [5.0, -5.0])
def test_a_clock_step_is_counted_and_the_new_clock_is_taken(step_s: float) -> None:
    w = StampWatch(timeout_ns=500 * MS)
    t0 = 1_000 * S
    for i in range(3):
        w.on_message(t0 + 100 * MS * i, t0 + 100 * MS * i)
    step = round(step_s * S)
    # After the step every message is in order on the new clock, even going back.
    assert w.on_message(t0 + 300 * MS + step, t0 + 300 * MS) == "clock_step"
    for i in range(4, 8):
        assert w.on_message(t0 + 100 * MS * i + step, t0 + 100 * MS * i) == "ok"
    assert (w.clock_steps, w.out_of_order, w.received) == (1, 0, 8)


def test_silence_after_the_first_message_is_stale_once_per_episode() -> None:
    w = StampWatch(timeout_ns=500 * MS)
    assert not w.stale(10 * S) and w.age_ns(10 * S) == -1  # never seen: not stale
    w.on_message(10 * S, 10 * S)
    assert not w.stale(10 * S + 500 * MS)
    assert w.stale(10 * S + 501 * MS) and w.stale(11 * S)
    assert w.stale_episodes == 1 and w.age_ns(11 * S) == S
    w.on_message(11 * S, 11 * S)
    assert not w.stale(11 * S + 100 * MS)
    assert w.stale(12 * S) and w.stale_episodes == 2
    with pytest.raises(ValueError):
        StampWatch(timeout_ns=0)


def test_header_stamp_of_odometry_and_scans_without_decoding() -> None:
    import numpy as np

    codec = get_codec("jazzy")
    stamp = 1_765_432_100 * S + 123_456_789
    odo = codec.encode_odometry(Odometry(stamp, "odom", "base_link", 1, 2, 0, 0, 0, 0, 1))
    scan = codec.encode_laser_scan(LaserScan(
        stamp_ns=stamp + 1, frame_id="laser", angle_min=-1.0, angle_max=1.0,
        angle_increment=0.5, time_increment=0.0, scan_time=0.1, range_min=0.1,
        range_max=10.0, ranges=np.ones(5, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32)))  # fmt: skip
    assert header_stamp_ns(odo) == stamp and header_stamp_ns(scan) == stamp + 1
    with pytest.raises(RosMessageError, match="too short"):
        header_stamp_ns(odo[:8])
    with pytest.raises(RosMessageError, match="not CDR"):
        header_stamp_ns(b"\x00\x07" + odo[2:])
