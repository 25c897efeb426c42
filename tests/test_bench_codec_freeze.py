"""bench_codec_freeze's photometric scan recovers a known forward step of the road plane, reads
an unchanged (frozen) road as still, and leaves a featureless road unjudged."""

import cv2
import numpy as np
import pytest

from features.motion import Intrinsics, MotionConfig, Mount, RoadPlane
from features.road_tracker import RoadBand, speed_hypothesis

K = Intrinsics.from_fov(320, 240, 60)
MOUNT = Mount(height_m=1.4, tilt_deg=6.0, lever_m=2.0)
STEP_M = 0.5  # m per frame: 15 m/s at 30 fps


@pytest.fixture
def scene(load_bench):
    bench = load_bench("bench_codec_freeze")
    road = RoadBand.of(K, MOUNT, MotionConfig())
    plane = RoadPlane(road.points, K, MOUNT)
    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur(rng.uniform(40, 200, (K.height, K.width)).astype(np.float32), (0, 0), 1.5)
    return bench, plane, bench.road_samples(plane), texture


def moved(img: np.ndarray, plane: RoadPlane, step_m: float) -> np.ndarray:
    """The next frame after a straight forward step: every road pixel x of img lands at h(x)."""
    h = plane.homography(speed_hypothesis(step_m))
    return cv2.warpPerspective(img, h, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR)


@pytest.mark.parametrize("share", [1.0, 0.5])
def test_the_scan_recovers_a_known_forward_step(scene, share):
    bench, plane, samples, texture = scene
    nxt = moved(texture, plane, share * STEP_M)
    assert bench.supported_ratio(texture, nxt, plane, samples, STEP_M) == pytest.approx(share)


def test_a_frozen_road_reads_as_still_and_a_blank_one_is_not_judged(scene):
    bench, plane, samples, texture = scene
    assert bench.supported_ratio(texture, texture.copy(), plane, samples, STEP_M) == 0.0
    blank = np.full_like(texture, 90.0)
    assert np.isnan(bench.supported_ratio(blank, blank.copy(), plane, samples, STEP_M))


def test_road_samples_leave_the_roadside_out(scene):
    from features.road_tracker import PATCH_PX, ROAD_HALF_WIDTH_M

    bench, plane, samples, _ = scene
    on = np.abs(plane.ground[:, 1]) < ROAD_HALF_WIDTH_M
    assert 0 < on.sum() < len(on)  # the band reaches past the road's edges at its far rows
    assert len(samples) == on.sum() * PATCH_PX**2


def test_the_summary_splits_still_drives_by_whether_the_frames_hold_the_motion(load_bench):
    import pandas as pd

    bench = load_bench("bench_codec_freeze")
    rows = pd.DataFrame({"drive_id": ["a", "b", "c", "d"], "crf": [18.0, 30.0, 30.0, 34.0],
                         "photo_ratio": [1.0, 0.9, 0.0, 0.1], "camera_ratio": [1.0, 0.1, 0.0, 0.9],
                         "still_share": [0.0, 0.1, 1.0, 0.8]})
    s = bench.summarise(rows).set_index("crf_band")
    assert s.loc["all", "camera_still"] == 0.5
    assert s.loc["all", "codec_froze"] == 0.25 and s.loc["all", "tracker_lost"] == 0.25
    assert s.loc["[26, 32)", "n"] == 2 and s.loc["[26, 32)", "tracker_lost"] == 0.5
