"""Property tests run on every registered parser: chunking, garbage, recovery."""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge.protocols import Event, Frame, ParseErrorEvent, get_parser, names
from tools.fuzz import corpus

# Deterministic so a rare adversarial draw cannot make CI flaky; still a few
# hundred distinct examples per test and parser.
FAST = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
ALL = names()


def _run(name: str, chunks: list[bytes], max_buffer: int = 4096) -> list[Event]:
    p = get_parser(name, max_buffer=max_buffer)
    events: list[Event] = []
    for c in chunks:
        events += p.feed(c)
        assert p.buffered() <= p.max_buffer
    events += p.flush()
    # "internal" is what a parser reports when its own code raised: a bug.
    assert not [e for e in events if isinstance(e, ParseErrorEvent) and e.reason == "internal"]
    return events


def _split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({min(c, len(data)) for c in cuts})
    out, prev = [], 0
    for c in points:
        out.append(data[prev:c])
        prev = c
    out.append(data[prev:])
    return out


def _pieces(name: str) -> st.SearchStrategy[bytes]:
    return st.one_of(
        st.sampled_from(corpus.VALID[name] + corpus.NOISE[name]),
        st.binary(max_size=40),
    )


def test_corpus_covers_every_parser() -> None:
    assert set(corpus.VALID) == set(ALL) == set(corpus.NOISE)


@pytest.mark.parametrize("name", ALL)
@FAST
@given(data=st.data())
def test_any_split_gives_identical_events(name: str, data: st.DataObject) -> None:
    stream = b"".join(data.draw(st.lists(_pieces(name), min_size=1, max_size=12)))
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=30))
    whole = _run(name, [stream])
    assert _run(name, _split(stream, cuts)) == whole
    if len(stream) < 400:
        assert _run(name, [bytes([b]) for b in stream]) == whole


@pytest.mark.parametrize("name", ALL)
@FAST
@given(
    chunks=st.lists(
        st.one_of(
            st.binary(max_size=700),
            st.text(max_size=80).map(lambda t: t.encode("utf-8", "surrogatepass")),
        ),
        max_size=12,
    )
)
def test_random_garbage_never_raises_and_stays_bounded(name: str, chunks: list[bytes]) -> None:
    for event in _run(name, chunks, max_buffer=300):
        assert isinstance(event, Event)


@pytest.mark.parametrize("name", ALL)
@FAST
@given(data=st.data())
def test_valid_frame_surrounded_by_garbage_is_recovered(name: str, data: st.DataObject) -> None:
    frame_bytes = data.draw(st.sampled_from(corpus.VALID[name]))
    (expected,) = [e for e in _run(name, [frame_bytes]) if isinstance(e, Frame)]
    before = data.draw(st.binary(max_size=300))
    after = data.draw(st.binary(max_size=300))
    sep = b"\n" if name in corpus.LINE_PROTOCOLS else b""
    stream = before + sep + frame_bytes + sep + after
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=8))
    frames = [e for e in _run(name, _split(stream, cuts)) if isinstance(e, Frame)]
    assert expected in frames


@pytest.mark.parametrize("name", ALL)
def test_overlong_input_without_frames_never_grows_buffer(name: str) -> None:
    p = get_parser(name, max_buffer=600)
    for i in range(200):
        p.feed(bytes([(i * 37 + j) % 256 for j in range(97)]) + b"x" * 50)
        assert p.buffered() <= p.max_buffer
    p.flush()
    assert p.buffered() == 0


@pytest.mark.parametrize("name", ALL)
def test_utf8_errors_and_nul_bytes(name: str) -> None:
    events = _run(name, [b"\xc3\x28\xa0\xa1\x00\x00\xff\r\n\xe2\x82\n"])
    assert events and not any(isinstance(e, Frame) for e in events)
    assert {e.reason for e in events} <= {"bad_line", "garbage"}  # type: ignore[union-attr]
