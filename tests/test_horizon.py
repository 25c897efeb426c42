"""features.horizon: the tilt of a camera over a rendered textured ground plane."""

import math

import cv2
import numpy as np
import pytest

from features.horizon import TiltConfig, estimate_tilt, foe
from features.motion import Intrinsics

K = Intrinsics.from_fov(240, 180, 60.0)
FPS = 10.0


def _texture(seed: int = 0) -> np.ndarray:
    """Multi-octave value noise (float32, 0..255) on a 512 x 512 grid that wraps."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((512, 512), np.float32)
    for cells, amp in [(8, 1.0), (32, 0.6), (128, 0.4), (512, 0.3)]:
        g = rng.random((cells, cells)).astype(np.float32)
        tex += amp * cv2.resize(g, (512, 512), interpolation=cv2.INTER_CUBIC if cells < 512 else cv2.INTER_NEAREST)
    return 255 * (tex - tex.min()) / np.ptp(tex)


def render(tilt_deg: float, n: int, step_m: float, height_m: float = 1.4, cell_m: float = 0.02,
           roll_deg: float = 0.0) -> list[np.ndarray]:
    """Frames of a ground plane (z = 0) seen from ``height_m`` by a camera tilted down ``tilt_deg``,
    then rolled ``roll_deg`` about its optical axis (right side down > 0), driving forward
    ``step_m`` per frame; the sky above the horizon is flat grey."""
    tex = _texture()
    b, r = math.radians(tilt_deg), math.radians(roll_deg)
    y, x = np.mgrid[0:K.height, 0:K.width].astype(np.float64) + 0.5
    xr, yr = (x - K.cx) / K.fx, (y - K.cy) / K.fy
    # the rolled camera's x axis points right and down in the unrolled one by r
    dx, dy = math.cos(r) * xr - math.sin(r) * yr, math.sin(r) * xr + math.cos(r) * yr
    fwd = math.cos(b) - dy * math.sin(b)
    down = dy * math.cos(b) + math.sin(b)
    ground = down > 1e-3
    t = np.where(ground, height_m / np.where(ground, down, 1.0), 0.0)
    frames = []
    for i in range(n):
        gx = (i * step_m + t * fwd) / cell_m
        gy = (-t * dx) / cell_m
        img = cv2.remap(tex, gx.astype(np.float32), gy.astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_WRAP)
        frames.append(np.where(ground, img, 128).astype(np.uint8))
    return frames


@pytest.mark.parametrize("tilt", [3.0, 11.0])
def test_tilt_of_rendered_ground_plane(tilt):
    est = estimate_tilt(render(tilt, 41, 0.25), K, FPS, TiltConfig(seconds=4.0, min_pairs=20))
    assert est.reliable, est.why
    assert est.why == ""
    assert abs(est.tilt_deg - tilt) < 0.5
    assert abs(est.horizon_row_px - (K.cy - K.fy * math.tan(math.radians(tilt)))) < 0.5 / 57.3 * K.fy * 1.1
    assert est.n_pairs >= 20


def test_static_video_is_unreliable():
    frames = render(6.0, 1, 0.0) * 30
    est = estimate_tilt(frames, K, FPS)
    assert not est.reliable
    assert "no frame pair" in est.why
    assert math.isnan(est.tilt_deg)


def test_foe_of_exact_radial_flow():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 320, 200), rng.uniform(150, 240, 200)
    xf, yf = 170.0, 95.0
    u, v = 0.05 * (x - xf), 0.05 * (y - yf)
    got = foe(x, y, u, v)
    assert got == pytest.approx((xf, yf), abs=1e-6)


def test_wrong_frame_size_and_fps_are_errors():
    with pytest.raises(ValueError, match="does not match"):
        estimate_tilt([np.zeros((10, 10), np.uint8)] * 3, K, FPS)
    with pytest.raises(ValueError, match="fps"):
        estimate_tilt([], K, 0.0)


@pytest.mark.parametrize("tilt, roll", [(8.0, 6.0), (4.0, -3.0)])
def test_roll_and_tilt_of_a_rolled_ground_plane(tilt, roll):
    est = estimate_tilt(render(tilt, 41, 0.25, roll_deg=roll), K, FPS, TiltConfig(seconds=4.0, min_pairs=20))
    assert est.reliable and est.roll_reliable, (est.why, est.roll_why)
    assert abs(est.roll_deg - roll) < 0.5
    assert est.roll_used_deg == est.roll_deg
    assert abs(est.tilt_deg - tilt) < 0.5
    # A roll given is the one the tilt uses.
    given = estimate_tilt(render(tilt, 41, 0.25, roll_deg=roll), K, FPS, TiltConfig(seconds=4.0, min_pairs=20),
                          roll_deg=roll)
    assert given.roll_used_deg == roll and abs(given.tilt_deg - tilt) < 0.5


def test_level_ground_plane_has_no_roll():
    est = estimate_tilt(render(6.0, 41, 0.25), K, FPS, TiltConfig(seconds=4.0, min_pairs=20))
    assert est.roll_reliable, est.roll_why
    assert abs(est.roll_deg) < 0.3
