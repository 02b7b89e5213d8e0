"""End-effector reference trajectories of the thesis's experiments (eqs. 5-1 ... 5-11) and the
fixed-end-effector and blackboard-line tasks, each with a documented smooth start and end.

A trajectory is a function of time returning an :class:`EETarget`: end-effector position (world,
m), pointing direction n_e (world, unit), the joint schedule eta1 (rad), the heading psi used
when n_e is vertical (rad), the reference normal force f_n (N, along e_n, on the vehicle) and the
contact surface (point p_c, outward normal e_n pointing towards the vehicle).

Smoothing (the thesis does not define it; erratum 7 of docs/thesis-deviations.md):
- every phase that starts or stops moving uses the C2 minimum-jerk time scaling
  ``s(u) = 10u^3 - 15u^4 + 6u^5`` (zero velocity and acceleration at both ends);
- periodic motions (the eights) advance a warped phase tau(t) whose rate ramps from 0 to 1 over
  ``ramp_s`` with the derivative of s(u) — position, velocity and acceleration stay continuous —
  and ramps back to 0 over the last ``ramp_s``.
- the move-to-surface phases ``0.96 sin(pi/2 t/t_move)`` (5-3, 5-6, 5-9) become
  ``0.96 sin(pi/2 s(t/t_move))``, which starts and ends at rest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

SQRT1_2 = float(np.sqrt(0.5))


@dataclass(frozen=True)
class EETarget:
    p_e_world_m: np.ndarray
    n_e_world: np.ndarray
    eta1_rad: float | None  # None: free, the inverse kinematics points the arm along n_e
    psi_rad: float
    f_n_ref_n: float  # reference normal contact force magnitude (N); 0 in free flight
    p_c_world_m: np.ndarray  # a point on the contact surface (any point when there is none)
    e_n_world: np.ndarray  # outward surface normal, towards the vehicle
    eta2_rad: float = 0.0  # joint 2 (roll about the arm's axis; moves neither p_e nor n_e)


Trajectory = Callable[[float], EETarget]


def min_jerk(u: float) -> float:
    """C2 time scaling on [0, 1] (clamped outside)."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def warped_time(t: float, t0: float, duration_s: float, ramp_s: float) -> float:
    """Phase time tau for a motion running from t0 for duration_s with ramps of ramp_s at both
    ends: d tau/dt rises 0 -> 1 as min_jerk over the first ramp, is 1 in the middle and falls
    back to 0 over the last ramp; tau is its exact integral (C3 in t)."""

    def ramp_integral(x: float) -> float:  # integral of min_jerk(u) du over [0, x], x in [0, 1]
        x = min(max(x, 0.0), 1.0)
        return x**4 * (2.5 + x * (-3.0 + x))

    s = t - t0
    if s <= 0.0:
        return 0.0
    T, R = duration_s, ramp_s
    if s <= R:
        return R * ramp_integral(s / R)
    tau_after_ramp = R * ramp_integral(1.0)
    if s <= T - R:
        return tau_after_ramp + (s - R)
    total = 2 * tau_after_ramp + (T - 2 * R)
    if s >= T:
        return total
    return total - R * ramp_integral((T - s) / R)


def warped_duration(duration_s: float, ramp_s: float) -> float:
    """Phase time reached at the end: duration - ramp (each ramp covers half its time)."""
    return duration_s - ramp_s


NO_SURFACE_P = np.zeros(3)
NO_SURFACE_N = np.array([0.0, 0.0, 1.0])


def eight(
    *,
    freq_hz: float = 0.2,
    duration_s: float = 20.0,
    ramp_s: float = 2.0,
    t_start_s: float = 1.0,
    amplitude_m: float = 1.0,
    center_world_m=(0.0, 0.0, 0.0),
    n_e=(0.0, 1.0, 0.0),
    eta1_rad: float | None = None,
    psi_rad: float = np.pi / 2,
) -> Trajectory:
    """Eq. 5-1 with t (erratum 7): e_x = A sin(2 pi f tau), e_y = A cos(2 pi f tau) sin(2 pi f tau),
    e_z = 0, direction 5-2. Peak speed 2 pi f A sqrt(2) = 1.78 m/s at f = 0.2 Hz, A = 1 m."""
    c = np.asarray(center_world_m, dtype=float)
    n = np.asarray(n_e, dtype=float) / np.linalg.norm(n_e)

    def at(t: float) -> EETarget:
        ph = 2 * np.pi * freq_hz * warped_time(t, t_start_s, duration_s, ramp_s)
        p = c + amplitude_m * np.array([np.sin(ph), np.cos(ph) * np.sin(ph), 0.0])
        return EETarget(p, n, eta1_rad, psi_rad, 0.0, NO_SURFACE_P, NO_SURFACE_N)

    return at


