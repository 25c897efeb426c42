"""Signal helpers: smooth band weights, band-limited differentiation, band-pass,
resampling. Frequencies in Hz, sample rates in Hz."""

from __future__ import annotations

import numpy as np

# scipy.signal (Butterworth filters) is imported where it is used: it costs ~60 MB resident
# and only the IMU side needs it, not the camera path of `pipeline score`.

#: Filters stop at this share of the sample rate: a guard below Nyquist (0.5).
NYQUIST_SHARE = 0.45


def nyquist_cap(hi: float, fs: float) -> float:
    """An upper band edge (Hz) held below the Nyquist frequency of rate ``fs`` (Hz)."""
    return min(hi, NYQUIST_SHARE * fs)


def band_weights(freqs: np.ndarray, lo: float, hi: float, octave: float = 0.5) -> np.ndarray:
    """Smooth band-pass gain: 1 in [lo, hi], raised-cosine roll-off over ``octave``."""
    w = np.ones_like(freqs)
    with np.errstate(divide="ignore"):
        lo_oct = np.log2(np.maximum(freqs, 1e-12) / lo)
        hi_oct = np.log2(np.maximum(freqs, 1e-12) / hi)
    w = np.where(lo_oct < 0, 0.5 * (1 + np.cos(np.pi * np.clip(-lo_oct / octave, 0, 1))), w)
    w = np.where(hi_oct > 0, 0.5 * (1 + np.cos(np.pi * np.clip(hi_oct / octave, 0, 1))), w)
    return w


def fill_nans(x: np.ndarray) -> np.ndarray:
    """``x`` (float) with its NaNs and infs linearly interpolated by index from the finite
    samples, the ends held; unchanged if all or none are finite."""
    x = np.asarray(x, dtype=float)
    bad = ~np.isfinite(x)
    if bad.all() or not bad.any():
        return x
    idx = np.arange(x.size)
    return np.interp(idx, idx[~bad], x[~bad])


def band_derivative(x: np.ndarray, fs: float, lo: float, hi: float, order: int = 1) -> np.ndarray:
    """Band-limited ``order``-th time derivative of x sampled at fs (Hz), done in the
    frequency domain (exact i*omega gain, zero phase); NaNs are interpolated first and
    the ends are mirrored to keep edge ringing out of the data."""
    x = np.asarray(x, dtype=float)
    n = x.size
    if n < 4:
        raise ValueError(f"need at least 4 samples to differentiate, got {n}")
    if not np.isfinite(x).any():
        return np.full(n, np.nan)
    x = fill_nans(x)
    pad = min(n - 1, max(8, n // 4))
    y = np.concatenate([x[pad:0:-1], x, x[-2:-pad - 2:-1]])
    y = y - np.linspace(y[0], y[-1], y.size)
    spec = np.fft.rfft(y)
    f = np.fft.rfftfreq(y.size, 1 / fs)
    spec *= band_weights(f, lo, hi) * (2j * np.pi * f) ** order
    return np.fft.irfft(spec, y.size)[pad:pad + n]


def bandpass(x: np.ndarray, fs: float, lo: float, hi: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth band-pass (filtfilt); ``hi`` is clipped below Nyquist."""
    from scipy import signal

    sos = signal.butter(order, [lo, nyquist_cap(hi, fs)], btype="band", fs=fs, output="sos")
    return signal.sosfiltfilt(sos, np.asarray(x, dtype=float))


def bridged_bandpass(t: np.ndarray, x: np.ndarray, fs: float, lo: float, hi: float) -> np.ndarray:
    """``x`` sampled at times ``t`` (s) with its NaN samples bridged linearly from their
    finite neighbours, then band-passed (``bandpass``); needs one finite sample."""
    good = np.isfinite(x)
    return bandpass(np.interp(t, t[good], x[good]), fs, lo, hi)


def resample_to(t_new: np.ndarray, t: np.ndarray, x: np.ndarray, fs_new: float) -> np.ndarray:
    """x(t) at times t_new: low-passed below fs_new's Nyquist first when x is faster, so
    the result does not alias."""
    t = np.asarray(t, dtype=float)
    fs = 1.0 / np.median(np.diff(t))
    x = np.asarray(x, dtype=float)
    if fs > fs_new * 1.05:
        from scipy import signal

        sos = signal.butter(6, nyquist_cap(np.inf, fs_new), btype="low", fs=fs, output="sos")
        x = signal.sosfiltfilt(sos, x)
    return np.interp(t_new, t, x)


def dynamic_acc(t: np.ndarray, proper_acc: np.ndarray, band: tuple[float, float],
                t_out: np.ndarray | None = None, fs_out: float | None = None) -> np.ndarray:
    """An accelerometer's dynamic vertical acceleration (m/s^2): its proper acceleration
    less its mean (gravity's constant reading, and any bias), band-passed at its own rate;
    sampled at ``t_out`` (rate ``fs_out``) if given."""
    t = np.asarray(t, dtype=float)
    fs = 1.0 / np.median(np.diff(t))
    x = np.asarray(proper_acc, dtype=float)
    acc = bandpass(x - np.mean(x), fs, *band)
    return acc if t_out is None else resample_to(t_out, t, acc, fs_out)


def fill_gaps(t: np.ndarray, x: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, float, float]:
    """``x`` with its NaN/inf samples linearly interpolated over ``t`` (s), and held at the
    first or last good value at the ends.

    Returns (filled, longest gap in s, start of that gap in s). A gap is the time between
    the good samples around a bad run, so k lost samples at spacing dt are a (k + 1) dt
    gap wherever they are (a run at an end counts one dt beyond the trace). Runs longer
    than ``max_gap_s`` (within 1 us) are left NaN for the caller to refuse."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    good = np.isfinite(x)
    if good.all():
        return x, 0.0, float("nan")
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if not good.any():
        return x, float(t[-1] - t[0] + 2 * dt), float(t[0] - dt)
    idx = np.flatnonzero(good)
    before = np.searchsorted(idx, np.arange(len(x)), side="right") - 1  # last good index <= i
    lo = np.where(before >= 0, t[idx[np.clip(before, 0, None)]], t[0] - dt)
    after = np.clip(before + 1, 0, len(idx) - 1)
    hi = np.where(before + 1 < len(idx), t[idx[after]], t[-1] + dt)
    gap = np.where(good, 0.0, hi - lo)
    worst = int(np.argmax(gap))
    out = x.copy()
    fill = ~good & (gap <= max_gap_s + 1e-6)
    out[fill] = np.interp(t[fill], t[idx], x[idx])
    return out, float(gap[worst]), float(lo[worst])
