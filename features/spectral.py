"""Per-window features of an acceleration trace: time domain, spectrum, ISO 2631-1 Wk.

All take a 1-D window x (m/s^2, or px/s^2 for the paper's trace) sampled at fs (Hz).
"""

from __future__ import annotations

import numpy as np

#: Band energies: name -> (Hz, Hz); an upper edge above Nyquist is clipped to it.
ENERGY_BANDS = {"band_low": (0.5, 2.0), "band_mid": (2.0, 5.0), "band_high": (5.0, 15.0)}


def wk_gain(f: np.ndarray) -> np.ndarray:
    """|Wk(f)|, the ISO 2631-1 frequency weighting for vertical whole-body vibration:
    band limits f1 = 0.4 Hz, f2 = 100 Hz (Q = 1/sqrt 2); a-v transition f3 = f4 = 12.5 Hz,
    Q4 = 0.63; upward step f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91."""
    s = 2j * np.pi * np.asarray(f, dtype=float)
    w = lambda fc: 2 * np.pi * fc  # noqa: E731
    q1 = 1 / np.sqrt(2)
    w1, w2, w3, w4, w5, w6 = w(0.4), w(100.0), w(12.5), w(12.5), w(2.37), w(3.35)
    high = s**2 / (s**2 + w1 / q1 * s + w1**2)
    low = w2**2 / (s**2 + w2 / q1 * s + w2**2)
    transition = (1 + s / w3) / (1 + s / (0.63 * w4) + s**2 / w4**2)
    step = (1 + s / (0.91 * w5) + s**2 / w5**2) / (1 + s / (0.91 * w6) + s**2 / w6**2) * (w5 / w6) ** 2
    return np.abs(high * low * transition * step)


def time_features(x: np.ndarray) -> dict[str, float]:
    """RMS, peak |x|, crest factor, kurtosis (Pearson: 3 for a Gaussian) and skewness,
    from the central moments m_k = mean((x - mean)^k): m4 / m2^2 and m3 / m2^1.5 (the
    biased estimators, as scipy.stats' defaults; scipy.stats itself costs ~60 MB resident,
    too much for `pipeline score`)."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    m2 = float(np.mean(x**2))
    rms = np.sqrt(m2)
    peak = float(np.max(np.abs(x)))
    flat = rms < 1e-12
    return {"rms": rms, "peak": peak, "crest": 0.0 if flat else peak / rms,
            "kurtosis": 3.0 if flat else float(np.mean(x**4)) / m2**2,
            "skewness": 0.0 if flat else float(np.mean(x**3)) / m2**1.5}


def spectral_features(x: np.ndarray, fs: float, lo: float = 0.5) -> dict[str, float]:
    """Dominant frequency and spectral centroid (Hz) above ``lo``; band energies
    (mean-square, units^2) for ENERGY_BANDS; ISO 2631-1 Wk-weighted RMS."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = x.size
    spec = np.fft.rfft(x)
    f = np.fft.rfftfreq(n, 1 / fs)
    # One-sided mean-square per bin, so that the sum over bins is mean(x**2) (Parseval).
    power = np.abs(spec) ** 2 / n**2
    power[1:] *= 2
    if n % 2 == 0:
        power[-1] /= 2
    nyq = fs / 2
    above = f >= lo
    total = power[above].sum()
    out = {
        "dom_freq": float(f[above][np.argmax(power[above])]) if above.any() else 0.0,
        "centroid": float((f[above] * power[above]).sum() / total) if total > 0 else 0.0,
    }
    for name, (b_lo, b_hi) in ENERGY_BANDS.items():
        inside = (f >= b_lo) & (f < min(b_hi, nyq + 1e-9))
        out[name] = float(power[inside].sum())
    out["wk_rms"] = float(np.sqrt((power * wk_gain(f) ** 2).sum()))
    return out
