"""Range calibration: Huber-IRLS fit, capture loaders, the CLI and the TOML writer."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from companion.calibrate import (
    CalibrationError,
    calibrate_files,
    fit_anchor,
    write_calibration,
)
from companion.cli import app
from shared.config import load_site, parse_site
from tests.conftest import SITE_EXAMPLE

TRUE_CAL = {"B": (0.97, 0.12), "A": (1.0, -0.25), "C": (1.02, 0.05), "D": (0.99, 0.30)}
MARKS = [(x, y) for x in (1.0, 8.0, 15.0, 24.0, 33.0, 42.0, 51.0, 60.0, 69.0) for y in (0.5, 2.0)]


def _raw(true: np.ndarray, aid: str, rng: np.random.Generator, nlos: float = 0.1) -> np.ndarray:
    scale, offset = TRUE_CAL[aid]
    raw = (true - offset) / scale + rng.normal(0.0, 0.05, true.size)
    bad = rng.uniform(size=true.size) < nlos
    raw[bad] += rng.uniform(0.5, 3.0, bad.sum())  # NLOS: too long
    return raw


def test_fit_recovers_known_scale_and_offset_despite_nlos() -> None:
    rng = np.random.default_rng(3)
    true = rng.uniform(1.0, 40.0, 600)
    for aid, (scale, offset) in TRUE_CAL.items():
        raw = _raw(true, aid, rng)
        f = fit_anchor(aid, raw, true)
        assert f.scale == pytest.approx(scale, abs=0.003)
        assert f.offset_m == pytest.approx(offset, abs=0.04)
        assert abs(f.after.median_m) < 0.02 and f.after.sigma_m < 0.08
        assert f.before.sigma_m > f.after.sigma_m or abs(f.before.median_m) > 0.1
        ols = np.polyfit(raw, true, 1)  # a plain line follows the NLOS tail
        assert abs(f.offset_m - offset) < abs(ols[1] - offset)


def test_offset_only_when_the_ranges_span_no_distance() -> None:
    true = np.full(50, 7.0)
    f = fit_anchor("B", true - 0.2 + np.linspace(-0.01, 0.01, 50), true)
    assert f.scale == 1.0 and f.offset_m == pytest.approx(0.2, abs=1e-6)
    with pytest.raises(CalibrationError, match="at least"):
        fit_anchor("B", [1.0, 2.0], [1.0, 2.0])


def _lec(ranges: dict[str, float]) -> str:
    parts = [f"DIST,{len(ranges)}"]
    for i, (dev, d) in enumerate(ranges.items()):
        parts.append(f"AN{i},{dev},0.00,0.00,0.00,{d:.2f}")
    return ",".join(parts)


def _site_copy(tmp: Path) -> Path:
    p = tmp / "site.toml"
    p.write_text(SITE_EXAMPLE.read_text())
    return p


def test_cli_marked_points_writes_the_toml_keeping_comments(tmp_path: Path) -> None:
    site_path = _site_copy(tmp_path)
    site = load_site(site_path)
    rng = np.random.default_rng(7)
    pts = []
    t = 1_718_000_000.0
    for i, (x, y) in enumerate(MARKS):
        lines = []
        for _ in range(30):
            t += 0.1
            rs = {}
            for a in site.anchors:
                true = math.sqrt((a.x - x) ** 2 + (a.y - y) ** 2 + (a.z - 0.3) ** 2)
                rs[a.id] = float(_raw(np.array([true]), a.id, rng, nlos=0.05)[0])
            lines.append(f"{t:.3f} {_lec(rs)}")
        (tmp_path / f"p{i}.log").write_text("\n".join(lines) + "\n")
        pts.append(f'[[point]]\nname = "P{i}"\nx_m = {x}\ny_m = {y}\ncapture = "p{i}.log"\n')
    (tmp_path / "points.toml").write_text("\n".join(pts))
    res = CliRunner().invoke(app, ["calibrate", "--site", str(site_path), "--points",
                                   str(tmp_path / "points.toml"), "--write"])
    assert res.exit_code == 0, res.output
    assert "before: median" in res.output and "wrote" in res.output
    new = site_path.read_text()
    old = SITE_EXAMPLE.read_text()
    # Every comment line of the original survives, in order.
    assert [ln for ln in old.splitlines() if ln.startswith("#")] == [
        ln for ln in new.splitlines() if ln.startswith("#")]
    cal = {a.id: (a.scale, a.offset_m) for a in parse_site(new).anchors}
    for aid, (scale, offset) in TRUE_CAL.items():
        assert cal[aid][0] == pytest.approx(scale, abs=0.005)
        assert cal[aid][1] == pytest.approx(offset, abs=0.06)


def test_reference_trajectory_mode(tmp_path: Path) -> None:
    site = load_site(SITE_EXAMPLE)
    rng = np.random.default_rng(11)
    t = np.arange(0.0, 140.0, 0.1)
    x = 0.5 * t
    y = 1.27 + 0.3 * np.sin(t / 10.0)
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    ref = np.column_stack([t, x, y, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t),
                           np.sin(yaw / 2), np.cos(yaw / 2)])
    (tmp_path / "ref.tum").write_text("\n".join(" ".join(f"{v:.6f}" for v in r) for r in ref))
    lines = []
    for k in range(t.size):
        rs = {}
        for a in site.anchors:
            true = math.sqrt((a.x - x[k]) ** 2 + (a.y - y[k]) ** 2 + (a.z - 0.3) ** 2)
            if true < 40.0:
                rs[a.id] = float(_raw(np.array([true]), a.id, rng, nlos=0.05)[0])
        lines.append(f"{1_718_000_000.0 + t[k]:.3f} {_lec(rs)}")
    (tmp_path / "drive.log").write_text("\n".join(lines) + "\n")
    fits, notes = calibrate_files(site, capture=tmp_path / "drive.log",
                                  reference=tmp_path / "ref.tum", time_offset_s=-1_718_000_000.0)
    assert not notes
    for f in fits:
        scale, offset = TRUE_CAL[f.anchor]
        assert f.scale == pytest.approx(scale, abs=0.005)
        assert f.offset_m == pytest.approx(offset, abs=0.06)


def test_ids_the_site_does_not_know_are_named(tmp_path: Path) -> None:
    site = load_site(SITE_EXAMPLE)
    (tmp_path / "p.log").write_text("\n".join(
        f"{1_718_000_000 + k * 0.1:.1f} {_lec({'1A2B': 5.0, 'C0DE': 9.0})}" for k in range(20)))
    (tmp_path / "pts.toml").write_text('[[point]]\nx_m = 1.0\ny_m = 1.0\ncapture = "p.log"\n')
    with pytest.raises(CalibrationError, match=r"reports \['1A2B', 'C0DE'\].*device_id"):
        calibrate_files(site, points=tmp_path / "pts.toml")
    (tmp_path / "bad.toml").write_text("[[point]]\nx_m = 1.0\ny_m = 1.0\n")
    with pytest.raises(CalibrationError, match="capture file or start_s"):
        calibrate_files(site, points=tmp_path / "bad.toml")


def test_writer_refuses_an_anchor_the_file_lacks(tmp_path: Path) -> None:
    from companion.calibrate import AnchorFit, ResidualStats

    r = ResidualStats(1, 0.0, 0.0, 0.0)
    with pytest.raises(CalibrationError, match="no \\[\\[anchors\\]\\] entry"):
        write_calibration(_site_copy(tmp_path), [AnchorFit("Z", 1.0, 0.0, 1, 1, r, r, 5.0)])


def test_plaza1_known_scale(datasets: Path) -> None:
    """Plaza1 (development): true ≈ 0.934 · raw + 0.02 on every beacon."""
    pytest.importorskip("scipy")
    from tools.evaluate.realdata import load_plaza

    rec = load_plaza(datasets / "plaza" / "Plaza1.mat")
    xy = rec.truth_at(rec.range_t)
    ids = np.array(rec.range_anchor)
    for aid, (ax, ay, _) in rec.anchors.items():
        m = ids == aid
        f = fit_anchor(aid, rec.range_m[m], np.hypot(xy[m, 0] - ax, xy[m, 1] - ay))
        assert f.scale == pytest.approx(0.934, abs=0.004)
        assert f.offset_m == pytest.approx(0.02, abs=0.12)
        assert f.after.rms_m < 0.6 < f.before.rms_m
