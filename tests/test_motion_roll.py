"""features.motion with a rolled camera: the road-plane flow against the simulator's camera
axes, the fit under roll, and the road band kept below the horizon."""

import dataclasses
import math

import numpy as np
import pytest

from features.motion import Intrinsics, MotionConfig, Mount, RoadPlane, fit_motion, grid, road_rows
from sim.vehicle import VEHICLES, camera_axes

K = Intrinsics.from_fov(320, 240, 60.0)


def sim_camera(tilt_deg, roll_deg):
    """World-to-camera rotation (camera x right, y down, z forward) of the camera the
    simulator mounts with this tilt and roll: rows are its axes in the car's frame."""
    v = dataclasses.replace(VEHICLES["sedan"], camera_pitch_deg=tilt_deg, camera_roll_deg=roll_deg)
    ax = np.array(camera_axes(v))
    right, up = ax[:3], ax[3:]
    return np.vstack([right, -up, np.cross(up, right)])  # MuJoCo looks along -(right x up)


def body_rotation(pitch, yaw, roll):
    """Body-to-world rotation Rz(yaw) Ry(pitch) Rx(roll)."""
    cp, sp, cy, sy, cr, sr = (f(a) for a in (pitch, yaw, roll) for f in (math.cos, math.sin))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def project(points_w, cam_pos, rot):
    pc = (points_w - cam_pos) @ rot.T
    return np.column_stack([K.fx * pc[:, 0] / pc[:, 2] + K.cx, K.fy * pc[:, 1] / pc[:, 2] + K.cy])


def road_view(mount):
    """Grid pixels of the road band and the road points (z = 0) the sim's camera sees there."""
    px = grid(K.width, K.height, 8, *road_rows(K, mount, MotionConfig())).astype(float)
    rot = sim_camera(mount.tilt_deg, mount.roll_deg)
    rays = np.column_stack([(px[:, 0] - K.cx) / K.fx, (px[:, 1] - K.cy) / K.fy, np.ones(len(px))]) @ rot
    assert (rays[:, 2] < 0).all()  # every band point looks down at the road
    return np.array([0, 0, mount.height_m]) + rays * (mount.height_m / -rays[:, 2])[:, None], px


def sim_flow(mount, p):
    """The flow the simulator's rolled camera sees for motion p = PARAMS (2N, stacked)."""
    pts_w, px = road_view(mount)
    pitch, yaw, roll, heave, forward, lateral = p
    rot = sim_camera(mount.tilt_deg, mount.roll_deg) @ body_rotation(pitch, yaw, roll).T
    after = project(pts_w, np.array([forward, lateral, mount.height_m + heave]), rot)
    return np.concatenate([(after - px)[:, 0], (after - px)[:, 1]]), px


@pytest.mark.parametrize("roll_deg", [-7.0, 2.5, 15.0])
def test_rolled_plane_flow_matches_the_simulators_camera(roll_deg):
    mount = Mount(1.3, 9.0, 2.0, roll_deg=roll_deg)
    p = np.array([1.5e-3, -8e-4, 6e-4, 3e-3, 0.5, 4e-3])
    want, px = sim_flow(mount, p)
    got = RoadPlane(px, K, mount).flow(p)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # the roll matters: the unrolled model of the same pixels is far off
    assert np.abs(RoadPlane(px, K, dataclasses.replace(mount, roll_deg=0.0)).flow(p) - want).max() > 0.05


def test_fit_recovers_a_motion_under_roll():
    mount = Mount(1.5, 7.0, 2.4, roll_deg=6.0)
    p = np.array([-1.2e-3, 5e-4, 4e-4, -3e-3, 0.35, 2e-3])
    flow, px = sim_flow(mount, p)
    fit = fit_motion(RoadPlane(px, K, mount), flow.reshape(2, -1).T, MotionConfig())
    tol = np.array([2e-5, 2e-5, 2e-5, 1e-4, 0.005, 1e-4]) + 0.02 * np.abs(p)
    assert (np.abs(fit.p - p) < tol).all(), (fit.p, p)


def test_no_roll_keeps_the_band_and_roll_moves_it_below_the_horizon():
    level, cfg = Mount(1.5, 8.0, 2.4), MotionConfig()
    assert road_rows(K, level, cfg) == road_rows(K, dataclasses.replace(level, roll_deg=0.0), cfg)
    for roll in (-10.0, 10.0):
        rolled = dataclasses.replace(level, roll_deg=roll)
        y0, y1 = road_rows(K, rolled, cfg)
        assert y0 > road_rows(K, level, cfg)[0]
        pts = grid(K.width, K.height, 8, y0, y1)
        s = rolled.height_m / RoadPlane(pts, K, rolled).ground[:, 0]  # h / forward distance, ~ s
        assert s.min() > 0.9 * cfg.s_min
