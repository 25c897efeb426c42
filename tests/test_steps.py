"""The detector's step sequences: any frame rate onto STEP_HZ, and labels from exact events."""

import numpy as np
import pandas as pd
import pytest

from features.steps import (
    FRONT_HALF_S,
    STEP_HZ,
    camera_steps,
    imu_steps,
    mark_unusable,
    step_labels,
    step_times,
    to_steps,
)

CLASSES = ("smooth", "rough", "bump", "pothole")


@pytest.mark.parametrize("fps", [10.0, 12.0, 30.0, 60.0, 200.0])
def test_a_slow_sine_reads_the_same_at_any_frame_rate(fps):
    t = (np.arange(int(8 * fps)) + 0.5) / fps
    x = np.sin(2 * np.pi * 1.5 * t)
    ts = step_times(8.0)
    y = to_steps(ts, t, x)
    inner = (ts > 0.2) & (ts < 7.8)
    # A step mean of a 1.5 Hz sine over 0.05 s loses < 1 % of its amplitude; linear
    # interpolation errs at most (2 pi f / fps)^2 / 8: 11 % at 10 Hz, 1 % at 30 Hz.
    bound = max(0.03, 1.1 * (2 * np.pi * 1.5 / fps) ** 2 / 8)
    assert np.max(np.abs(y[inner] - np.sin(2 * np.pi * 1.5 * ts[inner]))) < bound
    assert len(ts) == int(8 * STEP_HZ)


def test_a_step_mean_averages_the_samples_inside_it():
    t = (np.arange(60) + 0.5) / 60.0  # 1 s at 60 Hz: three samples a step
    x = np.arange(60, dtype=float)
    y = to_steps(step_times(1.0), t, x)
    np.testing.assert_allclose(y[1:-1], x.reshape(-1, 3).mean(axis=1)[1:-1])  # a ramp's step mean


def test_one_signal_gives_the_same_steps_at_10_30_and_60_fps():
    def signal(t):
        return np.sin(2 * np.pi * 0.7 * t) + 0.5 * np.sin(2 * np.pi * 2.3 * t + 1)

    ts = step_times(10.0)
    out = {fps: to_steps(ts, (np.arange(int(10 * fps)) + 0.5) / fps, signal((np.arange(int(10 * fps)) + 0.5) / fps))
           for fps in (10.0, 30.0, 60.0)}
    inner = (ts > 0.2) & (ts < 9.8)
    assert np.max(np.abs(out[10.0] - out[60.0])[inner]) < 0.1
    assert np.max(np.abs(out[30.0] - out[60.0])[inner]) < 0.02


def test_a_gap_is_not_bridged():
    fps = 10.0
    t = (np.arange(50) + 0.5) / fps
    x = np.ones(50)
    x[20:30] = np.nan  # 2.0-3.0 s unusable
    ts = step_times(5.0)
    y = to_steps(ts, t, x)
    assert np.isnan(y[(ts > 2.1) & (ts < 2.9)]).all()
    assert np.isfinite(y[(ts < 1.9) | (ts > 3.1)]).all()


def _drive():
    events = pd.DataFrame({"label": ["pothole", "bump", "rough"], "t_front": [4.0, 9.0, 12.0],
                           "t_rear": [4.2, 9.2, 12.2], "t_rear_end": [np.nan, np.nan, 16.0],
                           "amplitude_m": [0.06, 0.08, np.nan], "iri": [np.nan, np.nan, 6.5]})
    segments = pd.DataFrame({"x_start": [0.0, 120.0], "x_end": [120.0, 400.0], "iri": [2.0, 6.5]})
    truth = pd.DataFrame({"t": np.linspace(0, 20, 201), "x": np.linspace(0, 200, 201)})  # 10 m/s
    return events, segments, truth


def test_labels_mark_the_front_crossing_only_with_the_defect_size():
    events, segments, truth = _drive()
    ts = step_times(20.0)
    lab = step_labels(ts, events, segments, truth, CLASSES, 20.0)
    pothole = np.abs(ts - 4.0) <= FRONT_HALF_S + 1e-9
    assert (lab.y[pothole] == CLASSES.index("pothole")).all()
    np.testing.assert_allclose(lab.severity_cm[pothole], 6.0)
    bump = np.abs(ts - 9.0) <= FRONT_HALF_S + 1e-9
    np.testing.assert_allclose(lab.severity_cm[bump], 8.0)
    # The rear axle's crossing at 4.2 s + 0.15 s is not a second event.
    assert lab.y[(ts > 4.2) & (ts < 4.4)].eq(CLASSES.index("smooth")).all()
    assert lab.y[(ts > 12.0) & (ts < 16.0)].eq(CLASSES.index("rough")).all()
    assert lab.y[ts > 16.0].eq(CLASSES.index("smooth")).all()
    assert np.isnan(lab.severity_cm[~(pothole | bump)]).all()
    # IRI of the segment under the car: x = 10 t, the second segment starts at 120 m.
    np.testing.assert_allclose(lab.iri_m_km[ts < 11.9], 2.0)
    np.testing.assert_allclose(lab.iri_m_km[ts > 12.1], 6.5)


