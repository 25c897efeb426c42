"""The photometric check of the forward step (features.road_tracker.PhotoCheck): on a textured
road moved by a known forward step it recovers the step, takes only longer steps than the fit's,
and gives the speed back to a stream whose flow reads the moving road as still (as DIS does on
codec-flattened road), leaving its pitch and heave alone."""

import dataclasses

import cv2
import numpy as np
import pytest
from conftest import posed_road

from features import quality
from features.flow import sample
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


def test_the_held_step_guides_the_next_pair_off_a_still_lock():
    """A flow that finds the match nearest its first guess, as block matching does on a
    periodic road whose step is a whole number of periods a frame: from no guess, or from a
    guess 18 % off (the search's 14 and 20 m/s), it reads the road as still. The check reads
    the true step (17 m/s) from the frames. With ``photo_guides`` the next pair's flow starts
    there and the fit is the one the exact flow gives, the car's pitch with it; without, the
    fit stays still, its pitch 0."""
    step = 17.0 / FPS
    road = RoadBand.of(K, MOUNT, MotionConfig())
    plane = RoadPlane(road.points, K, MOUNT)
    base = road_texture(11)
    n = int(FPS)
    pitch = 0.004 * np.sin(2 * np.pi * 2.0 * np.arange(n) / FPS)  # rad: the car's pose at each frame
    # frames, and each pair's true displacement of the road band's points (px)
    frames, exact = posed_road(base, plane, [[pitch[i], 0.0, 0.0, 0.0, i * step, 0.0] for i in range(n)])

    def flows(nearest: bool):
        def flow(prev, nxt, points, init=None):
            i = next(j for j in range(n - 1) if np.array_equal(prev, frames[j][road.top:road.bottom]))
            guess = sample(init, points) if init is not None else np.zeros((len(points), 2))
            off = np.median(np.hypot(*(guess - exact[i]).T)) / np.median(np.hypot(*exact[i].T))
            return exact[i] if off < 0.1 or not nearest else np.zeros((len(points), 2))
        return flow

    cfg = dataclasses.replace(MotionConfig(), far_field=False, warp_zoom=0.0)
    got = {guides: estimate_motion(frames, FPS, K, MOUNT, dataclasses.replace(cfg, photo_guides=guides),
                                   flow=flows(nearest=True)) for guides in (False, True)}
    oracle = estimate_motion(frames, FPS, K, MOUNT, cfg, flow=flows(nearest=False))
    late = slice(1, None)  # from the pair after the first check
    assert np.abs(got[False].pitch_fit).max() < 1e-6  # locked still
    assert np.abs(oracle.pitch_fit[late]).max() > 1e-3  # the car's pitch, which the lock misses
    np.testing.assert_allclose(got[True].pitch_fit[late], oracle.pitch_fit[late], atol=2e-5)
    assert np.median(got[True].forward) == pytest.approx(step, rel=0.05)


def test_a_check_that_matched_nothing_guides_nothing(monkeypatch):
    """On white noise the scan's best step correlates the frames at about 0: it may be held
    as the pairs' forward step, but under PHOTO_GUIDE_MIN_CORR it guides no flow. A flow that
    returns its first guess (as on flat road) would otherwise make it the next fit's."""
    import features.road_tracker as rt

    rng = np.random.default_rng(4)
    frames = [rng.integers(0, 256, (K.height, K.width), dtype=np.uint8) for _ in range(20)]

    def first_guess(prev, nxt, points, init=None):
        return sample(init, points).astype(float) if init is not None else np.zeros((len(points), 2))

    cfg = dataclasses.replace(MotionConfig(), far_field=False, warp_zoom=0.0)

    def run(guides: bool):
        return estimate_motion(frames, FPS, K, MOUNT, dataclasses.replace(cfg, photo_guides=guides), flow=first_guess)
    off, on = run(False), run(True)
    assert (off.forward > 0.1).any()  # the scan held a step on the noise
    np.testing.assert_array_equal(on.match_corr, off.match_corr)
    np.testing.assert_array_equal(on.inlier_frac, off.inlier_frac)
    monkeypatch.setattr(rt, "PHOTO_GUIDE_MIN_CORR", -1.0)  # without the floor, the noise's step leads the fit
    assert not np.array_equal(run(True).match_corr, off.match_corr, equal_nan=True)
