"""Ground truth, wheel odometry and Cartographer's local SLAM for a simulated corridor run.

Everything here is open loop (the robot follows its planned path whatever the
estimator does), so a whole run is generated up front as numpy arrays at the
pose rate. Only the pose graph (``tools.sim.pose_graph``) runs in the loop.

Model (see ``tools/sim/README.md``):

* truth: a smooth out-and-back path. Speed ramps are cosine-shaped (continuous
  acceleration), the turnaround is an in-place rotation with a cosine yaw-rate
  profile, the lateral position weaves slowly around the lane;
* wheel odometry: body-frame increments of the truth with a per-run scale error,
  white noise per √m, slip events that multiply the distance increments: random
  ones, and at turnarounds a skid while braking and wheel spin while launching;
* local SLAM: the corridor-degenerate scan matcher. Lateral position and heading
  are seen against the walls (bounded AR(1) errors); the along-corridor increment
  is the odometry's, of which a fraction ``along_quality`` of the error is
  removed (more near the end walls), scaled by ``along_gain`` away from the end
  walls (corridor shortening), plus the matcher's own noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.sim.perturb import TrueWorld
from tools.sim.scenario import LoadedScenario, MotionConfig, scenario_world, world_is_site

EPOCH_NS = 1_767_225_600_000_000_000
"""Sim time 0 on the wire (2026-01-01T00:00:00Z): stamps look like real UNIX-epoch ns."""

PHASE_PAUSE, PHASE_DRIVE, PHASE_STOP, PHASE_TURN = 0, 1, 2, 3
"""Codes of ``Truth.phase``."""


def wrap(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to (-π, π]."""
    return np.arctan2(np.sin(a), np.cos(a))


@dataclass(frozen=True)
class Truth:
    """The true trajectory at the pose rate.

    Attributes:
        t: Sim time (s) from 0.
        x: Map x (m), along the corridor.
        y: Map y (m), across.
        yaw: Heading (rad, wrapped).
        s: Along-track distance travelled (m).
        speed: Forward speed (m/s).
        phase: ``PHASE_*`` code per sample.
        turnaround_index: Index of the turnaround being executed, -1 outside one.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    s: np.ndarray
    speed: np.ndarray
    phase: np.ndarray
    turnaround_index: np.ndarray


@dataclass(frozen=True)
class Odometry:
    """Wheel odometry and the local-SLAM pose built on it, at the pose rate.

    Attributes:
        dx: Measured body-frame forward increment per step (step k → k+1; last is 0).
        dy: Measured body-frame lateral increment per step.
        dyaw: Measured yaw increment per step.
        x: Integrated wheel-odometry pose in its own frame, which starts at identity
            at the true start pose like a robot's odom frame (so, like every pose here,
            it is in Cartographer's map frame, not the site frame).
        y: Integrated wheel-odometry y.
        yaw: Integrated wheel-odometry heading.
        slip: Slip fraction acting on each step (0 when none).
        scale_error: The run's distance scale error.
        along_gain: The run's scan-matcher along-corridor gain (corridor shortening).
        local_x: Local-SLAM x in Cartographer's map frame (the true start pose;
            identity at the first sample).
        local_y: Local-SLAM y.
        local_yaw: Local-SLAM heading.
        site_from_map: The true start pose in the site frame (x, y, yaw): site-frame
            poses are ``site_from_map ∘`` these.
    """

    dx: np.ndarray
    dy: np.ndarray
    dyaw: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    slip: np.ndarray
    scale_error: float
    along_gain: float
    local_x: np.ndarray
    local_y: np.ndarray
    local_yaw: np.ndarray
    site_from_map: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def local_in_site(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The local-SLAM poses in the site frame (the reference smoother's frame)."""
        return to_site(self.site_from_map, self.local_x, self.local_y, self.local_yaw)


