"""A few-seconds soak in the suite: ``tools/soak.py`` (its CLI) at 10× nominal rate."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("zenoh")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def test_short_soak_at_10x_has_no_gaps_or_drops(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.soak import main

    code = main(["--seconds", "4", "--rate-x", "10", "--sample-s", "0.5"])
    out = capsys.readouterr().out
    fig = json.loads(out.strip().splitlines()[-1])  # the last line is the JSON object
    with capsys.disabled():
        print("SOAK " + json.dumps(fig, sort_keys=True))
    assert code == 0
    for key in ("seq_gaps", "queue_drops", "rss_growth_edge_mb", "rss_growth_companion_mb",
                "cpu_edge_percent", "cpu_companion_percent", "seconds"):
        assert key in fig
    assert fig["exit_codes"] == [0, 0]
    assert fig["records_per_s"] > 80, fig  # 100 lines/s from the tag
    assert abs(fig["records"] - fig["tag_lines"]) <= 2
    assert fig["seq_gaps"] == 0 and fig["seq_gaps_observer"] == 0
    assert fig["queue_drops"] == 0 and fig["frames_lost_pty_to_edge"] == 0
    assert fig["edge_parse_errors"] == 0 and fig["companion_decode_errors"] == 0
    assert fig["companion_cycle_errors"] == 0
    assert fig["landmark_nonempty_share"] > 0.9
    assert 0 < fig["cpu_edge_percent"] < 100 and 0 < fig["cpu_companion_percent"] < 100
    assert fig["rss_growth_edge_mb"] < 5 and fig["rss_growth_companion_mb"] < 5


def test_soak_cli_refuses_bad_options() -> None:
    from tools.soak import main

    with pytest.raises(SystemExit) as exc:
        main(["--seconds", "0"])
    assert exc.value.code == 2
