"""World of the SITL plant: planar surfaces with soft contact and smooth stick-slip friction at
the end-effector point, and disturbances on the base (wind, gusts, force and torque pulses).

Contact (thesis 2-30 ... 2-32), per surface with outward normal e_n (towards the vehicle):

* penetration d = (p_c - p_e)^T e_n, d_dot = -e_n^T v_e; contact is possible where the point's
  projection lies inside the surface rectangle and 0 < d < thickness;
* normal force F_n = max(0, s(d, w) (k d + c d_dot)) along e_n, with the smooth step
  s(d, w) = 0 (d <= 0), 3 x^2 - 2 x^3 (x = d / w, 0 < d < w), 1 (d >= w); C1, s(0) = 0,
  s(w) = 1, monotone as 2-30 asks; clamped at zero so the surface never pulls;
* friction F_f = -mu_eff(|v_t|) F_n v_t / sqrt(|v_t|^2 + eps^2), with
  mu_eff(v) = mu_k + (mu_s - mu_k) exp(-(v / v_crit)^2) (s(v_crit, 0) = 1, -> 0 for
  v >> v_crit as 2-31 asks). The thesis's v / max(|v|, eps) is replaced by the smooth
  v / sqrt(|v|^2 + eps^2) (identical for |v| >> eps) so that the implicit solve below is smooth.

Sticking is the regularised kind: under a tangential load F_t < mu_s F_n the point creeps at
v = eps x / sqrt(1 - x^2) with x = F_t / (mu_s F_n) (e.g. 1.33 eps at x = 0.8); the presets use
eps = 1e-5 m/s, i.e. hundredths of a millimetre per second.

Implicit contact (used by the plant's semi-implicit integrator): over a step h the end-effector
velocity is v_e+ = u* + W F, where u* is the velocity without contact force and W = h J M^-1 J^T
(3x3); the contact force is solved from F = Phi(v_e+, d + h d_dot+) by Newton's method
(:func:`solve_contact`). This makes stiff springs and the steep friction regularisation stable
at a 1 kHz step. The explicit law is :func:`contact_force` (same formulas, h = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dsam_companion.config.sitl import DisturbanceParams, GroundParams, SurfaceParams


@dataclass(frozen=True)
class ContactForce:
    """Force of one surface on the end-effector point (world vectors)."""

    surface: str
    penetration_m: float
    normal_force_world_n: np.ndarray
    friction_force_world_n: np.ndarray

    @property
    def force_world_n(self) -> np.ndarray:
        return self.normal_force_world_n + self.friction_force_world_n


class Surface:
    """A compiled :class:`SurfaceParams` (floats for the hot path)."""

    def __init__(self, p: SurfaceParams):
        self.params = p
        self.name = p.name
        self.point = tuple(float(x) for x in p.point_m)
        self.n = tuple(float(x) for x in p.unit_normal)
        self.u = tuple(float(x) for x in p.unit_u)
        self.v = tuple(float(x) for x in p.unit_v)
        self.hu, self.hv = (float(x) for x in p.half_extent_m)
        self.thickness = float(p.thickness_m)
        self.k = float(p.stiffness_n_per_m)
        self.c = float(p.damping_n_s_per_m)
        self.w = float(p.transition_width_m)
        self.mus = float(p.mu_static)
        self.muk = float(p.mu_kinetic)
        self.vc = float(p.v_crit_mps)
        self.eps = float(p.friction_eps_mps)

    def penetration(self, pe) -> tuple[float, bool]:
        """(d, inside the rectangle) for the point ``pe`` (3 floats)."""
        dx = self.point[0] - pe[0]
        dy = self.point[1] - pe[1]
        dz = self.point[2] - pe[2]
        n, u, v = self.n, self.u, self.v
        d = dx * n[0] + dy * n[1] + dz * n[2]
        xu = -(dx * u[0] + dy * u[1] + dz * u[2])
        xv = -(dx * v[0] + dy * v[1] + dz * v[2])
        return d, (abs(xu) <= self.hu and abs(xv) <= self.hv)

    def mu_eff(self, vt: float) -> float:
        return self.muk + (self.mus - self.muk) * math.exp(-((vt / self.vc) ** 2))

    def force(self, d0: float, ve, h: float, jacobian: bool):
        """Contact force (normal vector, friction vector) at velocity ``ve`` with the penetration
        advanced implicitly, d = d0 + h d_dot; optionally the 3x3 Jacobian dF/dve (row major)."""
        n0, n1, n2 = self.n
        vn = ve[0] * n0 + ve[1] * n1 + ve[2] * n2
        dd = -vn
        d = d0 + h * dd
        w = self.w
        if d <= 0.0:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, (None if not jacobian else (0.0,) * 9)
        if d < w:
            x = d / w
            s = x * x * (3.0 - 2.0 * x)
            ds = 6.0 * x * (1.0 - x) / w
        else:
            s = 1.0
            ds = 0.0
        spring = self.k * d + self.c * dd
        Fn = s * spring
        if Fn <= 0.0:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, (None if not jacobian else (0.0,) * 9)
        # tangential velocity
        vtx = ve[0] - vn * n0
        vty = ve[1] - vn * n1
        vtz = ve[2] - vn * n2
        vt2 = vtx * vtx + vty * vty + vtz * vtz
        e = math.exp(-vt2 / (self.vc * self.vc))
        mu = self.muk + (self.mus - self.muk) * e
        qq = math.sqrt(vt2 + self.eps * self.eps)
        gg = mu / qq
        Fnv = (Fn * n0, Fn * n1, Fn * n2)
        Ff = (-Fn * gg * vtx, -Fn * gg * vty, -Fn * gg * vtz)
        if not jacobian:
            return Fnv, Ff, Fn, None
        # dFn/dve = a n with a = -(ds h spring + s (k h + c))
        a = -(ds * h * spring + s * (self.k * h + self.c))
        # mu'(vt)/vt = -2 (mus - muk) e / vc^2 ; beta = mu'/(vt q) - mu / q^3
        beta = (-2.0 * (self.mus - self.muk) * e / (self.vc * self.vc)) / qq - mu / (qq * qq * qq)
        # J = (n - gg vt) (a n)^T - Fn (gg (I - n n^T) + beta vt vt^T)
        c0 = (n0 - gg * vtx) * a
        c1 = (n1 - gg * vty) * a
        c2 = (n2 - gg * vtz) * a
        fg = Fn * gg
        fb = Fn * beta
        J = (
            c0 * n0 - fg * (1.0 - n0 * n0) - fb * vtx * vtx,
            c0 * n1 + fg * n0 * n1 - fb * vtx * vty,
            c0 * n2 + fg * n0 * n2 - fb * vtx * vtz,
            c1 * n0 + fg * n1 * n0 - fb * vty * vtx,
            c1 * n1 - fg * (1.0 - n1 * n1) - fb * vty * vty,
            c1 * n2 + fg * n1 * n2 - fb * vty * vtz,
            c2 * n0 + fg * n2 * n0 - fb * vtz * vtx,
            c2 * n1 + fg * n2 * n1 - fb * vtz * vty,
            c2 * n2 - fg * (1.0 - n2 * n2) - fb * vtz * vtz,
        )
        return Fnv, Ff, Fn, J


def contact_force(surface: Surface | SurfaceParams, p_e_world, v_e_world) -> ContactForce:
    """The explicit contact law of one surface on a point (public; used by tests and RK4)."""
    s = surface if isinstance(surface, Surface) else Surface(surface)
    pe = [float(x) for x in p_e_world]
    ve = [float(x) for x in v_e_world]
    d, inside = s.penetration(pe)
    if not inside or d <= 0.0 or d >= s.thickness:
        z = np.zeros(3)
        return ContactForce(s.name, d, z, z.copy())
    Fn, Ff, _, _ = s.force(d, ve, 0.0, False)
    return ContactForce(s.name, d, np.array(Fn), np.array(Ff))


def active_surfaces(surfaces: list[Surface], pe, margin_m: float) -> list[tuple[Surface, float]]:
    """Surfaces the point may touch within a step: inside the rectangle and -margin < d < thickness."""
    out = []
    for s in surfaces:
        d, inside = s.penetration(pe)
        if inside and -margin_m < d < s.thickness:
            out.append((s, d))
    return out


@dataclass
class ContactSolution:
    force_world_n: tuple
    per_surface: list  # [(Surface, d0, normal vec, friction vec, Fn)]
    iterations: int
    converged: bool
    velocity_world_mps: tuple = (0.0, 0.0, 0.0)  # the point's velocity at the end of the step


def _solve3(A, b):
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        return None
    i = 1.0 / det
    x0 = (c00 * b[0] + (a02 * a21 - a01 * a22) * b[1] + (a01 * a12 - a02 * a11) * b[2]) * i
    x1 = (c01 * b[0] + (a00 * a22 - a02 * a20) * b[1] + (a02 * a10 - a00 * a12) * b[2]) * i
    x2 = (c02 * b[0] + (a01 * a20 - a00 * a21) * b[1] + (a00 * a11 - a01 * a10) * b[2]) * i
    return (x0, x1, x2)


def solve_contact(
    candidates: list[tuple[Surface, float]],
    u_star,
    W,
    h: float,
    v_start=None,
    max_iterations: int = 40,
    tol_mps: float = 1e-10,
) -> ContactSolution:
    """Implicit contact force on a point (see module doc).

    ``u_star``: the point's world velocity at the end of the step without contact force;
    ``W`` (9 floats, row major) = h J M^-1 J^T maps a world force to the velocity change it causes
    over the step (a free point mass m: W = (h / m) I). Solves for the end velocity v:
    r(v) = v - u* - W Phi(v) = 0 by Newton's method with a backtracking line search on |r|
    (started from ``v_start``, e.g. last step's contact velocity, else u*), and returns
    F = Phi(v), so that v = u* + W F.
    """
    evaluate = _contact_residual(candidates, u_star, W, h)
    start = tuple(u_star) if v_start is None else tuple(v_start)
    v, F, parts, it, converged = _contact_newton(evaluate, W, start, max_iterations, tol_mps)
    if not converged and v_start is not None:
        v, F, parts, it2, converged = _contact_newton(evaluate, W, tuple(u_star), max_iterations, tol_mps)
        it += it2
    sol = ContactSolution(F, parts, it, converged)
    sol.velocity_world_mps = v
    return sol


def _contact_residual(candidates, u_star, W, h):
    """evaluate(ve, jac=True) -> (F, dPhi/dv (9 floats or None), per-surface parts, r(ve)) of the
    contact equation r(v) = v - u* - W Phi(v)."""
    u0, u1, u2 = u_star
    W00, W01, W02, W10, W11, W12, W20, W21, W22 = W
    single = candidates[0] if len(candidates) == 1 else None

    def evaluate(ve, jac=True):
        if single is not None:
            s, d0 = single
            Fn, Ff, fn, Jt = s.force(d0, ve, h, jac)
            tot0 = Fn[0] + Ff[0]
            tot1 = Fn[1] + Ff[1]
            tot2 = Fn[2] + Ff[2]
            parts = [(s, d0, Fn, Ff, fn)]
        else:
            tot0 = tot1 = tot2 = 0.0
            Jt = [0.0] * 9 if jac else None
            parts = []
            for s, d0 in candidates:
                Fn, Ff, fn, J = s.force(d0, ve, h, jac)
                tot0 += Fn[0] + Ff[0]
                tot1 += Fn[1] + Ff[1]
                tot2 += Fn[2] + Ff[2]
                parts.append((s, d0, Fn, Ff, fn))
                if jac:
                    for i in range(9):
                        Jt[i] += J[i]
        r = (
            ve[0] - u0 - (W00 * tot0 + W01 * tot1 + W02 * tot2),
            ve[1] - u1 - (W10 * tot0 + W11 * tot1 + W12 * tot2),
            ve[2] - u2 - (W20 * tot0 + W21 * tot1 + W22 * tot2),
        )
        return (tot0, tot1, tot2), Jt, parts, r

    return evaluate


def _contact_newton(evaluate, W, v, max_it: int, tol_mps: float):
    """Newton's method with a backtracking line search on |r|_1 from v: (v, F, parts,
    iterations, converged)."""
    W00, W01, W02, W10, W11, W12, W20, W21, W22 = W
    F, Jp, parts, r = evaluate(v)
    nr = abs(r[0]) + abs(r[1]) + abs(r[2])
    it = 0
    while nr > tol_mps and it < max_it:
        it += 1
        # Jacobian of r: I - W dPhi/dv
        A = (
            1.0 - (W00 * Jp[0] + W01 * Jp[3] + W02 * Jp[6]),
            -(W00 * Jp[1] + W01 * Jp[4] + W02 * Jp[7]),
            -(W00 * Jp[2] + W01 * Jp[5] + W02 * Jp[8]),
            -(W10 * Jp[0] + W11 * Jp[3] + W12 * Jp[6]),
            1.0 - (W10 * Jp[1] + W11 * Jp[4] + W12 * Jp[7]),
            -(W10 * Jp[2] + W11 * Jp[5] + W12 * Jp[8]),
            -(W20 * Jp[0] + W21 * Jp[3] + W22 * Jp[6]),
            -(W20 * Jp[1] + W21 * Jp[4] + W22 * Jp[7]),
            1.0 - (W20 * Jp[2] + W21 * Jp[5] + W22 * Jp[8]),
        )
        dv = _solve3(A, r)
        if dv is None:
            break
        lam = 1.0
        while True:
            vt = (v[0] - lam * dv[0], v[1] - lam * dv[1], v[2] - lam * dv[2])
            Ft, _, pt, rt = evaluate(vt, False)
            nt = abs(rt[0]) + abs(rt[1]) + abs(rt[2])
            if nt < nr or lam < 1e-6:
                break
            lam *= 0.5
        v, F, parts, r, nr = vt, Ft, pt, rt, nt
        if nr > tol_mps and it < max_it:
            Jp = evaluate(v)[1]  # the Jacobian only where another Newton step follows
    return v, F, parts, it, nr <= tol_mps


# ----------------------------------------------------------------------------------------------
# ground (landing gear on a floor)
# ----------------------------------------------------------------------------------------------


class Ground:
    """Landing-gear feet (points fixed in B) on the floor z = ``height_m`` (see
    :class:`~dsam_companion.config.sitl.GroundParams` for the force laws).

    :meth:`wrench` is called once per physics step with the state at the start of the step; it
    returns the feet's total force and torque on the base in B and advances the friction anchors
    (the only state of the model). The forces are explicit: the gear is soft enough for that at
    1 kHz (its fastest mode has omega h ~ 0.1)."""

    def __init__(self, p: GroundParams):
        self.params = p
        self.height = float(p.height_m)
        self.feet = [tuple(float(x) for x in f) for f in p.feet_body_m]
        self.k = float(p.stiffness_n_per_m)
        self.c = float(p.damping_n_s_per_m)
        self.w = float(p.damping_transition_m)
        self.mu = float(p.friction_mu)
        self.kt = float(p.tangential_stiffness_n_per_m)
        self.ct = float(p.tangential_damping_n_s_per_m)
        self.anchors: list[tuple[float, float] | None] = [None] * len(self.feet)
        self.force_world_n = (0.0, 0.0, 0.0)
        self.feet_in_contact = 0
        self._lowest = min(f[2] for f in self.feet)

    def reset(self) -> None:
        self.anchors = [None] * len(self.feet)
        self.force_world_n = (0.0, 0.0, 0.0)
        self.feet_in_contact = 0

    def rest_height_m(self, mass_kg: float, gravity_mps2: float) -> float:
        """Base CoG height of a level vehicle resting on the gear (equal load on every foot)."""
        return self.height - self._lowest - mass_kg * gravity_mps2 / (len(self.feet) * self.k)

    def wrench(self, q, v, R) -> tuple[tuple, tuple]:
        """(force in B, torque in B about the base CoG) of all feet; ``R`` is R_IB (9 floats, row
        major), ``v`` = [v_b world, omega_b body, ...]."""
        h0 = self.height
        zb = q[2]
        R6, R7, R8 = R[6], R[7], R[8]
        fbx = fby = fbz = tbx = tby = tbz = 0.0
        Fx = Fy = Fz = 0.0
        n_in = 0
        anchors = self.anchors
        for i, (px, py, pz) in enumerate(self.feet):
            d = h0 - (zb + R6 * px + R7 * py + R8 * pz)
            if d <= 0.0:
                anchors[i] = None
                continue
            n_in += 1
            wx, wy, wz = v[3], v[4], v[5]
            cx = wy * pz - wz * py
            cy = wz * px - wx * pz
            cz = wx * py - wy * px
            vx = v[0] + R[0] * cx + R[1] * cy + R[2] * cz
            vy = v[1] + R[3] * cx + R[4] * cy + R[5] * cz
            vz = v[2] + R6 * cx + R7 * cy + R8 * cz
            s = d / self.w if d < self.w else 1.0
            fn = self.k * d - s * self.c * vz
            if fn < 0.0:
                fn = 0.0
            x = q[0] + R[0] * px + R[1] * py + R[2] * pz
            y = q[1] + R[3] * px + R[4] * py + R[5] * pz
            a = anchors[i]
            if a is None:
                a = (x, y)
            ftx = -self.kt * (x - a[0]) - self.ct * vx
            fty = -self.kt * (y - a[1]) - self.ct * vy
            lim = self.mu * fn
            mag = math.sqrt(ftx * ftx + fty * fty)
            if mag > lim:  # sliding: Coulomb force, the anchor is dragged along
                sc = lim / mag
                ftx *= sc
                fty *= sc
                a = (x + ftx / self.kt, y + fty / self.kt)
            anchors[i] = a
            Fx += ftx
            Fy += fty
            Fz += fn
            # world -> B, torque p x F_B
            bx = R[0] * ftx + R[3] * fty + R6 * fn
            by = R[1] * ftx + R[4] * fty + R7 * fn
            bz = R[2] * ftx + R[5] * fty + R8 * fn
            fbx += bx
            fby += by
            fbz += bz
            tbx += py * bz - pz * by
            tby += pz * bx - px * bz
            tbz += px * by - py * bx
        self.force_world_n = (Fx, Fy, Fz)
        self.feet_in_contact = n_in
        return (fbx, fby, fbz), (tbx, tby, tbz)


# ----------------------------------------------------------------------------------------------
# disturbances
# ----------------------------------------------------------------------------------------------


class Disturbances:
    """Force (world, on the base CoG) and torque (B) disturbances at time t.

    ``sample(t, h)`` returns the values for the step [t, t + h) and advances the gust process
    (first-order Gauss-Markov per world axis, exact discretisation:
    g+ = g e^(-h/T) + std sqrt(1 - e^(-2h/T)) N(0, 1), started in its stationary distribution)."""

    def __init__(self, params: DisturbanceParams, rng: np.random.Generator):
        self.params = params
        self._rng = rng
        self.wind = tuple(float(x) for x in params.wind_force_world_n)
        self.torque = tuple(float(x) for x in params.constant_torque_body_nm)
        self.gust_std = tuple(float(x) for x in params.gust_std_n)
        self.has_gust = any(x > 0.0 for x in self.gust_std)
        self.T = float(params.gust_time_constant_s)
        self.gust = [
            float(self.gust_std[i] * rng.standard_normal()) if self.has_gust else 0.0 for i in range(3)
        ]
        self.fp = [
            (
                p.t_start_s,
                p.t_start_s + p.duration_s,
                tuple(float(x) for x in p.force_world_n),
                p.shape == "smooth",
            )
            for p in params.force_pulses
        ]
        self.tp = [
            (
                p.t_start_s,
                p.t_start_s + p.duration_s,
                tuple(float(x) for x in p.torque_body_nm),
                p.shape == "smooth",
            )
            for p in params.torque_pulses
        ]
        self._h = None
        self._a = 0.0
        self._b = 0.0
        self._noise = np.empty((0, 3))
        self._ni = 0

    @staticmethod
    def _pulse(t: float, pulses) -> tuple[float, float, float]:
        x = y = z = 0.0
        for t0, t1, f, smooth in pulses:
            if t0 <= t < t1:
                k = math.sin(math.pi * (t - t0) / (t1 - t0)) ** 2 if smooth else 1.0
                x += k * f[0]
                y += k * f[1]
                z += k * f[2]
        return x, y, z

    def sample(self, t: float, h: float) -> tuple[tuple, tuple]:
        fx, fy, fz = self.wind
        if self.has_gust:
            fx += self.gust[0]
            fy += self.gust[1]
            fz += self.gust[2]
            if self._h != h:
                self._a = math.exp(-h / self.T)
                self._b = math.sqrt(1.0 - self._a * self._a)
                self._h = h
            if self._ni >= self._noise.shape[0]:
                self._noise = self._rng.standard_normal((1024, 3))
                self._ni = 0
            z = self._noise[self._ni]
            self._ni += 1
            for i in range(3):
                self.gust[i] = self.gust[i] * self._a + self.gust_std[i] * self._b * float(z[i])
        tx, ty, tz = self.torque
        if self.fp:
            px, py, pz = self._pulse(t, self.fp)
            fx += px
            fy += py
            fz += pz
        if self.tp:
            px, py, pz = self._pulse(t, self.tp)
            tx += px
            ty += py
            tz += pz
        return (fx, fy, fz), (tx, ty, tz)
