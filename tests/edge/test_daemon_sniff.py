import asyncio
import io
from pathlib import Path

from edge.pipeline import RangePipeline
from edge.sniff import sniff_async
from edge.sources import create_source
from shared.config import parse_site
from tools.virtual_tag import DEFAULT_ANCHORS, format_lec, site_toml


def test_sniff_prints_raw_and_processed(tmp_path: Path) -> None:
    cap = tmp_path / "cap.log"
    line = format_lec([(a, 3.0 + i) for i, a in enumerate(DEFAULT_ANCHORS)])
    cap.write_bytes(line * 3 + b"garbage\r\n")
    out = io.StringIO()
    pipeline = RangePipeline(parse_site(site_toml()))
    n = asyncio.run(sniff_async(create_source(f"replay://{cap}?speed=0"), pipeline, out=out))
    text = out.getvalue()
    assert n == 3
    assert "022E 3.000 m  9280 4.000 m" in text
    assert "seq 2  B: raw 3.000" in text
    assert "!  bad_line" in text
    assert text.rstrip().endswith("-- end of source")
