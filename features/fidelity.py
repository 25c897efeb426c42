"""How well a camera acceleration trace matches an IMU's: correlation at the best lag,
dominant frequency and amplitude, all within one band (default 0.5-8 Hz)."""

from __future__ import annotations

import numpy as np

from features.signal import bandpass


def hann_spectrum(x: np.ndarray, fs: float, resolution_hz: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies (Hz) and Hann-windowed FFT magnitude |X| / n of x minus its mean,
    zero-padded to ``resolution_hz``."""
    x = np.asarray(x, dtype=float)
    n = max(x.size, int(np.ceil(fs / resolution_hz)))
    return np.fft.rfftfreq(n, 1 / fs), np.abs(np.fft.rfft((x - x.mean()) * np.hanning(x.size), n)) / x.size


def peak_frequency(x: np.ndarray, fs: float, band: tuple[float, float], resolution_hz: float = 0.01) -> float:
    """Frequency (Hz) of the largest Hann-windowed FFT magnitude of x within ``band``,
    zero-padded to ``resolution_hz``."""
    f, spec = hann_spectrum(x, fs, resolution_hz)
    inside = (f >= band[0]) & (f <= band[1])
    return float(f[inside][np.argmax(spec[inside])])


def dominant_frequency(x: np.ndarray, fs: float, band: tuple[float, float], segment_s: float = 4.0,
                       hop_s: float = 1.0) -> float:
    """The paper's Fig. 4 statistic: the mean of the FFT peak frequencies (Hz) of
    ``segment_s`` segments every ``hop_s`` over the trace (the whole trace if shorter).
    A single FFT of a drive with bumps has several near-equal peaks; the mean over
    segments does not jump between them."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    n, hop = int(segment_s * fs), max(1, int(hop_s * fs))
    if x.size <= n:
        return peak_frequency(x, fs, band)
    return float(np.mean([peak_frequency(x[i:i + n], fs, band) for i in range(0, x.size - n + 1, hop)]))


def fidelity(t: np.ndarray, a_cam: np.ndarray, fps: float, t_imu: np.ndarray, a_imu: np.ndarray,
             band: tuple[float, float] = (0.5, 8.0), max_lag_s: float = 0.2, lag_step_s: float = 0.005,
             trim_s: float = 1.0) -> dict:
    """Compare a camera trace a_cam(t) (at ``fps``) with an IMU trace a_imu(t_imu).

    Both are band-passed to ``band``; the IMU is evaluated at t + lag for lags within
    +-max_lag_s and the best Pearson r is kept. ``lag_s`` > 0 means the camera estimate
    is late by that much. ``trim_s`` is dropped at each end (filter edges). Amplitude
    figures assume both traces are in m/s^2."""
    t = np.asarray(t, dtype=float)
    a = np.asarray(a_cam, dtype=float)
    good = np.isfinite(a)
    if good.sum() < 4 * fps:
        raise ValueError(f"only {good.sum()} finite camera samples; need at least 4 s")
    a = np.interp(t, t[good], a[good])
    cam = bandpass(a, fps, *band)
    fs_imu = 1.0 / np.median(np.diff(t_imu))
    imu = bandpass(np.asarray(a_imu, dtype=float) - np.mean(a_imu), fs_imu, *band)
    keep = (t > t[0] + trim_s) & (t < t[-1] - trim_s)
    best = (-np.inf, 0.0, None)
    for lag in np.arange(-max_lag_s, max_lag_s + 1e-9, lag_step_s):
        ref = np.interp(t[keep] + lag, t_imu, imu)
        r = float(np.corrcoef(cam[keep], ref)[0, 1])
        if r > best[0]:
            best = (r, float(lag), ref)
    r, lag, ref = best
    x = cam[keep]
    f_cam = dominant_frequency(x, fps, band)
    f_imu = dominant_frequency(ref, fps, band)
    whole_cam, whole_imu = peak_frequency(x, fps, band), peak_frequency(ref, fps, band)
    rms_cam, rms_imu = float(np.std(x)), float(np.std(ref))
    return {
        "r": r, "lag_s": -lag, "f_cam_hz": f_cam, "f_imu_hz": f_imu, "f_err_hz": abs(f_cam - f_imu),
        "f_peak_cam_hz": whole_cam, "f_peak_imu_hz": whole_imu, "f_peak_err_hz": abs(whole_cam - whole_imu),
        "rms_cam": rms_cam, "rms_imu": rms_imu,
        "amplitude_err_pct": 100 * (rms_cam / rms_imu - 1) if rms_imu > 0 else np.nan,
        "rms_err_pct": 100 * float(np.std(x - ref)) / rms_imu if rms_imu > 0 else np.nan,
    }
