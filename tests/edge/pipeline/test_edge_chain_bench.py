"""The edge_chain benchmark's building blocks work, and the wire-size targets hold."""

from __future__ import annotations

from shared.records import encode
from tools.bench import edge_chain


def test_small_chain_run_and_record_size_targets() -> None:
    site = edge_chain.bench_site()
    reads = edge_chain._reads(edge_chain.make_capture(site, 60))
    seconds, ranges, last = edge_chain.run_chain(site, reads)
    assert ranges == 240 and last is not None and seconds > 0
    assert len(last.ranges) == 4
    size = len(encode(last))
    assert size <= 96
    assert edge_chain._json_bytes(last) >= 3 * size
