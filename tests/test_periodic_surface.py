"""The camera estimator on a strongly periodic road (pavers), where a forward step of a few
paver lengths per frame invites block matching to lock onto a neighbouring block.

Synthetic footage, no MuJoCo: a ground texture (pavers in running bond, each block its own
brightness, grain) is seen by a pinhole camera at a known pose, each pixel's ray traced to
the road plane and the texture sampled there (cv2.remap). Far rows see many blocks per
pixel, so the texture is prefiltered per depth (a ladder of blurs, blended per pixel) and
does not alias. Conventions are those of ``features.motion``: world x forward, y left,
z up; pitch > 0 is nose down; camera x right, y down, tilted down by the mount's tilt.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from features.flow import make_flow
from features.motion import Intrinsics, MotionConfig, Mount, RoadPlane, road_rows
from features.road_tracker import estimate_motion

K = Intrinsics.from_fov(320, 240, 50)
MOUNT = Mount(height_m=1.4, tilt_deg=8.0, lever_m=2.0)
PPM = 100  # ground texture px per m
TILE_M = (8.0, 4.0)  # the ground texture's period along and across the road (m)
PAVER_PX = (20, 10)  # a paver's length along and width across the road (texture px): 0.2 x 0.1 m
LEVEL_Z_M = 1.5 * 2 ** (np.arange(12) / 2)  # forward distances (m) of the prefilter ladder, 1.5-68 m
SIDE_U = (0.0, 0.3, 0.6)  # and its sideways ray slopes |x - cx| / fx
PITCH_AMP, PITCH_HZ = 0.004, 2.0  # rad, Hz
HEAVE_AMP, HEAVE_HZ = 0.004, 1.3  # m, Hz


def paver_ground(rng: np.random.Generator) -> np.ndarray:
    """Ground texture (float32 gray levels; column x PPM along the road, row -y PPM across
    it; periodic over TILE_M): pavers in running bond with dark 1 cm joints, each block a
    little lighter or darker, and grain."""
    rows, cols = int(TILE_M[1] * PPM), int(TILE_M[0] * PPM)
    length, width = PAVER_PX
    r, c = np.mgrid[0:rows, 0:cols]
    row = r // width
    along = c + (row % 2) * (length // 2)
    block = 1 + 0.06 * rng.standard_normal((rows // width, cols // length))
    img = 150 * block[row, (along // length) % (cols // length)] * (1 + 0.05 * rng.standard_normal((rows, cols)))
    img[(r % width == 0) | (along % length == 0)] *= 0.5
    return img.astype(np.float32)


def prefilter_ladder(ground: np.ndarray, k: Intrinsics, mount: Mount) -> np.ndarray:
    """(len(SIDE_U), len(LEVEL_Z_M), rows, cols) copies of the periodic ground blurred (FFT,
    Gaussian of 0.7 footprint) like a pixel at forward distance z and |x - cx| / fx = u sees
    it: z^2 / (fy h) m along the road, hypot(z / fx, u z^2 / (fy h)) m across."""
    spec = np.fft.rfft2(ground)
    fr = np.fft.fftfreq(ground.shape[0])[:, None]
    fc = np.fft.rfftfreq(ground.shape[1])[None, :]
    out = np.empty((len(SIDE_U), len(LEVEL_Z_M), *ground.shape), np.float32)
    for a, u in enumerate(SIDE_U):
        for b, z in enumerate(LEVEL_Z_M):
            along = z**2 / (k.fy * mount.height_m)
            s_along, s_across = 0.7 * PPM * along, 0.7 * PPM * math.hypot(z / k.fx, u * along)
            g = np.exp(-2 * np.pi**2 * ((s_along * fc) ** 2 + (s_across * fr) ** 2))
            out[a, b] = np.fft.irfft2(spec * g, s=ground.shape)
    return out


def _level_weights(q: np.ndarray, n: int) -> np.ndarray:
    """(n, len(q)) linear-interpolation weights of fractional level indices q (clipped)."""
    q = np.clip(q, 0, n - 1)
    return np.clip(1 - np.abs(q[None, :] - np.arange(n)[:, None]), 0, None)


def camera_to_world(mount: Mount, pitch: float) -> np.ndarray:
    """Columns: the camera's x (right), y (down) and z (optical axis) in world axes, for the
    car pitched nose down by ``pitch`` rad."""
    b = math.radians(mount.tilt_deg)
    level = np.array([[0.0, -math.sin(b), math.cos(b)],
                      [-1.0, 0.0, 0.0],
                      [0.0, -math.cos(b), -math.sin(b)]])
    c, s = math.cos(pitch), math.sin(pitch)
    body = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about y (left): nose down for pitch > 0
    return body @ level


def render(ladder: np.ndarray, k: Intrinsics, mount: Mount, x_m: float, pitch: float, heave: float,
           rng: np.random.Generator | None = None, noise: float = 1.0) -> np.ndarray:
    """uint8 frame of the camera at x_m (m) along the road, pitched by ``pitch`` (rad) and
    raised by ``heave`` (m); pixel (i, j) is the ray through x = j, y = i (OpenCV centres).
    Rays that miss the road or end beyond the ladder see the farthest level (the mean)."""
    j, i = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
    rays = np.stack([(j - k.cx) / k.fx, (i - k.cy) / k.fy, np.ones_like(j)], axis=-1) @ camera_to_world(mount, pitch).T
    height = mount.height_m + heave
    down = rays[..., 2] < -1e-6
    t = np.where(down, height / np.where(down, -rays[..., 2], 1.0), 0.0)  # ray length to the road
    depth = np.where(down, np.minimum(t * rays[..., 0], LEVEL_Z_M[-1]), LEVEL_Z_M[-1])  # forward (m)
    rows, cols = ladder.shape[2:]
    map_x = np.mod((x_m + t * rays[..., 0]) * PPM, cols).astype(np.float32)
    map_y = np.mod(-t * rays[..., 1] * PPM, rows).astype(np.float32)
    # Bilinear over the ladder's two axes. Without roll a pixel's forward distance depends
    # on its row only and its sideways slope on its column, so the weights are separable
    # and each level is sampled on the rows and columns that use it.
    wz = _level_weights(2 * np.log2(np.maximum(depth[:, 0], LEVEL_Z_M[0]) / LEVEL_Z_M[0]), len(LEVEL_Z_M))
    wu = _level_weights(np.abs(j[0] - k.cx) / k.fx / (SIDE_U[1] - SIDE_U[0]), len(SIDE_U))
    img = np.zeros(map_x.shape)
    for a, b in np.ndindex(ladder.shape[:2]):
        rows, cols = np.flatnonzero(wz[b]), np.flatnonzero(wu[a])
        if rows.size and cols.size:
            box = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
            seen = cv2.remap(ladder[a, b], map_x[box], map_y[box], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            img[box] += np.outer(wz[b, box[0]], wu[a, box[1]]) * seen
    if rng is not None:
        img = img + noise * rng.standard_normal(img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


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
