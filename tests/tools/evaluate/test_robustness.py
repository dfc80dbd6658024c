"""The robustness table's worlds and its markdown."""

from __future__ import annotations

import pytest

from tools.evaluate.robustness import ROWS, table, worlds
from tools.sim.scenario import PERTURBATIONS, REALISTIC


def test_every_perturbation_alone_at_realistic_and_twice_then_all() -> None:
    ws = worlds()
    assert ws[0] == ("site (no perturbation)", {})
    assert ws[-1] == ("all realistic", {"realistic": True})
    alone = ws[1:-1]
    assert len(alone) == 2 * len(PERTURBATIONS)
    for i, key in enumerate(PERTURBATIONS):
        (_, once), (_, twice) = alone[2 * i], alone[2 * i + 1]
        assert once == {key: REALISTIC[key]}
        assert twice == {key: 2 * REALISTIC[key]}
        assert type(twice[key]) is type(REALISTIC[key])  # people stay a count


def test_only_and_unknown_keys() -> None:
    assert [w for _, w in worlds(["bend_deg"])] == [
        {}, {"bend_deg": REALISTIC["bend_deg"]}, {"bend_deg": 2 * REALISTIC["bend_deg"]}]
    with pytest.raises(SystemExit, match="unknown"):
        worlds(["bend"])


def test_table_flags_a_row_worse_than_baseline() -> None:
    names = [r[0] for r in ROWS]
    doc = {"baseline_mean_error_m": 2.0, "variants": {
        n: {"mean_error_m": 1.0, "worse_seeds": [3] if n == "uwb" else []} for n in names}}
    text = table([("w", doc)])
    row = text.splitlines()[-1]
    assert row.startswith("| w | 2.00 | 1.000 (-50 %) ! |")
    assert row.count("!") == 1
