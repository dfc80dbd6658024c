"""``companion.recording.bagsafe``: a recording cut at any byte is rebuilt into a readable bag."""

from __future__ import annotations

import random
import shutil
import time
from pathlib import Path

import pytest

pytest.importorskip("rosbags")

from companion.recording.bagsafe import BagRecoveryError, complete_prefix, recover_bag
from companion.recording.record import BagRecorder, iter_bag
from companion.ros.messages import get_codec

CODEC = get_codec("jazzy")


def _record(tmp: Path, n: int) -> Path:
    rec = BagRecorder(tmp / "src.mcap", CODEC, flush_s=3600)  # flushes only by hand here
    t0 = time.time_ns()
    for i in range(n):
        rec._write("/uwbcarto/status", t0 + i * 1_000_000, CODEC.encode_string(f"msg {i}"))
        if i % 10 == 9:
            rec._flusher.flush()  # a chunk every 10 messages, as the timer would
    mcap = rec.path / "src.mcap"
    cut = mcap.read_bytes()  # the file as a kill would leave it: no footer, no metadata
    rec.close()
    out = tmp / "killed.bin"
    out.write_bytes(cut)
    return out


def test_a_bag_cut_at_any_byte_is_recovered_readable(tmp_path: Path) -> None:
    killed = _record(tmp_path, 95).read_bytes()
    rng = random.Random(7)
    cuts = sorted({*(rng.randrange(0, len(killed) + 1) for _ in range(25)), 0, 5, len(killed)})
    last = -1
    for k, cut in enumerate(cuts):
        bag = tmp_path / f"b{k}"
        bag.mkdir()
        (bag / f"b{k}.mcap").write_bytes(killed[:cut])
        rep = recover_bag(bag)
        assert rep.recovered and (bag / "metadata.yaml").is_file()
        texts = [CODEC.decode_string(raw) for _t, _ts, raw in iter_bag(bag, CODEC)]
        assert texts == [f"msg {i}" for i in range(len(texts))], "a gap-free prefix"
        assert rep.messages == len(texts) >= last, "more bytes never give fewer messages"
        assert rep.kept_bytes + rep.torn_bytes == cut
        last = len(texts)
    assert last == 90  # the 5 unflushed messages are what a kill loses


def test_complete_bag_is_left_alone_and_garbage_is_refused(tmp_path: Path) -> None:
    with BagRecorder(tmp_path / "ok.mcap", CODEC) as rec:
        rec._write("/uwbcarto/status", 1, CODEC.encode_string("x"))
    rep = recover_bag(tmp_path / "ok.mcap")
    assert not rep.recovered and rep.messages == 1
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "bad.mcap").write_bytes(b"not an mcap at all")
    with pytest.raises(BagRecoveryError, match="not an MCAP"):
        recover_bag(bad)
    with pytest.raises(BagRecoveryError, match="no recording"):
        recover_bag(tmp_path / "missing")
    with pytest.raises(BagRecoveryError):
        complete_prefix(b"\x89MCAP0\r\n")
    shutil.rmtree(bad)
