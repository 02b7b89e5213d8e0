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
    """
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
        return EETarget(p, n_e, eta1, psi, f_n_ref_n, p_c, e_n)

    return at


def blackboard_line(
    *,
    f_n_ref_n: float = 1.0,
    t_move_s: float = 3.0,
    t_write_s: float = 5.0,
    x_left_m: float = -0.2,
    x_right_m: float = 0.2,
    leg_s: float = 3.0,
    hold_s: float = 10.0,
) -> Trajectory:
    """Horizontal line on a vertical blackboard (5-2-4): approach the board (y = 0.95, e_n = -y)
    like 5-3, then slide along x: 0 -> x_left (min-jerk over leg_s), hold hold_s (the thesis's
    "10 seconds where x_E = -0.2"), x_left -> x_right over 2 leg_s, hold 5 s. The thesis gives no
    timing beyond that: these legs are assumptions."""
    e_n = np.array([0.0, -1.0, 0.0])
    p_c = np.array([0.0, 0.95, 0.0])
    n_e = np.array([0.0, 1.0, 0.0])

    def at(t: float) -> EETarget:
        y = 0.96 * np.sin(0.5 * np.pi * min_jerk(t / t_move_s))
        t1 = t_write_s
        t2 = t1 + leg_s + hold_s
        if t < t2:
            x = x_left_m * min_jerk((t - t1) / leg_s)
        else:
            x = x_left_m + (x_right_m - x_left_m) * min_jerk((t - t2) / (2 * leg_s))
        return EETarget(np.array([x, y, 0.0]), n_e, 0.0, np.pi / 2, f_n_ref_n, p_c, e_n)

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