def to_map(
    site_from_map: tuple[float, float, float], x: np.ndarray, y: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Site-frame poses in the map frame whose origin is ``site_from_map``."""
    x0, y0, th0 = site_from_map
    c, s = math.cos(th0), math.sin(th0)
    dx, dy = x - x0, y - y0
    return c * dx + s * dy, -s * dx + c * dy, np.asarray(wrap(yaw - th0))


def to_site(
    site_from_map: tuple[float, float, float], x: np.ndarray, y: np.ndarray, yaw: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map-frame poses in the site frame (inverse of ``to_map``)."""
    x0, y0, th0 = site_from_map
    c, s = math.cos(th0), math.sin(th0)
    return x0 + c * x - s * y, y0 + s * x + c * y, np.asarray(wrap(yaw + th0))


def _drive_profile(length: float, v: float, a: float) -> tuple[float, float, float, float]:
    """(peak speed, ramp time, cruise time, total) of a cosine-ramped drive of ``length``."""
    v_c = min(v, math.sqrt(2.0 * a * length / math.pi))
    t_r = math.pi * v_c / (2.0 * a)
    t_c = max(0.0, (length - v_c * t_r) / v_c)
    return v_c, t_r, t_c, 2.0 * t_r + t_c


def _drive_distance(tau: np.ndarray, v_c: float, t_r: float, t_c: float) -> np.ndarray:
    d_r = v_c * t_r / 2.0
    out = np.empty_like(tau)
    m1 = tau < t_r
    out[m1] = v_c / 2.0 * (tau[m1] - t_r / math.pi * np.sin(math.pi * tau[m1] / t_r))
    m2 = (~m1) & (tau < t_r + t_c)
    out[m2] = d_r + v_c * (tau[m2] - t_r)
    m3 = ~(m1 | m2)
    tp = np.minimum(tau[m3] - t_r - t_c, t_r)
    out[m3] = d_r + v_c * t_c + v_c / 2.0 * (tp + t_r / math.pi * np.sin(math.pi * tp / t_r))
    return out


@dataclass
class _Piece:
    duration: float
    kind: int
    s0: float = 0.0  # along-track distance at the start
    length: float = 0.0  # drive length
    direction: int = 1  # +1 out, -1 back
    x0: float = 0.0  # x at the start of the piece
    yaw0: float = 0.0  # unwrapped yaw at the start (turns)
    dyaw: float = 0.0  # rotation (turns)
    turn_index: int = -1


def _plan(m: MotionConfig) -> list[_Piece]:
    amp, per = m.weave_amplitude_m, m.weave_period_m

    def slope(s: float) -> float:
        return amp * 2.0 * math.pi / per * math.cos(2.0 * math.pi * s / per)

    pieces: list[_Piece] = []
    s, x, yaw, turns = 0.0, m.start_x_m, math.atan2(slope(0.0), 1.0), 0
    start_turn = 0.0
    if m.start_yaw_deg is not None:
        start_turn = float(wrap(yaw - math.radians(m.start_yaw_deg)))
    if abs(start_turn) > 1e-12:
        # Leave the dock: turn in place (shorter way) to the path's heading, within the
        # start pause if the turn fits at the peak turn rate.
        d = max(m.start_pause_s, 2.0 * abs(start_turn) / m.turn_rate_radps)
        pieces.append(_Piece(d, PHASE_TURN, s0=s, x0=x, yaw0=yaw - start_turn,
                             dyaw=start_turn))
    else:
        pieces.append(_Piece(m.start_pause_s, PHASE_PAUSE, s0=s, x0=x, yaw0=yaw))
    for lap in range(m.laps):
        for leg, direction, target in (("out", 1, m.far_x_m), ("back", -1, m.start_x_m)):
            stops = sorted(
                (st for st in m.stops if st.leg == leg), key=lambda st: direction * st.x_m
            )
            waypoints = [(st.x_m, st.duration_s) for st in stops] + [(target, 0.0)]
            for wx, pause in waypoints:
                length = abs(wx - x)
                if length > 1e-9:
                    *_, total = _drive_profile(length, m.cruise_speed_mps, m.accel_mps2)
                    pieces.append(
                        _Piece(total, PHASE_DRIVE, s0=s, length=length, direction=direction, x0=x)
                    )
                    s += length
                    x = wx
                if pause > 0:
                    pieces.append(_Piece(pause, PHASE_STOP, s0=s, x0=x, direction=direction))
            last = lap == m.laps - 1 and (leg == "back" or m.one_way)
            if last:
                break
            # In-place CCW rotation from the current heading to the opposite one.
            sl = slope(s)
            yaw_now = math.atan2(sl, float(direction))
            yaw_next = math.atan2(sl, float(-direction))
            d = (yaw_next - yaw_now) % (2.0 * math.pi)
            y0 = yaw + float(wrap(yaw_now - yaw))
            tp = m.turnaround_pause_s
            pieces.append(_Piece(tp, PHASE_TURN, s0=s, x0=x, yaw0=y0, turn_index=turns))
            pieces.append(
                _Piece(2.0 * d / m.turn_rate_radps, PHASE_TURN, s0=s, x0=x, yaw0=y0, dyaw=d,
                       turn_index=turns, direction=direction)
            )
            pieces.append(_Piece(tp, PHASE_TURN, s0=s, x0=x, yaw0=y0 + d, turn_index=turns))
            yaw = y0 + d
            turns += 1
    end_dir = 1 if m.one_way else -1
    pieces.append(_Piece(m.end_pause_s, PHASE_PAUSE, s0=s, x0=x, direction=end_dir))
    return pieces


def make_truth(loaded: LoadedScenario) -> Truth:
    """The true trajectory of a scenario at its pose rate."""
    sc, site = loaded.scenario, loaded.site
    m = sc.motion
    lane = m.lane_y_m if m.lane_y_m is not None else site.corridor.width_m / 2.0
    amp, per = m.weave_amplitude_m, m.weave_period_m
    pieces = _plan(m)
    dt = 1.0 / sc.pose_rate_hz
    total = sum(p.duration for p in pieces)
    if sc.duration_s > 0:
        total = min(total, sc.duration_s)
    n = math.floor(total / dt + 1e-9) + 1
    t = np.arange(n) * dt
    s = np.zeros(n)
    x = np.zeros(n)
    yaw_u = np.zeros(n)
    phase = np.zeros(n, dtype=np.int8)
    tidx = np.full(n, -1, dtype=np.int16)
    direction = np.ones(n)
    start = 0.0
    drive_mask = np.zeros(n, dtype=bool)
    for p in pieces:
        sel = (t >= start - 1e-12) & (t < start + p.duration - 1e-12)
        if p is pieces[-1]:
            sel = t >= start - 1e-12
        tau = t[sel] - start
        phase[sel] = p.kind
        tidx[sel] = p.turn_index
        if p.kind == PHASE_DRIVE:
            v_c, t_r, t_c, _ = _drive_profile(p.length, m.cruise_speed_mps, m.accel_mps2)
            d = _drive_distance(tau, v_c, t_r, t_c)
            s[sel] = p.s0 + d
            x[sel] = p.x0 + p.direction * d
            direction[sel] = p.direction
            drive_mask[sel] = True
        else:
            s[sel] = p.s0
            x[sel] = p.x0
            direction[sel] = p.direction
            if p.kind == PHASE_TURN:
                if p.dyaw != 0:
                    # yaw(τ) of a cosine yaw-rate profile whose integral is dyaw.
                    w_p = 2.0 * p.dyaw / p.duration
                    yaw_u[sel] = p.yaw0 + w_p / 2.0 * (
                        tau - p.duration / (2.0 * math.pi)
                        * np.sin(2.0 * math.pi * tau / p.duration)
                    )
                else:
                    yaw_u[sel] = p.yaw0
        start += p.duration
    y = lane + amp * np.sin(2.0 * math.pi * s / per)
    slope = amp * 2.0 * math.pi / per * np.cos(2.0 * math.pi * s / per)
    path_yaw = np.arctan2(slope, direction)
    # Outside turns the heading follows the path tangent.
    not_turn = phase != PHASE_TURN
    yaw_u[not_turn] = path_yaw[not_turn]
    if not world_is_site(sc.world):
        # The robot drives along the corridor as it really stands ([world]).
        w = scenario_world(sc, site)
        if w.warps:
            x, y, yaw_u = w.warp_path(x, y, yaw_u)
    yaw = np.asarray(wrap(yaw_u))
    speed = np.zeros(n)
    step = np.hypot(np.diff(x), np.diff(y))
    speed[:-1] = step / dt
    speed[-1] = speed[-2] if n > 1 else 0.0
    return Truth(t, x, y, yaw, s, speed, phase, tidx)


def make_odometry(loaded: LoadedScenario, truth: Truth, rng: np.random.Generator) -> Odometry:
    """Wheel odometry and local-SLAM poses for a true trajectory (see the module docstring)."""
    sc, site = loaded.scenario, loaded.site
    o, sm = sc.odometry, sc.scan_matching
    n = truth.t.size
    dt = 1.0 / sc.pose_rate_hz
    # True body-frame increments.
    c, s_ = np.cos(truth.yaw[:-1]), np.sin(truth.yaw[:-1])
    gx, gy = np.diff(truth.x), np.diff(truth.y)
    bx = c * gx + s_ * gy
    by = -s_ * gx + c * gy
    bth = np.asarray(wrap(np.diff(truth.yaw)))
    dist = np.hypot(bx, by)

    scale = o.scale_error + o.scale_error_sd * rng.standard_normal()
    yaw_scale = o.yaw_scale_error_sd * rng.standard_normal()
    slip = np.zeros(n - 1)
    # Random slip events: Poisson in distance, each lasting an exponential time.
    total_dist = float(dist.sum())
    n_events = rng.poisson(o.slip_rate_per_100m * total_dist / 100.0) if total_dist > 0 else 0
    s_along = truth.s[:-1]
    for _ in range(n_events):
        s_e = rng.uniform(0.0, total_dist)
        k0 = int(np.searchsorted(s_along, s_e))
        k1 = min(n - 1, k0 + max(1, int(rng.exponential(o.slip_duration_s) / dt)))
        slip[k0:k1] += o.slip_fraction_mean + o.slip_fraction_sd * rng.standard_normal()
    # Turnaround slip: skid while braking into, wheel spin while launching out of it.
    turn_ids = sorted({int(i) for i in truth.turnaround_index if i >= 0})
    for ti in turn_ids:
        ks = np.flatnonzero(truth.turnaround_index[:-1] == ti)
        s_turn = truth.s[ks[0]]
        if rng.uniform() < o.turnaround_slip_probability:
            brake = o.turnaround_brake_fraction_mean + o.turnaround_brake_fraction_sd * (
                rng.standard_normal()
            )
            launch = o.turnaround_launch_fraction_mean + o.turnaround_launch_fraction_sd * (
                rng.standard_normal()
            )
            w = o.turnaround_slip_window_m
            before = (s_along >= s_turn - w) & (np.arange(n - 1) < ks[0])
            after = (s_along <= s_turn + w) & (np.arange(n - 1) > ks[-1])
            slip[before] += brake
            slip[after] += launch
    noise = o.noise_m_per_sqrt_m * np.sqrt(dist) * rng.standard_normal(n - 1)
    odx = bx * (1.0 + scale + slip) + noise
    ody = by * (1.0 + scale + slip)
    yaw_noise = np.sqrt(
        o.yaw_noise_rad_per_sqrt_m**2 * dist + o.yaw_noise_rad_per_sqrt_rad**2 * np.abs(bth)
    ) * rng.standard_normal(n - 1)
    odth = bth * (1.0 + yaw_scale) + yaw_noise
    if not world_is_site(sc.world):
        odx, odth = _world_odometry(scenario_world(sc, site), truth, bx, bth, odx, odth)

    # Integrate the wheel odometry (its own frame, starting at the true start pose).
    ox, oy, oth = np.empty(n), np.empty(n), np.empty(n)
    ox[0], oy[0], oth[0] = truth.x[0], truth.y[0], truth.yaw[0]
    th = oth[0] + np.concatenate([[0.0], np.cumsum(odth)])
    cth, sth = np.cos(th[:-1]), np.sin(th[:-1])
    ox[1:] = ox[0] + np.cumsum(cth * odx - sth * ody)
    oy[1:] = oy[0] + np.cumsum(sth * odx + cth * ody)
    oth[:] = np.asarray(wrap(th))

    # Local SLAM. Along-corridor error: the odometry's step error projected on the
    # corridor axis with the true heading, reduced by the scan-matching quality.
    err_x = c * (odx - bx) - s_ * (ody - by)
    corridor = site.corridor
    near = (truth.x[:-1] - corridor.origin_m < sm.end_wall_range_m) | (
        corridor.origin_m + corridor.length_m - truth.x[:-1] < sm.end_wall_range_m
    )
    q = np.where(near, sm.along_quality_near_ends, sm.along_quality)
    along_noise = sm.along_noise_m_per_sqrt_m * np.sqrt(np.abs(gx)) * rng.standard_normal(n - 1)
    gain = sm.along_gain_mean + sm.along_gain_sd * rng.standard_normal()
    g = np.where(near, 1.0, gain)
    ex = np.concatenate([[0.0], np.cumsum(g * (gx + (1.0 - q) * err_x) - gx + along_noise)])
    rho = math.exp(-dt / sm.correlation_s)
    innov = math.sqrt(1.0 - rho * rho)
    ey = _ar1(n, rho, innov * sm.across_sigma_m, rng)
    eth = _ar1(n, rho, innov * sm.yaw_sigma_rad, rng)
    lx, ly = truth.x + ex, truth.y + ey
    lth = np.asarray(wrap(truth.yaw + eth))
    # Cartographer's map frame is the start pose: hand every pose over in it.
    dock = (float(truth.x[0]), float(truth.y[0]), float(truth.yaw[0]))
    lx, ly, lth = to_map(dock, lx, ly, lth)
    ox, oy, oth = to_map(dock, ox, oy, oth)
    pad = np.zeros(1)
    return Odometry(
        np.concatenate([odx, pad]), np.concatenate([ody, pad]), np.concatenate([odth, pad]),
        ox, oy, oth, np.concatenate([slip, pad]), float(scale), float(gain), lx, ly, lth,
        dock,
    )


def _world_odometry(w: TrueWorld, truth: Truth, bx: np.ndarray, bth: np.ndarray,
                    odx: np.ndarray, odth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ``[world]``'s odometry errors on top of the per-run model.

    A scale error that drifts with distance travelled, and unequal wheel radii: when the
    odometry takes the right wheel's radius as ``1 + a/2`` and the left's as ``1 − a/2``
    times the true ones, each wheel's travel is reported that much long or short, so per
    step the reported distance is off by ``a·b·dθ/4`` (the turn's sign decides) and the
    reported heading by ``a·ds/b`` (``b`` the wheel track).
    """
    if w.scale_drift_per_m:
        odx = odx + bx * w.scale_drift_per_m * truth.s[:-1]
    a = w.turn_asymmetry
    if a:
        odx = odx + a * w.track_width * bth / 4.0
        odth = odth + a * bx / w.track_width
    return odx, odth


def _ar1(n: int, rho: float, sigma_innov: float, rng: np.random.Generator) -> np.ndarray:
    """An AR(1) sequence starting at 0 (the start pose is known)."""
    out = np.zeros(n)
    w = sigma_innov * rng.standard_normal(n)
    for k in range(1, n):
        out[k] = rho * out[k - 1] + w[k]
    return out
