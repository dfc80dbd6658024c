"""The wall fit's self-check against the UWB ranges (companion.core.wallcheck)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.core.wallcheck import PassFit, WallCheck, fit_pass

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


def test_walls_off_the_site_are_corrected_and_the_correction_ends_with_hysteresis() -> None:
    rng = np.random.default_rng(7)
    check = WallCheck()
    assert check.state == "pending" and check.correction_m == 0.0
    _drive(check, 0.02, rng)
    assert check.state == "ok" and check.correction_m == 0.0 and check.passes == 1
    _drive(check, 0.2, rng)  # between on_m and off_m, not corrected: stays ok
    assert check.state == "ok" and check.correction_m == 0.0
    _drive(check, 0.45, rng)
    assert check.state == "corrected"
    assert check.correction_m == pytest.approx(0.45, abs=0.04)
    assert "anchor A" in check.reason and "+0.4" in check.reason
    _drive(check, 0.2, rng)  # still off the site's lines: the correction follows
    assert check.state == "corrected" and check.correction_m == pytest.approx(0.2, abs=0.04)
    _drive(check, 0.03, rng)
    assert check.state == "ok" and check.correction_m == 0.0 and check.reason == ""
    assert check.changes == 2


def test_an_anchor_on_the_robots_line_is_not_used() -> None:
    check = WallCheck()
    rng = np.random.default_rng(8)
    s, _, r = _pass(0.0, rng, y_true=2.3)
    for k in range(s.size):  # the walls say 2.3 m: 0.1 m from the anchor's across
        check.add_range("A", float(s[k]), A_ALONG, A_ACROSS, DZ, 2.3, float(r[k]))
    check.add_range("A", A_ALONG + 6.0, A_ALONG, A_ACROSS, DZ, 2.3, 6.0)
    assert check.passes == 0 and check.state == "pending"


def test_an_unsure_pass_far_off_starts_a_correction_but_never_ends_one() -> None:
    check = WallCheck()
    far = PassFit("A", 0.9, 0.2, 0.05, 80, True)  # 0.9 m, give or take 0.2 m
    unsure_small = PassFit("A", 0.05, 0.2, 0.05, 80, True)
    check._decide(unsure_small)
    assert check.state == "pending"
    check._decide(far)
    assert check.state == "corrected" and check.correction_m == 0.9
    check._decide(unsure_small)
    assert check.state == "corrected" and check.correction_m == 0.9


def test_a_robot_parked_by_an_anchor_does_not_grow_the_pass() -> None:
    check = WallCheck()
    for _ in range(5000):
        check.add_range("A", A_ALONG + 0.5, A_ALONG, A_ACROSS, DZ, 1.27, 2.05)
    assert len(check._s) < check.config.max_samples
    assert check.state == "pending"  # one place, one side: nothing to decide on
