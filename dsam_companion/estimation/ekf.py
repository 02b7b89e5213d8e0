"""Error-state EKF: IMU as the prediction input, mocap pose as the measurement; the filter object
(buffers, delayed measurements, gating and re-anchoring, health, interfaces). The model, its
Jacobians and the measurement model are the pure functions of :mod:`.ekf_math` (state layout,
sensor models and propagation are described there).

The error state is injected into the nominal state after every update and reset to zero, so the
quaternion only ever changes multiplicatively and stays on the unit sphere.

filterpy: a ``KalmanFilter`` (``self.kf``) holds the error-state filter: ``kf.P`` is the
15 x 15 error-state covariance (always the current one; it is a view of a ring-buffer slot that
is reused later, so copy it, or use ``covariance``, to keep it), ``kf.H`` the measurement
Jacobian, ``kf.R`` the mocap noise, ``kf.x`` the error-state mean (zero between updates). The
measurement update is ``kf.update`` (Joseph form P = (I - K H) P (I - K H)^T + K R K^T) with the
innovation as the measurement of the zero prior mean; the injection of its mean into the nominal
state and the attitude reset of the covariance follow in this module. (In ``"linear"``
re-propagation the newer buffered states receive the update as its correction carried forward,
see :mod:`.ekf_buffer`; the posterior at the capture time is then formed by ``kf.update`` only
when a later pose starts there.) The prediction
P = F P F^T + Q is filterpy's equation, evaluated by compiled code into the ring-buffer slot of
the sample (``kf.predict`` is generic and allocates; it would cost more than the whole
specialised prediction); the tests pin it against ``KalmanFilter.predict``. The gate and the
gain for carrying an update forward come from one Cholesky factorisation of S
(:func:`.ekf_math.innovation_gain`).

Latency and the ring buffer: see :mod:`.ekf_buffer`. The IMU's own delay: a frame stamped t
carries IMU data measured ``imu.delay_s`` earlier (the sensor's delay, half the window the FC
averages); the sample is placed there, on the mocap's time base, and :meth:`output` carries the
estimate on to t with that sample held (:func:`.ekf_math.step`). Unplaced, the estimate's
attitude lags by omega * delay: at 4 rad/s and 1.5 ms a 6 mrad innovation against 2 mrad mocap
noise, and the health monitor's NIS test fails in a fast oscillation the vehicle rides out.

A mocap orientation offset is not estimated (``dsam-companion calibrate-mocap`` measures it, the
core removes it). Consistency and the adapted mocap noise: ``monitor`` (:mod:`.ekf_health`).

Dropouts: without poses the filter runs on the IMU alone, the covariance grows, and ``stale`` is
set once no pose captured within ``mocap.stale_after_s`` was accepted. Outliers: a pose whose
innovation's squared Mahalanobis distance exceeds the chi-square (6 dof) quantile
``gating.confidence`` is rejected and counted (as is one whose S is not positive definite);
``gating.max_consecutive_rejections`` rejections in a row re-anchor position and attitude on the
mocap (a lost filter must not ignore mocap forever). Bad inputs (non-finite, wrong shape,
non-unit quaternion, time going backwards) are counted and dropped, never raised.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from ..codegen import FastFunction
from ..config.estimation import EstimationParams
from .ekf_buffer import DelayBuffer
from .ekf_health import InnovationMonitor
from .ekf_math import (  # noqa: F401 - the model's names are part of this module's API
    MEASUREMENT_JACOBIAN,
    P_,
    Q_,
    boxminus,
    boxplus,
    boxplus_into,
    gravity_vector,
    initial_covariance_diagonal,
    innovation_gain,
    measurement_residual,
    prediction_function,
    process_noise_basis,
    propagate,
    step,
    transition_matrix,
)
from .ekf_results import EkfCounters, EkfOutput, MocapUpdate  # noqa: F401 - part of this module's API

_step = step  # the name the compiled-path tests import
_D6 = np.arange(6)


_JUDGED = frozenset({MocapUpdate.ACCEPTED, MocapUpdate.GATED, MocapUpdate.REANCHORED})


# ----------------------------------------------------------------------------------------------
# The filter
# ----------------------------------------------------------------------------------------------
class ErrorStateEkf(DelayBuffer):
    """IMU/mocap error-state EKF with latency compensation (see the module docstring).

    ``predict(t_s, gyro, specific_force)`` at the IMU rate; ``update_mocap(t_capture_s, p, q)``
    whenever a pose arrives (capture time in the IMU's time base); ``output()`` for the controller.
    The filter initializes itself from the first valid pose (velocity and biases zero).
    """

    def __init__(self, params: EstimationParams, gravity_mps2: float):
        if isinstance(gravity_mps2, bool) or not isinstance(gravity_mps2, (int, float)):
            raise ValueError(f"gravity_mps2 must be a number, got {gravity_mps2!r}")
        if not (math.isfinite(gravity_mps2) and gravity_mps2 > 0):
            raise ValueError(f"gravity_mps2 must be finite and > 0, got {gravity_mps2!r}")
        self.params = params
        self._g = gravity_vector(gravity_mps2)
        self._chi2 = params.gating.chi2_threshold
        self._max_rejections = params.gating.max_consecutive_rejections
        self._stale_after = params.mocap.stale_after_s
        self._max_dt = params.imu.max_dt_s
        self._imu_delay = params.imu.delay_s
        self._linear = params.buffer.repropagation == "linear"
        m = params.mocap
        kf = KalmanFilter(dim_x=15, dim_z=6)
        kf.H = MEASUREMENT_JACOBIAN.copy()
        kf.R = np.diag([m.position_std_m**2] * 3 + [m.attitude_std_rad**2] * 3)
        self._R = kf.R.copy()
        self.kf = kf
        self._r_last, self._hph_last = np.zeros(6), np.zeros(6)  # the newest pose's r, diag(H P H^T)
        # Discrete process noise Qd(dt) = [dt, dt^2, dt^3] @ _Q123. Two cached Qd(dt): the regular
        # IMU period stays cached while the odd partial steps to capture times use the other entry
        # (most recently used first). Entries [dt, Qd, Qd flat].
        self._Q123 = process_noise_basis(params.process_noise_density)
        self._qcache = []
        for _ in range(2):
            Q = np.zeros((15, 15))
            self._qcache.append([-1.0, Q, Q.reshape(225)])
        # the per-sample prediction (state, transition matrix, covariance) compiled
        self._predict_fast = FastFunction(prediction_function(self._g))
        self._P0_diag = initial_covariance_diagonal(params.initial)
        self._init_buffer(params.buffer.samples)
        self._init_state()
        self._init_scratch()

    def _init_state(self) -> None:
        """The current estimate, the node of the newest accepted pose, and the input bookkeeping."""
        # Current state, at time self._t with the IMU sample self._u there. self._x and self._P
        # (which is also kf.P) refer to the newest buffer slot once a sample has been propagated,
        # else to the own buffers _xo, _Po; self._u is never written in place either (it is
        # rebound to a buffer slot or a fresh array).
        self._xo = np.zeros(16)
        self._xo[6] = 1.0
        self._Po = self.kf.P
        self._x = self._xo
        self._P = self._Po
        self._t = math.nan
        self._u = np.zeros(6)
        self._t_imu_last: float | None = None
        self._u_last = np.zeros(6)
        self._uin = np.empty(6)
        self.initialized = False
        # The node of the newest accepted pose: time, IMU there, posterior state and covariance
        # (own buffers, swapped with the scratch _xc, _Pc).
        self._n_t = -math.inf
        self._n_u = np.zeros(6)
        self._n_x = np.zeros(16)
        self._n_P = np.zeros((15, 15))
        # 'linear': the node may hold the prior at its time and the innovation r, the update not
        # yet applied (only a later pose that starts from the node needs the posterior there;
        # _node_posterior).
        self._n_residual: np.ndarray | None = None
        self._t_last_mocap = -math.inf
        self._pending: tuple[float, np.ndarray, np.ndarray] | None = None
        self._consecutive_rejections = 0
        self.last_mahalanobis2 = math.nan
        self.counters = EkfCounters()
        self.monitor = InnovationMonitor(self.params.health, self.params.adaptation, np.diag(self._R))

    def _init_scratch(self) -> None:
        """Scratch for the delayed update: state and covariance at the capture time, the partial
        step's transition matrix, [P H^T; r] (16 x 6, so that its transpose is the Fortran-order
        right-hand side of the Cholesky solve), S, the attitude reset Jacobian (identity outside
        its dtheta block), K [U^T, r] for _transport, and products."""
        self._xc = np.zeros(16)
        self._Pc = np.zeros((15, 15))
        self._Phic = np.eye(15)
        self._Phio = np.eye(15)  # (written by the output's step, never read)
        self._Bt = np.zeros((16, 6))
        self._S = np.zeros((6, 6))
        self._Gr = np.eye(15)
        self._T = np.zeros((15, 15))
        self._KE = np.zeros((15, 7))

    # -- inputs ---------------------------------------------------------------------------------
    def predict(self, t_s: float, gyro_rad_s_body, specific_force_mps2_body) -> bool:
        """Add one IMU sample (raw gyro rad/s and specific force m/s^2, body axes) of the frame
        stamped ``t_s`` and propagate to it. The sample is placed at ``t_s - imu.delay_s``, when
        it was measured (the estimate's time ``t_s`` is then that), so that it lines up with the
        mocap's capture times. False (and counted) if the sample is invalid or not after the last."""
        u = self._uin
        try:
            t = float(t_s) - self._imu_delay
            if np.shape(gyro_rad_s_body) != (3,) or np.shape(specific_force_mps2_body) != (3,):
                raise ValueError("shape")
            u[0:3] = gyro_rad_s_body
            u[3:6] = specific_force_mps2_body
        except (TypeError, ValueError):
            self.counters.imu_invalid += 1
            return False
        a, b, c, d, e, f = u.tolist()
        if not (math.isfinite(t) and math.isfinite(a + b + c + d + e + f)):
            self.counters.imu_invalid += 1
            return False
        t_last = self._t_imu_last
        if t_last is not None:
            if t <= t_last:
                self.counters.imu_out_of_order += 1
                return False
            if t - t_last > self._max_dt:
                self.counters.imu_gaps += 1
        self.counters.imu_samples += 1
        i = self._head + 1
        if i == self._N:
            i = 0
        self._rt[i] = t
        ui = self._ruv[i]
        ui[:] = u
        self._rcorr[i] = self._corr_id
        if self.initialized:
            f = self._predict_fast  # _step and _cov_step in one compiled call
            a = f.inputs
            a[0][:] = self._x
            a[1][:] = self._u
            a[2][:] = ui
            dt = t - self._t
            a[3][0] = dt
            a[4][:] = self._P.reshape(225)
            a[5][:] = self._qd(dt).reshape(225)
            f()
            x = self._rxv[i]
            x[:] = f.outputs[0]
            self._rPhiv[i].reshape(225)[:] = f.outputs[1]
            P = self._rPv[i]
            P.reshape(225)[:] = f.outputs[2]
            self._x = x
            self._P = self.kf.P = P
            self._t = t
            self._u = ui
            self._rvalid[i] = True
        else:
            self._rvalid[i] = False
        self._head = i
        if self._count < self._N:
            self._count += 1
        self._t_imu_last = t
        self._u_last = ui
        if self._pending is not None and self._pending[0] <= t:
            tc, p, q = self._pending
            self._pending = None
            self._count_mocap(
                self._apply_delayed(tc, p, q) if self.initialized else self._initialize(tc, p, q)
            )
        return True

    def predict_imu(self, sample) -> bool:
        """:meth:`predict` for any object with ``t_s, gyro_rad_s_body, specific_force_mps2_body``."""
        return self.predict(sample.t_s, sample.gyro_rad_s_body, sample.specific_force_mps2_body)

    def update_mocap(self, t_capture_s: float, p_world_m, q_wxyz) -> MocapUpdate:
        """Fuse one pose (q_IB, w x y z) captured at ``t_capture_s`` (IMU time base)."""
        res = self._update_mocap(t_capture_s, p_world_m, q_wxyz)
        self._count_mocap(res)
        return res

    def update_mocap_sample(self, sample) -> MocapUpdate:
        """:meth:`update_mocap` for an object with ``t_capture_s, occluded, p_world_m, q_wxyz``
        (a :class:`dsam_companion.io.mocap.MocapReading` or the SITL's ``MocapSample``)."""
        if bool(getattr(sample, "occluded", False)):
            self._count_mocap(MocapUpdate.OCCLUDED)
            return MocapUpdate.OCCLUDED
        return self.update_mocap(sample.t_capture_s, sample.p_world_m, sample.q_wxyz)

    # -- outputs --------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Time of the current estimate (the newest IMU sample once initialized; NaN before)."""
        return self._t

    @property
    def state(self) -> np.ndarray:
        """A copy of the nominal state [p, v, q_wxyz, b_g, b_a]."""
        return self._x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """A copy of the 15 x 15 error-state covariance (order dp, dv, dtheta, db_g, db_a)."""
        return self._P.copy()

    @property
    def stale(self) -> bool:
        """No pose captured within ``mocap.stale_after_s`` of the current time was accepted."""
        if not self.initialized:
            return True
        return self._t - self._t_last_mocap > self._stale_after

    @property
    def healthy(self) -> bool:
        """Initialized, everything finite, variances non-negative and the position std within
        ``health.max_position_std_m``."""
        return self._flags()[1]

    @property
    def converged(self) -> bool:
        """Attitude and accelerometer-bias stds below their ``health.converged_*`` limits."""
        return self._flags()[2]

    def _flags(self) -> tuple[bool, bool, bool]:
        """(stale, healthy, converged)."""
        if not self.initialized:
            return True, False, False
        stale = self._t - self._t_last_mocap > self._stale_after
        P = self._P
        d = P.diagonal().tolist()
        h = self.params.health
        healthy = (
            math.isfinite(float(self._x.sum()))
            and math.isfinite(float(P.sum()))
            and min(d) >= 0.0
            and max(d[0:3]) <= h.max_position_std_m**2
        )
        converged = (
            healthy
            and max(d[6:9]) < h.converged_attitude_std_rad**2
            and max(d[12:15]) < h.converged_accel_bias_std_mps2**2
        )
        return stale, healthy, converged

    def output(self) -> EkfOutput:
        """The estimate for the controller (copies; see :class:`EkfOutput`)."""
        x = self._x.copy()
        u = self._u_last
        stale, healthy, converged = self._flags()
        d = self._imu_delay
        if d > 0.0 and self.initialized:  # to the frame's time on the newest sample (module doc)
            step(self._x, u, u, d, self._g, x, self._Phio)
        return EkfOutput(
            t_s=self._t + d,
            p_b_world=x[0:3],
            v_b_world=x[3:6],
            q_IB=x[6:10],
            omega_b_body=u[0:3] - x[10:13],
            specific_force_body=u[3:6] - x[13:16],
            accel_bias_body=x[13:16],
            gyro_bias_body=x[10:13],
            covariance=self._P.copy(),
            initialized=self.initialized,
            stale=stale,
            converged=converged,
            healthy=healthy,
            t_last_mocap_s=self._t_last_mocap,
        )

    def process_noise(self, dt: float) -> np.ndarray:
        """The discrete process noise Qd(dt) added per propagation step (a copy)."""
        return self._qd(float(dt)).copy()

    # -- internals ------------------------------------------------------------------------------
    def _count_mocap(self, res: MocapUpdate) -> None:
        self.counters.mocap[res] += 1  # a StrEnum member is its value as a key
    def _qd(self, dt: float) -> np.ndarray:
        c = self._qcache
        tol = 1e-12 * dt
        if abs(dt - c[0][0]) <= tol:
            return c[0][1]
        c.reverse()
        e = c[0]
        if abs(dt - e[0]) > tol:
            np.matmul(np.array((dt, dt * dt, dt * dt * dt)), self._Q123, out=e[2])
            e[0] = dt
        return e[1]

    def _cov_step(self, P: np.ndarray, Phi: np.ndarray, dt: float, out: np.ndarray) -> None:
        """out <- Phi P Phi^T + Qd(dt) (filterpy's predict of the covariance; out may be P)."""
        T = self._T
        np.matmul(Phi, P, out=T)
        np.matmul(T, Phi.T, out=out)
        out += self._qd(dt)

    def _update_mocap(self, t_capture_s, p_world_m, q_wxyz) -> MocapUpdate:
        try:
            tc = float(t_capture_s)
            p = np.array(p_world_m, dtype=float)
            q = np.array(q_wxyz, dtype=float)
        except (TypeError, ValueError):
            return MocapUpdate.INVALID
        if p.shape != (3,) or q.shape != (4,):
            return MocapUpdate.INVALID
        p0, p1, p2 = p.tolist()
        qw, qx, qy, qz = q.tolist()
        if not (math.isfinite(tc) and math.isfinite(p0 + p1 + p2 + qw + qx + qy + qz)):
            return MocapUpdate.INVALID
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if abs(n - 1.0) > 1e-3:
            return MocapUpdate.INVALID
        q = np.array((qw / n, qx / n, qy / n, qz / n))
        if tc <= self._t_last_mocap:
            return MocapUpdate.OUT_OF_ORDER
        t_imu = self._t_imu_last
        if t_imu is None or tc > t_imu:
            # Captured after the newest IMU sample: wait until the IMU gets there.
            if self._pending is not None:
                self.counters.pending_replaced += 1
            self._pending = (tc, p, q)
            return MocapUpdate.PENDING
        if not self.initialized:
            return self._initialize(tc, p, q)
        return self._apply_delayed(tc, p, q)

    def _initialize(self, tc: float, p: np.ndarray, q: np.ndarray) -> MocapUpdate:
        """Start at the pose captured at tc (some IMU sample is at or after tc): velocity and
        biases zero, initial covariance; then propagate through the newer IMU samples."""
        base, nxt = self._scan(tc)
        if base is not None and nxt is not None:
            u_c = self._interp(base, nxt, tc)
        elif nxt is not None:  # every buffered sample is newer: hold the oldest back to tc
            u_c = self._ru[nxt].copy()
        else:  # tc is exactly the newest sample's time
            u_c = self._ru[base].copy()
        x, P = self._xc, self._Pc
        x[:] = 0.0
        x[P_] = p
        x[Q_] = q
        P[:] = np.diag(self._P0_diag)
        self.initialized = True
        self._consecutive_rejections = 0
        self.kf.x[:] = 0.0
        self._t = tc
        self._u = u_c
        self._accept_node(tc, u_c, None)
        self._set_current(tc, u_c, nxt)
        return MocapUpdate.INITIALIZED

    def _accept_node(self, tc: float, u_c: np.ndarray, residual: np.ndarray | None) -> None:
        """The state and covariance at tc in the scratch _xc, _Pc become the node's (the old
        node's buffers become the scratch). ``residual``: the innovation of an update not yet
        applied there ('linear', see _node_posterior), or None when they are the posterior."""
        self._n_t = tc
        self._n_u[:] = u_c
        self._n_x, self._xc = self._xc, self._n_x
        self._n_P, self._Pc = self._Pc, self._n_P
        self._n_residual = residual
        self._t_last_mocap = tc

    def _set_current(self, tc: float, u_c: np.ndarray, nxt: int | None) -> None:
        """After an update at tc: the node's posterior is the current estimate if no buffered
        sample is newer; else re-propagate it exactly through slots nxt..head."""
        if nxt is not None:
            self._repropagate(nxt, self._n_x, self._n_P, u_c, tc)
        else:
            self._xo[:] = self._n_x
            self._Po[:] = self._n_P
            self._x = self._xo
            self._P = self.kf.P = self._Po

    def _node_posterior(self) -> None:
        """Apply the node's deferred update (the same arithmetic, just later)."""
        r = self._n_residual
        self._n_residual = None
        self._posterior(self._n_x, self._n_P, r)

    def _apply_delayed(self, tc: float, p: np.ndarray, q: np.ndarray) -> MocapUpdate:
        """The pose at tc fused (or gated, or re-anchored), then judged by the innovation
        monitor, whose adapted mocap noise becomes R for the next pose (see :mod:`.ekf_health`)."""
        res = self._fuse_delayed(tc, p, q)
        if res in _JUDGED:
            d2 = self.last_mahalanobis2
            ok = math.isfinite(d2)
            if (R := self.monitor.pose(tc, res.value, d2, self._r_last if ok else None, self._hph_last)) is not None:
                self._R[_D6, _D6] = R
                self.kf.R[_D6, _D6] = R
        return res

    def _fuse_delayed(self, tc: float, p: np.ndarray, q: np.ndarray) -> MocapUpdate:
        base, nxt = self._scan(tc)
        if base is None and self._count == self._N:
            return MocapUpdate.TOO_OLD  # the buffer no longer reaches back to tc
        # Start from the newest state not after tc: the last update node (always before tc), or
        # a buffered state after it (those already contain that update).
        from_node = base is None or not self._rvalid[base] or self._n_t >= self._rt[base]
        if from_node:
            if self._n_residual is not None:
                self._node_posterior()
            t0, u0, x0, P0 = self._n_t, self._n_u, self._n_x, self._n_P
        else:
            self._fold(base)
            t0, u0, x0, P0 = self._rt[base], self._ruv[base], self._rxv[base], self._rPv[base]
        corrs = self._corrs
        while corrs and corrs[0].t_last < t0:
            # A correction that ends before this start can never be needed again (they are in
            # the order of their t_last).
            del corrs[0]
        if nxt is None:
            u_c = u0.copy()
        else:  # the IMU sample interpolated to tc
            u_c = u0 + ((tc - t0) / (self._rt[nxt] - t0)) * (self._ruv[nxt] - u0)
        # The prior at tc, in scratch: the current estimate stays as it is if the pose is gated.
        x, P = self._xc, self._Pc
        if tc > t0:
            step(x0, u0, u_c, tc - t0, self._g, x, self._Phic)
            self._cov_step(P0, self._Phic, tc - t0, P)
        else:
            x[:] = x0
            P[:] = P0
        K, U, d2 = innovation_gain(x, P, p, q, self._R, self._Bt, self._S)
        self.last_mahalanobis2 = d2
        self._r_last[:] = self._Bt[15]
        np.subtract(self._S.diagonal(), self._R.diagonal(), out=self._hph_last)
        if d2 <= self._chi2:
            self._consecutive_rejections = 0
            r = self._Bt[15].copy()
            self._t = tc
            self._u = u_c
            if self._linear and not from_node and nxt is not None:
                # The posterior at tc is needed only if a later pose starts from this node:
                # keep the prior and r there, and carry the update forward.
                self._accept_node(tc, u_c, r)
                self._transport(nxt, tc, t0, K, U, r)
                return MocapUpdate.ACCEPTED
            self._posterior(x, P, r)
            result = MocapUpdate.ACCEPTED
        else:
            self._consecutive_rejections += 1
            if self._consecutive_rejections < self._max_rejections:
                return MocapUpdate.GATED
            self._reanchor(x, P, p, q)
            result = MocapUpdate.REANCHORED  # a large correction: re-propagate exactly
            self._t = tc
            self._u = u_c
        self._accept_node(tc, u_c, None)
        self._set_current(tc, u_c, nxt)
        return result

    def _posterior(self, x: np.ndarray, P: np.ndarray, r: np.ndarray) -> None:
        """In place: the measurement update of the error state (prior mean zero, innovation r as
        the measurement) by filterpy's ``KalmanFilter.update``, Joseph form
        P <- (I - K H) P (I - K H)^T + K R K^T; then x <- x ⊞ dx and the attitude reset."""
        kf = self.kf
        kf.x = np.zeros((15, 1))
        kf.P = P
        kf.update(r)
        P[:] = kf.P
        dx = kf.x[:, 0]
        kf.x = np.zeros((15, 1))
        kf.P = self._P  # kf.P is the current covariance
        self._inject(x, P, dx)

    def _inject(self, x: np.ndarray, P: np.ndarray, dx: np.ndarray) -> None:
        """x <- x ⊞ dx, and the attitude-reset Jacobian G = I - [dtheta/2]x applied to P."""
        boxplus_into(x, dx)
        a, b, c = (0.5 * dx[6:9]).tolist()
        G, T = self._Gr, self._T
        G[6:9, 6:9] = ((1.0, c, -b), (-c, 1.0, a), (b, -a, 1.0))
        np.matmul(G, P, out=T)
        np.matmul(T, G.T, out=P)

    def _reanchor(self, x: np.ndarray, P: np.ndarray, p: np.ndarray, q: np.ndarray) -> None:
        """Put position and attitude on the measurement; forget their correlations; velocity
        uncertainty back to its initial value (biases are kept)."""
        x[P_] = p
        x[Q_] = q
        self._consecutive_rejections = 0
        P[0:9, :] = 0.0
        P[:, 0:9] = 0.0
        d = np.arange(9)
        P[d, d] = self._P0_diag[:9]
