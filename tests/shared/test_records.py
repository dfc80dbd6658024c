"""Wire records: golden bytes, round trips, version and garbage rejection."""

from __future__ import annotations

import contextlib
import re

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shared import records as r
from shared.errors import RecordError

UPDATE = r.RangeUpdate(
    v=r.SCHEMA_VERSION,
    stamp_ns=1_700_000_000_123_456_789,
    seq=42,
    ranges=(
        r.AnchorRange("B", 9123, 9100, 987, 0),
        r.AnchorRange("A", 18012, 18000, 1000, int(r.RangeFlag.FILTER_RESET)),
        r.AnchorRange("C", None, None, 0, int(r.RangeFlag.NOT_FINITE)),
        r.AnchorRange("D", 54321, 54300, 700, int(r.RangeFlag.UNSTABLE), -7845, -8120),
    ),
)

# Pinned: a change here means Pi and laptop of different builds disagree.
GOLDEN_HEX = (
    "95a17201cf17979cfe3d85cd152a94"
    "97a142cd23a3cd238ccd03db00c0c0"
    "97a141cd465ccd4650cd03e8cd0200c0c0"
    "97a143c0c00001c0c0"
    "97a144cdd431cdd41ccd02bccc80d1e15bd1e048"
)


def test_golden_bytes() -> None:
    assert r.encode(UPDATE).hex() == GOLDEN_HEX


def test_golden_decodes() -> None:
    assert r.decode(bytes.fromhex(GOLDEN_HEX)) == UPDATE
    assert r.decode_range_update(bytes.fromhex(GOLDEN_HEX)) == UPDATE


def test_four_anchor_record_is_compact() -> None:
    assert len(r.encode(UPDATE)) <= 96


def test_metres_properties() -> None:
    a = UPDATE.ranges[0]
    assert a.raw_m == pytest.approx(9.123)
    assert a.filtered_m == pytest.approx(9.1)
    assert a.confidence == pytest.approx(0.987)
    assert a.usable
    assert not UPDATE.ranges[2].usable


def test_wrong_version_rejected() -> None:
    bad = msgspec.structs.replace(UPDATE, v=r.SCHEMA_VERSION + 1)
    with pytest.raises(RecordError, match="schema version"):
        r.decode(r.encode(bad))


def test_wrong_kind_rejected() -> None:
    health = r.EdgeHealth(r.SCHEMA_VERSION, 1, 0, "open", "replay://x", 0, 0, 0, 0, 0, ())
    with pytest.raises(RecordError):
        r.decode_range_update(r.encode(health))
    assert isinstance(r.decode(r.encode(health)), r.EdgeHealth)


def test_truncated_rejected() -> None:
    data = r.encode(UPDATE)
    for n in range(len(data)):
        with pytest.raises(RecordError):
            r.decode(data[:n])


def test_appended_field_is_ignored_by_older_decoder() -> None:
    # A newer peer appends a field; this build must still decode the record.
    raw = msgspec.msgpack.decode(r.encode(UPDATE))
    raw.append("future")
    assert r.decode(msgspec.msgpack.encode(raw)) == UPDATE


def test_status_round_trip() -> None:
    s = r.CompanionStatus(
        r.SCHEMA_VERSION, 5, 1, "ai", "A", "A", None, 20.0, 1.2, 0.3, 0.01, 4.2,
        r.WeightFactors(10.0, 0.9, 0.94, 0.6, 1.0, 1.2), "model", 1,
    )
    # Compare bytes: appended defaults may be NaN, and NaN != NaN.
    data = r.encode(s)
    assert r.encode(r.decode_status(data)) == data
    assert r.decode_status(data).zone == "A"


def test_flags_rejecting() -> None:
    assert r.RangeFlag.GATED & r.RangeFlag.rejecting()
    assert not r.RangeFlag.UNSTABLE & r.RangeFlag.rejecting()


@given(st.binary(max_size=200))
def test_garbage_never_escapes_as_other_errors(data: bytes) -> None:
    with contextlib.suppress(RecordError):
        r.decode(data)


# ------------------------------------------------------------------ the resume state
RESUME = r.ResumeState(
    r.SCHEMA_VERSION, r.RESUME_FORMAT, "robot1", 1_700_000_000_000_000_000, 7,
    r.RelayOdometryState(
        (1.0, 2.0, 0.5), (1.1, 2.2, 0.5), 12.5,
        r.ScaleState((r.SegmentState("A", 1.08, 6.0, 80, 0.03),), 1,
                     r.OpenSegmentState("B", 0.1, 1, (12.0, 12.05), (3.0, 3.05)))),
    r.FusionResume(
        r.ZoneResume("B", 40, 2, 0), r.SideResume(0.3, 0.6, 14.2),
        r.RangeSideState(14.0, 14.2, (r.RangeSideAnchor("B", -1, -0.9, 13.0, 2.5),)),
        (r.BiasAnchor("B", (0.12, 0.15), 0),)),
)


def test_resume_state_round_trips_and_is_the_only_kind_accepted() -> None:
    data = r.encode(RESUME)
    assert r.decode_resume_state(data) == RESUME
    assert r.decode(data) == RESUME
    with pytest.raises(RecordError):
        r.decode_resume_state(r.encode(UPDATE))
    with pytest.raises(RecordError):
        r.decode_status(data)


def _mangled(path: tuple[int, ...], value: object) -> bytes:
    raw = msgspec.msgpack.decode(r.encode(RESUME))
    at = raw
    for i in path[:-1]:
        at = at[i]
    at[path[-1]] = value
    return msgspec.msgpack.encode(raw)


@pytest.mark.parametrize(("path", "value", "says"), [
    ((6, 0, 2), "x", "field relay.raw[2]"),                      # a pose that is no number
    ((6, 3, 0, 0, 1), "k", "field relay.scale.segments[0].k"),
    ((7, 0, 1), "long", "field fusion.zone.since"),
    ((6, 0, 0), float("nan"), "relay.raw is not finite"),
    ((6, 1, 1), float("inf"), "relay.out is not finite"),
    ((6, 3, 0, 0, 1), -1.0, "not a fitted segment"),
    ((6, 3, 2, 3), [1.0], "1 travel_m and 2 along_m"),
    ((2,), 2, "format 2"),                                      # another format version
    ((1,), r.SCHEMA_VERSION + 1, "schema version"),
    ((7, 2, 2, 0, 1), 5, "side 5"),
])
def test_a_bad_resume_state_is_refused_naming_the_field(
        path: tuple[int, ...], value: object, says: str) -> None:
    with pytest.raises(RecordError, match=re.escape(says)):
        r.decode_resume_state(_mangled(path, value))


def test_a_resume_state_is_bounded() -> None:
    big = msgspec.structs.replace(RESUME.relay.scale, segments=(  # type: ignore[union-attr]
        r.SegmentState("A", 1.0, 5.0, 30, 0.01),) * 3000)
    rec = msgspec.structs.replace(
        RESUME, relay=msgspec.structs.replace(RESUME.relay, scale=big))  # type: ignore[type-var]
    with pytest.raises(RecordError, match="length"):
        r.decode_resume_state(r.encode(rec))
    for n in range(0, len(r.encode(RESUME)), 7):
        with pytest.raises(RecordError):
            r.decode_resume_state(r.encode(RESUME)[:n])
