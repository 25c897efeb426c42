"""Optical flow, scikit-image style: warp a seeded texture by a known motion, recover it."""

import cv2
import numpy as np
import pytest

from features.flow import METHODS, check_pair, make_flow, sample

H, W = 120, 160
TOL = {"farneback": 0.08, "dis": 0.08, "lk": 0.08, "hs": 0.15}  # px, median error


def texture(seed=0):
    rng = np.random.default_rng(seed)
    img = np.zeros((H, W), np.float32)
    for sigma, amp in ((1.0, 0.6), (3.0, 1.0), (8.0, 1.2)):
        img += amp * cv2.GaussianBlur(rng.standard_normal((H, W)).astype(np.float32), (0, 0), sigma) * sigma
    img = (img - img.min()) / np.ptp(img) * 255
    return img.astype(np.uint8)


def warp(img, matrix):
    """Sample img at matrix^-1 @ p: content moves by the affine map ``matrix``."""
    return cv2.warpAffine(img, matrix, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


def interior_points(step=8, margin=24):
    xs, ys = np.meshgrid(np.arange(margin, W - margin, step), np.arange(margin, H - margin, step))
    return np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float32)


@pytest.mark.parametrize("name", sorted(METHODS))
def test_subpixel_translation_is_recovered(name):
    img = texture(1)
    shift = np.array([1.3, -0.7])
    moved = warp(img, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]))
    pts = interior_points()
    flow = make_flow(name)(img, moved, pts)
    err = np.linalg.norm(flow - shift, axis=1)
    assert np.nanmedian(err) < TOL[name]


@pytest.mark.parametrize("name", sorted(METHODS))
def test_small_rotation_is_recovered(name):
    img = texture(2)
    angle = 0.8  # deg, about the image centre
    m = cv2.getRotationMatrix2D((W / 2, H / 2), angle, 1.0)
    moved = warp(img, m)
    pts = interior_points()
    expected = (np.column_stack([pts, np.ones(len(pts))]) @ m.T) - pts
    flow = make_flow(name)(img, moved, pts)
    err = np.linalg.norm(flow - expected, axis=1)
    assert np.nanmedian(err) < 2 * TOL[name]
    # The rotation's signature: vertical flow changes sign across the image.
    left, right = pts[:, 0] < W / 2 - 20, pts[:, 0] > W / 2 + 20
    assert np.sign(np.nanmedian(flow[left, 1])) != np.sign(np.nanmedian(flow[right, 1]))


@pytest.mark.parametrize("name", sorted(METHODS))
def test_zero_motion_gives_about_zero(name):
    img = texture(3)
    flow = make_flow(name)(img, img.copy(), interior_points())
    assert np.nanmax(np.abs(flow)) < 0.02


@pytest.mark.parametrize("name", sorted(METHODS))
def test_float32_frames_work_like_uint8(name):
    img = texture(4)
    moved = warp(img, np.float32([[1, 0, 0.5], [0, 1, 0.5]]))
    pts = interior_points()
    a = make_flow(name)(img, moved, pts)
    b = make_flow(name)(img.astype(np.float32), moved.astype(np.float32), pts)
    np.testing.assert_allclose(a, b, atol=0.02)


@pytest.mark.parametrize(
    "prev, nxt, message",
    [
        (np.zeros((H, W), np.uint8), np.zeros((H, W + 2), np.uint8), "differ in shape"),
        (np.zeros((H, W), np.uint8), np.zeros((H, W), np.float32), "differ in dtype"),
        (np.zeros((H, W), np.float64), np.zeros((H, W), np.float64), "uint8 or float32"),
        (np.zeros((H, W, 3), np.uint8), np.zeros((H, W, 3), np.uint8), "2-D grayscale"),
        (np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.uint8), "too small"),
    ],
)
def test_bad_frames_raise_value_error(prev, nxt, message):
    with pytest.raises(ValueError, match=message):
        check_pair(prev, nxt)
    for name in METHODS:
        with pytest.raises(ValueError):
            make_flow(name)(prev, nxt, interior_points())


def test_unknown_method_names_the_choices():
    with pytest.raises(ValueError, match="farneback"):
        make_flow("magic")


def test_sample_is_bilinear():
    field = np.zeros((10, 10, 2), np.float32)
    field[..., 0] = np.arange(10)[None, :]
    field[..., 1] = 2 * np.arange(10)[:, None]
    out = sample(field, np.array([[2.5, 3.25]]))
    np.testing.assert_allclose(out, [[2.5, 6.5]], atol=1e-5)


def test_every_frame_layout_becomes_the_same_uint8_gray():
    from features.video import to_gray

    rng = np.random.default_rng(3)
    gray = (rng.random((48, 64)) * 255).astype(np.uint8)
    bgr = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    bgra = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGRA)
    for frame in (gray, bgr, bgra):
        out = to_gray(frame)
        assert out.dtype == np.uint8 and out.shape == (48, 64)
        np.testing.assert_array_equal(out, gray)
    # 16-bit frames keep their high byte (a fixed scale: no per-frame flicker); floats
    # in [0, 1] are scaled to 0-255.
    np.testing.assert_array_equal(to_gray(gray.astype(np.uint16) * 257), gray)
    dim = to_gray((gray.astype(np.uint16) * 257) // 4)
    np.testing.assert_array_equal(dim, gray // 4)
    np.testing.assert_allclose(to_gray(gray.astype(np.float32) / 255.0), gray, atol=1)
