"""Per-anchor range calibration (true = scale · raw + offset): robust fit, report, TOML update.

Two ways to get (raw range, true range) pairs, both from a real tag capture (the device's
own lines or bytes, read with ``edge.capture`` and the site's protocol parser):

* **marked points** (``--points POINTS.toml``): the tag stood still on surveyed marks;
  each ``[[point]]`` gives the mark (``x_m``, ``y_m``, optional ``z_m`` = tag height,
  default ``robot.tag_height_m``) and either its own capture file (``capture``, relative
  to the points file) or a time window (``start_s``, ``end_s``, seconds from the first
  stamp) in the common ``--capture``;
* **a drive with a reference trajectory** (``--reference REF.tum``): the capture's
  stamped ranges against a TUM trajectory of the tracking frame in the site frame
  (``t x y z qx qy qz qw``, same clock as the capture's host stamps plus
  ``--time-offset``), with the tag lever arm ``robot.tag_offset_m`` applied.

The fit (``fit_anchor``) is iteratively reweighted least squares with Huber weights
(``k = 1.345`` robust σ, σ re-estimated each pass from the MAD) on
``true = scale · raw + offset``: NLOS ranges are too long and spikes far off, and a
plain least-squares line would follow them. ``write_calibration`` puts the values into
the site TOML with ``tomlkit``, keeping its comments and layout. The core is pure (no
file I/O) except the two loaders and the writer at the bottom.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import msgspec
import numpy as np

from companion.errors import CompanionError
from shared.config import AnchorConfig, SiteConfig

HUBER_K: Final = 1.345
"""Huber threshold in robust σ (95 % efficiency on Gaussian residuals)."""
MIN_SAMPLES: Final = 10
_MIN_SIGMA: Final = 0.005


class CalibrationError(CompanionError):
    """Calibration input is missing, malformed or not enough to fit."""


@dataclass(frozen=True)
class ResidualStats:
    """Residuals ``true − (scale · raw + offset)`` of one anchor under one calibration.

    Attributes:
        n: Samples.
        median_m: Median residual (m): the bias left.
        sigma_m: Robust σ (1.4826 · MAD, m).
        rms_m: Root mean square (m), outliers included.
    """

    n: int
    median_m: float
    sigma_m: float
    rms_m: float


@dataclass(frozen=True)
class AnchorFit:
    """The fitted calibration of one anchor and its residuals before and after.

    Attributes:
        anchor: Site anchor id.
        scale: Fitted scale.
        offset_m: Fitted offset (m).
        n: Samples used.
        inliers: Samples with Huber weight 1 at the end.
        before: Residuals with the site's current calibration.
        after: Residuals with the fitted one.
        span_m: Range of raw ranges covered (max − min, m): a scale is only as good as it.
    """

    anchor: str
    scale: float
    offset_m: float
    n: int
    inliers: int
    before: ResidualStats
    after: ResidualStats
    span_m: float


def residual_stats(raw: np.ndarray, true: np.ndarray, scale: float, offset: float) -> (
    ResidualStats
):
    """Residual figures of ``true − (scale · raw + offset)``."""
    r = true - (scale * raw + offset)
    if r.size == 0:
        return ResidualStats(0, math.nan, math.nan, math.nan)
    med = float(np.median(r))
    return ResidualStats(int(r.size), med, float(1.4826 * np.median(np.abs(r - med))),
                         float(np.sqrt(np.mean(r * r))))


def fit_anchor(
    anchor: str,
    raw: Sequence[float] | np.ndarray,
    true: Sequence[float] | np.ndarray,
    *,
    current: tuple[float, float] = (1.0, 0.0),
    fit_scale: bool | None = None,
    iterations: int = 50,
) -> AnchorFit:
    """Huber-IRLS fit of ``true = scale · raw + offset`` for one anchor.

    Args:
        anchor: The anchor's site id (for messages).
        raw: Raw device ranges (m).
        true: True slant ranges at the same instants (m).
        current: The site's (scale, offset), for the "before" residuals.
        fit_scale: Fit the scale too; None = only when the raw ranges span at least 2 m
            (with all samples at one distance a scale is not identifiable: offset only).
        iterations: IRLS passes at most.

    Raises:
        CalibrationError: fewer than ``MIN_SAMPLES`` finite positive samples.
    """
    r = np.asarray(raw, dtype=float)
    t = np.asarray(true, dtype=float)
    ok = np.isfinite(r) & np.isfinite(t) & (r > 0.0)
    r, t = r[ok], t[ok]
    if r.size < MIN_SAMPLES:
        raise CalibrationError(
            f"anchor {anchor}: {r.size} usable ranges, need at least {MIN_SAMPLES}"
        )
    span = float(r.max() - r.min())
    if fit_scale is None:
        fit_scale = span >= 2.0
    # Offset only: true − raw = offset (scale held at 1).
    A = np.column_stack([r, np.ones_like(r)]) if fit_scale else np.ones((r.size, 1))
    y = t if fit_scale else t - r
    w = np.ones_like(r)
    coef = np.zeros(A.shape[1])
    for _ in range(iterations):
        sw = np.sqrt(w)
        new = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)[0]
        res = y - A @ new
        sigma = max(1.4826 * float(np.median(np.abs(res - np.median(res)))), _MIN_SIGMA)
        u = np.abs(res) / (HUBER_K * sigma)
        w = np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1e-12))
        done = np.allclose(new, coef, rtol=0.0, atol=1e-7)
        coef = new
        if done:
            break
    scale, offset = (float(coef[0]), float(coef[1])) if fit_scale else (1.0, float(coef[0]))
    if not scale > 0.0:
        raise CalibrationError(f"anchor {anchor}: fitted scale {scale:.4f} is not positive")
    return AnchorFit(
        anchor=anchor, scale=scale, offset_m=offset, n=int(r.size), inliers=int((w >= 1.0).sum()),
        before=residual_stats(r, t, *current), after=residual_stats(r, t, scale, offset),
        span_m=span,
    )


def fit_site(
    site: SiteConfig, pairs: Mapping[str, tuple[np.ndarray, np.ndarray]],
    fit_scale: bool | None = None,
) -> list[AnchorFit]:
    """Fit every anchor that has pairs; anchors without data are left out (and named).

    Raises:
        CalibrationError: an id that is no site anchor, or no anchor with enough data.
    """
    fits = []
    for aid, (raw, true) in pairs.items():
        a = site.anchor(aid)
        if a is None:
            raise CalibrationError(f"ranges from {aid!r}, which is no anchor of the site")
        fits.append(fit_anchor(a.id, raw, true, current=(a.scale, a.offset_m),
                               fit_scale=fit_scale))
    if not fits:
        raise CalibrationError("no ranges from any site anchor in the capture")
    return fits


def report(fits: Iterable[AnchorFit]) -> list[str]:
    """One line per anchor: the fit and the residuals before and after."""
    lines = [f"{'anchor':8s} {'n':>6s} {'scale':>8s} {'offset':>8s}   "
             "before: median  sigma    rms   after: median  sigma    rms   (m)"]
    for f in fits:
        b, a = f.before, f.after
        lines.append(
            f"{f.anchor:8s} {f.n:6d} {f.scale:8.4f} {f.offset_m:+8.3f}   "
            f"{b.median_m:+13.3f} {b.sigma_m:6.3f} {b.rms_m:6.3f}   "
            f"{a.median_m:+13.3f} {a.sigma_m:6.3f} {a.rms_m:6.3f}"
            + ("" if f.span_m >= 2.0 else f"   (ranges span {f.span_m:.1f} m: offset only)")
        )
    return lines


# ------------------------------------------------------------------ pairs from geometry
def true_slant(anchor: AnchorConfig, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Slant ranges from tag positions (site frame, z = tag height) to an anchor."""
    out: np.ndarray = np.sqrt((anchor.x - x) ** 2 + (anchor.y - y) ** 2 + (anchor.z - z) ** 2)
    return out


