"""Window features on signals whose answer is known, ISO 2631-1 Wk, and window labels."""

import numpy as np
import pandas as pd
import pytest

from features.spectral import spectral_features, time_features, wk_gain
from features.windows import WindowConfig, drive_windows, window_labels, window_starts
from sim.vehicle import G

FS = 30.0


def sine(f, amp=1.0, seconds=2.0, fs=FS):
    t = np.arange(int(seconds * fs)) / fs
    return amp * np.sin(2 * np.pi * f * t)


def test_time_features_of_a_sine():
    x = sine(3.0, 2.0, seconds=4.0, fs=200.0)
    f = time_features(x)
    assert f["rms"] == pytest.approx(2 / np.sqrt(2), rel=1e-3)
    assert f["peak"] == pytest.approx(2.0, rel=1e-3)
    assert f["crest"] == pytest.approx(np.sqrt(2), rel=1e-3)
    assert f["kurtosis"] == pytest.approx(1.5, rel=1e-2)
    assert f["skewness"] == pytest.approx(0.0, abs=1e-6)


def test_an_impulse_has_high_crest_and_kurtosis():
    x = np.zeros(60)
    x[30] = 5.0
    f = time_features(x)
    assert f["crest"] > 5 and f["kurtosis"] > 30


def test_spectral_features_of_a_sine():
    f = spectral_features(sine(3.0, 2.0), FS)
    assert f["dom_freq"] == pytest.approx(3.0, abs=0.5)
    assert f["centroid"] == pytest.approx(3.0, abs=0.5)
    assert f["band_mid"] == pytest.approx(2.0, rel=0.02)  # mean square of a 2-amplitude sine
    assert f["band_low"] < 1e-6 and f["band_high"] < 1e-6


def test_band_energies_add_up_to_the_mean_square():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(60)
    f = spectral_features(x, FS, lo=0.5)
    total = f["band_low"] + f["band_mid"] + f["band_high"]
    x0 = x - x.mean()
    assert total == pytest.approx(np.mean(x0**2), rel=0.15)  # all but the bin below 0.5 Hz


def test_wk_matches_the_iso_2631_table():
    f = np.array([0.5, 1.0, 2.0, 4.0, 5.0, 6.3, 8.0, 10.0, 16.0, 31.5])
    table = np.array([0.418, 0.482, 0.531, 0.967, 1.039, 1.054, 1.036, 0.988, 0.768, 0.405])
    np.testing.assert_allclose(wk_gain(f), table, rtol=0.01)


def test_wk_rms_of_a_sine_is_weighted():
    x = sine(1.0, 1.0, seconds=4.0, fs=200.0)
    assert spectral_features(x, 200.0)["wk_rms"] == pytest.approx(0.482 / np.sqrt(2), rel=0.02)


def test_window_starts_fit_inside_the_drive():
    starts = window_starts(10.0, WindowConfig())
    assert starts[0] == 0 and starts[-1] + 2.0 <= 10.0 and np.allclose(np.diff(starts), 0.5)
    assert len(starts) == 17


def events(rows):
    cols = ["label", "t_front", "t_rear", "t_rear_end"]
    return pd.DataFrame(rows, columns=cols)


def test_labels_follow_the_precedence_rules():
    ev = events([
        ["rough", 10.0, 10.3, 20.0],
        ["bump", 12.2, 12.5, np.nan],
        ["pothole", 30.0, 30.3, np.nan],
        ["bump", 31.9, 32.2, np.nan],
    ])
    starts = np.array([0.0, 9.0, 10.5, 11.0, 12.4, 19.5, 29.0, 30.5, 40.0])
    labels = window_labels(starts, 2.0, ev, 60.0)
    assert labels == [
        "smooth",   # 0-2: nothing
        "smooth",   # 9-11: one second on the rough segment: not most of the window
        "bump",     # 10.5-12.5: on rough, but the bump at 12.2 outranks it
        "bump",     # 11-13
        "bump",     # 12.4-14.4: the rear axle crosses at 12.5
        "smooth",   # 19.5-21.5: half a second of rough only
        "pothole",  # 29-31: pothole crossings at 30.0 and 30.3
        "bump",     # 30.5-32.5: the pothole's crossings are before it; the bump's 31.9 is in
        "smooth",   # 40-42
    ]


def test_nearest_crossing_to_the_centre_wins():
    ev = events([["pothole", 10.1, 10.4, np.nan], ["bump", 11.2, 11.5, np.nan]])
    assert window_labels(np.array([10.0]), 2.0, ev, 30.0) == ["bump"]  # 11.2 is 0.2 s from 11
    assert window_labels(np.array([9.5]), 2.0, ev, 30.0) == ["pothole"]  # 10.4 is 0.1 s from 10.5


def test_drive_windows_give_both_camera_and_imu_columns():
    t_cam = (np.arange(300) + 0.5) / FS
    cam = pd.DataFrame({"t": t_cam, "a_z": np.sin(2 * np.pi * 2 * t_cam), "pitch_rate": 0.01 * np.ones(300),
                        "roll_rate": np.zeros(300), "speed": 12.0})
    t_imu = np.arange(2000) / 200.0
    imu = pd.DataFrame({"t": t_imu, "cam_acc_z": G + np.sin(2 * np.pi * 2 * t_imu), "gyro_x": 0.0, "gyro_y": 0.0})
    ev = events([["bump", 5.1, 5.4, np.nan]]).assign(x_start=0.0)
    odo = pd.DataFrame({"t": t_cam, "speed": 11.0})
    w = drive_windows(cam, FS, imu, ev, "d0", "test", 10.0, WindowConfig(), odometry=odo)
    assert {"rms", "imu_rms", "trace_00", "trace_63", "imu_trace_63", "pitch_rate_rms", "wk_rms",
            "pitch_rate_trace_00", "roll_rate_trace_63", "imu_roll_rate_rms"} <= set(w)
    assert (w.speed == 12.0).all() and (w.imu_speed == 11.0).all()
    assert (w.drive_id == "d0").all() and (w.split == "test").all()
    assert w.rms.iloc[5] == pytest.approx(1 / np.sqrt(2), rel=0.05)
    assert w.imu_rms.iloc[5] == pytest.approx(1 / np.sqrt(2), rel=0.05)
    assert set(w[w.label == "bump"].t_start) == {3.5, 4.0, 4.5, 5.0}
    # A drive whose every camera pair is unusable (blanked a_z) has no windows, not a crash.
    blank = drive_windows(cam.assign(a_z=np.nan), FS, imu, ev, "d0", "test", 10.0, WindowConfig(), odometry=odo)
    assert len(blank) == 0 and {"drive_id", "t_start", "label"} <= set(blank)


def test_moment_features_equal_scipy_stats():
    from scipy import stats

    x = np.random.default_rng(4).gamma(2.0, size=500)
    f = time_features(x)
    assert f["kurtosis"] == pytest.approx(stats.kurtosis(x, fisher=False), rel=1e-12)
    assert f["skewness"] == pytest.approx(stats.skew(x), rel=1e-12)
