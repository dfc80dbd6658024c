"""The inline Kalman algebra matches filterpy's own predict/update."""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_discrete_white_noise
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.pipeline.kalman import RangeRateKalman


@given(dt=st.floats(0.0, 5.0), var=st.floats(0.01, 10.0))
def test_q_scaling_matches_filterpy(dt: float, var: float) -> None:
    kf = RangeRateKalman(0.1, float(np.sqrt(var)), 1.5)
    np.testing.assert_allclose(
        kf.q(dt), Q_discrete_white_noise(dim=2, dt=dt, var=var), rtol=1e-9, atol=1e-15
    )


def test_new_filter_is_a_filterpy_kalmanfilter_with_the_model() -> None:
    kf = RangeRateKalman(0.2, 1.0, 1.5).new_filter(7.0)
    assert kf.x[0, 0] == 7.0 and kf.x[1, 0] == 0.0
    np.testing.assert_allclose(kf.H, [[1.0, 0.0]])
    np.testing.assert_allclose(kf.R, [[0.04]])
    np.testing.assert_allclose(kf.P, [[0.04, 0.0], [0.0, 2.25]])


@settings(max_examples=40, deadline=None)
@given(
    steps=st.lists(
        st.tuples(st.floats(0.0, 1.0), st.floats(-3.0, 3.0)), min_size=1, max_size=40
    ),
    sigma=st.floats(0.02, 0.5),
    accel=st.floats(0.1, 5.0),
)
def test_inline_matches_filterpy_predict_update(
    steps: list[tuple[float, float]], sigma: float, accel: float
) -> None:
    fast = RangeRateKalman(sigma, accel, 1.5)
    ref = RangeRateKalman(sigma, accel, 1.5, use_filterpy=True)
    fast.reset(5.0)
    ref.reset(5.0)
    z = 5.0
    for dt, dz in steps:
        z += dz
        fast.predict(dt)
        ref.predict(dt)
        y1, s1 = fast.innovation(z)
        y2, s2 = ref.innovation(z)
        assert abs(y1 - y2) < 1e-9 and abs(s1 - s2) < 1e-9 * max(1.0, s2)
        fast.update(z, y1, s1)
        ref.update(z, y2, s2)
        for a, b in ((fast.r, ref.r), (fast.v, ref.v), (fast.p00, ref.p00),
                     (fast.p01, ref.p01), (fast.p11, ref.p11)):
            assert abs(a - b) <= 1e-9 * max(1.0, abs(b))


def test_tracks_a_ramp_without_lag() -> None:
    kf = RangeRateKalman(0.05, 0.5, 1.5)
    kf.reset(10.0)
    for i in range(1, 200):
        z = 10.0 + 1.0 * i * 0.1
        kf.predict(0.1)
        y, s = kf.innovation(z)
        kf.update(z, y, s)
    assert abs(kf.v - 1.0) < 1e-3
    assert abs(kf.r - (10.0 + 19.9)) < 1e-3
