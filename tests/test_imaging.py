"""Dashcam imaging (sim/imaging.py) and the lossy H.264 writer (sim/video.py)."""

import dataclasses
import json

import cv2
import numpy as np
import pytest

from sim.imaging import (
    IMAGING_OFF,
    FrameEffects,
    ImagingConfig,
    ImagingDraw,
    distort_points,
    distortion_maps,
    lens_coefficients,
    pinhole_fov_covering,
    render_size,
    sample_imaging,
    undistort_points,
)
from sim.video import VideoWriter

W, H, FPS = 160, 120, 10
F = (H / 2) / np.tan(np.radians(30))  # 60 deg vertical fov
CX, CY = W / 2, H / 2


def frames(n, seed=0, w=W, h=H):
    """Textured frames that move: every pixel changes from frame to frame."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 256, (h + 4 * n, w + 4 * n, 3), dtype=np.uint8), (0, 0), 1.2)
    return [np.ascontiguousarray(base[2 * i:2 * i + h, 3 * i:3 * i + w]) for i in range(n)]


def effects(seed=0, **kw):
    return FrameEffects(dataclasses.replace(IMAGING_OFF, **kw), W, H, FPS, np.random.default_rng(seed))


# ---------------------------------------------------------------- lens


def test_distortion_round_trip_is_exact_and_matches_opencv():
    k1, k2 = lens_coefficients(0.2, 0.3, W, H, 60.0)
    u, v = np.meshgrid(np.linspace(0, W, 33), np.linspace(0, H, 25))
    uv = np.column_stack([u.ravel(), v.ravel()])
    xy = undistort_points(uv, F, F, CX, CY, k1, k2)
    assert np.abs(distort_points(xy, F, F, CX, CY, k1, k2) - uv).max() < 1e-6
    assert np.abs(undistort_points(distort_points(xy, F, F, CX, CY, k1, k2), F, F, CX, CY, k1, k2) - xy).max() < 1e-9
    K = np.array([[F, 0, CX], [0, F, CY], [0, 0, 1]])
    cv_uv, _ = cv2.projectPoints(np.column_stack([xy, np.ones(len(xy))]), np.zeros(3), np.zeros(3), K,
                                 np.array([k1, k2, 0, 0, 0]))
    assert np.abs(cv_uv.reshape(-1, 2) - uv).max() < 1e-6


def test_barrel_bends_a_straight_line_and_keeps_the_centre():
    k1, k2 = lens_coefficients(0.15, 0.0, W, H, 60.0)
    assert k1 < 0
    assert np.allclose(distort_points([[0.0, 0.0]], F, F, CX, CY, k1, k2), [[CX, CY]])
    line = np.column_stack([np.linspace(-0.7, 0.7, 15), np.full(15, -0.45)])  # a horizontal line above the centre
    uv = distort_points(line, F, F, CX, CY, k1, k2)
    height = CY - uv[:, 1]  # distance above the centre, px
    assert height[7] - height[0] > 2 and np.allclose(height, height[::-1])  # bowed: ends pulled in
    flat = distort_points(line, F, F, CX, CY, 0.0, 0.0)
    assert np.ptp(flat[:, 1]) < 1e-9


def test_lens_coefficients_pull_the_corner_in_by_the_barrel_share():
    for barrel, share in [(0.05, 0.0), (0.2, 0.4), (0.3, 0.6)]:
        k1, k2 = lens_coefficients(barrel, share, 320, 240, 60.0)
        f = 120 / np.tan(np.radians(30))
        ray = undistort_points([[0.0, 0.0]], f, f, 160, 120, k1, k2)[0]  # the image corner
        r_d = np.hypot(160, 120) / f
        assert np.hypot(*ray) * (1 - barrel) == pytest.approx(r_d, rel=1e-9)
        r = np.linspace(0, np.hypot(*ray), 500)
        assert (1 + 3 * k1 * r**2 + 5 * k2 * r**4).min() >= 0.1 - 1e-9  # never folds over the image
    with pytest.raises(ValueError, match="barrel"):
        lens_coefficients(1.2, 0.0, 320, 240, 60.0)


def test_covering_pinhole_and_maps_cover_the_distorted_image():
    assert pinhole_fov_covering(W, H, F, F, 0.0, 0.0)[1] == pytest.approx(60.0)
    k1, k2 = lens_coefficients(0.15, 0.2, W, H, 60.0)
    fovx, fovy = pinhole_fov_covering(W, H, F, F, k1, k2)
    assert fovy > 64 and fovx > 2 * np.degrees(np.arctan(W / 2 / F)) + 4
    sw, sh = 200, 150
    sf = (sw / 2) / np.tan(np.radians(fovx) / 2)
    mx, my = distortion_maps(W, H, F, F, CX, CY, k1, k2, sf, sf, sw / 2, sh / 2)
    assert mx.shape == (H, W) and mx.dtype == np.float32
    assert mx.min() >= -0.5 - 1e-3 and mx.max() <= sw - 0.5 + 1e-3 and my.min() >= -0.5 - 1e-3
    assert mx[H // 2, W // 2] + 0.5 - sw / 2 == pytest.approx(0.5 * sf / F, abs=1e-3)  # centre to centre
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    xy = undistort_points(np.column_stack([u.ravel(), v.ravel()]), F, F, CX, CY, k1, k2)
    assert np.abs(mx.ravel() + 0.5 - (sf * xy[:, 0] + sw / 2)).max() < 1e-4
    assert np.abs(my.ravel() + 0.5 - (sf * xy[:, 1] + sh / 2)).max() < 1e-4
    with pytest.raises(ValueError, match="folds"):
        undistort_points([[0.0, 0.0]], F, F, CX, CY, -0.6, 0.0)  # the corner is past the fold


def test_lens_effect_renders_wider_and_distorts():
    fx = effects(barrel=0.15, k2_share=0.2)
    assert fx.render_fovy_deg > 64 and fx.render_wh == (W, H)
    img = np.full((H, W, 3), 200, np.uint8)
    cv2.line(img, (0, 30), (W - 1, 30), (0, 0, 0), 1)  # a straight row in the pinhole render
    out = fx.apply(img, 0)
    dark = [np.argmin(out[:, c, 0]) for c in (3, W // 2, W - 4)]
    assert dark[0] - dark[1] >= 2 and dark[2] - dark[1] >= 2  # barrel: the ends bend towards the middle row


# ---------------------------------------------------------------- sampling


def test_sampling_is_seeded_json_able_and_in_range():
    cfg = ImagingConfig()
    draws = [sample_imaging(cfg, np.random.default_rng(s)) for s in range(40)]
    assert sample_imaging(cfg, np.random.default_rng(3)) == draws[3]
    assert len({d.noise_sigma for d in draws}) == 40
    json.dumps([dataclasses.asdict(d) for d in draws])
    for d in draws:
        assert cfg.noise_sigma[0] <= d.noise_sigma <= cfg.noise_sigma[1]
        assert cfg.crf[0] <= d.crf <= cfg.crf[1] and d.preset in cfg.presets
        assert d.barrel == 0.0 or cfg.barrel[0] <= d.barrel <= cfg.barrel[1]
    assert 5 < sum(d.hood for d in draws) < 35 and 5 < sum(d.barrel > 0 for d in draws) < 38
    assert sample_imaging(ImagingConfig(enabled=False), np.random.default_rng(0)) == IMAGING_OFF
    # a probability changes only its own feature
    other = sample_imaging(dataclasses.replace(cfg, hood_prob=1.0), np.random.default_rng(3))
    assert other.hood and other.noise_sigma == draws[3].noise_sigma and other.crf == draws[3].crf


def test_config_validates_like_the_other_configs():
    from pipeline.config import ConfigError, from_dict

    cfg = from_dict(ImagingConfig, {"crf": [20, 28], "hood_colours": ["red"]}, "imaging")
    assert cfg.crf == (20.0, 28.0) and cfg.hood_colours == ("red",)
    with pytest.raises(ConfigError, match="outside the allowed range"):
        from_dict(ImagingConfig, {"barrel": [0.0, 0.5]}, "imaging")
    with pytest.raises(ConfigError, match="unknown value"):
        from_dict(ImagingConfig, {"presets": ["placebo"]}, "imaging")


# ---------------------------------------------------------------- per-frame effects


def test_off_draw_returns_the_input_untouched():
    img = frames(1)[0]
    for draw in (IMAGING_OFF, ImagingDraw(crf=30, preset="fast"), ImagingDraw(stamp_corner="tr")):
        out = FrameEffects(draw, W, H, FPS, np.random.default_rng(0)).apply(img, 5)
        assert out is img


def test_same_seed_same_frames():
    kw = dict(noise_sigma=3.0, shot_share=0.5, exposure_s=0.05, ae_drift=0.1, ae_tau_s=0.5, hood=True,
              hood_share=0.1, hood_texture=2.0, stamp=True, stamp_start_s=1e9, vignetting=0.2, barrel=0.1)
    src = frames(6)
    a, b, c = effects(1, **kw), effects(1, **kw), effects(2, **kw)
    out_a = [a.apply(f, i) for i, f in enumerate(src)]
    out_b = [b.apply(f, i) for i, f in enumerate(src)]
    assert all(np.array_equal(x, y) for x, y in zip(out_a, out_b, strict=True))
    assert not np.array_equal(out_a[3], c.apply(src[3], 3))
    assert all(x.dtype == np.uint8 and x.shape == (H, W, 3) for x in out_a)


def test_noise_sigma_matches_the_draw():
    fx = effects(noise_sigma=4.0, shot_share=0.5)
    for level, sigma in [(128, 4.0), (32, np.sqrt(8 + 8 * 32 / 128))]:  # read 8 + shot 8 * level / 128
        flat = np.full((H, W, 3), level, np.uint8)
        out = [fx.apply(flat, i).astype(float) for i in range(2)]
        assert out[0].std() == pytest.approx(sigma, rel=0.1)
        assert abs(out[0].mean() - level) < 0.2
        r = np.corrcoef((out[0] - level).ravel(), (out[1] - level).ravel())[0, 1]
        assert abs(r) < 0.05  # consecutive frames' noise is independent


def test_vignetting_darkens_the_corners_by_the_drawn_share():
    out = effects(vignetting=0.3).apply(np.full((H, W, 3), 200, np.uint8), 0)
    for y, x in [(0, 0), (0, W - 1), (H - 1, 0), (H - 1, W - 1)]:
        assert out[y, x, 1] == 140
    assert out[H // 2, W // 2, 1] == 200


def test_tone_curve_and_auto_exposure_drift():
    flat = np.full((H, W, 3), 100, np.uint8)
    assert effects(gain=1.5).apply(flat, 0)[0, 0, 0] == 150
    assert effects(gamma=2.0).apply(flat, 0)[0, 0, 0] == round(255 * (100 / 255) ** 2)
    assert effects(contrast=2.0).apply(flat, 0)[0, 0, 0] == round(255 * (0.5 + 2 * (100 / 255 - 0.5)))
    fx = effects(ae_drift=0.2, ae_tau_s=2.0)
    mean = np.array([fx.apply(flat, i).mean() for i in range(100)])
    assert np.ptp(mean) > 5 and np.abs(np.diff(mean)).max() < 4  # wanders, but slowly
    late = effects(ae_drift=0.2, ae_tau_s=2.0)
    assert late.apply(flat, 500).mean() > 0 and late.apply(flat, 40).mean() == mean[40]  # any order


def test_motion_blur_blends_the_previous_frame():
    a, b = np.full((H, W, 3), 40, np.uint8), np.full((H, W, 3), 200, np.uint8)
    fx = effects(exposure_s=1 / FPS)  # shutter open the whole frame interval: previous weighs 1/2
    assert fx.apply(a, 0)[0, 0, 0] == 40
    assert fx.apply(b, 1)[0, 0, 0] == 120
    assert fx.apply(a, 5)[0, 0, 0] == 40  # no previous frame: no blur


def test_hood_and_timestamp_are_static():
    fx = effects(noise_sigma=3.0, ae_drift=0.2, ae_tau_s=0.3, exposure_s=0.05, hood=True, hood_share=0.15,
                 hood_curve=0.4, hood_texture=3.0, hood_colour="red", stamp=True, stamp_box=True,
                 stamp_corner="tr", stamp_scale=0.08, stamp_start_s=1e9 + 0.35)
    src = frames(14)
    out = np.stack([fx.apply(f, i) for i, f in enumerate(src)])
    mask = fx.overlay_mask()
    hood = mask.copy()
    hood[: H // 2] = False
    assert 0.08 * W * H < hood.sum() < 0.15 * W * H
    assert (out[:, hood] == out[0, hood]).all()  # hood: identical in every frame
    changes = [i for i in range(1, 14) if fx.stamp_text(i) != fx.stamp_text(i - 1)]
    assert changes == [7]  # 1e9 + 0.35 + 7 / 10 crosses a second
    box = mask.copy()
    box[H // 2:] = False
    ys, xs = np.nonzero(box)
    assert box.sum() > 200 and ys.max() < H / 4 and xs.mean() > W / 2 and xs.max() > W - 6  # top right
    assert all((out[i, box] == out[0, box]).all() for i in range(7))
    assert all((out[i, box] == out[7, box]).all() for i in range(7, 14))
    diff = (out[6] != out[7]).any(axis=2)
    assert diff[box].any() and not diff[box & ~_glyph_area(fx)].any()  # only the digits change
    scene = ~mask
    assert (out[6][scene] != out[7][scene]).mean() > 0.5


def _glyph_area(fx):
    """The box minus its padding: where the text is drawn."""
    x, y, bw, bh = fx._stamp_box
    pad = max(2, int(round(fx.draw.stamp_scale * H)) // 3)
    out = np.zeros((H, W), bool)
    out[y + pad - 1: y + bh - pad + 2, x + pad - 1: x + bw - pad + 1] = True
    return out


def test_outlined_timestamp_without_box_is_opaque():
    fx = effects(stamp=True, stamp_box=False, stamp_corner="bl", stamp_scale=0.08, stamp_start_s=0.0)
    src = frames(3)
    out = [fx.apply(f, i) for i, f in enumerate(src)]
    drawn = (out[0] != src[0]).any(axis=2)
    assert 50 < drawn.sum() < 0.5 * fx.overlay_mask().sum()
    assert (out[1][drawn] == out[0][drawn]).all()  # same second, same text pixels
    assert fx.stamp_text(0) == "1970-01-01 00:00:00"


def test_render_size_cap_and_resize():
    assert render_size(320, 240, 320 * 240) == (320, 240)
    assert render_size(320, 240, None) == (320, 240)
    w, h = render_size(1280, 720, 320 * 240)
    assert w * h <= 320 * 240 and w * h > 0.97 * 320 * 240 and abs(w / h - 16 / 9) < 0.02
    fx = FrameEffects(IMAGING_OFF, 1280, 720, 30, np.random.default_rng(0), max_pixels=320 * 240)
    assert fx.render_wh == (w, h)
    out = fx.apply(np.full((h, w, 3), 77, np.uint8), 0)
    assert out.shape == (720, 1280, 3) and (out == 77).all()
    with pytest.raises(ValueError, match="expected"):
        fx.apply(np.zeros((720, 1280, 3), np.uint8), 0)


# ---------------------------------------------------------------- lossy video


def _encode(path, src, **kw):
    with VideoWriter(path, 30, src[0].shape[1], src[0].shape[0], "h264lossy", **kw) as w:
        for f in src:
            w.write(f)
    return path.stat().st_size


def test_higher_crf_gives_a_smaller_file(tmp_path):
    src = frames(60, w=320, h=240)
    sizes = [_encode(tmp_path / f"crf{c}.mp4", src, crf=c, preset="ultrafast") for c in (18, 26, 35)]
    assert sizes[0] > 1.5 * sizes[1] > 1.5 * 1.5 * sizes[2]


def test_lossy_video_reads_back_with_size_and_fps(tmp_path):
    import av

    path = tmp_path / "video.mp4"
    src = frames(12, w=320, h=240)
    _encode(path, src, crf=20)
    cap = cv2.VideoCapture(str(path))
    ok, bgr = cap.read()
    assert ok and bgr.shape == (240, 320, 3) and cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30)
    err = np.abs(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(int) - src[0]).mean()
    assert 0.3 < err < 12  # lossy, but the same picture
    cap.release()
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        assert (s.codec_context.width, s.codec_context.height) == (320, 240)
        assert s.average_rate == 30 and s.codec_context.pix_fmt == "yuv420p"
        assert sum(1 for _ in c.decode(s)) == 12


def test_lossy_options_are_checked(tmp_path):
    with pytest.raises(ValueError, match="even"):
        VideoWriter(tmp_path / "a.mp4", 30, 321, 240, "h264lossy")
    with pytest.raises(ValueError, match="only to codec h264lossy"):
        VideoWriter(tmp_path / "b.mp4", 30, 320, 240, "h264", crf=20)
    with pytest.raises(ValueError, match="preset"):
        VideoWriter(tmp_path / "c.mp4", 30, 320, 240, "h264lossy", preset="placebo")
    assert not any(tmp_path.iterdir())
