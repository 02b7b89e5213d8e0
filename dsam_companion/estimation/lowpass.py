"""Second-order discrete low-pass filters for the INDI loops (thesis 4-2-3, 4-3-2, 4-4).

Design: a 2nd-order Butterworth made digital by the bilinear transform with the cut-off
pre-warped (``scipy.signal.butter(2, f_hz, fs=rate_hz, output="sos")`` warps the analogue
prototype to 2 fs tan(pi f / fs), so the digital filter is exactly -3 dB at ``f_hz``; the tests
measure it). Cut-offs come in as :class:`~dsam_companion.config.core.Frequency` and are read with
``.hz`` explicitly -- never converted silently.

Run time: one direct-form-II-transposed biquad step in plain numpy per sample, vectorised over
channels (no scipy call in the loop)::

    y  = b0 x + z1
    z1 = b1 x - a1 y + z2
    z2 = b2 x - a2 y

Two objects:

* :class:`LowPass2` -- one cut-off, any number of channels, ``update(x) -> y``; can be started at
  a steady value (output = input, no transient).
* :class:`FilterBank` -- every filter of a control loop in one state vector. It is made of
  :class:`FilterGroup` s; a group is ONE cut-off applied to every signal in it (the thesis's
  rule: signals that are differenced against each other pass through the same filter so that
  their delays match). A group lists *value* signals (filtered as they are) and *rate* signals
  (their time derivative is filtered). The derivative is the backward difference
  (x_k - x_{k-1}) fs, which lags by half a sample; so in a group that has rate signals, the value
  signals are pre-averaged (x_k + x_{k-1}) / 2, which lags by exactly half a sample too. Both
  pre-stages are linear-phase, so a value channel fed with dx/dt and a rate channel fed with x
  give the same output (up to O((w T)^2)); the tests check that. Groups without rate signals get
  no pre-stage (the plain filter, identical to ``scipy.signal.sosfilt``).

  ``FilterBank.step_expression`` is the same step as CasADi expressions of an explicit state
  (the scheme's compiled inner step carries the bank's state through it); both run the one
  recurrence written in ``FilterBank._advance``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.signal

from ..config.core import Frequency


def butter2_sos(cutoff: Frequency, rate_hz: float) -> np.ndarray:
    """(1, 6) second-order section [b0, b1, b2, 1, a1, a2] of the pre-warped bilinear Butterworth."""
    if not isinstance(cutoff, Frequency):
        raise TypeError(f"cutoff must be a Frequency (value with its unit), got {type(cutoff).__name__}")
    rate_hz = float(rate_hz)
    if not np.isfinite(rate_hz) or rate_hz <= 0.0:
        raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz}")
    if not 0.0 < cutoff.hz < 0.5 * rate_hz:
        raise ValueError(
            f"cut-off {cutoff} = {cutoff.hz:.4g} Hz must lie in (0, {0.5 * rate_hz:g} Hz), the Nyquist band of a "
            f"{rate_hz:g} Hz loop"
        )
    sos = scipy.signal.butter(2, cutoff.hz, btype="low", fs=rate_hz, output="sos")
    sos = np.asarray(sos, dtype=float)
    # butter(2, ...) gives a single section; normalise so that a0 = 1 exactly.
    sos = sos / sos[:, 3:4]
    return sos


def _steady_state(b: np.ndarray, a: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """DF2T states (z1, z2) for which a constant input x0 gives the output x0 (unit DC gain)."""
    b0, b1, b2 = b
    _, a1, a2 = a
    z2 = (b2 - a2) * x0
    z1 = (b1 - a1) * x0 + z2
    return z1, z2


class LowPass2:
    """A 2nd-order Butterworth low-pass of one cut-off over ``n_channels`` channels."""

    def __init__(self, cutoff: Frequency, rate_hz: float, n_channels: int, initial=None):
        if int(n_channels) != n_channels or n_channels < 1:
            raise ValueError(f"n_channels must be a positive integer, got {n_channels}")
        self.cutoff = cutoff
        self.rate_hz = float(rate_hz)
        self.n_channels = int(n_channels)
        self.sos = butter2_sos(cutoff, rate_hz)
        self._b0, self._b1, self._b2 = (float(c) for c in self.sos[0, :3])
        self._a1, self._a2 = float(self.sos[0, 4]), float(self.sos[0, 5])
        self._z1 = np.zeros(self.n_channels)
        self._z2 = np.zeros(self.n_channels)
        self._y = np.zeros(self.n_channels)
        self.initialised = False
        if initial is not None:
            self.reset(initial)

    def _check(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_channels,):
            if x.ndim == 0:
                return np.full(self.n_channels, float(x))
            raise ValueError(f"filter input must have shape ({self.n_channels},), got {x.shape}")
        return x

    def reset(self, value) -> None:
        """Start at a steady value: the output is ``value`` and stays so for a constant input."""
        x0 = self._check(value)
        b = np.array([self._b0, self._b1, self._b2])
        a = np.array([1.0, self._a1, self._a2])
        z1, z2 = _steady_state(b, a, x0)
        self._z1[:] = z1
        self._z2[:] = z2
        self._y[:] = x0
        self.initialised = True

    def update(self, x) -> np.ndarray:
        """One sample in, one filtered sample out (a fresh array). An un-started filter starts at
        its first sample (steady, no transient)."""
        x = self._check(x)
        if not self.initialised:
            self.reset(x)
        y = self._b0 * x + self._z1
        self._z1 = self._b1 * x - self._a1 * y + self._z2
        self._z2 = self._b2 * x - self._a2 * y
        self._y = y
        return y

    @property
    def value(self) -> np.ndarray:
        """The last output."""
        return self._y


# ------------------------------------------------------------------------------------------------
# Filter bank
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FilterGroup:
    """One cut-off for a set of signals whose filtered values are combined with each other.

    ``values``: signal name -> channel count, filtered as they are.
    ``rates``: signal name -> channel count, whose time derivative is filtered.
    A signal may be in both (its filtered value and its filtered derivative).
    """

    name: str
    cutoff: Frequency
    values: Mapping[str, int] = field(default_factory=dict)
    rates: Mapping[str, int] = field(default_factory=dict)


class FilterBank:
    """All filters of a loop in one vectorised biquad (see the module doc).

    ``update(**signals)`` takes every input signal the groups use (each exactly once, by name, even
    if several groups use it) and advances all groups by one sample. Read results with
    ``get(group, signal)`` (values) or ``get_rate(group, signal)`` (filtered derivatives); for a hot
    loop take the slice once with ``value_slice`` / ``rate_slice`` and index :attr:`output`.
    """

    def __init__(self, rate_hz: float, groups: Sequence[FilterGroup]):
        self.rate_hz = float(rate_hz)
        if not groups:
            raise ValueError("a FilterBank needs at least one FilterGroup")
        names = [g.name for g in groups]
        if len(set(names)) != len(names):
            raise ValueError(f"filter group names must be unique, got {names}")
        self.groups = tuple(groups)
        sizes: dict[str, int] = {}
        gather: list[int] = []  # channel -> index into the raw input vector
        c_now: list[float] = []
        c_prev: list[float] = []
        coeffs: list[np.ndarray] = []
        self._value_slices: dict[tuple[str, str], slice] = {}
        self._rate_slices: dict[tuple[str, str], slice] = {}
        self.sos: dict[str, np.ndarray] = {}
        # First pass: the input layout.
        for g in groups:
            for kind, sigs in (("value", g.values), ("rate", g.rates)):
                for sig, n in sigs.items():
                    if int(n) != n or n < 1:
                        raise ValueError(
                            f"group {g.name!r}: {kind} signal {sig!r} needs a positive channel count"
                        )
                    if sizes.setdefault(sig, int(n)) != int(n):
                        raise ValueError(f"signal {sig!r} is declared with {sizes[sig]} and {n} channels")
            if not g.values and not g.rates:
                raise ValueError(f"group {g.name!r} has no signals")
        self.input_names = tuple(sizes)
        self.input_sizes = dict(sizes)
        self._input_keys = dict.fromkeys(self.input_names).keys()
        self._sizes = tuple(sizes[n] for n in self.input_names)
        offsets: dict[str, int] = {}
        off = 0
        for sig in self.input_names:
            offsets[sig] = off
            off += sizes[sig]
        self._input_slices = {sig: slice(offsets[sig], offsets[sig] + sizes[sig]) for sig in self.input_names}
        self._raw = np.zeros(off)
        # Second pass: the channel layout.
        ch = 0
        fs = self.rate_hz
        for g in groups:
            sos = butter2_sos(g.cutoff, fs)
            self.sos[g.name] = sos
            has_rates = bool(g.rates)
            for kind, sigs in (("value", g.values), ("rate", g.rates)):
                for sig, n in sigs.items():
                    idx = list(range(offsets[sig], offsets[sig] + n))
                    gather.extend(idx)
                    if kind == "rate":
                        c_now.extend([fs] * n)
                        c_prev.extend([-fs] * n)
                        self._rate_slices[(g.name, sig)] = slice(ch, ch + n)
                    else:
                        c_now.extend([0.5 if has_rates else 1.0] * n)
                        c_prev.extend([0.5 if has_rates else 0.0] * n)
                        self._value_slices[(g.name, sig)] = slice(ch, ch + n)
                    coeffs.extend([sos[0]] * n)
                    ch += n
        self.n_channels = ch
        self._gather = np.array(gather, dtype=np.intp)
        self._c_now = np.array(c_now)
        self._c_prev = np.array(c_prev)
        self._is_rate = self._c_prev < 0.0
        self._value_mask = np.where(self._is_rate, 0.0, 1.0)
        C = np.array(coeffs)
        self._b0, self._b1, self._b2 = C[:, 0].copy(), C[:, 1].copy(), C[:, 2].copy()
        self._a1, self._a2 = C[:, 4].copy(), C[:, 5].copy()
        self._prev = np.zeros(ch)
        self._z1 = np.zeros(ch)
        self._z2 = np.zeros(ch)
        self.output = np.zeros(ch)
        self.initialised = False
        self.n_updates = 0

    # -- layout ----------------------------------------------------------------------------------
    def value_slice(self, group: str, signal: str) -> slice:
        try:
            return self._value_slices[(group, signal)]
        except KeyError:
            raise KeyError(f"group {group!r} has no value signal {signal!r}") from None

    def rate_slice(self, group: str, signal: str) -> slice:
        try:
            return self._rate_slices[(group, signal)]
        except KeyError:
            raise KeyError(f"group {group!r} has no rate signal {signal!r}") from None

    def get(self, group: str, signal: str) -> np.ndarray:
        """Filtered value of ``signal`` in ``group`` (a copy)."""
        return self.output[self.value_slice(group, signal)].copy()

    def get_rate(self, group: str, signal: str) -> np.ndarray:
        """Filtered time derivative of ``signal`` in ``group`` (a copy), in signal units per second."""
        return self.output[self.rate_slice(group, signal)].copy()

    # -- run -------------------------------------------------------------------------------------
    def _load(self, signals: Mapping[str, np.ndarray]) -> np.ndarray:
        if signals.keys() != self._input_keys:
            missing = [s for s in self.input_names if s not in signals]
            extra = [s for s in signals if s not in self._input_slices]
            raise ValueError(
                f"FilterBank.update needs exactly the signals {list(self.input_names)}"
                f" (missing {missing}, unknown {extra})"
            )
        arrays = [signals[s] for s in self.input_names]
        try:
            raw = np.concatenate(arrays, dtype=float) if tuple(map(len, arrays)) == self._sizes else None
        except (TypeError, ValueError):
            raw = None  # a 0-d or mismatched input; diagnosed below
        if raw is None or raw.shape != self._raw.shape:
            for sig, sl in self._input_slices.items():
                n = sl.stop - sl.start
                if np.shape(signals[sig]) != (n,):
                    raise ValueError(f"signal {sig!r} must have shape ({n},), got {np.shape(signals[sig])}")
        return raw[self._gather]

    def _coefficients(self, symbolic: bool):
        names = ("_c_now", "_c_prev", "_b0", "_b1", "_b2", "_a1", "_a2", "_value_mask")
        arrays = [getattr(self, n) for n in names]
        return [ca.DM(a) for a in arrays] if symbolic else arrays

    @staticmethod
    def _steady(x, c):
        """(z1, z2, output) of every channel at rest at the inputs x (rate channels at 0)."""
        _, _, _, b1, b2, a1, a2, value = c
        x0 = value * x
        z2 = (b2 - a2) * x0
        return (b1 - a1) * x0 + z2, z2, x0

    @staticmethod
    def _advance(x, prev, z1, z2, c):
        """One step of every channel: (y, z1, z2) from the gathered inputs x, the previous ones and
        the state (numpy arrays or CasADi expressions alike)."""
        c_now, c_prev, b0, b1, b2, a1, a2, _ = c
        u = c_now * x + c_prev * prev
        y = b0 * u + z1
        return y, b1 * u - a1 * y + z2, b2 * u - a2 * y

    def reset(self, **signals) -> None:
        """Start every channel steady at the given signal values (rate channels at 0)."""
        x = self._load(signals)
        self._prev[:] = x
        self._z1, self._z2, x0 = self._steady(x, self._coefficients(False))
        self.output = x0.copy()
        self.initialised = True

    def update(self, **signals) -> np.ndarray:
        """Advance one sample; returns :attr:`output` (the flat vector of every filtered channel)."""
        x = self._load(signals)
        if not self.initialised:
            self.reset(**signals)
        y, self._z1, self._z2 = self._advance(x, self._prev, self._z1, self._z2, self._coefficients(False))
        self._prev = x
        self.output = y
        self.n_updates += 1
        return y

    @property
    def n_state(self) -> int:
        """Size of the state vector of :meth:`step_expression`: [previous inputs; z1; z2]."""
        return 3 * self.n_channels

    def step_expression(self, signals: Mapping[str, ca.SX], state: ca.SX, initialised: ca.SX):
        """:meth:`update` as CasADi expressions: (output (n_channels), new state (n_state)) of the
        signals (each a column of its channel count), the state [previous inputs; z1; z2] and a
        flag that is 0 on the first step (the bank then starts steady at these signals, as
        :meth:`update` does)."""
        missing = [n for n in self.input_names if n not in signals]
        if missing or len(signals) != len(self.input_names):
            raise ValueError(f"step_expression needs exactly the signals {list(self.input_names)}")
        raw = ca.vertcat(*[signals[n] for n in self.input_names])
        x = raw[[int(i) for i in self._gather]]
        n = self.n_channels
        c = self._coefficients(True)
        z1_0, z2_0, _ = self._steady(x, c)
        prev = ca.if_else(initialised, state[0:n], x)
        z1 = ca.if_else(initialised, state[n : 2 * n], z1_0)
        z2 = ca.if_else(initialised, state[2 * n : 3 * n], z2_0)
        y, z1, z2 = self._advance(x, prev, z1, z2, c)
        return y, ca.vertcat(x, z1, z2)
