"""The estimator's view of its own consistency: the mocap innovations of the error-state EKF
over a bounded window (:class:`InnovationMonitor`).

Why: an EKF told the wrong mocap noise (a marker set noisier than its belief, a bumped
camera) tracks the noise, rejects good poses, re-anchors, and drifts centimetres off with every
flag still green. The innovation sequence shows it: for a consistent filter each pose's
normalised innovation squared NIS = r^T S^-1 r is chi-square with 6 degrees of freedom, so the
sum over a window of N poses is chi-square with 6 N.

What it does, per pose the filter processes (accepted, gated or re-anchored):

* the NIS consistency test: the window's mean NIS above ``chi2.ppf(health.nis_confidence, 6 N) / N``
  (its upper bound; once inconsistent, until it is back below the midpoint of that bound and
  the consistent mean 6, so that a marginal filter does not flap), or more than ``health.max_rejected_fraction`` of the window's poses
  rejected, or a re-anchor in the window, makes the filter *inconsistent*;
* covariance matching (``[adaptation]``, when enabled): the mocap noise variance per axis is
  estimated as the window's mean of r_i^2 (each winsorised at 3 predicted sigmas: outliers do
  not count) minus its mean of (H P H^T)_ii (E[r r^T] = H P H^T + R for a consistent filter), bounded between ``min_std_scale`` and ``max_std_scale`` times the
  configured std, and becomes the filter's R. A mocap noisier than believed is thus learnt in
  about one window; the configured values are the floor. With ``enabled = false`` the estimate
  is still formed but used only once ``fallback`` is set (the core sets it when the state
  machine holds or lands the vehicle for this filter's inconsistency): the hold and the landing
  are flown on a filter that believes its sensor's real noise;
* the health level, from how long the inconsistency has lasted: ``WARN`` at once, ``HOLD``
  after ``health.warn_to_hold_s``, ``LAND`` after ``health.hold_to_land_s`` more; consistent
  again: ``OK``. The state machine acts on it (see :mod:`dsam_companion.runtime.statemachine`:
  a landing, once begun, is never called off; on the ground a level above ``OK`` keeps the
  vehicle from being ready to arm).

Counts (``poses``, ``rejected``, ``reanchored``) and the windowed figures are for the status
message and the logs.
"""

from __future__ import annotations

import enum
import math

import numpy as np

from ..config.estimation import EkfAdaptationParams, EkfHealthParams

CLIP_SIGMA = 3.0  # the covariance matching winsorises each innovation component here


class HealthLevel(enum.IntEnum):
    """The estimator's health, in the order of its severity (the state machine's reaction)."""

    OK = 0
    WARN = 1
    HOLD = 2
    LAND = 3


