"""Second-order low-pass filters: design, gain, equality with scipy, matched delays."""

import math

import numpy as np
import pytest
import scipy.signal

from dsam_companion.config.core import Frequency
from dsam_companion.estimation.lowpass import FilterBank, FilterGroup, LowPass2, butter2_sos

FS = 500.0


def _amplitude(y: np.ndarray, t: np.ndarray, w: float) -> float:
    """Least-squares amplitude of the sinusoid of angular frequency w in y(t)."""
    A = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    c, *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(math.hypot(c[0], c[1]))


def _run(f: LowPass2, x: np.ndarray) -> np.ndarray:
    return np.array([f.update(xi).copy() for xi in x])


def test_dc_gain_is_one_from_zero_state():
    f = LowPass2(Frequency(60.0, "rad/s"), FS, 2)
    f.reset(np.zeros(2))
    y = _run(f, np.tile([1.5, -2.0], (1000, 1)))
    np.testing.assert_allclose(y[-1], [1.5, -2.0], rtol=0, atol=1e-12)
    b, a = f.sos[0, :3], f.sos[0, 3:]
    assert b.sum() / a.sum() == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize(
    "cutoff",
    [Frequency(60.0, "rad/s"), Frequency(30.0, "rad/s"), Frequency(12.0, "Hz"), Frequency(150.0, "Hz")],
)
def test_minus_3db_at_the_cutoff_measured_with_a_sine(cutoff):
    f = LowPass2(cutoff, FS, 1, initial=[0.0])
    w = cutoff.rad_s
    n = int(FS * 40 * 2 * math.pi / w) + 2000  # 40 periods plus a settling time
    t = np.arange(n) / FS
    y = _run(f, np.sin(w * t)[:, None])[:, 0]
    half = n // 2
    gain = _amplitude(y[half:], t[half:], w)
    assert gain == pytest.approx(1.0 / math.sqrt(2.0), rel=1e-4)


