"""The NMPC's solver: one Gauss–Newton RTI step of the OCP (:mod:`.ocp`) per call, compiled
or interpreted, warm-started (:mod:`.warm_start`), with its fallbacks (:mod:`.fallback`), on
the caller's thread (:meth:`NmpcFF.solve`) or on the compiled library's worker thread
(:meth:`NmpcFF.start`). See :mod:`dsam_companion.control.nmpc` for the method.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ... import codegen as _codegen
from ...config.controller import ControllerParams
from ...config.vehicle import VehicleParams
from ...model import DSAMModel
from ...model.state import NX, X_ETA, X_POS, X_QUAT
from ...reference.window import NP, NU, NmpcReference
from .fallback import Outcome
from .ocp import NTHETA, Ocp, theta_vector
from .solution import NmpcSolution, usable
from .warm_start import WarmStart


def _hpipm_options(user: dict | None) -> dict:
    opts = {"mode": "speed_abs", "iter_max": 30, "warm_start": 0}
    if user:
        opts.update(user)
    return opts


def _wrench6(f_dist_world, m_dist_body) -> np.ndarray:
    """[F_dist (world, N); M_dist (body, N m)] as the OCP's w_dist input."""
    return np.r_[np.asarray(f_dist_world, float).reshape(3), np.asarray(m_dist_body, float).reshape(3)]


@dataclass
class _Step:
    """One step's checked inputs and warm start (``NmpcFF._begin``)."""

    t0: float  # time.perf_counter() at the start
    x0: np.ndarray
    P: np.ndarray
    F_hat: np.ndarray
    Xg: np.ndarray
    Ug: np.ndarray
    shift_s: float
    step_size: float


class NmpcJob:
    """A step started by :meth:`NmpcFF.start`."""

    def __init__(self, solver: NmpcFF | None, step: _Step | None, solution: NmpcSolution | None = None):
        self._solver = solver
        self.step = step
        self._solution = solution

    @classmethod
    def finished(cls, solution: NmpcSolution) -> NmpcJob:
        return cls(None, None, solution)

    def done(self) -> bool:
        """Whether ``result()`` would return without waiting."""
        return self._solution is not None or self._solver._worker.done()

    def result(self, timeout_s: float | None = None) -> NmpcSolution | None:
        """The step's solution (or fallback, as :meth:`NmpcFF.solve` returns it), waiting up to
        ``timeout_s`` (None: as long as it takes); None if it is still running then. Taking it
        again returns the same solution."""
        if self._solution is None:
            self._solution = self._solver._collect(self, timeout_s)
        return self._solution


