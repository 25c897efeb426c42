"""The photometric check of the forward step (features.road_tracker.PhotoCheck): on a textured
road moved by a known forward step it recovers the step, takes only longer steps than the fit's,
and gives the speed back to a stream whose flow reads the moving road as still (as DIS does on
codec-flattened road), leaving its pitch and heave alone."""

import dataclasses

import cv2
import numpy as np
import pytest

from features import quality
from features.motion import Intrinsics, MotionConfig, Mount, RoadPlane
from features.road_tracker import PARAMS, PhotoCheck, RoadBand, estimate_motion, speed_hypothesis

K = Intrinsics.from_fov(320, 240, 60)
MOUNT = Mount(height_m=1.4, tilt_deg=6.0, lever_m=2.0)
FPS = 30.0
STEP_M = 0.5  # m per frame: 15 m/s
FORWARD = PARAMS.index("forward")


def road_texture(seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.uniform(40, 200, (K.height, K.width)).astype(np.float32), (0, 0), 1.5)


def moved(img: np.ndarray, plane: RoadPlane, step_m: float) -> np.ndarray:
    """img after a straight forward step: every road pixel x lands at the homography's h(x)."""
    h = plane.homography(speed_hypothesis(step_m))
    return cv2.warpPerspective(img, h, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR)


@pytest.fixture
def pair():
    road = RoadBand.of(K, MOUNT, MotionConfig())
    plane = RoadPlane(road.points, K, MOUNT)
    first = road_texture()
    crops = [quality.smooth(f[road.top:road.bottom]) for f in (first, moved(first, plane, STEP_M))]
    return PhotoCheck(plane, road.top), crops, np.zeros(len(road.points), bool)


def test_a_fit_reading_a_fraction_of_the_step_gets_the_true_step(pair):
    check, crops, masked = pair
    got = check.forward(speed_hypothesis(0.1 * STEP_M), FPS, *crops, masked)
    assert got == pytest.approx(STEP_M, rel=0.05)


def test_a_right_or_a_longer_fit_step_stands(pair):
    check, crops, masked = pair
    assert check.forward(speed_hypothesis(STEP_M), FPS, *crops, masked) is None
    assert check.forward(speed_hypothesis(2 * STEP_M), FPS, *crops, masked) is None  # never shortened


def test_a_still_road_gives_no_longer_step(pair):
    check, crops, masked = pair
    assert check.forward(speed_hypothesis(0.0), FPS, crops[0], crops[0].copy(), masked) is None


def still_flow(prev, nxt, points, init=None):
    """A flow that reads every point as standing still."""
    return np.zeros((len(points), 2))


def test_a_stream_whose_flow_reads_still_gets_its_speed_back():
    road = RoadBand.of(K, MOUNT, MotionConfig())
    plane = RoadPlane(road.points, K, MOUNT)
    base = road_texture(5)
    frames = [np.clip(moved(base, plane, i * STEP_M), 0, 255).astype(np.uint8) for i in range(int(FPS))]
    speeds = {}
    for check_s in (0.0, MotionConfig().photo_check_s):
        # far_flow "road": the far band is read by the same still flow (Lucas-Kanade would see the motion)
        cfg = dataclasses.replace(MotionConfig(), photo_check_s=check_s, far_flow="road")
        m = estimate_motion(frames, FPS, K, MOUNT, cfg, flow=still_flow)
        speeds[check_s] = m.forward.to_numpy() * FPS
        assert np.allclose(m.pitch_fit, 0.0, atol=1e-6) and np.allclose(m.heave_fit, 0.0, atol=1e-6)
    assert np.abs(speeds[0.0]).max() < 0.5  # the flow alone: a standstill
    assert np.median(speeds[MotionConfig().photo_check_s]) == pytest.approx(STEP_M * FPS, rel=0.05)


def true_flow_of(plane: RoadPlane, step_m: float):
    """A flow that reads every grid point's exact displacement for a forward step (px)."""
    exact = np.column_stack(np.split(plane.flow(speed_hypothesis(step_m)), 2))

    def flow(prev, nxt, points, init=None):
        return exact.copy()
    return flow


def test_the_check_runs_every_photo_check_s_and_its_step_never_shortens_a_pair(monkeypatch):
    """The scan runs on the first pair and then every ceil(photo_check_s * fps) pairs; between
    checks its step is held, but a pair whose own fit reads longer keeps its own."""
    import features.road_tracker as rt

    road = RoadBand.of(K, MOUNT, MotionConfig())
    plane = RoadPlane(road.points, K, MOUNT)
    calls = []
    short = 0.5 * STEP_M

    def fixed(self, p, fps, prev_crop, next_crop, masked):
        calls.append(len(calls))
        return short
    monkeypatch.setattr(rt.PhotoCheck, "forward", fixed)
    frames = [road_texture(7).astype(np.uint8)] * 31  # content is not read: the flow and the scan are stubs
    for flow, want in ((still_flow, short), (true_flow_of(plane, STEP_M), STEP_M)):
        calls.clear()
        # the stub flows answer for the road points only
        m = estimate_motion(frames, FPS, K, MOUNT, MotionConfig(far_field=False), flow=flow)
        assert len(calls) == 2  # pairs 1 and 16 of 30 (15 pairs = 0.5 s at 30 fps)
        assert np.allclose(m.forward, want, rtol=1e-3)


def test_with_every_point_masked_there_is_no_verdict(pair):
    check, crops, masked = pair
    assert check.forward(speed_hypothesis(0.1 * STEP_M), FPS, *crops, np.ones_like(masked)) is None
