"""A renderer of road footage without MuJoCo: a camera over a flat textured road, ray-traced.

Each pixel's ray is traced to the road plane and a ground texture sampled there
(cv2.remap). Far rows see many texels per pixel, so the texture is prefiltered per depth (a
ladder of blurs, blended per pixel) and does not alias. Rays that miss the road (the sky) see
the texture's mean: a flat grey above the horizon, no scenery. Conventions are those of
``features.motion`` (not imported: sim does not read features): world x forward, y left, z up;
pitch > 0 is nose down; camera x right, y down, tilted down by the mount's tilt. An
intrinsics argument ``k`` needs fx, fy, cx, cy, width and height (px); a ``mount``
height_m (m) and tilt_deg.

Textures (float32 grey levels; column x PPM along the road, row -y PPM across it, periodic
over TILE_M): ``paver_ground`` (pavers in running bond, a periodic surface that invites a
block matcher to lock onto the neighbouring block) and ``asphalt_ground`` (aggregate grain
and patches over a range of scales, not periodic within a tile).
"""

from __future__ import annotations

import math
from typing import Protocol

import cv2
import numpy as np


class Pinhole(Protocol):
    """What the renderer reads of a camera's intrinsics (px)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class Mounting(Protocol):
    """What the renderer reads of a camera's mount: height over the road (m), tilt down (deg)."""

    height_m: float
    tilt_deg: float


PPM = 100  # ground texture px per m
TILE_M = (8.0, 4.0)  # the ground texture's period along and across the road (m)
PAVER_PX = (20, 10)  # a paver's length along and width across the road (texture px): 0.2 x 0.1 m
LEVEL_Z_M = 1.5 * 2 ** (np.arange(12) / 2)  # forward distances (m) of the prefilter ladder, 1.5-68 m
SIDE_U = (0.0, 0.3, 0.6)  # and its sideways ray slopes |x - cx| / fx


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


def asphalt_ground(rng: np.random.Generator) -> np.ndarray:
    """Ground texture of asphalt (as paver_ground lays it out): aggregate grain of a few mm,
    stones and binder of a few cm, and patches of worn and repaired surface over metres,
    each a band of white noise filtered in the Fourier domain (so periodic over TILE_M but
    not within it), with a few dark tar-sealed cracks across the road."""
    rows, cols = int(TILE_M[1] * PPM), int(TILE_M[0] * PPM)
    fr = np.fft.fftfreq(rows)[:, None] * PPM  # cycles per m
    fc = np.fft.rfftfreq(cols)[None, :] * PPM
    f = np.hypot(fr, fc)
    img = np.zeros((rows, cols))
    for scale_m, gain in ((0.004, 14.0), (0.03, 14.0), (0.6, 7.0)):
        band = np.exp(-0.5 * (f * scale_m) ** 2) * (1 - np.exp(-0.5 * (f * scale_m * 4) ** 2))
        layer = np.fft.irfft2(np.fft.rfft2(rng.standard_normal((rows, cols))) * band, s=(rows, cols))
        img += gain * layer / layer.std()
    c = np.arange(cols)
    for x0 in rng.uniform(0, cols, 3):  # cracks: thin dark wavy lines across the road
        r = np.arange(rows)
        centre = x0 + 6 * np.sin(2 * np.pi * r / rows * rng.integers(1, 4))
        img[np.abs(c[None, :] - centre[:, None]) < 1.5] -= 35
    return (110 + img).astype(np.float32)


def prefilter_ladder(ground: np.ndarray, k: Pinhole, mount: Mounting) -> np.ndarray:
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


def camera_to_world(mount: Mounting, pitch: float) -> np.ndarray:
    """Columns: the camera's x (right), y (down) and z (optical axis) in world axes, for the
    car pitched nose down by ``pitch`` rad."""
    b = math.radians(mount.tilt_deg)
    level = np.array([[0.0, -math.sin(b), math.cos(b)],
                      [-1.0, 0.0, 0.0],
                      [0.0, -math.cos(b), -math.sin(b)]])
    c, s = math.cos(pitch), math.sin(pitch)
    body = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about y (left): nose down for pitch > 0
    return body @ level


def render(ladder: np.ndarray, k: Pinhole, mount: Mounting, x_m: float, pitch: float, heave: float,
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
