"""The heave of a car's front end that its pitch implies through the wheelbase.

The rear axle crosses what the front axle crossed one wheelbase L (m) earlier. If the body's
height over the rear axle then repeats the height it had over the front one (both ends ride
the same road on like suspensions), the pitch theta (rad, nose down > 0, ``sim.drive``) fixes
the front's height z_f (m) along the distance travelled s (m), up to what repeats every L:

    z_f(s) - z_f(s - L) = -L theta(s),   so per wavenumber k:   z_f = -L theta / (1 - e^{-ikL}).

The camera reads pitch well at any speed, but its heave (the flow's translation) fades above
about 10 m/s (bench/bench_az_ceiling.py): this gives part of that heave back. Where k L is a
whole multiple of 2 pi (a road wave of L, L / 2, ...: at 20 m/s and L = 2.75 m, 7.3 Hz, 14.5 Hz)
both ends rise together and leave no pitch; the inversion is regularised there (Tikhonov,
``leak``) and returns nothing rather than noise. It is solved on a uniform grid of distance,
the trace resampled by the speed, so the delay L / v may change along the drive.
"""

from __future__ import annotations

import numpy as np

from features.signal import band_derivative, fill_nans, nyquist_cap

#: m: a wheelbase for a car whose own is not known: a mid-size car's (sim.variety draws
#: 2.3-3.2 m), the one bench_fidelity's variant "wheelbase term 2.75 m" measures.
NOMINAL_WHEELBASE_M = 2.75
#: The inversion's regularisation: at a whole period of the wheelbase the gain falls to 0, and
#: it peaks at 1 / (2 sqrt(leak)) x L (2.2 L) either side.
LEAK = 0.05
#: m/s: slower steps are taken at this speed (at a standstill the pitch is the body's own).
MIN_SPEED_MPS = 2.0
#: s: the running median over which the camera's per-pair speed is taken.
SPEED_MEDIAN_S = 1.0
#: Hz: the pitch is integrated from its rate and high-passed here first, so the flow's drift
#: does not grow without bound.
PITCH_LO_HZ = 0.2


def _filled(x: np.ndarray) -> np.ndarray:
    """``x`` with its gaps bridged (``fill_nans``); zeros if nothing is finite."""
    x = fill_nans(x)
    return x if np.isfinite(x).any() else np.zeros(x.size)


def running_median(x: np.ndarray, size: int) -> np.ndarray:
    """Median of each ``size`` (odd) samples around each sample, the ends repeated."""
    if size <= 1 or x.size < size:
        return x
    half = size // 2
    padded = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, size), axis=1)


def front_heave(pitch_rate: np.ndarray, speed_mps: np.ndarray, fps: float,
                wheelbase_m: float = NOMINAL_WHEELBASE_M, leak: float = LEAK) -> np.ndarray:
    """The body's height over the front axle (m, up > 0, about mean 0) per sample, implied by the
    pitch rate (rad/s, nose down > 0) and speed (m/s) sampled at ``fps`` (Hz); NaNs in either
    are bridged. The speed is a running median over SPEED_MEDIAN_S, at least MIN_SPEED_MPS.
    The inversion reads the pitch on both sides of each point, so near a trace's ends (a
    file's, or a live window's) it is approximate: on a random road at 7-23 m/s its 0.5-8 Hz
    acceleration errs by about 25 % rms against the whole trace's 0.6-2 s before the end and
    by 65 % in the last 0.6 s; live scoring with the term would not reproduce the file's."""
    q = _filled(pitch_rate)
    if q.size < 4:
        return np.zeros(q.size)
    v = running_median(_filled(speed_mps), int(round(SPEED_MEDIAN_S * fps)) | 1)
    v = np.maximum(v, MIN_SPEED_MPS)
    theta = band_derivative(np.cumsum(q) / fps, fps, PITCH_LO_HZ, nyquist_cap(np.inf, fps), order=0)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / fps)])
    # The grid step is the distance the 10th-percentile speed covers in a frame (the slowest
    # tenth of the drive a little under-sampled), at least 1/8 of the mean step.
    ds = max(float(np.percentile(v, 10)) / fps, s[-1] / (8 * q.size))
    grid = np.arange(0.0, s[-1] + ds, ds)
    x = np.interp(grid, s, theta)
    n = x.size
    size = 1 << int(np.ceil(np.log2(2 * n + 8)))  # zero-padded: the delay does not wrap around
    delay = np.exp(-1j * 2 * np.pi * np.fft.rfftfreq(size, ds) * wheelbase_m)
    spectrum = -wheelbase_m * np.fft.rfft(x, size) * np.conj(1 - delay) / (np.abs(1 - delay) ** 2 + leak)
    return np.interp(s, grid, np.fft.irfft(spectrum, size)[:n])