class NmpcFF:
    """The NMPC-FF controller (see :mod:`dsam_companion.control.nmpc`). ``solve(x0, ref)`` runs one RTI step.

    Arguments: ``force_in_dynamics`` / ``force_in_cost`` select the ablations of 5-1-4;
    ``codegen`` True (compile, raise if impossible), False (interpreted) or "auto" (compile; if
    that is impossible — no gcc, generated code of an unsupported CasADi version — interpreted,
    with a warning); ``substeps`` RK4 sub-steps per stage;
    ``deadline_s`` a step slower than this counts as failed (default one NMPC period);
    ``max_shifted_fallbacks`` consecutive failures answered by the shifted plan before hover;
    ``shift_s`` warm-start advance per call (default one NMPC period); ``initial_guess`` "hold"
    or "rollout"; ``hpipm_options`` overrides of the HPIPM options (changes the compiled code);
    ``cache_dir`` for the compiled library; ``model`` an existing DSAMModel of ``vehicle``;
    ``worker_cpus`` the CPUs of :meth:`start`'s worker thread (None: wherever its creator may run).

    Not thread-safe: one instance per thread (the compiled library's QP status is a static).
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        controller: ControllerParams,
        *,
        force_in_dynamics: bool = True,
        force_in_cost: bool = True,
        codegen: bool | str = "auto",
        substeps: int = 1,
        deadline_s: float | None = None,
        max_shifted_fallbacks: int = 5,
        shift_s: float | None = None,
        initial_guess: str = "hold",
        hpipm_options: dict | None = None,
        cache_dir=None,
        model: DSAMModel | None = None,
        worker_cpus=None,
    ):
        if substeps < 1:
            raise ValueError("substeps must be >= 1")
        if max_shifted_fallbacks < 0:
            raise ValueError("max_shifted_fallbacks must be >= 0")
        self.vehicle = vehicle
        self.controller = controller
        self.model = model if model is not None else DSAMModel(vehicle)
        nm = controller.nmpc
        self.N = int(nm.horizon_steps)
        self.step_s = float(nm.step_s)
        period = 1.0 / controller.rates.nmpc_rate_hz
        self.deadline_s = period if deadline_s is None else float(deadline_s)
        self.shift_s = period if shift_s is None else float(shift_s)
        self.max_shifted_fallbacks = int(max_shifted_fallbacks)
        # fault injection (tests, ``[fault_injection]`` of a campaign): every step fails as an
        # HPIPM failure would, so the fallbacks run exactly as on a real failure
        self.inject_failure = False
        if initial_guess not in ("hold", "rollout"):
            raise ValueError("initial_guess must be 'hold' or 'rollout'")
        self.initial_guess = initial_guess
        self.force_in_dynamics = bool(force_in_dynamics)
        self.force_in_cost = bool(force_in_cost)
        self._ocp = Ocp(self.model, self.N, self.step_s, substeps)
        self.u_min = self._ocp.u_min.copy()
        self.u_max = self._ocp.u_max.copy()
        self.theta = self._theta(controller)
        self._build_qp(hpipm_options)
        self._compile(codegen, cache_dir)
        self._worker: _codegen.NativeWorker | None = None  # started by the first start()
        self.worker_cpus = None if worker_cpus is None else set(worker_cpus)
        self._job: NmpcJob | None = None
        if self.codegen:
            self._bind()
        self._warm = WarmStart(self.N, self.step_s)
        self._outcome = Outcome(self.N, self.step_s, self._warm, self.hover_input)
        self.reset()
        self._warm_up()

    # -- construction helpers -------------------------------------------------------------------
    def _build_qp(self, hpipm_options: dict | None) -> None:
        """The QP functions of one RTI step and the HPIPM solver of their structure."""
        qp_build, update = self._ocp.build_functions()
        self._qp_build, self._update = qp_build, update
        self._rollout = self._ocp.rollout()
        hpipm = _hpipm_options(hpipm_options)
        # structure of the QP
        sp = qp_build.sparsity_out
        h_sp, a_sp = sp("h"), sp("a")
        N = self.N
        qp_opts = {
            "N": N,
            "nx": [0] + [NX] * N,
            "nu": [NU] * N + [0],
            "ng": [0] * (N + 1),
            "hpipm": hpipm,
            "error_on_fail": False,
        }
        self._conic = ca.conic("nmpc_qp", "hpipm", {"h": h_sp, "a": a_sp}, qp_opts)

    def _compile(self, codegen: bool | str, cache_dir) -> None:
        """The compiled RTI step (``codegen`` True/"auto"), or None for the interpreted one."""
        if codegen not in (True, False, "auto"):
            raise ValueError("codegen must be True, False or 'auto'")
        self._compiled = None
        self.last_compiled_call_s = float("nan")  # wall time of the compiled call inside the last step
        # the worker thread's CPU time in it (start(); below the wall time: the worker waited for a CPU)
        self.last_compiled_call_cpu_s = float("nan")
        if codegen is not False:
            try:
                self._compiled = _codegen.compile_cached(
                    self._rti_function(), link_hpipm=True, directory=cache_dir, worker=True
                )
            except _codegen.CodegenError as exc:
                if codegen is True:
                    raise
                warnings.warn(
                    f"NmpcFF: no compiled solver ({exc}); using the interpreted one (about 5x slower)",
                    RuntimeWarning,
                    stacklevel=3,
                )
        self.codegen = self._compiled is not None

    def _bind(self) -> None:
        """The compiled function's input and output buffers and its call on them."""
        self._rti = self._compiled.function
        f = self._rti
        self._buf_in = [np.zeros(f.sparsity_in(i).nnz()) for i in range(f.n_in())]
        self._buf_out = [np.zeros(f.sparsity_out(i).nnz()) for i in range(f.n_out())]
        self._run = self._compiled.bind(self._buf_in, self._buf_out)
        self._buf_in[5][:] = self.theta

    def _theta(self, c: ControllerParams) -> np.ndarray:
        return theta_vector(c, self.force_in_dynamics, self.force_in_cost)

    def _rti_function(self) -> ca.Function:
        """The whole RTI step as one MX function (for code generation)."""
        N = self.N
        x0 = ca.MX.sym("x0", NX)
        Xg = ca.MX.sym("Xg", NX, N)
        Ug = ca.MX.sym("Ug", NU, N)
        P = ca.MX.sym("P", NP, N + 1)
        F_hat = ca.MX.sym("F_hat", 3)
        th = ca.MX.sym("theta", NTHETA)
        wd = ca.MX.sym("w_dist", 6)
        h, g, a, b, lbx, ubx, cost, max_gap = self._qp_build(x0, Xg, Ug, P, F_hat, th, wd)
        sol = self._conic(h=h, g=g, a=a, lba=b, uba=b, lbx=lbx, ubx=ubx)
        X, U = self._update(Xg, Ug, sol["x"], th[36])
        # the multipliers are outputs so that the generated HPIPM code never writes through NULL
        return ca.Function(
            "dsam_nmpc_rti",
            [x0, Xg, Ug, P, F_hat, th, wd],
            [X, U, cost, max_gap, sol["lam_a"], sol["lam_x"], sol["cost"]],
            ["x0", "Xg", "Ug", "P", "F_hat", "theta", "w_dist"],
            ["X", "U", "cost", "max_gap", "lam_a", "lam_x", "qp_cost"],
        )

    def _warm_up(self):
        """A throw-away step at hover. CasADi 3.8.2's generated HPIPM code left option fields
        uninitialised, so early calls could fail at random; :mod:`dsam_companion.codegen` patches the cause,
        and this call stays as cheap insurance (it also loads every page of the library)."""
        x = self.hover_state()
        ref = NmpcReference.stationary(self, x)
        self.solve(x, ref)
        self.reset()

    # -- public helpers ---------------------------------------------------------------------------
    @property
    def worker_native_id(self) -> int | None:
        """The OS thread id of :meth:`start`'s worker thread (None before the first start)."""
        return None if self._worker is None else self._worker.native_id

    @property
    def library_path(self):
        """Path of the compiled shared library (None in interpreted mode)."""
        return self._compiled.path if self._compiled is not None else None

    @property
    def nx(self) -> int:
        return NX

    @property
    def nu(self) -> int:
        return NU

    def hover_input(self, eta_rad) -> np.ndarray:
        """[G~1^-1 hover speeds for eta, eta] clipped to the bounds; arm-centred hover speeds if
        eta cannot hover."""
        eta = np.clip(np.asarray(eta_rad, dtype=float).reshape(2), self.u_min[4:], self.u_max[4:])
        try:
            w = self.model.hover_rotor_speeds(eta)
        except ValueError:
            w = self.model.hover_rotor_speeds(np.zeros(2))
        return np.r_[np.clip(w, self.u_min[:4], self.u_max[:4]), eta]

    def hover_state(self, position=(0.0, 0.0, 1.0), eta=(0.0, 0.0)) -> np.ndarray:
        x = np.zeros(NX)
        x[X_POS] = position
        x[X_QUAT] = [1.0, 0.0, 0.0, 0.0]
        x[X_ETA] = eta
        return x

    def ee_position_direction(self, x) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position and x axis (world) of a state (17,)."""
        x = np.asarray(x, dtype=float).reshape(NX)
        p, R = self.model.ee_pose(np.r_[x[X_POS], x[X_QUAT], x[X_ETA]])
        return p, R[:, 0]

    def discrete_dynamics(
        self, x, u, f_ee_world=(0.0, 0.0, 0.0), f_dist_world=(0.0, 0.0, 0.0), m_dist_body=(0.0, 0.0, 0.0)
    ) -> np.ndarray:
        """f_d of the OCP (RK4 over step_s, quaternion renormalised) with a given end-effector force
        and disturbance wrench on the base."""
        th = self.theta
        wd = _wrench6(f_dist_world, m_dist_body)
        return np.asarray(
            self._ocp.f_disc(
                np.asarray(x, float), np.asarray(u, float), np.asarray(f_ee_world, float), th[32], th[33], wd
            )
        ).reshape(NX)

    def continuous_dynamics(
        self, x, u, f_ee_world=(0.0, 0.0, 0.0), f_dist_world=(0.0, 0.0, 0.0), m_dist_body=(0.0, 0.0, 0.0)
    ) -> np.ndarray:
        th = self.theta
        wd = _wrench6(f_dist_world, m_dist_body)
        return np.asarray(
            self._ocp.f_cont(
                np.asarray(x, float), np.asarray(u, float), np.asarray(f_ee_world, float), th[32], th[33], wd
            )
        ).reshape(NX)

    def dynamics_force(self, ref: NmpcReference) -> np.ndarray:
        """(N+1, 3) contact force F_c,dyn = i_c F_ref the OCP puts in each stage's dynamics (4-9)."""
        P = ref.stage_matrix(self.N)
        return np.asarray(self._ocp.force_dyn.map(self.N + 1)(P.T, self.theta)).T

    def objective(self, x_traj, u_traj, ref: NmpcReference) -> float:
        """The OCP objective (4-15) of a trajectory."""
        P = ref.stage_matrix(self.N)
        F_hat = np.asarray(ref.F_hat, float)
        total = 0.0  # (the disturbance wrench enters the dynamics, not the cost)
        for k in range(self.N):
            total += float(self._ocp.stage_cost(x_traj[k], u_traj[k], P[k], F_hat, self.theta))
        return total + float(self._ocp.term_cost(x_traj[self.N], P[self.N], F_hat, self.theta))

    def set_tuning(self, controller: ControllerParams) -> None:
        """Switch to another tuning (weights, contact constants, arm model gains) of the same
        horizon and step without rebuilding: they are runtime parameters."""
        if controller.nmpc.horizon_steps != self.N or controller.nmpc.step_s != self.step_s:
            raise ValueError("set_tuning: horizon_steps and step_s must match; build a new NmpcFF")
        self.theta = self._theta(controller)
        self.controller = controller

    def time_compiled_step(self) -> float:
        """Re-run the compiled RTI function on the inputs of the last compiled call and return
        its wall time in s (for benchmarks; the solver state is not changed)."""
        if not self.codegen:
            raise RuntimeError("time_compiled_step needs codegen=True")
        t = time.perf_counter()
        self._run()
        return time.perf_counter() - t

    def reset(self):
        """Forget the warm start and the failure history (a job in flight is waited for and
        dropped)."""
        job = getattr(self, "_job", None)
        if job is not None:
            self._worker.wait(None)
            self._job = None
        self._w_dist = np.zeros(6)  # [F_dist; M_dist] of the current solve
        self._warm.forget()
        self._outcome.reset()

    # -- the step ---------------------------------------------------------------------------------
    def _check_x0(self, x0) -> np.ndarray:
        x0 = np.array(x0, dtype=float)  # a copy
        if x0.shape != (NX,):
            raise ValueError(f"x0: shape {x0.shape}, expected ({NX},)")
        if not np.isfinite(x0).all():
            raise ValueError("x0: non-finite values")
        q = x0[X_QUAT]
        nq = math.sqrt(float(q @ q))
        if abs(nq - 1.0) > 1e-3:
            raise ValueError(f"x0: quaternion norm {nq:.6f}, expected a unit quaternion")
        q /= nq
        return x0

    def _initial_guess(self, x0, P):
        """Inputs from the reference (clipped to the bounds), states by rolling the discrete
        dynamics forward from x0 (all gaps zero)."""
        Ug = np.clip(P[: self.N, 17:23], self.u_min, self.u_max)
        if self.initial_guess == "rollout":
            X = np.asarray(self._rollout(x0, Ug.T, P.T, self.theta, self._w_dist)).T
            if np.all(np.isfinite(X)):
                return X, Ug
        return np.tile(x0, (self.N, 1)), Ug

    def _load(self, x0, Xg, Ug, P, F_hat, step_size) -> None:
        """Write one step's inputs into the compiled function's buffers."""
        b_in = self._buf_in
        b_in[0][:] = x0
        b_in[1][:] = Xg.reshape(-1)  # (N, 17) C order == CasADi's column-major 17 x N
        b_in[2][:] = Ug.reshape(-1)
        b_in[3][:] = P.reshape(-1)
        b_in[4][:] = F_hat
        b_in[5][:] = self.theta
        b_in[5][36] = step_size
        b_in[6][:] = self._w_dist

    def _outputs(self, rc: int):
        """(X (N,17), U (N,6), cost, max_gap, status, iters) of the compiled call that returned
        ``rc``; X is None if the compiled function itself reported an error."""
        if rc != 0:
            return None, None, float("nan"), float("nan"), -1, -1
        b_out = self._buf_out
        status, iters = self._compiled.qp_info()[0:2]
        return (
            b_out[0].reshape(self.N, NX).copy(),
            b_out[1].reshape(self.N, NU).copy(),
            float(b_out[2][0]),
            float(b_out[3][0]),
            status,
            iters,
        )

    def _call(self, x0, Xg, Ug, P, F_hat, step_size=1.0):
        """One RTI step from the guess (Xg: x_1..x_N, Ug: u_0..u_{N-1}).
        Returns (X (N,17), U (N,6), cost, max_gap, status, iters); X is None if the compiled
        function itself reported an error."""
        if self.codegen:
            self._load(x0, Xg, Ug, P, F_hat, step_size)
            t = time.perf_counter()
            rc = self._run()
            self.last_compiled_call_s = time.perf_counter() - t
            return self._outputs(rc)
        wd = self._w_dist
        h, g, a, b, lbx, ubx, cost, gap = self._qp_build(x0, Xg.T, Ug.T, P.T, F_hat, self.theta, wd)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = self._conic(h=h, g=g, a=a, lba=b, uba=b, lbx=lbx, ubx=ubx)
        st = self._conic.stats()
        status, iters = int(st.get("return_status", -1)), int(st.get("iter_count", -1))
        X, U = self._update(Xg.T, Ug.T, sol["x"], step_size)
        return np.asarray(X).T.copy(), np.asarray(U).T.copy(), float(cost), float(gap), status, iters

    def _begin(self, x0, ref: NmpcReference, shift_s, step_size) -> _Step:
        """Validate one step's inputs and form its warm start."""
        t0 = time.perf_counter()
        x0 = self._check_x0(x0)
        P = ref.stage_matrix(self.N)
        F_hat = np.asarray(ref.F_hat, dtype=float)
        if F_hat.shape != (3,) or not np.all(np.isfinite(F_hat)):
            raise ValueError(f"NmpcReference.F_hat: expected 3 finite numbers, got {ref.F_hat!r}")
        wd = self._w_dist
        for sl, name in ((slice(0, 3), "F_dist"), (slice(3, 6), "M_dist")):
            a = np.asarray(getattr(ref, name, (0.0, 0.0, 0.0)), dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"NmpcReference.{name}: expected 3 finite numbers, got {a!r}")
            wd[sl] = a
        if not 0.0 < step_size <= 1.0:
            raise ValueError(f"step_size must be in (0, 1], got {step_size!r}")
        shift = self.shift_s if shift_s is None else float(shift_s)
        if shift < 0.0 or not np.isfinite(shift):
            raise ValueError(f"shift_s must be a finite number >= 0, got {shift!r}")
        if self._warm.X is None:
            Xg, Ug = self._initial_guess(x0, P)
        else:  # the last valid iterate, advanced by the time since it was computed
            Xg, Ug = self._warm.advanced(x0, shift)
        return _Step(t0, x0, P, F_hat, Xg, Ug, shift, float(step_size))

    def solve(
        self,
        x0,
        ref: NmpcReference,
        *,
        iterations: int = 1,
        shift_s: float | None = None,
        step_size: float = 1.0,
    ) -> NmpcSolution:
        """One RTI step from the measured state ``x0`` (17,) for the reference ``ref``.

        ``iterations`` > 1 runs that many SQP iterations at this x0 (tests, initialisation);
        ``shift_s`` is how far the previous solution is advanced for the warm start (default:
        ``self.shift_s``, one NMPC period); ``step_size`` in (0, 1] damps the SQP step (1: the
        plain Gauss–Newton RTI; see the package doc on local convergence). Never raises for
        numerical trouble (see the package doc for the fallbacks); raises ValueError for
        malformed inputs."""
        st = self._begin(x0, ref, shift_s, step_size)
        Xg, Ug = st.Xg, st.Ug
        out = None
        for _ in range(max(1, int(iterations))):
            out = self._call(st.x0, Xg, Ug, st.P, st.F_hat, step_size)
            if not usable(out):
                break
            Xg, Ug = out[0], out[1]
        return self._conclude(st, out, time.perf_counter() - st.t0)

    def start(self, x0, ref: NmpcReference, *, shift_s: float | None = None) -> NmpcJob:
        """:meth:`solve` (one RTI iteration) in the background: the inputs are checked and the
        warm start formed now, in the caller's thread; the compiled step runs on the solver's
        worker thread, a POSIX thread of the compiled library that never takes the GIL
        (:class:`~dsam_companion.codegen.NativeWorker`); :meth:`NmpcJob.result` waits for it and concludes the step exactly as
        ``solve`` does. One job at a time: take its result before the next ``start``,
        ``solve`` or ``reset``. Without the compiled solver the step runs here and now."""
        if self._job is not None:
            raise RuntimeError("NmpcFF.start: the previous job's result() was not taken")
        if not self.codegen:
            return NmpcJob.finished(self.solve(x0, ref, shift_s=shift_s))
        st = self._begin(x0, ref, shift_s, 1.0)
        self._load(st.x0, st.Xg, st.Ug, st.P, st.F_hat, 1.0)
        if self._worker is None:
            self._worker = self._compiled.worker(self._run, self.worker_cpus)
        self._job = job = NmpcJob(self, st)
        self._worker.submit()
        return job

    def _collect(self, job: NmpcJob, timeout_s: float | None) -> NmpcSolution | None:
        if not self._worker.wait(timeout_s):
            return None
        rc, t_call0, t_call1, cpu_s = self._worker.result()
        self._job = None
        self.last_compiled_call_s = t_call1 - t_call0
        self.last_compiled_call_cpu_s = cpu_s
        st = job.step
        # the step's own time: from its start to the compiled call's end, plus the conclusion
        # (not the time the caller let the finished job wait)
        return self._conclude(st, self._outputs(rc), t_call1 - st.t0)

    def _conclude(self, st: _Step, out, elapsed_s: float) -> NmpcSolution:
        """The solution (or fallback) of a step whose last call returned ``out`` after
        ``elapsed_s`` of work; updates the warm start and the failure history. The solution's
        ``solve_time_s`` is ``elapsed_s`` plus this conclusion."""
        t = time.perf_counter()
        sol = self._outcome.conclude(
            st.x0,
            st.shift_s,
            out,
            elapsed_s,
            inject_failure=self.inject_failure,
            deadline_s=self.deadline_s,
            max_shifted_fallbacks=self.max_shifted_fallbacks,
        )
        sol.solve_time_s += time.perf_counter() - t
        return sol
