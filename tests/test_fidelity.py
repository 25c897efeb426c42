"""Fidelity metrics on traces whose relation is known."""

import numpy as np
import pytest

from features.fidelity import dominant_frequency, fidelity, peak_frequency
from sim.vehicle import G


def traces(delay_s=0.0, gain=1.0, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t_imu = np.arange(0, 30, 1 / 200)
    imu = G + np.sin(2 * np.pi * 1.3 * t_imu) + 0.4 * np.sin(2 * np.pi * 4.1 * t_imu + 1)
    t = (np.arange(int(30 * 30)) + 0.5) / 30
    cam = gain * (np.interp(t - delay_s, t_imu, imu) - G) + noise * rng.standard_normal(t.size)
    return t, cam, t_imu, imu


def test_a_perfect_camera_scores_one_with_no_lag():
    f = fidelity(*traces()[:2], 30.0, *traces()[2:])
    assert f["r"] > 0.995 and abs(f["lag_s"]) < 0.006
    assert f["f_cam_hz"] == pytest.approx(1.3, abs=0.02) and f["f_err_hz"] < 0.02
    assert abs(f["amplitude_err_pct"]) < 2


def test_a_late_camera_reports_its_lag():
    t, cam, t_imu, imu = traces(delay_s=0.1)
    f = fidelity(t, cam, 30.0, t_imu, imu)
    assert f["lag_s"] == pytest.approx(0.1, abs=0.006) and f["r"] > 0.99


def test_amplitude_and_noise_show_in_the_errors():
    t, cam, t_imu, imu = traces(gain=1.5, noise=0.5)
    f = fidelity(t, cam, 30.0, t_imu, imu)
    assert f["amplitude_err_pct"] > 40
    assert 0.6 < f["r"] < 0.98


def test_dominant_frequency_finds_the_peak():
    t = np.arange(0, 20, 1 / 30)
    x = np.sin(2 * np.pi * 0.87 * t) + 0.3 * np.sin(2 * np.pi * 3 * t)
    assert peak_frequency(x, 30.0, (0.5, 8.0)) == pytest.approx(0.87, abs=0.02)
    assert dominant_frequency(x, 30.0, (0.5, 8.0)) == pytest.approx(0.87, abs=0.05)


def test_dominant_frequency_is_the_mean_of_segment_peaks():
    t = np.arange(0, 20, 1 / 30)
    x = np.where(t < 10, np.sin(2 * np.pi * 1.0 * t), np.sin(2 * np.pi * 3.0 * t))
    assert dominant_frequency(x, 30.0, (0.5, 8.0)) == pytest.approx(2.0, abs=0.15)


def test_too_short_a_trace_is_refused():
    t, cam, t_imu, imu = traces()
    with pytest.raises(ValueError, match="at least 4 s"):
        fidelity(t[:60], cam[:60], 30.0, t_imu, imu)


def test_bridged_bandpass_fills_gaps_from_neighbours_then_filters():
    """A NaN gap is bridged linearly before the band-pass: a 2 Hz sine with 0.1 s missing
    (a fifth of a period) comes back as the band-passed complete sine within the chord's
    error, and NaN never spreads through the filter."""
    from features.signal import bandpass, bridged_bandpass

    fs = 50.0
    t = np.arange(0, 10, 1 / fs)
    x = np.sin(2 * np.pi * 2.0 * t)
    gappy = x.copy()
    gappy[200:205] = np.nan
    out = bridged_bandpass(t, gappy, fs, 0.5, 8.0)
    assert np.isfinite(out).all()
    assert np.max(np.abs(out - bandpass(x, fs, 0.5, 8.0))) < 0.15