def test_prewarping_matters_at_a_high_cutoff():
    """Without pre-warping, a bilinear Butterworth at 150 Hz / 500 Hz would not be -3 dB there."""
    fc = 150.0
    b, a = scipy.signal.butter(2, 2 * math.pi * fc, analog=True)
    bz, az = scipy.signal.bilinear(b, a, fs=FS)  # no pre-warp
    _, h = scipy.signal.freqz(bz, az, worN=[fc], fs=FS)
    assert abs(abs(h[0]) - 1 / math.sqrt(2)) > 0.05
    _, h2 = scipy.signal.sosfreqz(butter2_sos(Frequency(fc, "Hz"), FS), worN=[fc], fs=FS)
    assert abs(h2[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-12)


def test_matches_sosfilt_sample_by_sample():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((400, 3)) * [1.0, 10.0, 100.0] + [0.0, 5.0, -50.0]
    cutoff = Frequency(60.0, "rad/s")
    sos = scipy.signal.butter(2, cutoff.hz, fs=FS, output="sos")
    # from rest
    f = LowPass2(cutoff, FS, 3, initial=np.zeros(3))
    np.testing.assert_allclose(_run(f, x), scipy.signal.sosfilt(sos, x, axis=0), rtol=1e-12, atol=1e-12)
    # from a steady start at the first sample (scipy's sosfilt_zi scaled per channel)
    zi = scipy.signal.sosfilt_zi(sos)[:, :, None] * x[0][None, None, :]
    ref, _ = scipy.signal.sosfilt(sos, x, axis=0, zi=zi)
    g = LowPass2(cutoff, FS, 3)  # un-started: starts steady at its first sample
    np.testing.assert_allclose(_run(g, x), ref, rtol=1e-12, atol=1e-10)


def test_steady_start_has_no_transient():
    f = LowPass2(Frequency(6.0, "Hz"), FS, 4, initial=[1000.0, 1100.0, 900.0, 0.0])
    for _ in range(50):
        y = f.update([1000.0, 1100.0, 900.0, 0.0])
        np.testing.assert_allclose(y, [1000.0, 1100.0, 900.0, 0.0], rtol=0, atol=1e-9)


def test_bank_value_group_equals_lowpass2():
    rng = np.random.default_rng(4)
    x = rng.standard_normal((300, 4)) + 1000.0
    bank = FilterBank(FS, [FilterGroup("allo", Frequency(60.0, "rad/s"), values={"w": 4})])
    lp = LowPass2(Frequency(60.0, "rad/s"), FS, 4)
    for xi in x:
        bank.update(w=xi)
        np.testing.assert_allclose(bank.get("allo", "w"), lp.update(xi), rtol=1e-14, atol=1e-10)


def _chirpish(t):
    """A smooth test signal and its exact derivative."""
    x = np.sin(7.0 * t) + 0.5 * np.cos(19.0 * t + 0.3)
    dx = 7.0 * np.cos(7.0 * t) - 0.5 * 19.0 * np.sin(19.0 * t + 0.3)
    return x, dx


def test_rate_channel_and_value_channel_have_the_same_delay():
    """Filtered d/dt of x (rate channel) equals the filtered exact derivative (value channel) of the
    SAME group, sample by sample: the derivative and the values are delay-matched."""
    cutoff = Frequency(60.0, "rad/s")
    bank = FilterBank(FS, [FilterGroup("att", cutoff, values={"dx": 1}, rates={"x": 1})])
    t = np.arange(2000) / FS
    x, dx = _chirpish(t)
    bank.reset(x=x[:1], dx=dx[:1])
    out_rate, out_val = [], []
    for xi, dxi in zip(x, dx, strict=True):
        bank.update(x=np.array([xi]), dx=np.array([dxi]))
        out_rate.append(bank.get_rate("att", "x")[0])
        out_val.append(bank.get("att", "dx")[0])
    err = np.abs(np.array(out_rate) - np.array(out_val))[500:]
    scale = np.abs(dx).max()
    assert err.max() < 3e-4 * scale  # O((w T)^2): measured ~8e-5 relative for 19 rad/s at 500 Hz
    # Without the matched pre-stage (plain filter on the values, backward difference on x) the
    # half-sample lag shows as an error two orders of magnitude larger.
    lp_val = LowPass2(cutoff, FS, 1, initial=[dx[0]])
    lp_rate = LowPass2(cutoff, FS, 1, initial=[0.0])
    naive = []
    xp = x[0]
    for xi, dxi in zip(x, dx, strict=True):
        naive.append(lp_rate.update([(xi - xp) * FS])[0] - lp_val.update([dxi])[0])
        xp = xi
    assert np.abs(naive[500:]).max() > 50 * err.max()


def test_signals_through_the_same_group_have_identical_delay_and_other_groups_do_not():
    t = np.arange(1500) / FS
    s = np.sin(9.0 * t)
    bank = FilterBank(
        FS,
        [
            FilterGroup("a", Frequency(60.0, "rad/s"), values={"u": 1, "v": 1}),
            FilterGroup("b", Frequency(30.0, "rad/s"), values={"v": 1}),
        ],
    )
    ua, va, vb = [], [], []
    for si in s:
        bank.update(u=np.array([si]), v=np.array([3.0 * si]))
        ua.append(bank.get("a", "u")[0])
        va.append(bank.get("a", "v")[0])
        vb.append(bank.get("b", "v")[0])
    ua, va, vb = map(np.array, (ua, va, vb))
    np.testing.assert_allclose(va, 3.0 * ua, rtol=1e-12, atol=1e-12)  # same filter: same delay
    assert np.abs(vb - 3.0 * ua)[500:].max() > 0.1  # a different cut-off: a different delay


def test_bank_steady_reset_and_rate_zero():
    bank = FilterBank(FS, [FilterGroup("g", Frequency(12.0, "Hz"), values={"w": 2}, rates={"w": 2})])
    bank.reset(w=np.array([3.0, 4.0]))
    for _ in range(20):
        bank.update(w=np.array([3.0, 4.0]))
    np.testing.assert_allclose(bank.get("g", "w"), [3.0, 4.0], atol=1e-12)
    np.testing.assert_allclose(bank.get_rate("g", "w"), [0.0, 0.0], atol=1e-10)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="Nyquist"):
        LowPass2(Frequency(300.0, "Hz"), FS, 1)
    with pytest.raises(ValueError, match="Nyquist"):
        LowPass2(Frequency(2 * math.pi * 260.0, "rad/s"), FS, 1)
    with pytest.raises(TypeError, match="Frequency"):
        butter2_sos(60.0, FS)
    f = LowPass2(Frequency(60.0, "rad/s"), FS, 3)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        f.update(np.zeros(4))
    bank = FilterBank(FS, [FilterGroup("g", Frequency(60.0, "rad/s"), values={"a": 2}, rates={"b": 3})])
    with pytest.raises(ValueError, match="missing"):
        bank.update(a=np.zeros(2))
    with pytest.raises(ValueError, match="'b' must have shape"):
        bank.update(a=np.zeros(2), b=np.zeros(2))
    with pytest.raises(KeyError, match="no rate signal"):
        bank.rate_slice("g", "a")
    with pytest.raises(ValueError, match="declared with"):
        FilterBank(
            FS,
            [
                FilterGroup("g", Frequency(60.0, "rad/s"), values={"a": 2}),
                FilterGroup("h", Frequency(60.0, "rad/s"), values={"a": 3}),
            ],
        )


def test_bank_rejects_swapped_sizes_even_when_the_total_matches():
    bank = FilterBank(FS, [FilterGroup("g", Frequency(60.0, "rad/s"), values={"a": 2, "b": 3})])
    with pytest.raises(ValueError, match="'a' must have shape"):
        bank.update(a=np.zeros(3), b=np.zeros(2))
    with pytest.raises(ValueError, match="'a' must have shape"):
        bank.update(a=1.0, b=np.zeros(3))
