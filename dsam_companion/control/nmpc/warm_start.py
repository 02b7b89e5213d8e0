"""The NMPC's warm start: the last valid iterate, advanced by the time since it was computed.

A trajectory (states x_1..x_N after its x_0, inputs u_0..u_{N-1}) is advanced by a fractional
number of stages by linear interpolation in stage time, held at the end, with the quaternions
renormalised and put in the measured state's hemisphere (q and -q are the same attitude; an
estimator may switch sign between calls).
"""

from __future__ import annotations

import numpy as np

from ...model.state import NX, X_QUAT


def align_quaternions(x0: np.ndarray, X: np.ndarray) -> None:
    """Flip the sign of planned quaternions in the other hemisphere from x0's, in place."""
    # the plan is continuous in time, so one test against x0 decides for all of it
    if float(X[0, X_QUAT] @ x0[X_QUAT]) < 0.0:
        X[:, X_QUAT] *= -1.0


def state_at(x_traj: np.ndarray, N: int, stages: float) -> np.ndarray:
    """The state of a plan x_traj (N+1, 17) at ``stages`` (fractional) stages after its start."""
    X = x_traj
    k = min(int(np.floor(stages)), N)
    a = min(stages - k, 1.0) if k < N else 0.0
    x = (1.0 - a) * X[k] + a * X[min(k + 1, N)]
    x[X_QUAT] /= np.linalg.norm(x[X_QUAT])
    return x


class WarmStart:
    """The last valid iterate of an N-stage NMPC with stages ``step_s`` apart: ``X`` (N, 17)
    the states x_1..x_N, ``U`` (N, 6) the inputs, ``x0`` the state they start from (all None
    before the first valid step or after :meth:`forget`), and ``pending_s`` its age beyond one
    shift (the failed steps since)."""

    def __init__(self, N: int, step_s: float):
        self.N, self.step_s = N, step_s
        self._buf = np.empty((N + 1, NX))
        self._cache = {}
        self.forget()

    def forget(self) -> None:
        """No iterate: the next step starts afresh."""
        self.X = None  # (N, 17): warm start x_1..x_N (last valid iterate)
        self.U = None  # (N, 6)
        self.x0 = None  # the x_0 that trajectory starts from
        self.pending_s = 0.0  # age of that iterate beyond one shift (failed steps since)

    def accept(self, X: np.ndarray, U: np.ndarray, x0: np.ndarray) -> None:
        """A valid iterate (even a late one) is the next warm start."""
        self.X, self.U, self.x0 = X, U, x0
        self.pending_s = 0.0

    def age(self, shift_s: float) -> None:
        """A step failed: keep the last valid iterate, remember it is older now."""
        if self.X is not None:
            self.pending_s += shift_s

    def advanced(self, x0: np.ndarray, shift_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The iterate advanced to a step ``shift_s`` after the last one, in x0's hemisphere."""
        Xg, Ug = self.shift(self.X, self.U, self.x0, (self.pending_s + shift_s) / self.step_s)
        align_quaternions(x0, Xg)
        return Xg, Ug

    def _indices(self, stages: float):
        key = round(float(stages), 12)
        idx = self._cache.get(key)
        if idx is None:
            N = self.N
            t = np.arange(1, N + 1) + stages  # new stage k+1 sits at old stage time k+1+stages
            i = np.minimum(np.floor(t).astype(int), N)
            a = np.clip(t - i, 0.0, 1.0)[:, None]
            tu = np.arange(N) + stages
            iu = np.minimum(np.floor(tu).astype(int), N - 1)
            au = np.clip(tu - iu, 0.0, 1.0)[:, None]
            idx = (i, np.minimum(i + 1, N), a, iu, np.minimum(iu + 1, N - 1), au)
            if len(self._cache) < 64:
                self._cache[key] = idx
        return idx

    def shift(self, X: np.ndarray, U: np.ndarray, x0_prev: np.ndarray, stages: float):
        """A trajectory (states x_1..x_N after ``x0_prev``, inputs u_0..u_{N-1}) advanced by
        ``stages`` (fractional) stages: linear interpolation in stage time, held at the end;
        quaternions renormalised. Inputs are interpolated too (this is a warm start; the
        'shifted' fallback takes its inputs from the held stages instead)."""
        if stages <= 0.0:
            return X.copy(), U.copy()
        i, j, a, iu, ju, au = self._indices(stages)
        Xf = self._buf
        Xf[0] = x0_prev
        Xf[1:] = X
        Xs = Xf[i]
        Xs += a * (Xf[j] - Xs)
        q = Xs[:, X_QUAT]
        q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
        Us = U[iu]
        Us += au * (U[ju] - Us)
        return Xs, Us