class Point(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One marked, measured point of a points file.

    Attributes:
        x_m: Site-frame x of the mark (where the tag's antenna stood).
        y_m: Site-frame y of the mark.
        z_m: Tag height there; None = ``robot.tag_height_m``.
        capture: A capture file of this point (relative to the points file).
        start_s: Window start in the common capture (s from its first stamp).
        end_s: Window end (s).
        name: A label for messages.
    """

    x_m: float
    y_m: float
    z_m: float | None = None
    capture: str | None = None
    start_s: float | None = None
    end_s: float | None = None
    name: str = ""


class PointsFile(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A points file: ``[[point]]`` tables."""

    point: list[Point]


def pairs_at_points(
    site: SiteConfig, points: Sequence[Point],
    ranges: Sequence[Sequence[tuple[float, str, float]]],
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(raw, true) per site anchor from the ranges taken at each point.

    Args:
        site: The site (anchors, tag height).
        points: The marks.
        ranges: For each point, its ``(t_s, device id, raw range)`` samples.
    """
    raw: dict[str, list[float]] = {}
    true: dict[str, list[float]] = {}
    for p, rs in zip(points, ranges, strict=True):
        z = site.robot.tag_height_m if p.z_m is None else p.z_m
        for _, dev, r in rs:
            a = site.anchor(dev)
            if a is None:
                continue
            raw.setdefault(a.id, []).append(r)
            true.setdefault(a.id, []).append(float(true_slant(
                a, np.array([p.x_m]), np.array([p.y_m]), np.array([z]))[0]))
    return {k: (np.array(raw[k]), np.array(true[k])) for k in raw}


def pairs_along_reference(
    site: SiteConfig, ranges: Sequence[tuple[float, str, float]], ref: np.ndarray,
    max_gap_s: float = 0.5,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(raw, true) per site anchor from stamped ranges and a reference trajectory.

    Args:
        site: The site (anchors, tag height and lever arm).
        ranges: ``(t_s, device id, raw range)`` samples.
        ref: TUM rows ``t x y z qx qy qz qw`` (tracking frame in the site frame).
        max_gap_s: Ranges farther than this from a reference sample are dropped.
    """
    if ref.shape[0] < 2:
        raise CalibrationError("the reference trajectory has fewer than two poses")
    tr = ref[:, 0]
    yaw = np.unwrap(2.0 * np.arctan2(ref[:, 6], ref[:, 7]))
    ox, oy, _ = site.robot.tag_offset_m
    raw: dict[str, list[float]] = {}
    true: dict[str, list[float]] = {}
    ts = np.array([r[0] for r in ranges])
    idx = np.clip(np.searchsorted(tr, ts), 1, tr.size - 1)
    gap = np.minimum(np.abs(tr[idx] - ts), np.abs(tr[idx - 1] - ts))
    inside = (ts >= tr[0]) & (ts <= tr[-1]) & (gap <= max_gap_s)
    x = np.interp(ts, tr, ref[:, 1])
    y = np.interp(ts, tr, ref[:, 2])
    th = np.interp(ts, tr, yaw)
    tx = x + np.cos(th) * ox - np.sin(th) * oy
    ty = y + np.sin(th) * ox + np.cos(th) * oy
    for k, (_, dev, r) in enumerate(ranges):
        if not inside[k]:
            continue
        a = site.anchor(dev)
        if a is None:
            continue
        raw.setdefault(a.id, []).append(r)
        true.setdefault(a.id, []).append(float(true_slant(
            a, tx[k : k + 1], ty[k : k + 1], np.array([site.robot.tag_height_m]))[0]))
    return {k: (np.array(raw[k]), np.array(true[k])) for k in raw}


# ------------------------------------------------------------------ I/O shells
def read_capture_ranges(
    path: Path, protocol: str, rate_hz: float = 10.0
) -> list[tuple[float, str, float]]:
    """``(t_s, device id, raw range)`` of every parsed range of a tag capture file.

    ``t_s`` is the host stamp in seconds (UNIX time when the capture has stamps, else
    paced at ``rate_hz`` from 0); ranges the device did not report are skipped.

    Raises:
        CalibrationError: the file cannot be read or holds no range.
    """
    from edge.capture import iter_capture, stamp_events
    from edge.errors import EdgeError
    from edge.protocols import get_parser
    from edge.protocols.base import Frame

    try:
        events = stamp_events(iter_capture(path), get_parser(protocol), rate_hz)
        out: list[tuple[float, str, float]] = []
        for stamp_ns, ev in events:
            if not isinstance(ev, Frame):
                continue
            for m in ev.ranges:
                if math.isfinite(m.range_m):
                    out.append((stamp_ns * 1e-9, m.anchor, float(m.range_m)))
    except (OSError, EdgeError) as err:
        raise CalibrationError(f"{path}: {err}") from err
    if not out:
        raise CalibrationError(f"{path}: no ranges parsed (protocol {protocol!r})")
    return out


def load_points(path: Path) -> PointsFile:
    """Read a points file.

    Raises:
        CalibrationError: unreadable, not TOML, an unknown field, or a point with neither
            ``capture`` nor a ``start_s``/``end_s`` window.
    """
    try:
        pf = msgspec.toml.decode(path.read_bytes(), type=PointsFile)
    except OSError as err:
        raise CalibrationError(f"{path}: cannot read: {err.strerror}") from err
    except (msgspec.ValidationError, msgspec.DecodeError) as err:
        raise CalibrationError(f"{path}: {err}") from err
    for i, p in enumerate(pf.point):
        if p.capture is None and (p.start_s is None or p.end_s is None):
            raise CalibrationError(
                f"{path}: point[{i}] needs a capture file or start_s and end_s"
            )
        if p.start_s is not None and p.end_s is not None and not p.start_s < p.end_s:
            raise CalibrationError(f"{path}: point[{i}]: start_s must be < end_s")
    return pf


def write_calibration(site_path: Path, fits: Iterable[AnchorFit], digits: int = 4) -> str:
    """Write the fitted ``scale``/``offset_m`` into the site TOML, keeping its layout.

    Only the ``[[anchors]]`` entries of fitted anchors change (their two keys set or
    added); comments, order and every other table stay byte for byte. The file is
    replaced atomically and checked to decode as a site first.

    Returns:
        The new text.

    Raises:
        CalibrationError: unreadable file, or an anchor the file does not list.
    """
    import tomlkit

    from shared.config import parse_site
    from shared.errors import ConfigError

    try:
        text = site_path.read_text(encoding="utf-8")
    except OSError as err:
        raise CalibrationError(f"{site_path}: cannot read: {err.strerror}") from err
    doc = tomlkit.parse(text)
    tables = {str(t.get("id")): t for t in doc.get("anchors", [])}
    for f in fits:
        t = tables.get(f.anchor)
        if t is None:
            raise CalibrationError(f"{site_path}: no [[anchors]] entry with id {f.anchor!r}")
        t["scale"] = round(f.scale, digits + 2)
        t["offset_m"] = round(f.offset_m, digits)
    new = tomlkit.dumps(doc)
    try:
        parse_site(new, str(site_path))
    except ConfigError as err:
        raise CalibrationError(f"the calibrated site would not validate: {err}") from err
    tmp = site_path.with_name(site_path.name + ".tmp")
    try:
        tmp.write_text(new, encoding="utf-8")
        tmp.replace(site_path)
    except OSError as err:
        raise CalibrationError(f"{site_path}: cannot write: {err.strerror}") from err
    return new


def read_tum(path: Path) -> np.ndarray:
    """TUM rows ``t x y z qx qy qz qw`` (``#`` comments allowed).

    Raises:
        CalibrationError: unreadable, or a row without 8 numbers.
    """
    rows: list[list[float]] = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as err:
        raise CalibrationError(f"{path}: cannot read: {err.strerror}") from err
    for i, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            vals = [float(v) for v in s.split()]
        except ValueError as err:
            raise CalibrationError(f"{path}:{i}: not a TUM row: {err}") from err
        if len(vals) != 8:
            raise CalibrationError(f"{path}:{i}: a TUM row has 8 numbers, got {len(vals)}")
        rows.append(vals)
    ref = np.array(rows).reshape(-1, 8)
    if ref.shape[0] and np.any(np.diff(ref[:, 0]) <= 0):
        raise CalibrationError(f"{path}: timestamps must increase")
    return ref


def calibrate_files(
    site: SiteConfig,
    *,
    points: Path | None = None,
    capture: Path | None = None,
    reference: Path | None = None,
    protocol: str = "dwm1001-lec",
    time_offset_s: float = 0.0,
    fit_scale: bool | None = None,
) -> tuple[list[AnchorFit], list[str]]:
    """The whole fit from files: marked points, or a capture along a reference trajectory.

    Returns:
        The fits, and notes for the user (ids in the capture that match no anchor).

    Raises:
        CalibrationError: a missing or malformed input, too few ranges, or a capture
            whose ids match no anchor (naming the ids the tag reports and the site expects).
    """
    if (points is None) == (reference is None):
        raise CalibrationError("give either --points POINTS.toml or --reference REF.tum")
    if points is not None:
        pf = load_points(points)
        common = read_capture_ranges(capture, protocol) if capture is not None else None
        per_point: list[list[tuple[float, str, float]]] = []
        for i, p in enumerate(pf.point):
            if p.capture is not None:
                rs = read_capture_ranges(points.parent / p.capture, protocol)
                t0 = rs[0][0]
            elif common is None:
                raise CalibrationError(f"point[{i}] uses a time window: give --capture")
            else:
                rs, t0 = common, common[0][0]
            if p.start_s is not None and p.end_s is not None:
                lo, hi = t0 + p.start_s, t0 + p.end_s
                rs = [r for r in rs if lo <= r[0] <= hi]
            if not rs:
                raise CalibrationError(f"point[{i}] {p.name}: no ranges in its capture/window")
            per_point.append(rs)
        seen = {a for rs_ in per_point for _, a, _ in rs_}
        pairs = pairs_at_points(site, pf.point, per_point)
    else:
        assert reference is not None
        if capture is None:
            raise CalibrationError("--reference needs --capture (the drive's tag capture)")
        rs = [(t + time_offset_s, a, r) for t, a, r in read_capture_ranges(capture, protocol)]
        seen = {a for _, a, _ in rs}
        pairs = pairs_along_reference(site, rs, read_tum(reference))
    unknown = sorted(a for a in seen if site.anchor(a) is None)
    expected = sorted(a.device_id or a.id for a in site.anchors)
    if not pairs:
        raise CalibrationError(
            f"no range matches a site anchor: the tag reports {sorted(seen)}, the site "
            f"expects {expected} (set device_id in [[anchors]] to the id the tag prints)"
        )
    notes = []
    if unknown:
        notes.append(f"ids the tag reports that match no anchor (ignored): {unknown}; the "
                     f"site expects {expected}")
    return fit_site(site, pairs, fit_scale=fit_scale), notes
