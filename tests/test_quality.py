"""Flow quality: featureless and incoherent video is flagged, textured video in rigid
motion (or standing still) is not, and windows follow their pairs."""

import cv2
import numpy as np
import pandas as pd
import pytest

from features.flow import make_flow
from features.motion import Intrinsics, MotionConfig, Mount
from features.quality import (
    QualityConfig,
    match_corr,
    pair_problems,
    quality_summary,
    smooth,
    texture,
    usable_pairs,
    window_usable,
)
from features.road_tracker import estimate_motion
from features.video import gray_frames

W, H, FPS, N = 160, 120, 30.0, 60
K = Intrinsics.from_fov(W, H, 60.0)


def road_texture(seed=0, shape=(2 * H, 2 * W)):
    """Multi-scale seeded noise, gray levels about 110 +- 30."""
    rng = np.random.default_rng(seed)
    img = sum(cv2.GaussianBlur(rng.normal(0, 1, shape).astype(np.float32), (0, 0), s) * s
              for s in (1.0, 3.0, 8.0))
    return np.clip(110 + 30 * img / img.std(), 0, 255).astype(np.float32)


def shifted(n=N, seed=0):
    """Frames of one texture moving by a known sub-pixel translation each frame (px)."""
    tex = road_texture(seed)
    frames = []
    for i in range(n):
        dx, dy = 40 + 0.7 * i, 40 + 1.5 * np.sin(i / 4)
        m = np.float32([[1, 0, -dx], [0, 1, -dy]])
        frames.append(cv2.warpAffine(tex, m, (W, H), flags=cv2.INTER_LINEAR).astype(np.uint8))
    return frames


def motion_of(frames, cfg: MotionConfig = MotionConfig()):
    return estimate_motion(frames, FPS, K, Mount(), cfg, flow=make_flow("dis", preset="medium"))


def test_texture_is_the_gradient_in_gray_levels_per_px():
    ramp = np.tile(np.arange(64, dtype=np.float32) * 2.0, (48, 1))
    assert texture(smooth(ramp)[8:-8, 8:-8]) == pytest.approx(2.0, rel=1e-3)
    assert texture(smooth(np.zeros((48, 64), np.uint8))) == 0.0


def test_match_corr_is_high_for_the_true_flow_and_low_for_none():
    tex = road_texture(1)
    a, b = tex[:H, :W], tex[3:H + 3, 2:W + 2]  # b shows a moved up-left: flow (-2, -3) px
    pts = np.column_stack([g.ravel() for g in np.meshgrid(np.arange(20, W - 20, 8.0), np.arange(20, H - 20, 8.0))])
    true = np.tile([-2.0, -3.0], (len(pts), 1))
    assert match_corr(smooth(a), smooth(b), pts, true) > 0.999
    assert match_corr(smooth(a), smooth(b), pts, np.full_like(pts, 15.0)) < 0.3
    assert np.isnan(match_corr(smooth(a), smooth(b), pts[:5], true[:5]))


def test_textured_road_in_known_motion_is_usable():
    # a flat picture shifted is no 3-D scene above the horizon: the road band's own fit alone
    mo = motion_of(shifted(), MotionConfig(far_field=False))
    assert mo.match_corr.min() > 0.95
    assert mo.texture.min() > 1.0
    assert usable_pairs(mo).all()
    assert quality_summary(mo, usable_pairs(mo)) is None
    # A uniform shift is nearly a rotation: the rigid fit explains every point to 0.1 px.
    assert mo.resid_px.max() < 0.1
    assert (mo.inlier_frac == 1.0).all()


def test_noisy_lossy_video_is_still_usable(tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "noisy.mp4"
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (W, H))
    for f in shifted():
        noisy = np.clip(f + rng.normal(0, 8, f.shape), 0, 255).astype(np.uint8)
        out.write(cv2.cvtColor(noisy, cv2.COLOR_GRAY2BGR))
    out.release()
    mo = motion_of(list(gray_frames(path)))
    assert len(mo) == N - 1
    assert usable_pairs(mo).all()