class InnovationMonitor:
    """Windowed NIS, rejection and re-anchor rates and the adapted mocap noise of one filter.

    ``R_diag`` (6: position m^2, attitude rad^2) is the configured noise variance: the floor of
    the adapted one. ``pose(t_s, kind, d2, r, hph_diag)`` per processed pose returns the new R
    diagonal when the adaptation changed it (else None)."""

    def __init__(self, health: EkfHealthParams, adaptation: EkfAdaptationParams, R_diag: np.ndarray):
        self.health = health
        self.adaptation = adaptation
        n = health.nis_window_poses
        self._n = n
        from scipy.stats import chi2

        self.nis_upper = float(chi2.ppf(health.nis_confidence, 6 * n)) / n
        self._R0 = np.asarray(R_diag, dtype=float).copy()
        self._R_min = self._R0 * adaptation.min_std_scale**2
        self._R_max = self._R0 * adaptation.max_std_scale**2
        self.R_diag = self._R_min.copy()  # in use
        self.R_est: np.ndarray | None = None  # the covariance-matching estimate (a full window)
        self.fallback = False  # adaptation off, but the learnt noise in use (set by the core)
        na = adaptation.window_poses
        self._na = na
        self._r2 = np.zeros((na, 6))
        self._hph = np.zeros((na, 6))
        self._ia = 0
        self._sum_a = np.zeros(6)  # sum over the window of r^2 - diag(H P H^T)
        self._filled_a = 0
        self._nis = np.zeros(n)
        self._rej = np.zeros(n, dtype=bool)
        self._anchor = np.zeros(n, dtype=bool)
        self._i = 0
        self._nis_sum = 0.0
        self._n_rej = 0  # rejected poses in the window
        self._n_anchor = 0  # re-anchors in the window
        self._filled = 0
        self.poses = 0
        self.rejected = 0
        self.reanchored = 0
        self.level = HealthLevel.OK
        self._bad_since: float | None = None
        self.reason = ""

    # -- figures ------------------------------------------------------------------------------
    @property
    def nis_mean(self) -> float:
        """The window's mean NIS (NaN until the window is full; 6 when consistent)."""
        if self._filled < self._n:
            return math.nan
        return self._nis_sum / self._n

    @property
    def rejected_fraction(self) -> float:
        return self._n_rej / self._filled if self._filled else 0.0

    @property
    def noise_std(self) -> tuple[float, float]:
        """The mocap noise std in use: (position m, attitude rad), the largest axis of each."""
        return math.sqrt(float(self.R_diag[0:3].max())), math.sqrt(float(self.R_diag[3:6].max()))

    # -- per pose -----------------------------------------------------------------------------
    def pose(self, t_s: float, kind: str, d2: float, r: np.ndarray | None, hph_diag: np.ndarray | None):
        """One processed pose at ``t_s``: ``kind`` "accepted", "gated" or "reanchored"; ``d2``
        its NIS (inf: S not positive definite), ``r`` its innovation and ``hph_diag`` the
        diagonal of H P H^T at its prior (None when unknown). Returns the new R diagonal if the
        adaptation changed it, else None."""
        self.poses += 1
        rejected = kind != "accepted"
        self.rejected += rejected
        self.reanchored += kind == "reanchored"
        i = self._i
        v = min(d2, 1e6) if math.isfinite(d2) else 1e6  # a broken S counts as a huge NIS
        self._nis_sum += v - self._nis[i]
        self._nis[i] = v
        if i == 0:
            self._nis_sum = float(self._nis.sum())
        self._n_rej += rejected - int(self._rej[i])
        self._n_anchor += (kind == "reanchored") - int(self._anchor[i])
        self._rej[i] = rejected
        self._anchor[i] = kind == "reanchored"
        self._i = (i + 1) % self._n
        self._filled = min(self._filled + 1, self._n)
        self._grade(t_s)
        if r is None or hph_diag is None or kind == "reanchored":
            return None
        self._adapt(r, hph_diag)
        if not (self.adaptation.enabled or self.fallback):
            return None
        new = self.R_est
        if new is None or float(np.abs(new - self.R_diag).max()) <= 1e-3 * float(self.R_diag.min()):
            return None
        self.R_diag = new
        return new

    def _adapt(self, r: np.ndarray, hph_diag: np.ndarray) -> None:
        j = self._ia
        row_r2, row_hph = self._r2[j], self._hph[j]
        self._sum_a -= row_r2
        self._sum_a += row_hph
        np.multiply(r, r, out=row_r2)
        row_hph[:] = hph_diag
        # winsorised at 3 sigma of the innovation's predicted std: a gross outlier (a 30 cm jump)
        # cannot inflate the estimate; a noise larger than believed still raises it, pose by
        # pose, until it is matched (at a match the clipping biases the variance 0.5 % low)
        ref = self.R_diag if self.R_est is None else self.R_est  # (the estimate, used or not)
        np.minimum(row_r2, CLIP_SIGMA**2 * (hph_diag + ref), out=row_r2)
        self._sum_a += row_r2
        self._sum_a -= row_hph
        self._ia = j = (j + 1) % self._na
        if j == 0:  # once a window: the running sum afresh (no rounding drift)
            self._sum_a = self._r2.sum(axis=0) - self._hph.sum(axis=0)
        self._filled_a = min(self._filled_a + 1, self._na)
        if self._filled_a < self._na:
            return
        s = self._sum_a / self._na
        # one noise level per block (position, attitude): the axes of a marker set share it
        est = np.repeat(((s[0] + s[1] + s[2]) / 3.0, (s[3] + s[4] + s[5]) / 3.0), 3)
        self.R_est = np.minimum(np.maximum(est, self._R_min), self._R_max)

    def _grade(self, t_s: float) -> None:
        h = self.health
        why = ""
        if self._filled >= self._n:
            m = self._nis_sum / self._n
            # hysteresis: once inconsistent, consistent again only halfway back to the mean of 6
            bound = self.nis_upper if self._bad_since is None else 0.5 * (6.0 + self.nis_upper)
            if m > bound:
                why = f"innovations inconsistent: mean NIS {m:.1f} over {self._n} poses (bound {self.nis_upper:.1f})"
        frac = self.rejected_fraction
        if not why and self._filled >= self._n and frac > h.max_rejected_fraction:
            why = f"{100 * frac:.0f} % of the last {self._n} poses rejected (limit {100 * h.max_rejected_fraction:g} %)"
        if not why and self._n_anchor:
            why = f"re-anchored on the mocap within the last {self._n} poses"
        self.reason = why
        if not why:
            self._bad_since = None
            self.level = HealthLevel.OK
            return
        if self._bad_since is None:
            self._bad_since = t_s
        bad_s = t_s - self._bad_since
        if bad_s > h.warn_to_hold_s + h.hold_to_land_s:
            self.level = HealthLevel.LAND
        elif bad_s > h.warn_to_hold_s:
            self.level = HealthLevel.HOLD
        else:
            self.level = HealthLevel.WARN

    def counts_text(self) -> str:
        """One line for a STATUSTEXT and the logs: the counts and the windowed figures."""
        p, a = self.noise_std
        return (
            f"EKF {self.level.name}: {self.rejected} rejected, {self.reanchored} re-anchored of {self.poses} poses; "
            f"NIS {self.nis_mean:.1f} (bound {self.nis_upper:.1f}); mocap std {1e3 * p:.1f} mm {1e3 * a:.1f} mrad"
        )
