"""The error-state EKF's ring buffer of IMU samples and its delayed-update machinery (a mixin of
:class:`.ekf.ErrorStateEkf`, which owns the attributes).

Latency: every IMU sample is kept in a ring buffer (``buffer.samples``) with the state,
covariance and transition matrix after it. A pose captured at t_c (same time base as the IMU
sample times) is applied at t_c: the filter goes back to the newest buffered state not after
t_c, propagates to t_c (IMU interpolated linearly), gates and updates there, and carries the
result forward to the newest sample through the buffer. ``buffer.repropagation = "exact"``
re-runs the nonlinear propagation and covariance over every buffered sample after t_c;
``"linear"`` (default) carries the update's correction K r and covariance reduction K S K^T
forward through the stored transition matrices (first order in the correction; agrees with
"exact" to micrometres, see the tests) and costs one 15 x 7 product per buffered sample; the
older buffered states take the correction when a later pose starts from them, and the posterior
at t_c itself is only formed if a later pose starts there (two poses within one IMU interval).
A pose captured after the newest IMU sample waits (one slot, newest wins) until the IMU gets
there.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .ekf_math import boxplus_into, step


class Correction(NamedTuple):
    """A 'linear' delayed update carried forward to the n slots first, first + 1, ... (mod N):
    with G[k] = Phi(t_slot, tc) K, E[k] = G[k] [U^T, r] = [W[k], D[k]] holds slot k's state
    correction D[k] and the factor of its covariance reduction G[k] S G[k]^T = W[k] W[k]^T
    (S = U^T U); the newest slot's time is t_last."""

    id: int
    first: int
    n: int
    E: np.ndarray
    t_last: float