def hover(
    *, p_e_world_m=(0.0, 0.0, 0.0), n_e=(0.0, 1.0, 0.0), eta1_rad: float = 0.0, psi_rad: float = np.pi / 2
):
    p = np.asarray(p_e_world_m, dtype=float)
    n = np.asarray(n_e, dtype=float) / np.linalg.norm(n_e)

    def at(t: float) -> EETarget:
        return EETarget(p, n, eta1_rad, psi_rad, 0.0, NO_SURFACE_P, NO_SURFACE_N)

    return at


def surface_writing(
    *,
    surface: str,
    f_n_ref_n: float = 1.0,
    freq_hz: float = 0.1,
    omega_rad_s: float = 0.3 * np.pi,
    amplitude_m: float = 0.3,
    t_move_s: float = 3.0,
    t_write_s: float = 5.0,
    write_duration_s: float = 20.0,
    ramp_s: float = 2.0,
    behind_m: float = 0.01,
    approach_standoff_m: float = 0.0,
    approach_speed_mps: float = 0.0,
    force_ramp_s: float = 0.0,
    retreat_m: float = 0.0,
    retreat_s: float = 2.0,
) -> Trajectory:
    """The aerial-writing references of 5-1-3.

    ``surface = "vertical"``: 5-3/5-4/5-5: wall y = 0.95, e_n = -y, reference y = 0.96, eight in
    the x-z plane at f_r = 0.1 Hz, n_e = +y, psi = pi/2, eta1 = 0.
    ``"horizontal"``: 5-6/5-7/5-8: surface z = 0.01, e_n = +z, reference z = 0 (descending from
    0.3 m), eight in x-y, n_e = -z, psi = pi/2, eta1 = pi/2.
    ``"inclined"``: 5-9/5-10/5-11 with 0.3 pi rad/s (erratum 8): the eight in the 45 deg plane
    through [0, 0.46, -0.46], e_n = [0, -1, 1]/sqrt 2, n_e = [0, 1, -1]/sqrt 2, eta1 = pi/4. As
    printed the reference lies exactly on that plane (d_pen = 0, contact indicator 1/2); like the
    other two tasks we place the surface 1 cm in front of the reference instead.
    The surfaces stay where the thesis puts them; the reference plane lies ``behind_m`` (default
    1 cm, the thesis's value) behind the surface: the reference penetration depth (4-7), reached
    at the end of the approach. ``amplitude_m = 0`` gives
    a point contact (Fig. 5-35). The writing phase starts from rest at t_write with the warped
    phase (no velocity jump).

    ``approach_speed_mps`` > 0: a contact approach, a force ramp and (``retreat_m`` > 0) a
    retreat after the writing (:class:`_ContactApproach`).
    """
    approach = _ContactApproach(
        t_move_s, behind_m, approach_standoff_m, approach_speed_mps, force_ramp_s, retreat_m, retreat_s
    )
    approach.check_writing_start(t_write_s)
    t_write_end = t_write_s + write_duration_s
    e_n, p_c, n_e, eta1, psi = _writing_surface(surface)

    def at(t: float) -> EETarget:
        s_move = min_jerk(t / t_move_s)
        tau = warped_time(t, t_write_s, write_duration_s, ramp_s)
        if surface == "vertical":
            ph = 2 * np.pi * freq_hz * tau
            p = np.array(
                [
                    amplitude_m * np.sin(ph),
                    0.96 * np.sin(0.5 * np.pi * s_move),
                    amplitude_m * np.cos(ph) * np.sin(ph),
                ]
            )
        elif surface == "horizontal":
            ph = 2 * np.pi * freq_hz * tau
            p = np.array(
                [
                    amplitude_m * np.sin(ph),
                    amplitude_m * np.cos(ph) * np.sin(ph),
                    0.3 - 0.3 * np.sin(0.5 * np.pi * s_move),
                ]
            )
        else:
            ph = omega_rad_s * tau
            a = 0.46 * np.sin(0.5 * np.pi * s_move)
            d = SQRT1_2 * amplitude_m * np.sin(ph)
            p = np.array([amplitude_m * np.sin(ph) * np.cos(ph), a + d, -a + d])
        p = p + (0.01 - behind_m) * s_move * e_n  # the printed references are 1 cm behind
        if not approach.enabled:
            return EETarget(p, n_e, eta1, psi, f_n_ref_n, p_c, e_n)
        p = p + approach.normal_offset_m(t, s_move, t_write_end) * e_n
        return EETarget(p, n_e, eta1, psi, f_n_ref_n * approach.force_scale(t, t_write_end), p_c, e_n)

    return at


