"""The camera estimator on a strongly periodic road (pavers), where a forward step of a few
paver lengths per frame invites block matching to lock onto a neighbouring block.

Synthetic footage, no MuJoCo: a ground texture (pavers in running bond, each block its own
brightness, grain) is seen by a pinhole camera at a known pose, ray-traced by
``sim.raytrace``.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from features.flow import make_flow
from features.motion import Intrinsics, MotionConfig, Mount, RoadPlane, road_rows
from features.road_tracker import estimate_motion
from sim.raytrace import paver_ground, prefilter_ladder, render

K = Intrinsics.from_fov(320, 240, 50)
MOUNT = Mount(height_m=1.4, tilt_deg=8.0, lever_m=2.0)
PITCH_AMP, PITCH_HZ = 0.004, 2.0  # rad, Hz
HEAVE_AMP, HEAVE_HZ = 0.004, 1.3  # m, Hz


def truth_pose(t: np.ndarray, v: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera x (m), pitch (rad) and heave (m) at times t (s): pitching about a centre
    ``lever_m`` behind the camera lowers it by lever * sin(pitch), on top of its own heave."""
    pitch = PITCH_AMP * np.sin(2 * np.pi * PITCH_HZ * t)
    heave = HEAVE_AMP * np.sin(2 * np.pi * HEAVE_HZ * t + 1.0) - MOUNT.lever_m * np.sin(pitch)
    return v * t, pitch, heave


@pytest.fixture(scope="module")
def ladder() -> np.ndarray:
    return prefilter_ladder(paver_ground(np.random.default_rng(0)), K, MOUNT)


def footage(ladder: np.ndarray, v: float, fps: float, seconds: float, seed: int = 1):
    """Grayscale frames of ``seconds`` at ``fps`` (sensor noise of 1 gray level), and the
    true pitch (rad) and heave (m) at each frame."""
    t = np.arange(int(round(seconds * fps))) / fps
    x, pitch, heave = truth_pose(t, v)
    rng = np.random.default_rng(seed)
    return [render(ladder, K, MOUNT, *pose, rng=rng) for pose in zip(x, pitch, heave, strict=True)], pitch, heave


def _patch_shift(a: np.ndarray, b: np.ndarray, x: int, y: int, half: int = 12) -> np.ndarray:
    """Sub-pixel shift (dx, dy; px) of the patch around (x, y) from frame a to frame b:
    the translation that best aligns it with b (OpenCV's ECC; phase correlation's
    sub-pixel peak is biased by a third here)."""
    warp = np.array([[1, 0, x - half], [0, 1, y - half]], dtype=np.float32)
    patch = a[y - half:y + half, x - half:x + half].astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-5)
    _, warp = cv2.findTransformECC(patch, b.astype(np.float32), warp, cv2.MOTION_TRANSLATION, criteria, None, 1)
    return warp[:, 2] - (x - half, y - half)


@pytest.mark.parametrize("p", [(0, 0, 0, 0, 0.04, 0), (0.003, 0, 0, 0, 0, 0), (0, 0, 0, 0.02, 0, 0)],
                         ids=["forward", "pitch", "heave"])
def test_renderer_moves_the_road_as_road_plane_flow_predicts(ladder, p):
    """The renderer's conventions are the estimator's: a patch's measured shift between
    two rendered frames is RoadPlane.flow at the patch (mean over its pixels)."""
    pitch, heave, forward = p[0], p[3], p[4]
    a = render(ladder, K, MOUNT, 0.0, 0.0, 0.0)
    b = render(ladder, K, MOUNT, forward, pitch, heave)
    for x, y in ((160, 150), (90, 165), (230, 160), (160, 180)):
        pts = np.stack(np.meshgrid(np.arange(x - 12, x + 12), np.arange(y - 12, y + 12)), -1).reshape(-1, 2)
        model = RoadPlane(pts, K, MOUNT).flow(np.array(p, dtype=float)).reshape(2, -1).mean(axis=1)
        assert np.abs(model).max() > 0.4, "a shift worth measuring"
        np.testing.assert_allclose(_patch_shift(a, b, x, y), model, atol=0.1)


def figures(ladder: np.ndarray, v: float, fps: float, seconds: float, cfg: MotionConfig) -> tuple[float, np.ndarray]:
    """Pitch-increment correlation with the truth, and each pair's relative forward-step
    error, of the estimator on footage at v (m/s) and fps."""
    frames, pitch, _ = footage(ladder, v, fps, seconds)
    m = estimate_motion(frames, fps, K, MOUNT, cfg, flow=make_flow("dis", preset="medium"))
    r = float(np.corrcoef(m.pitch.to_numpy(), np.diff(pitch))[0, 1])
    return r, m.forward.to_numpy() / (v / fps) - 1


@pytest.mark.parametrize(("v", "fps", "seconds"), [(15.0, 30.0, 1.5), (25.0, 30.0, 1.5), (8.0, 10.0, 3.0),
                                                  (12.0, 10.0, 3.0)],
                         ids=["2.5_pavers_per_frame", "4_pavers_per_frame", "4_pavers_per_frame_at_10fps",
                              "6_pavers_per_frame_at_10fps"])
def test_pitch_and_speed_on_pavers_at_several_paver_lengths_per_frame(ladder, v, fps, seconds):
    """A match on a neighbouring paver shows as a pair whose forward step is off by a
    paver length (0.2 m: 24-40 % of these steps) and as a pitch spike; the start counts
    (a video begins at speed)."""
    r, forward_err = figures(ladder, v, fps, seconds, MotionConfig())
    assert r >= 0.9, f"pitch increments r = {r:.3f}"
    assert np.abs(forward_err).max() < 0.05, f"forward step errors {np.round(forward_err, 3)}"


def test_a_hood_over_the_bottom_of_the_road_band_is_not_read_as_a_standstill(ladder):
    """A static hood (its own texture: reflections) covers the nearest 30 % of the road
    band's rows, where the road moves most. Unmasked, the fit explains the hood as a car
    standing still; masked, the speed comes from the road above it. (Without the near
    rows the forward step trades off against heave and pitch. The heave prior holds the
    heave, so the forward step takes the trade: read within 45 %, against 18 % without the
    prior, while the pitch reads at r 0.87 against 0.71: a limit of a hood, not of the mask.)
    The texture gate (the default) also leaves out the far pavers, which the distance blurs:
    the fit keeps about 230 of 304 points and the forward step reads within 60 %, its pitch
    at r 0.91 against 0.97 without the gate. The mask is judged without it and with it."""
    v, fps = 15.0, 30.0
    frames, pitch, _ = footage(ladder, v, fps, 2.0)
    y0, y1 = road_rows(K, MOUNT, MotionConfig())
    top = int(y1 - 0.3 * (y1 - y0))
    hood = cv2.GaussianBlur(np.random.default_rng(3).uniform(20, 90, (K.height - top, K.width)), (0, 0), 3)
    for f in frames:
        f[top:] = hood.astype(np.uint8)
    err = {}
    for gate in (0.0, MotionConfig().min_point_texture):
        for masked in (False, True):
            m = estimate_motion(frames, fps, K, MOUNT, MotionConfig(mask_persistent=masked, min_point_texture=gate),
                                flow=make_flow("dis", preset="medium"))
            late = slice(int(fps), None)  # once the mask has had a second to learn
            err[gate, masked] = float(np.median(np.abs(m.forward.to_numpy()[late] / (v / fps) - 1)))
        assert err[gate, False] > 0.85, err  # unmasked: near standstill
        assert err[gate, True] < err[gate, False] - 0.25, err
    assert err[0.0, True] < 0.45, err