class DelayBuffer:
    """The ring buffer and the delayed-update steps of :class:`.ekf.ErrorStateEkf`."""

    def _init_buffer(self, n: int) -> None:
        """Ring buffer, one slot per IMU sample: time, raw IMU, then (once initialized) the state,
        covariance and transition matrix after that sample. :func:`.ekf_math.step` writes only the
        non-trivial entries of a transition matrix, so every slot starts as the identity."""
        self._N = n
        self._rt = [-math.inf] * n  # a list: read one float at a time
        self._ru = np.zeros((n, 6))
        self._rx = np.zeros((n, 16))
        self._rP = np.zeros((n, 15, 15))
        self._rPhi = np.tile(np.eye(15), (n, 1, 1))
        self._rvalid = [False] * n
        # The slots as lists of views (indexing a list is several times cheaper than an array).
        self._ruv, self._rxv, self._rPv, self._rPhiv = (
            list(a) for a in (self._ru, self._rx, self._rP, self._rPhi)
        )
        # 'linear' corrections: slot i already contains every correction with id <= _rcorr[i];
        # newer ones that cover it are folded in when it is next used (see _transport).
        self._rcorr = [0] * n
        self._corr_id = 0
        self._corrs: list[Correction] = []
        self._head = -1
        self._count = 0

    def _scan(self, tc: float) -> tuple[int | None, int | None]:
        """(newest buffered slot with time <= tc, oldest buffered slot with time > tc)."""
        rt = self._rt
        N = self._N
        i = self._head
        nxt = None
        for _ in range(self._count):
            if rt[i] <= tc:
                return i, nxt
            nxt = i
            i = i - 1 if i > 0 else N - 1
        return None, nxt

    def _interp(self, a: int, b: int, tc: float) -> np.ndarray:
        ta, tb = self._rt[a], self._rt[b]
        return self._ru[a] + ((tc - ta) / (tb - ta)) * (self._ru[b] - self._ru[a])

    def _fold(self, i: int) -> None:
        """Fold every 'linear' correction that covers slot i and is not yet in it into its stored
        state and covariance."""
        have = self._rcorr[i]
        if have < self._corr_id:
            N = self._N
            T = self._T
            for c in self._corrs:
                if c.id <= have:
                    continue
                k = (i - c.first) % N
                if k < c.n:
                    Ek = c.E[k]
                    boxplus_into(self._rxv[i], Ek[:, 6])
                    W = Ek[:, 0:6]
                    np.matmul(W, W.T, out=T)
                    self._rPv[i] -= T
            self._rcorr[i] = self._corr_id

    def _repropagate(self, j: int, x: np.ndarray, P: np.ndarray, u: np.ndarray, t: float) -> None:
        """'exact': propagate state x and covariance P (at time t, IMU u) through slots j..head,
        overwriting their stored states, covariances and transition matrices; the result is the
        current estimate."""
        N = self._N
        rt, ru, rx, rP, rPhi = self._rt, self._ruv, self._rxv, self._rPv, self._rPhiv
        g = self._g
        while True:
            tj = rt[j]
            uj = ru[j]
            xj, Pj, Phij = rx[j], rP[j], rPhi[j]
            dt = tj - t
            step(x, u, uj, dt, g, xj, Phij)
            self._cov_step(P, Phij, dt, Pj)
            x, P, u, t = xj, Pj, uj, tj
            self._rcorr[j] = self._corr_id
            self._rvalid[j] = True
            self.counters.repropagated_steps += 1
            if j == self._head:
                break
            j = j + 1 if j + 1 < N else 0
        self._x = x
        self._P = self.kf.P = P
        self._t = t
        self._u = u

    def _transport(
        self, j: int, tc: float, t_prev: float, K: np.ndarray, U: np.ndarray, r: np.ndarray
    ) -> None:
        """'linear': carry the update made at tc (gain K, innovation covariance S = U^T U,
        innovation r) forward to slots j..head through their stored transition matrices. With
        G_i = Phi(t_i, tc) K, slot i's state gets dx_i = G_i r and its covariance loses
        G_i S G_i^T = W_i W_i^T, W_i = G_i U^T (P+ = P- - K S K^T, propagated). G_i itself is not
        needed: the chain runs on E_i = G_i [U^T, r] = [W_i, dx_i] (15 x 7), one product per
        buffered sample. The newest slot (the current estimate) is corrected now; the others
        when they are next used (as the start of a later delayed update). Phi(t_j, tc) of the
        first slot is its stored transition from t_prev, shortened to start at tc by linear
        interpolation (error O(|A|^2 dt^2 / 8), far below the noise)."""
        N = self._N
        n = (self._head - j) % N + 1
        E = np.empty((n, 15, 7))
        KE = self._KE
        np.matmul(K, U.T, out=KE[:, 0:6])
        np.matmul(K, r, out=KE[:, 6])
        t_j = self._rt[j]
        frac = (t_j - tc) / (t_j - t_prev)
        # E[0] = (I + frac (Phi_j - I)) KE = KE + frac (Phi_j KE - KE)
        Ek = E[0]
        rPhi = self._rPhiv
        np.matmul(rPhi[j], KE, out=Ek)
        Ek -= KE
        Ek *= frac
        Ek += KE
        slot = j
        for k in range(1, n):
            slot = slot + 1 if slot + 1 < N else 0
            Eprev, Ek = Ek, E[k]
            np.matmul(rPhi[slot], Eprev, out=Ek)
        self._corr_id += 1
        self._corrs.append(Correction(self._corr_id, j, n, E, self._rt[slot]))
        self.counters.repropagated_steps += n
        # The current estimate is the newest slot: correct it now (it has every older correction).
        h = self._head
        x = self._rxv[h]
        boxplus_into(x, Ek[:, 6])
        P = self._rPv[h]
        T = self._T
        Wh = Ek[:, 0:6]
        np.matmul(Wh, Wh.T, out=T)
        P -= T
        np.add(P, P.T, out=T)
        np.multiply(T, 0.5, out=P)
        self._rcorr[h] = self._corr_id
        self._x = x
        self._P = self.kf.P = P
        self._t = self._rt[h]
        self._u = self._ruv[h]
