"""Per-anchor constant range offset, estimated online from the range's minimum at each pass.

Why. An anchor whose antenna delay was never calibrated reads every range a constant
``b`` long or short (a few decimetres is common). The landmark built from such a range
puts the robot ``b / cos`` off along the corridor near the anchor, and near abeam a short
range (``r_h < c``) clamps the along offset to zero over a span of metres.

How. Driving past an anchor along a straight corridor, the slant range follows

    r(s) = sqrt(k² (s − s0)² + h²) + b

with ``s`` the robot's jump-free along travel (``companion.core.rangeside``), ``s0`` the
(unknown) point abeam, ``k`` the pose's scale error against the truth (unknown, near 1),
``h`` the closest-approach distance, known from the surveyed anchor, the pose's across
coordinate (Cartographer holds it from the corridor walls) and the anchor's height above
the tag; and ``b`` the offset. The curve's minimum is ``h + b`` whatever ``k`` and
``s0`` are, so every pass that has samples well on both sides of its minimum yields one
estimate of ``b`` by a three-parameter Gauss–Newton fit. A pass whose fit is poor (an
NLOS episode, a spike, a turn) or implausible (``|k − 1|`` or ``|b|`` too large) is
dropped. The estimate is the mean of the accepted passes shrunk toward zero by a prior
worth ``prior_passes`` passes, so one pass cannot move a calibrated anchor far.

Pure: no clocks, no I/O; driven by ``add`` (one per new range).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from shared.records import BiasAnchor

_MIN_SAMPLES = 12
_GN_ITERATIONS = 12


@dataclass(frozen=True)
class PassFit:
    """One accepted pass of one anchor.

    Attributes:
        bias_m: The offset this pass implies (m).
        scale: The fitted scale ``k`` of the along travel.
        residual_m: RMS residual of the fit (m).
        samples: Samples in the fit.
    """

    bias_m: float
    scale: float
    residual_m: float
    samples: int


@dataclass
class _AnchorState:
    samples: deque[tuple[float, float, float]] = field(
        default_factory=lambda: deque(maxlen=400)
    )
    # The sample with the smallest range excess over ``h`` (kept up to date as samples come
    # and go, so a new range costs O(1) instead of a scan of the pass).
    lowest: tuple[float, float, float] | None = None
    direction: int = 0
    turn_from: float = math.nan  # along coordinate of the extreme before a reversal
    fits: list[float] = field(default_factory=list)
    rejected: int = 0


class RangeBias:
    """Per-anchor range offsets from pass minima (see the module docstring)."""

    def __init__(
        self,
        window_m: float = 4.0,
        min_side_m: float = 1.5,
        max_bias_m: float = 1.0,
        max_scale_error: float = 0.3,
        max_residual_m: float = 0.12,
        prior_passes: float = 1.0,
        reverse_m: float = 0.3,
    ) -> None:
        """Create the estimator.

        Args:
            window_m: Samples farther than this along the travel from the pass's minimum
                are not fitted (m): far from abeam the curve says little about ``b``.
            min_side_m: A pass is fitted only with samples at least this far on both
                sides of its minimum (m).
            max_bias_m: A pass implying a larger ``|b|`` is dropped (m).
            max_scale_error: A pass whose fitted ``|k − 1|`` is larger is dropped.
            max_residual_m: A pass whose RMS residual is larger is dropped (m).
            prior_passes: Weight of the zero prior, in passes.
            reverse_m: Travel back past the extreme that counts as a reversal (m); a
                reversal ends the pass (the curve is no longer one hyperbola).
        """
        if not (window_m > min_side_m > 0.0 and max_bias_m > 0.0 and prior_passes >= 0.0):
            raise ValueError("RangeBias: need window_m > min_side_m > 0, max_bias_m > 0, "
                             "prior_passes >= 0")
        self._window = window_m
        self._min_side = min_side_m
        self._max_bias = max_bias_m
        self._max_k = max_scale_error
        self._max_res = max_residual_m
        self._prior = prior_passes
        self._reverse = reverse_m
        self._anchors: dict[str, _AnchorState] = {}

    def bias(self, anchor: str) -> float:
        """The current offset estimate of ``anchor`` (m; 0 before any accepted pass)."""
        st = self._anchors.get(anchor)
        if st is None or not st.fits:
            return 0.0
        return sum(st.fits) / (len(st.fits) + self._prior)

    def passes(self, anchor: str) -> tuple[int, int]:
        """Accepted and dropped passes of ``anchor``."""
        st = self._anchors.get(anchor)
        return (0, 0) if st is None else (len(st.fits), st.rejected)

    def state(self, max_fits: int = 1024) -> tuple[BiasAnchor, ...]:
        """Each anchor's accepted passes (the newest ``max_fits``) and dropped count.

        The pass being collected is not kept: a resumed estimator starts a new one.
        """
        return tuple(BiasAnchor(a, tuple(st.fits[-max_fits:]), st.rejected)
                     for a, st in self._anchors.items())

    def restore(self, state: tuple[BiasAnchor, ...]) -> None:
        """Replace the accepted passes with ``state``'s (``bias`` then says what it said)."""
        self._anchors = {b.anchor: _AnchorState(fits=list(b.fits), rejected=b.rejected)
                         for b in state}

    def add(self, anchor: str, along_m: float, range_m: float, closest_m: float) -> PassFit | None:
        """One new slant range of ``anchor``.

        Args:
            anchor: Anchor id.
            along_m: The robot's jump-free along travel now (m).
            range_m: The slant range as the fusion uses it (m), before this correction.
            closest_m: The closest-approach distance ``h`` at the current across
                position: ``sqrt(c² + dz²)`` (m).

        Returns:
            The pass fit when this sample completed an accepted pass, else None.
        """
        if not (math.isfinite(along_m) and math.isfinite(range_m) and math.isfinite(closest_m)):
            return None
        st = self._anchors.setdefault(anchor, _AnchorState())
        if st.samples:
            last = st.samples[-1][0]
            step = along_m - last
            if st.direction == 0 and abs(step) > 0.0:
                st.direction = 1 if step > 0 else -1
                st.turn_from = along_m
            elif st.direction != 0:
                if (along_m - st.turn_from) * st.direction >= 0.0:
                    st.turn_from = along_m
                elif abs(along_m - st.turn_from) > self._reverse:
                    # The robot turned round: what was collected is not one pass.
                    _clear(st)
                    st.direction = -st.direction
                    st.turn_from = along_m
        if len(st.samples) == st.samples.maxlen:
            _drop_oldest(st)
        sample = (along_m, range_m, closest_m)
        st.samples.append(sample)
        if st.lowest is None or range_m - closest_m < st.lowest[1] - st.lowest[2]:
            st.lowest = sample
        # Drop samples that fell behind the window of the current pass.
        while st.samples and abs(st.samples[0][0] - along_m) > 2.0 * self._window:
            _drop_oldest(st)
        return self._try_fit(st)

    def _try_fit(self, st: _AnchorState) -> PassFit | None:
        pts = st.samples
        if len(pts) < _MIN_SAMPLES:
            return None
        assert st.lowest is not None  # set by every append
        s_min = st.lowest[0]
        s_now = pts[-1][0]
        if abs(s_now - s_min) < self._min_side:
            return None  # not yet far enough past the minimum
        s_first = pts[0][0]
        if abs(s_min - s_first) < self._min_side:
            return None  # the pass started at its minimum: no approach seen
        sel = [p for p in pts if abs(p[0] - s_min) <= self._window]
        _clear(st)  # this pass is used up, whatever the fit says
        fit = _fit_pass(sel, s_min)
        if fit is None or fit.residual_m > self._max_res or abs(fit.scale - 1.0) > self._max_k \
                or abs(fit.bias_m) > self._max_bias:
            st.rejected += 1
            return None
        st.fits.append(fit.bias_m)
        return fit


