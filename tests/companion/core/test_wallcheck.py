"""The wall fit's self-check against the UWB ranges (companion.core.wallcheck)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.wallcheck import WallCheck, fit_pass

A_ALONG, A_ACROSS = 27.0, 2.4  # anchor A of the example site (its across coordinate)
DZ = 1.7  # its height above the tag


def _pass(e_true: float, rng: np.random.Generator, *, pose_along_error: float = 0.4,
          y_true: float = 1.27, nlos: float = 0.0, half_m: float = 4.0, noise: float = 0.03,
          one_side: bool = False, along_scale: float = 1.0
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pass at 1 m/s, 10 Hz: pose along, the walls' across, measured slant range.

    The walls say the robot is ``e_true`` farther across than it is; the pose is off along
    by ``pose_along_error``; the robot weaves 5 cm; a share ``nlos`` of ranges is 0.4 m long.
    """
    x_true = np.arange(A_ALONG - half_m, (A_ALONG if one_side else A_ALONG + half_m), 0.1)
    y = y_true + 0.05 * np.sin(x_true / 3.0)
    r = np.sqrt((A_ACROSS - y) ** 2 + (x_true - A_ALONG) ** 2 + DZ**2)
    r = r + noise * rng.standard_normal(x_true.size)
    r = r + np.where(rng.random(x_true.size) < nlos, 0.4, 0.0)
    pose_along = A_ALONG + (x_true - A_ALONG) * along_scale + pose_along_error
    return pose_along, y + e_true, r


@pytest.mark.parametrize("e_true", [0.0, 0.3, -0.4, 0.12])
def test_a_pass_measures_how_far_the_walls_are_off(e_true: float) -> None:
    rng = np.random.default_rng(3)
    s, y, r = _pass(e_true, rng)
    fit = fit_pass("A", s, y, A_ALONG, A_ACROSS, DZ, r)
    assert fit is not None and fit.decisive
    assert fit.offset_m == pytest.approx(e_true, abs=0.03)
    assert fit.sigma_m < 0.03 and fit.rms_m < 0.05


def test_a_pose_whose_along_scale_is_off_still_measures_the_walls() -> None:
    # Before the odometry scale is known the pose's along increments are 13 % short.
    rng = np.random.default_rng(11)
    s, y, r = _pass(0.3, rng, along_scale=0.87)
    fit = fit_pass("A", s, y, A_ALONG, A_ACROSS, DZ, r)
    assert fit is not None and fit.decisive
    assert fit.offset_m == pytest.approx(0.3, abs=0.03)


def test_nlos_ranges_are_left_out_of_the_pass() -> None:
    rng = np.random.default_rng(4)
    s, y, r = _pass(0.3, rng, nlos=0.15)
    fit = fit_pass("A", s, y, A_ALONG, A_ACROSS, DZ, r)
    assert fit is not None and fit.decisive
    assert fit.offset_m == pytest.approx(0.3, abs=0.04)
    assert fit.samples < s.size  # the long ones were dropped


def test_a_pass_on_one_side_of_the_anchor_or_too_short_decides_nothing() -> None:
    rng = np.random.default_rng(5)
    s, y, r = _pass(0.3, rng, one_side=True, pose_along_error=0.0)
    assert fit_pass("A", s, y, A_ALONG, A_ACROSS, DZ, r) is None
    s, y, r = _pass(0.3, rng, half_m=0.5)
    assert fit_pass("A", s, y, A_ALONG, A_ACROSS, DZ, r) is None


def test_noisy_ranges_make_a_pass_indecisive() -> None:
    rng = np.random.default_rng(6)
    s, y, r = _pass(0.3, rng, noise=0.4)
    fit = fit_pass("A", s, y, A_ALONG, A_ACROSS, DZ, r)
    assert fit is not None and not fit.decisive


def _drive(check: WallCheck, e_true: float, rng: np.random.Generator,
           anchor: str = "A") -> None:
    s, y, r = _pass(e_true, rng)
    for k in range(s.size):
        check.add_range(anchor, float(s[k]), A_ALONG, A_ACROSS, DZ, float(y[k]), float(r[k]))
    # leaving the pass's window closes it
    check.add_range(anchor, A_ALONG + 6.0, A_ALONG, A_ACROSS, DZ, 1.27, 6.0)


def test_walls_off_the_site_turn_the_fix_off_and_back_on_with_hysteresis() -> None:
    rng = np.random.default_rng(7)
    check = WallCheck()
    assert check.state == "pending" and check.use
    _drive(check, 0.02, rng)
    assert check.state == "ok" and check.use and check.passes == 1
    _drive(check, 0.45, rng)
    assert check.state == "off" and not check.use
    assert "anchor A" in check.reason and "+0.4" in check.reason
    assert check.last is not None and check.last.offset_m == pytest.approx(0.45, abs=0.04)
    _drive(check, 0.2, rng)  # between on_m and off_m: stays off
    assert check.state == "off"
    _drive(check, 0.03, rng)
    assert check.state == "ok" and check.use and check.reason == ""
    assert check.changes == 2


def test_an_anchor_on_the_robots_line_is_not_used() -> None:
    check = WallCheck()
    rng = np.random.default_rng(8)
    s, _, r = _pass(0.0, rng, y_true=2.3)
    for k in range(s.size):  # the walls say 2.3 m: 0.1 m from the anchor's across
        check.add_range("A", float(s[k]), A_ALONG, A_ACROSS, DZ, 2.3, float(r[k]))
    check.add_range("A", A_ALONG + 6.0, A_ALONG, A_ACROSS, DZ, 2.3, 6.0)
    assert check.passes == 0 and check.state == "pending"


def _slopes(check: WallCheck, slopes_deg: list[float], start_m: float = 0.0,
            yaw_rel: float = 0.0) -> list[bool]:
    return [check.add_slope(start_m + 0.1 * k, math.radians(b), yaw_rel)
            for k, b in enumerate(slopes_deg)]


def test_a_bend_suspends_the_walls_until_a_pass_decides() -> None:
    rng = np.random.default_rng(9)
    check = WallCheck()
    noise = list(0.3 * rng.standard_normal(200))
    said = _slopes(check, noise[:100] + [2.0 + n for n in noise[100:]])
    assert any(said) and check.state == "suspended" and not check.use
    assert "turned by +1." in check.reason  # said as soon as the step shows
    _drive(check, 0.05, rng)  # the pass says the walls are where the site says
    assert check.state == "ok" and check.use


def test_slope_noise_a_lean_standing_still_and_turning_suspend_nothing() -> None:
    rng = np.random.default_rng(10)
    check = WallCheck()
    # A constant lean (a start heading off, a rotated corridor) with noise: no step.
    assert not any(_slopes(check, list(1.5 + 0.3 * rng.standard_normal(400))))
    # Standing still: one place's scans count once.
    for _ in range(200):
        assert not check.add_slope(40.0, math.radians(5.0), 0.0)
    # Turning on the spot (heading 30 deg off the axis): not used.
    assert not any(_slopes(check, [5.0] * 100, start_m=41.0, yaw_rel=math.radians(30)))
    assert check.state == "pending"
