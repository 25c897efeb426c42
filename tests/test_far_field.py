"""The far field: the rotation from scene points of unknown depth above the horizon, against
projective geometry, and what its rows add to the road fit."""

import math

import cv2
import numpy as np
import pytest

from features import quality
from features.far_field import FAR_MIN_TEXTURE, FarField, far_flow
from features.flow import DIS
from features.motion import FAR_FLOW_METHODS, MotionConfig, RoadPlane, body_rotation, fit_motion, prior_precision
from features.road_tracker import TEXTURE_BLOCK_PX, point_texture
from tests.test_motion import MOUNT, K, camera_rotation, project, road_points_in_view

TILT = math.radians(MOUNT.tilt_deg)


def scene_in_view(far: FarField, rng: np.random.Generator) -> np.ndarray:
    """World points seen at the far field's grid pixels, each at its own depth (8-300 m)."""
    px = far.points.astype(float)
    rays = np.column_stack([(px[:, 0] - K.cx) / K.fx, (px[:, 1] - K.cy) / K.fy, np.ones(len(px))])
    rays = rays @ camera_rotation(0, 0, 0, TILT)
    depth = rng.uniform(8.0, 300.0, len(px))
    return np.array([0.0, 0.0, MOUNT.height_m]) + rays * depth[:, None]


def pair_flow(points_w: np.ndarray, px: np.ndarray, p: dict) -> np.ndarray:
    cam = np.array([p["forward"], p["lateral"], MOUNT.height_m + p["heave"]])
    return project(points_w, cam, camera_rotation(p["pitch"], p["yaw"], p["roll"], TILT)) - px


MOTION = {"pitch": 1.2e-3, "yaw": -6e-4, "roll": 4e-4, "heave": 3e-3, "forward": 0.6, "lateral": 0.01}


def params(p: dict) -> np.ndarray:
    return np.array([p[n] for n in ("pitch", "yaw", "roll", "heave", "forward", "lateral")])


@pytest.mark.parametrize("motion", [MOTION, {**MOTION, "forward": 0.0, "lateral": 0.0, "heave": 0.0},
                                    {**MOTION, "yaw": 0.04}])
def test_the_rows_give_the_rotation_whatever_the_depth(motion):
    """Points at random depths from 8 to 300 m: their flow's translation part differs point by
    point, yet the rows' least-squares rotation is the true one, standing still too and through
    a sharp turn (0.04 rad in one pair: the rows are exact at the fit's rotation, here the true
    one)."""
    far = FarField(K, MOUNT, MotionConfig())
    pts_w = scene_in_view(far, np.random.default_rng(0))
    flow = pair_flow(pts_w, far.points, motion)
    rows = far.rows(flow, np.full(len(flow), 10.0), params(motion))
    assert rows is not None
    rot = np.linalg.lstsq(rows.a[:, :3] * np.sqrt(rows.weight)[:, None], rows.z * np.sqrt(rows.weight), rcond=None)[0]
    np.testing.assert_allclose(rot, [motion["pitch"], motion["yaw"], motion["roll"]], rtol=0.02, atol=2e-6)
    # The naive reading, both components as if the scene were at infinity, is far off while driving.
    if motion["forward"]:
        n = len(flow)
        naive = np.linalg.lstsq(far.jacobian, np.concatenate([flow[:, 0], flow[:, 1]]), rcond=None)[0]
        assert abs(naive[0] - motion["pitch"]) > 10 * abs(rot[0] - motion["pitch"]) and n > 100


def test_rows_need_texture_and_a_sensible_translation():
    far = FarField(K, MOUNT, MotionConfig())
    pts_w = scene_in_view(far, np.random.default_rng(1))
    flow = pair_flow(pts_w, far.points, MOTION)
    assert far.rows(flow, np.full(len(flow), 0.99 * FAR_MIN_TEXTURE), params(MOTION)) is None  # the sky
    assert far.rows(flow, np.full(len(flow), FAR_MIN_TEXTURE), params(MOTION)) is not None
    textured = np.where(np.arange(len(flow)) < 10, 10.0, 0.0)
    assert far.rows(flow, textured, params(MOTION)) is None  # 10 points are too few
    # the same step backwards has the same FOE: the same rows
    back = params(MOTION)
    back[3:] *= -1
    fwd, back = (far.rows(flow, np.full(len(flow), 10.0), p) for p in (params(MOTION), back))
    np.testing.assert_allclose(back.z, fwd.z)
    np.testing.assert_allclose(back.weight, fwd.weight)
    half = flow.copy()
    half[::2] = np.nan
    assert len(far.rows(half, np.full(len(flow), 10.0), params(MOTION)).z) < len(flow)


def test_a_fit_that_reads_the_car_still_takes_the_foe_from_the_forward_axis():
    """On codec-frozen road the road fit can read a moving car as still. The rows then take
    the FOE from the car's forward axis, and the rotation of a scene driven past at 0.6 m per
    pair (with 3 mm of heave, which puts the true FOE 1.4 px off the axis) is still read to
    within 3 %; reading both flow components, as a still camera's, would put the pitch off by
    more than its own size."""
    far = FarField(K, MOUNT, MotionConfig())
    motion = {**MOTION, "lateral": 0.0}
    flow = pair_flow(scene_in_view(far, np.random.default_rng(3)), far.points, motion)
    still = params({**motion, "forward": 0.0, "heave": 0.0})
    rows = far.rows(flow, np.full(len(flow), 10.0), still)
    sw = np.sqrt(rows.weight)
    rot = np.linalg.lstsq(rows.a[:, :3] * sw[:, None], rows.z * sw, rcond=None)[0]
    np.testing.assert_allclose(rot, [motion["pitch"], motion["yaw"], motion["roll"]], rtol=0.03, atol=1e-5)
    naive = np.linalg.lstsq(far.jacobian, np.concatenate([flow[:, 0], flow[:, 1]]), rcond=None)[0]
    assert abs(naive[0] - motion["pitch"]) > motion["pitch"]