def test_a_still_camera_is_usable_with_zero_flow():
    mo = motion_of([shifted(1)[0]] * 20)
    assert (mo.match_corr == 1.0).all()
    assert usable_pairs(mo).all()
    assert np.abs(mo.pitch).max() < 1e-6


def test_black_video_has_no_texture():
    mo = motion_of([np.zeros((H, W), np.uint8)] * 20)
    problems = pair_problems(mo)
    assert problems.no_texture.all() and not problems.incoherent.any()
    assert not usable_pairs(mo).any()
    msg = quality_summary(mo, usable_pairs(mo))
    assert msg.startswith("100% of frame pairs carry no usable optical flow (no texture in the road band")


def test_white_noise_is_textured_but_incoherent():
    rng = np.random.default_rng(3)
    mo = motion_of([rng.integers(0, 256, (H, W), dtype=np.uint8) for _ in range(30)])
    problems = pair_problems(mo)
    assert (mo.texture > 1.0).all() and not problems.no_texture.any()
    assert problems.incoherent.all()
    assert "the flow matches nothing from frame to frame" in quality_summary(mo, usable_pairs(mo))


def test_black_then_textured_windows():
    frames = [np.zeros((H, W), np.uint8)] * 30 + shifted()  # 1 s black, then 2 s of road
    mo = motion_of(frames)
    usable = usable_pairs(mo)
    np.testing.assert_array_equal(usable, mo.t.to_numpy() > 1.0)
    starts = np.arange(0.0, 2.01, 0.25)  # 1 s windows
    ok = window_usable(mo.t.to_numpy(), usable, starts, 1.0, QualityConfig().min_share)
    # Usable once 80 % of a window's pairs lie past the black second: from 0.8 s, so from
    # 1.0 s on this grid (the window at 0.75 s holds 22 usable pairs of 30).
    np.testing.assert_array_equal(ok, starts >= 1.0)
    msg = quality_summary(mo, usable)
    assert msg.startswith("34% of frame pairs carry no usable optical flow (no texture")


def test_window_usable_counts_the_share_of_usable_pairs():
    t = np.arange(10) + 0.5
    usable = np.array([1, 1, 1, 1, 0, 1, 1, 1, 1, 1], bool)
    starts = np.array([0.0, 0.0, 4.0, 20.0])
    np.testing.assert_array_equal(window_usable(t, usable, starts[:1], 5.0, 0.8), [True])  # 4 of 5
    np.testing.assert_array_equal(window_usable(t, usable, starts, 5.0, 0.9), [False, False, False, False])
    np.testing.assert_array_equal(window_usable(t, usable, starts, 5.0, 0.8), [True, True, True, False])
    with pytest.raises(ValueError, match="differ in shape"):
        window_usable(t, usable[:3], starts, 5.0, 0.8)


def test_a_fitted_pair_whose_tracks_were_all_lost_is_unusable():
    mo = pd.DataFrame({"texture": [2.0, 2.0], "match_corr": [np.nan, 0.95], "pitch": [np.nan, 0.001]})
    np.testing.assert_array_equal(usable_pairs(mo), [False, True])


def test_without_fitted_flow_only_texture_is_judged():
    # The paper's method fits no flow (no pitch anywhere): its match_corr is not judged.
    mo = pd.DataFrame({"texture": [0.0, 2.0, 2.0], "match_corr": [np.nan, np.nan, 0.1], "pitch": np.nan})
    np.testing.assert_array_equal(usable_pairs(mo), [False, True, False])
    assert quality_summary(mo.iloc[1:2], usable_pairs(mo.iloc[1:2])) is None
    msg = quality_summary(mo, usable_pairs(mo))
    assert msg.startswith("67% of frame pairs") and "33%: no texture" in msg and "33%: the flow matches" in msg


def test_motion_without_quality_columns_is_refused():
    with pytest.raises(ValueError, match="motion lacks texture, match_corr"):
        usable_pairs(pd.DataFrame({"t": [0.5]}))