def _writing_surface(surface: str):
    """(e_n, p_c, n_e, eta1, psi) of a writing task's surface (:func:`surface_writing`)."""
    if surface == "vertical":
        e_n = np.array([0.0, -1.0, 0.0])
        p_c = np.array([0.0, 0.95, 0.0])
        n_e = np.array([0.0, 1.0, 0.0])
        eta1, psi = 0.0, np.pi / 2
    elif surface == "horizontal":
        e_n = np.array([0.0, 0.0, 1.0])
        p_c = np.array([0.0, 0.0, 0.01])
        n_e = np.array([0.0, 0.0, -1.0])
        eta1, psi = np.pi / 2, np.pi / 2
    elif surface == "inclined":
        e_n = np.array([0.0, -SQRT1_2, SQRT1_2])
        p_c = np.array([0.0, 0.46, -0.46]) + 0.01 * e_n
        n_e = np.array([0.0, SQRT1_2, -SQRT1_2])
        eta1, psi = np.pi / 4, np.pi / 2
    else:
        raise ValueError(f"surface must be 'vertical', 'horizontal' or 'inclined', got {surface!r}")

    return e_n, p_c, n_e, eta1, psi


class _ContactApproach:
    """The contact approach, force ramp and retreat of :func:`surface_writing`: the reference's
    offset along e_n (m, towards the vehicle) and the force reference's scale.

    Off with ``approach_speed_mps = 0`` (the thesis as printed). On: the move ends
    at rest ``approach_standoff_m`` in front of the surface; the reference then moves along -e_n
    at ``approach_speed_mps`` (reached and left with min-jerk rate ramps of at most 0.5 s) until
    it lies ``behind_m`` behind the surface, so the end effector touches at that bounded normal
    speed (an impact's force peak grows with the speed: v sqrt(k m) on a stiff surface). The
    force reference ramps from 0 to ``f_n_ref_n`` over ``force_ramp_s`` (min-jerk) from the time
    the reference crosses the surface; i_c (4-8) follows the reference penetration across the
    transition width. The writing must start after the approach and the force ramp.
    ``retreat_m`` > 0: after the writing phase the force ramps back to 0 over ``retreat_s`` while
    the reference moves (min-jerk) ``retreat_m`` out of the surface along e_n, so a hover after
    the trajectory holds a pose clear of the surface.
    """

    MAX_RATE_RAMP_S = 0.5

    def __init__(self, t_move_s, behind_m, standoff_m, speed_mps, force_ramp_s, retreat_m, retreat_s):
        for name, value in (
            ("approach_standoff_m", standoff_m),
            ("approach_speed_mps", speed_mps),
            ("force_ramp_s", force_ramp_s),
            ("retreat_m", retreat_m),
        ):
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        if not (np.isfinite(retreat_s) and retreat_s > 0.0):
            raise ValueError(f"retreat_s must be > 0 s, got {retreat_s}")
        self.enabled = speed_mps > 0.0
        if not self.enabled:
            return
        if standoff_m <= 0.0:
            raise ValueError("approach_standoff_m must be > 0 m with an approach speed")
        self.t_move_s, self.behind_m, self.standoff_m = t_move_s, behind_m, standoff_m
        self.retreat_m, self.retreat_s = retreat_m, retreat_s
        self.distance_m = standoff_m + behind_m  # from the stand-off to the final penetration
        cruise_s = self.distance_m / speed_mps
        self.ramp_s = min(self.MAX_RATE_RAMP_S, cruise_s)
        self.duration_s = cruise_s + self.ramp_s  # warped_duration(T, R) = T - R = cruise
        self.speed_mps = speed_mps
        # the reference crosses the surface where the warped phase has covered the stand-off
        tau_touch = standoff_m / speed_mps
        half = 0.5 * self.ramp_s  # the phase covered by one rate ramp
        if tau_touch >= half:
            self.t_touch_s = t_move_s + self.ramp_s + (tau_touch - half)
        else:  # inside the first ramp: invert tau = R u^4 (2.5 - 3u + u^2) by bisection
            lo, hi = 0.0, self.ramp_s
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if warped_time(t_move_s + mid, t_move_s, self.duration_s, self.ramp_s) < tau_touch:
                    lo = mid
                else:
                    hi = mid
            self.t_touch_s = t_move_s + 0.5 * (lo + hi)
        self.force_ramp_s = force_ramp_s
        self.t_force_full_s = max(self.t_touch_s + force_ramp_s, t_move_s + self.duration_s)

    def check_writing_start(self, t_write_s: float) -> None:
        """ValueError unless the writing starts after the approach and the force ramp."""
        if self.enabled and t_write_s < self.t_force_full_s - 1e-9:
            raise ValueError(
                f"t_write_s = {t_write_s:g} s starts before the approach and force ramp end "
                f"({self.t_force_full_s:.3f} s); start the writing later"
            )

    def normal_offset_m(self, t: float, s_move: float, t_write_end: float) -> float:
        """Offset along e_n of the printed reference: the move stops at the stand-off, the
        approach covers the rest at the bounded speed, the retreat leaves the surface."""
        tau = warped_time(t, self.t_move_s, self.duration_s, self.ramp_s)
        offset = self.distance_m * s_move - self.speed_mps * tau
        if self.retreat_m > 0.0:
            offset += self.retreat_m * min_jerk((t - t_write_end) / self.retreat_s)
        return offset

    def force_scale(self, t: float, t_write_end: float) -> float:
        """0 ... 1: the force ramp after the reference touches, and back down on the retreat."""
        up = 1.0 if self.force_ramp_s <= 0.0 else min_jerk((t - self.t_touch_s) / self.force_ramp_s)
        if t < self.t_touch_s:
            up = 0.0
        down = 1.0 - min_jerk((t - t_write_end) / self.retreat_s) if self.retreat_m > 0.0 else 1.0
        return up * down


