"""Drives: determinism, ride levels per road class, event timing, sensor contracts."""

import numpy as np
import pandas as pd
import pytest

from sim.drive import IMU_COLUMNS, TRUTH_COLUMNS, DriveSpec, SimConfig, run_drive
from sim.modes import flat_road
from sim.road import RoadConfig, defect_profile, events_frame
from sim.scene import SceneConfig
from sim.vehicle import Camera, G, get_vehicle

CLASS_A_ONLY = RoadConfig(rough_fraction=0.0, defect_mix={"bump": 0.0, "hump": 0.0, "pothole": 0.0})


def drive(seed=3, speed=12.0, duration=6.0, vehicle="sedan", road_cfg=None, road=None, frame_sink=None):
    spec = DriveSpec(vehicle=get_vehicle(vehicle), speed_mps=speed, duration_s=duration, seed=seed)
    return run_drive(spec, Camera(), SimConfig(), road_cfg or RoadConfig(), SceneConfig(),
                     frame_sink=frame_sink, road=road)


def test_same_seed_gives_identical_imu_and_truth():
    a, b = drive(seed=11), drive(seed=11)
    np.testing.assert_array_equal(a.imu.to_numpy(), b.imu.to_numpy())
    np.testing.assert_array_equal(a.truth.to_numpy(), b.truth.to_numpy())
    pd.testing.assert_frame_equal(a.events, b.events)
    c = drive(seed=12)
    assert not np.array_equal(a.imu.acc_z.to_numpy(), c.imu.acc_z.to_numpy())


def test_rendering_does_not_change_the_physics():
    frames = []
    a = drive(seed=4, duration=1.0, frame_sink=frames.append)
    b = drive(seed=4, duration=1.0)
    np.testing.assert_array_equal(a.imu.to_numpy(), b.imu.to_numpy())
    assert len(frames) == a.n_frames == 30
    assert frames[0].shape == (240, 320, 3) and frames[0].dtype == np.uint8
    # A textured scene, not a flat grey: the frame has detail at fine scales.
    grey = frames[0].mean(axis=2)
    assert np.std(np.diff(grey[150:], axis=1)) > 3.0


def test_sensor_tables_follow_the_contract():
    r = drive(duration=2.0)
    assert list(r.imu.columns) == IMU_COLUMNS and list(r.truth.columns) == TRUTH_COLUMNS
    np.testing.assert_allclose(r.imu.t, np.arange(len(r.imu)) / 200, atol=1e-9)
    np.testing.assert_allclose(r.truth.t, np.arange(len(r.truth)) / 30, atol=1e-9)
    assert len(r.imu) == 400 and len(r.truth) == 60
    assert r.truth.speed.between(11.5, 12.5).all(), "the controller holds the speed"


CLASS_A_RMS_BOUND = 0.3  # m/s^2: a car on good asphalt sees a few tenths RMS


@pytest.mark.parametrize("vehicle", ["sedan", "compact"])
def test_class_a_road_rides_smoothly(vehicle):
    r = drive(seed=2, speed=15.0, duration=12.0, vehicle=vehicle, road_cfg=CLASS_A_ONLY)
    acc = r.imu.acc_z.to_numpy()[100:]
    rms = np.sqrt(np.mean((acc - G) ** 2))
    assert 0.02 < rms < CLASS_A_RMS_BOUND
    assert abs(acc.mean() - G) < 0.05


def test_rough_road_is_rougher_than_smooth():
    rough = RoadConfig(rough_fraction=1.0, rough_classes=("D",),
                       defect_mix={"bump": 0.0, "hump": 0.0, "pothole": 0.0})
    smooth = drive(seed=2, speed=15.0, duration=10.0, road_cfg=CLASS_A_ONLY)
    bad = drive(seed=2, speed=15.0, duration=10.0, road_cfg=rough)
    t = smooth.imu.t > 3.0
    rms_a = np.std(smooth.imu.acc_z[t])
    rms_d = np.std(bad.imu.acc_z[t])
    assert rms_d > 4 * rms_a


def single_defect_road(kind, length, height, x0=60.0, tracks="both"):
    road = flat_road(200.0)
    shape = defect_profile(kind, road.x - x0, length, height)
    for t, name in enumerate(("left", "right")):
        if tracks in ("both", name):
            road.z[t] += shape
    label = "pothole" if kind == "pothole" else "bump"
    road.events = events_frame([{"label": label, "kind": kind, "x_start": x0, "x_end": x0 + length,
                                 "severity": height / 0.1, "amplitude_m": height, "tracks": tracks,
                                 "iso_class": "", "iri": np.nan}])
    return road


def first_peak_time(r, column="acc_z"):
    """Time (s) of the largest |acc - g| while only the front axle is on the defect."""
    tf, tr = r.events.t_front[0], r.events.t_rear[0]
    t = r.imu.t.to_numpy()
    a = np.abs(r.imu[column].to_numpy() - G)
    w = (t > tf - 0.2) & (t < (tf + tr) / 2)
    return t[w][np.argmax(a[w])]


@pytest.mark.parametrize("speed", [8.0, 16.0])
def test_single_bump_peaks_within_one_frame_of_front_axle_time(speed):
    road = single_defect_road("circular", 0.5, 0.08)
    r = drive(speed=speed, duration=70 / speed, road=road)
    tf = r.events.t_front[0]
    # The events' t_front is where the front axle reaches x_start, from the trajectory.
    assert tf == pytest.approx((60.0 - 5.0 - get_vehicle("sedan").front_axle_x) / speed, rel=0.02)
    assert abs(first_peak_time(r) - tf) <= 1 / 30
    assert abs(first_peak_time(r, "cam_acc_z") - tf) <= 1 / 30
    peak = np.abs(r.imu.acc_z - G).max()
    assert peak > 3.0, "an 8 cm bump is felt"


def test_pothole_under_one_track_rolls_the_car_and_hits_at_its_far_edge():
    road = single_defect_road("pothole", 0.8, 0.07, tracks="left")
    r = drive(speed=10.0, duration=7.0, road=road)
    tf = r.events.t_front[0]
    # The wheel drops in and strikes the far edge, 0.8 m / 10 m/s after t_front.
    assert abs(first_peak_time(r) - (tf + 0.08)) <= 1 / 30
    w = (r.imu.t > tf - 0.1) & (r.imu.t < tf + 0.5)
    assert np.abs(r.imu.gyro_x[w]).max() > 5 * np.abs(r.imu.gyro_x[r.imu.t < tf - 0.5]).max()


def test_a_flat_road_leaves_the_camera_mount_still():
    """bench_fidelity's still road: on a flat road at constant speed nothing excites the
    body, so the camera-mount IMU's vertical acceleration stays at the physics' own hum,
    far under the class-A ride of the same car."""
    still = RoadConfig(rough_fraction=0.0, defect_mix={"bump": 0.0, "hump": 0.0, "pothole": 0.0}, smooth_scale=0.0)
    flat, class_a = (drive(seed=2, speed=15.0, duration=6.0, road_cfg=cfg).imu.cam_acc_z.to_numpy()[200:]
                     for cfg in (still, CLASS_A_ONLY))
    assert np.std(flat) < 0.01 < 0.05 < np.std(class_a)