def test_unusable_steps_are_ignored_in_training():
    events, segments, truth = _drive()
    ts = step_times(20.0)
    lab = step_labels(ts, events, segments, truth, CLASSES, 20.0)
    usable = np.where(np.abs(ts - 4.0) < 0.5, 0.2, 1.0)
    out = mark_unusable(pd.concat([pd.DataFrame({"t": ts, "usable": usable}), lab], axis=1))
    assert (out.y[usable < 0.5] == -1).all() and out.severity_cm[usable < 0.5].isna().all()
    assert (out.y[usable >= 0.5] >= 0).all()


def test_camera_steps_carry_quality_and_the_videos_noise_floor():
    fps, n = 30.0, 300
    t = (np.arange(n) + 0.5) / fps
    usable = np.ones(n, bool)
    usable[100:160] = False  # 3.3-5.3 s
    acc = pd.DataFrame({"t": t, "a_z": np.where(usable, 1.0, np.nan), "pitch_rate": 0.1, "roll_rate": 0.0,
                        "speed": 12.0, "usable": usable})
    motion = pd.DataFrame({"pitch_sd": np.full(n, 0.002), "heave_sd": 0.02, "resid_px": 0.5, "inlier_frac": 0.8,
                           "match_corr": 0.99, "texture": 0.6, "heave": 0.001, "pitch_fit": 0.004,
                           "heave_fit": -0.002})
    steps = camera_steps(acc, motion, n / fps, fps)
    assert len(steps) == int(10 * STEP_HZ)
    np.testing.assert_allclose(steps.noise_floor, 0.002 * fps)  # the sd of a rate (rad/s), any fps
    np.testing.assert_allclose(steps.pitch_sd[steps.t < 3.2], 0.002 * fps)
    inside = (steps.t > 3.5) & (steps.t < 5.1)
    assert (steps.usable[inside] == 0).all() and steps.a_z[inside].isna().all()
    np.testing.assert_allclose(steps.speed[~inside & (steps.t < 3.2)], 12.0)
    # Per-pair steps become rates: heave 1 mm a pair at 30 Hz is 0.03 m/s.
    early = steps.t < 3.2
    np.testing.assert_allclose(steps.heave_rate[early], 0.03)
    np.testing.assert_allclose(steps.pitch_rate_fit[early], 0.12)
    np.testing.assert_allclose(steps.heave_rate_fit[early], -0.06)
    with pytest.raises(ValueError, match="pairs"):
        camera_steps(acc, motion.iloc[:10], n / fps, fps)


def test_imu_steps_recover_a_known_vibration():
    fs = 200.0
    t = np.arange(int(10 * fs)) / fs
    imu = pd.DataFrame({"t": t, "cam_acc_z": 9.81 + 2.0 * np.sin(2 * np.pi * 2.0 * t),
                        "gyro_y": 0.3 * np.cos(2 * np.pi * 1.0 * t), "gyro_x": 0.0})
    odo = pd.DataFrame({"t": t, "speed": np.full(t.size, 15.0)})
    steps = imu_steps(imu, odo, 10.0, (0.5, 14.0))
    inner = (steps.t > 2) & (steps.t < 8)  # away from the band-pass's edge transients
    ts = steps.t[inner].to_numpy()
    ref = 2.0 * np.sin(2 * np.pi * 2.0 * ts)
    assert np.corrcoef(steps.a_z[inner], ref)[0, 1] > 0.995  # gravity's constant reading is gone
    assert abs(np.std(steps.a_z[inner]) / np.std(ref) - 1) < 0.03
    assert np.max(np.abs(steps.pitch_rate[inner] - 0.3 * np.cos(2 * np.pi * ts))) < 0.01
    np.testing.assert_allclose(steps.speed, 15.0)


def test_the_decoders_columns_are_the_registrys():
    """models.events cannot import the registry; its tables must still fit events.csv."""
    from models.events import EVENT_COLUMNS, ROUGH_COLUMNS
    from pipeline import layout

    assert set(EVENT_COLUMNS) | set(ROUGH_COLUMNS) == set(layout.EVENT_COLUMNS) - set(layout.EVENT_POSITION_COLUMNS)