def _clear(st: _AnchorState) -> None:
    st.samples.clear()
    st.lowest = None


def _drop_oldest(st: _AnchorState) -> None:
    gone = st.samples.popleft()
    if gone is st.lowest:
        st.lowest = min(st.samples, key=lambda p: p[1] - p[2]) if st.samples else None


def _fit_pass(pts: list[tuple[float, float, float]], s_min: float) -> PassFit | None:
    """Gauss–Newton fit of ``r = sqrt(k²(s − s0)² + h²) + b`` over one pass."""
    if len(pts) < _MIN_SAMPLES:
        return None
    a = np.asarray(pts, dtype=float)
    s, r, h = a[:, 0], a[:, 1], a[:, 2]
    h2 = h * h
    k, s0 = 1.0, s_min
    b = float(np.min(r - h))
    for _ in range(_GN_ITERATIONS):
        d = s - s0
        q = np.sqrt(k * k * d * d + h2)
        res = r - (q + b)
        jac = np.column_stack([k * d * d / q, -k * k * d / q, np.ones_like(d)])
        step, *_ = np.linalg.lstsq(jac, res, rcond=None)
        k += float(step[0])
        s0 += float(step[1])
        b += float(step[2])
        if not (math.isfinite(k) and math.isfinite(s0) and math.isfinite(b)) or k <= 0.0:
            return None
        if float(np.max(np.abs(step))) < 1e-6:
            break
    q = np.sqrt(k * k * (s - s0) ** 2 + h2)
    rms = float(np.sqrt(np.mean((r - q - b) ** 2)))
    # The minimum must lie inside the samples, else b and k trade off freely.
    if not (float(s.min()) < s0 < float(s.max())):
        return None
    return PassFit(b, k, rms, len(pts))