def test_far_rows_take_flow_noise_out_of_the_pitch():
    """Flow noise (0.3 px) on the road band trades pitch against heave; far rows with the same
    noise pin the rotation. Over 30 noisy pairs the joint fit's pitch error is 0.38-0.50 of
    the road fit's and its heave error 0.50-0.66 (heave prior on and off)."""
    rng = np.random.default_rng(2)
    pts_w, px = road_points_in_view(MOUNT.height_m, TILT)
    far = FarField(K, MOUNT, MotionConfig())
    scene = scene_in_view(far, rng)
    truth = params(MOTION)
    for prior in (None, prior_precision(MotionConfig(), 30.0, MOUNT.lever_m)):
        err = {"road": [], "joint": []}
        for _ in range(30):
            road = pair_flow(pts_w, px, MOTION) + rng.normal(0, 0.3, (len(px), 2))
            sky = pair_flow(scene, far.points, MOTION) + rng.normal(0, 0.3, (len(far.points), 2))
            alone = fit_motion(RoadPlane(px, K, MOUNT), road, MotionConfig(), prior)
            rows = far.rows(sky, np.full(len(sky), 10.0), alone.p)
            joint = fit_motion(RoadPlane(px, K, MOUNT), road, MotionConfig(), prior, extra=rows)
            err["road"].append(alone.p - truth)
            err["joint"].append(joint.p - truth)
        rms = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in err.items()}
        assert rms["joint"][0] < 0.6 * rms["road"][0]
        assert rms["joint"][3] < 0.8 * rms["road"][3]
        # the standard error says so too
        assert joint.sd[0] < alone.sd[0]


def test_a_camera_that_sees_no_sky_has_no_far_field():
    """Tilted down 40 degrees with a 60 degree field of view, the horizon is out of the frame;
    with the horizon 24 px down and no margin the crop would be too short for the flow."""
    far = FarField(K, type(MOUNT)(height_m=1.5, tilt_deg=40.0, lever_m=2.4), MotionConfig())
    assert len(far.points) == 0 and far.rows(np.zeros((0, 2)), np.zeros(0), params(MOTION)) is None
    tilt = math.degrees(math.atan((K.cy - 24) / K.fy))
    low = type(MOUNT)(height_m=1.5, tilt_deg=tilt, lever_m=2.4)
    assert len(FarField(K, low, MotionConfig(margin_px=0)).points) == 0
    assert len(FarField(K, low, MotionConfig()).points) > 0


def rotated_pair(rot: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A textured frame whose top rows are blank sky, and the same frame as the camera sees it
    after the rotation ``rot`` (pitch, yaw, roll; rad): a pure rotation moves every pixel by
    one homography, whatever its depth, here fitted to the far field's own rotation flow."""
    noise = cv2.GaussianBlur(rng.uniform(0, 255, (K.height, K.width)).astype(np.float32), (0, 0), 2.0)
    prev = np.clip(128 + 4.0 * (noise - noise.mean()), 0, 255).astype(np.uint8)
    prev[:20] = 200  # sky: nothing to match
    dense = FarField(K, MOUNT, MotionConfig(grid_step_px=8))
    moved = dense.points + np.column_stack(np.split(dense._rotation_flow(body_rotation(*rot)), 2))
    h, _ = cv2.findHomography(dense.points.astype(np.float64), moved)
    return prev, cv2.warpPerspective(prev, h, (K.width, K.height), flags=cv2.INTER_CUBIC,
                                     borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("method", FAR_FLOW_METHODS)
def test_the_far_flow_recovers_a_known_rotation_from_frames(method):
    """Frames warped by a known rotation (a pitch of 0.3 degrees with some yaw and roll): the far
    band's flow, by either method, at its textured points, gives rows whose least-squares
    rotation is the true one; the blank sky is not measured."""
    cfg = MotionConfig(far_flow=method)
    far = FarField(K, MOUNT, cfg)
    rot = np.array([5e-3, -2e-3, 1e-3])
    prev, frame = rotated_pair(rot, np.random.default_rng(3))
    texture = point_texture(quality.smooth(prev[:far.bottom]), far.points)
    flow = far.measure(far_flow(cfg, DIS()), prev, frame, texture)
    sky = far.points[:, 1] < 20 - TEXTURE_BLOCK_PX
    assert sky.any() and np.isnan(flow[sky]).all() and np.isfinite(flow[~sky]).mean() > 0.9
    rows = far.rows(flow, texture, np.zeros(6))
    got = np.linalg.lstsq(rows.a[:, :3] * np.sqrt(rows.weight)[:, None], rows.z * np.sqrt(rows.weight), rcond=None)[0]
    # rad: 0.05 px at fy 208; both methods read about 0.04 px of sub-pixel bias on this texture
    np.testing.assert_allclose(got, rot, atol=2.5e-4)