def blackboard_line(
    *,
    f_n_ref_n: float = 1.0,
    t_move_s: float = 3.0,
    t_write_s: float = 5.0,
    x_left_m: float = -0.2,
    x_right_m: float = 0.2,
    leg_s: float = 3.0,
    hold_s: float = 10.0,
    approach_standoff_m: float = 0.0,
    approach_speed_mps: float = 0.0,
    force_ramp_s: float = 0.0,
) -> Trajectory:
    """Horizontal line on a vertical blackboard (5-2-4): approach the board (y = 0.95, e_n = -y)
    like 5-3, then slide along x: 0 -> x_left (min-jerk over leg_s), hold hold_s (the thesis's
    "10 seconds where x_E = -0.2"), x_left -> x_right over 2 leg_s, hold 5 s. The thesis gives no
    timing beyond that: these legs are assumptions. ``approach_speed_mps`` > 0: the contact
    approach and force ramp of :func:`surface_writing` (:class:`_ContactApproach`, 1 cm deep);
    the line must start (``t_write_s``) after them. No retreat: the mission's hover backs off."""
    e_n = np.array([0.0, -1.0, 0.0])
    p_c = np.array([0.0, 0.95, 0.0])
    n_e = np.array([0.0, 1.0, 0.0])
    approach = _ContactApproach(
        t_move_s, 0.01, approach_standoff_m, approach_speed_mps, force_ramp_s, 0.0, 2.0
    )
    approach.check_writing_start(t_write_s)

    def at(t: float) -> EETarget:
        s_move = min_jerk(t / t_move_s)
        y = 0.96 * np.sin(0.5 * np.pi * s_move)
        if approach.enabled:
            y -= approach.normal_offset_m(t, s_move, np.inf)  # e_n = -y
        t1 = t_write_s
        t2 = t1 + leg_s + hold_s
        if t < t2:
            x = x_left_m * min_jerk((t - t1) / leg_s)
        else:
            x = x_left_m + (x_right_m - x_left_m) * min_jerk((t - t2) / (2 * leg_s))
        f_n = f_n_ref_n * approach.force_scale(t, np.inf) if approach.enabled else f_n_ref_n
        return EETarget(np.array([x, y, 0.0]), n_e, 0.0, np.pi / 2, f_n, p_c, e_n)

    return at


def fixed_end_effector(
    *,
    p_e_world_m=(0.0, 0.0, 0.0),
    eta1_amplitude_rad: float = 0.5,
    psi_amplitude_rad: float = 0.5,
    freq_hz: float = 0.1,
    duration_s: float = 20.0,
    ramp_s: float = 2.0,
    t_start_s: float = 1.0,
) -> Trajectory:
    """5-2-2: the end effector stays at p_e while the joint eta1 and the base heading psi sweep
    sinusoidally (smooth start/end by the warped phase); the base position follows from the
    inverse kinematics. n_e is the level-base direction [cos psi cos eta1, sin psi cos eta1, -sin eta1]."""
    p = np.asarray(p_e_world_m, dtype=float)

    def at(t: float) -> EETarget:
        ph = 2 * np.pi * freq_hz * warped_time(t, t_start_s, duration_s, ramp_s)
        eta1 = eta1_amplitude_rad * np.sin(ph)
        psi = np.pi / 2 + psi_amplitude_rad * np.sin(ph)
        n = np.array([np.cos(psi) * np.cos(eta1), np.sin(psi) * np.cos(eta1), -np.sin(eta1)])
        return EETarget(p, n, eta1, psi, 0.0, NO_SURFACE_P, NO_SURFACE_N)

    return at


def arm_swing(
    *,
    p_b_world_m=(0.0, 0.0, 0.0),
    psi_rad: float = np.pi / 2,
    eta1_amplitude_rad: float = np.pi / 4,
    eta2_amplitude_rad: float = np.pi / 4,
    freq_hz: float = 1.0,
    duration_s: float = 8.0,
    ramp_s: float = 1.0,
    t_start_s: float = 0.5,
    p_br_body_m=(0.045, 0.0, -0.01),
    p_re_arm_m=(0.19, 0.0, 0.0),
) -> Trajectory:
    """The arm swinging while the base hovers: eta1 = A1 sin(2 pi f tau), eta2 = A2 sin(2 pi f
    tau) (warped phase tau: smooth start and end over ``ramp_s``), the end effector where the
    arm puts it on a level base at ``p_b_world_m`` with heading psi: p_e = p_b + R_z(psi) (p_br +
    R_y(eta1) p_re), n_e = R_z(psi) R_y(eta1) e_x. ``p_br_body_m`` / ``p_re_arm_m`` are the
    vehicle's arm geometry (the default: params/vehicle/sim_nominal.toml); the inverse kinematics
    then keeps the base near p_b, tilting it as the swinging arm's reaction asks."""
    p_b = np.asarray(p_b_world_m, dtype=float)
    p_br = np.asarray(p_br_body_m, dtype=float)
    p_re = np.asarray(p_re_arm_m, dtype=float)
    c, s = np.cos(psi_rad), np.sin(psi_rad)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def at(t: float) -> EETarget:
        ph = 2 * np.pi * freq_hz * warped_time(t, t_start_s, duration_s, ramp_s)
        eta1 = eta1_amplitude_rad * np.sin(ph)
        ce, se = np.cos(eta1), np.sin(eta1)
        Ry = np.array([[ce, 0.0, se], [0.0, 1.0, 0.0], [-se, 0.0, ce]])
        p = p_b + Rz @ (p_br + Ry @ p_re)
        n = Rz @ Ry[:, 0]
        return EETarget(
            p,
            n,
            float(eta1),
            psi_rad,
            0.0,
            NO_SURFACE_P,
            NO_SURFACE_N,
            float(eta2_amplitude_rad * np.sin(ph)),
        )

    return at
