"""The road band streamed through optical flow and the rigid fit, one frame pair at a time.

Per pair (``MotionConfig`` switches each step):

1. **Prediction** (``predict``): the car keeps its speed and heading, so the road plane
   moves by about the last pair's forward step. That motion's plane homography gives
   every pixel a first guess the flow starts from, so its search covers only what
   changed (pitch, heave, speed change): a few px instead of tens at low frame rates or
   high speed, where block matching would otherwise lock onto a neighbouring paver,
   slab or lane dash. (Warping the frame instead resamples one image of the pair and
   costs accuracy: pitch r 0.65 against 0.84 unwarped on a 60 fps drive.) But the flow's
   patches match by translation, and where the predicted step grows the nearest road
   point's image by more than ``warp_zoom`` (a long step per frame: high speed, a low frame
   rate) the near road no longer looks the same in both frames: there the flow also runs
   on the second frame warped by the prediction (``warped_crop``), and the trial that
   explains more points wins; the way that won is kept for WARP_CHECK_S before both are
   tried again. The first
   pair, and at most every ``SEARCH_EVERY_S`` a pair after a failed or poor fit, also
   start from every speed in ``SEARCH_SPEEDS_MPS`` and keep the fit that explains most
   points. (Running the flow once more from the fit when it moved far from the
   prediction was measured and dropped: no better pitch, 20-45 % more time.)
2. **Persistent outliers** (``mask_persistent``): each grid point's residual against
   the fit is averaged over ``MASK_TAU_S``. Points whose average stays above
   ``MASK_FACTOR`` times the median and above ``MASK_FLOOR_PX`` (a car driving ahead at
   our speed), or that stay still where the road moves (a hood, a burned-in timestamp),
   are left out of the fit; they return when they agree again.
3. **Textureless points** (``min_point_texture``; ``point_texture``,
   ``fit_points``): unmasked points whose texture is under it are left out of the fit, of
   the score of a first guess and of the persistent-outlier averages, unless too few pass.
4. **The robust fit** (``features.motion.fit_motion``) with standard errors, and a prior on
   the body's heave (``MotionConfig.heave_prior_mps``, ``features.motion.prior_precision``).
   A fit far faster than a road vehicle moves (``MAX_RATES``) has diverged and counts as failed.
   With ``far_field``, the flow also runs on the scene above the horizon (its own flow
   instance, no first guess) and the winning fit is solved again with its rows
   (``features.far_field``): they pin the rotation, and with it the heave. With
   ``aperture_weights`` (off), its pitch, roll and heave are then fitted once more with each
   point's flow in its own axes (``point_apertures``): the flow along an edge weighed down;
   not where too few points passed the texture gate (step 3), whose tensors are noise.

5. **The forward step against the frames** (``PhotoCheck``; ``MotionConfig.photo_check_s``):
   on the first pair and then every ``photo_check_s``, a scan of forward steps, the fit's
   pitch and heave kept, correlates the road's own pixels of the two frames under each
   step's plane homography. Where a clearly longer step than the fit's explains them
   better, it is the pairs' ``forward`` until the next check (where a pair's own step is
   longer, the pair keeps its own). On flat or codec-smoothed
   road the flow returns its first guess or the codec's block edges, which stay put, and
   the fit reads the car as nearly still from any first guess, though on about half of
   such videos the frames still hold the road's motion (bench/bench_codec_freeze.py; on
   the rest the codec froze it and nothing is recovered); pitch and heave hold there. Only
   longer steps are taken: static texture (a hood, an overlay, block edges) pulls the
   correlation towards a standstill as it does the flow.

After the stream, pitch and heave rates are smoothed (``smoother``; features.smoother)
with each pair weighted by its fit's standard error.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd

from features import quality
from features.far_field import FAR_MIN_POINTS, FarField, FarRows, far_flow
from features.motion import (
    MOTION_COLUMNS,
    PARAMS,
    Apertures,
    Fit,
    Intrinsics,
    MotionConfig,
    Mount,
    RoadPlane,
    finite_median,
    fit_motion,
    grid,
    prior_precision,
    road_rows,
)
from features.smoother import smooth_rate
from features.timing import FrameClock, to_clock
from features.video import VideoError

MASK_TAU_S = 1.0  # s: averaging time of a point's residual
MASK_FACTOR = 4.0  # a point is masked above this multiple of the median averaged residual...
MASK_FLOOR_PX = 1.0  # ...and above this many px
STILL_PX = 0.08  # px per pair: a point whose average flow stays under this...
STILL_SHARE = 0.2  # ...and under this share of a road point's at its depth is still
SEARCH_SPEEDS_MPS = (2.0, 5.0, 9.0, 14.0, 20.0, 27.0, 35.0)  # m/s: first guesses when lost
SEARCH_BELOW = 0.3  # a fit explaining less than this share of the points counts as lost...
SEARCH_EVERY_S = 2.0  # ...and the speeds are searched again at most this often (s)
TEXTURE_BLOCK_PX = 7  # window (px) of point_texture and point_apertures
APERTURE_FREE = np.isin(PARAMS, ("pitch", "roll", "heave"))  # the parameters the aperture refit fits
APERTURE_FREE.setflags(write=False)
APERTURE_MIN_WEIGHT = 0.01  # the least weight of a point's flow along its edge (point_apertures)
TEXTURED_MIN_SHARE = 0.15  # with fewer textured points than this share of the unmasked ones,...
TEXTURED_MIN_POINTS = 20  # ...or than this many, every unmasked point is fitted (fit_points)
ROAD_HALF_WIDTH_M = 3.0  # m: grid points this close to the camera's line (laterally) are on the road
PATCH_PX = 5  # px: the square of pixels around each such point that PhotoCheck correlates
#: m/s: the forward speeds PhotoCheck scans first (then refines around the best)
PHOTO_SPEEDS_MPS = (0.0, 1.0, 2.0, 3.5, 5.0, 7.0, 9.5, 12.5, 16.0, 20.0, 25.0, 31.0, 38.0, 46.0)
PHOTO_REFINE = 8  # golden-section steps of that refinement
PHOTO_MARGIN = 0.002  # correlation the scan's step must gain over the fit's to replace it...
PHOTO_MIN_CHANGE = 0.2  # ...and be longer than it by more than this share of it (nearer, the flow's is finer)
#: The held step guides the next pairs' flow (MotionConfig.photo_guides) only where the check's correlation
#: at it is at least this: on white noise the scan's best read 0.02, a true step on ray-traced
#: asphalt and pavers 0.26-0.82 (tests/test_photo_check.py holds the noise).
PHOTO_GUIDE_MIN_CORR = 0.2
#: A warped pixel counts where the road under it is still this share of its depth ahead after the step.
WARP_MIN_DEPTH = 0.3
WARP_CHECK_S = 0.5  # s: how often a zooming pair's flow is run both ways (plain and warped) to pick one
WARP_EDGE_PX = 4  # px: half the flow's patch (DIS medium: 8 px); points this near a dropped pixel are dropped
#: A fit this far beyond what a road vehicle does has diverged and counts as failed: rad/s
#: for pitch, yaw and roll, m/s for heave, forward and lateral (PARAMS order), read as one
#: measured pair's step times the clock's rate at the assumed camera height. A car pitches
#: at under 1 rad/s even over a harsh bump and drives under 70 m/s; the bounds are those
#: (4 rad/s, 5, 70 and 10 m/s) times 7.5, because one pair may span 3 ticks of a clock
#: that dropped frames (features.timing.MAX_BRIDGE) and the camera height from GPS may
#: rescale translations by up to 2.5x afterwards. A diverged solve reads far beyond them.
MAX_RATES = (30.0, 30.0, 30.0, 37.5, 525.0, 75.0)
_PITCH, _YAW, _HEAVE, _FORWARD, _LATERAL = (PARAMS.index(n) for n in ("pitch", "yaw", "heave", "forward", "lateral"))


def predicted_motion(last: np.ndarray | None) -> np.ndarray:
    """The next pair's expected motion from the last fit: the same forward, lateral and
    yaw steps; no pitch, roll or heave (they oscillate about zero)."""
    p = np.zeros(len(PARAMS))
    if last is not None and np.isfinite(last).all():
        p[[_FORWARD, _LATERAL, _YAW]] = last[[_FORWARD, _LATERAL, _YAW]]
    return p


def speed_hypothesis(forward_m: float) -> np.ndarray:
    """A straight forward step of ``forward_m`` (m) and nothing else."""
    p = np.zeros(len(PARAMS))
    p[_FORWARD] = forward_m
    return p


def mapped_rows(h: np.ndarray, width: int, top: int, bottom: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the homography h sends every pixel of the crop rows top..bottom: x and y (px,
    float32, (bottom - top, width)) and w, the ratio of a road point's camera depth after
    the step to before (w <= 0 below the horizon: the camera reaches it within the step)."""
    x = np.arange(width, dtype=np.float32)[None, :]
    y = np.arange(top, bottom, dtype=np.float32)[:, None]
    h = h.astype(np.float32)
    w = h[2, 0] * x + h[2, 1] * y + h[2, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        mx = (h[0, 0] * x + h[0, 1] * y + h[0, 2]) / w
        my = (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / w
    return mx, my, w


def predicted_field(h: np.ndarray, width: int, top: int, bottom: int) -> np.ndarray:
    """(bottom - top, width, 2) float32 flow (px) that the homography h gives the pixels of
    the crop rows top..bottom: the first guess handed to the flow. w is the ratio of a road
    point's camera depth after the step to before, so for a pixel below the horizon w <= 0
    is a road point the camera reaches within the step (low frame rates at high speed): it
    gets no guess (0), as does a pixel whose guess is longer than max(width, bottom) px.
    (Not handled: a crop margin that reaches above the horizon, on cameras with fy under
    about 265 px, where both depths are negative, w > 0, and the guess points at the
    horizon.)"""
    mx, my, w = mapped_rows(h, width, top, bottom)
    field = np.empty((bottom - top, width, 2), np.float32)
    with np.errstate(invalid="ignore"):
        field[..., 0] = mx - np.arange(width, dtype=np.float32)[None, :]
        field[..., 1] = my - np.arange(top, bottom, dtype=np.float32)[:, None]
    reach = float(max(width, bottom))
    bad = ~(w > 0) | ~(np.abs(field) <= reach).all(axis=-1)
    field[bad] = 0.0
    return field


def warped_crop(h: np.ndarray, frame: np.ndarray, top: int, bottom: int) -> tuple[np.ndarray, np.ndarray]:
    """``frame`` (the pair's second image, whole) sampled where h sends each pixel of the crop
    rows top..bottom (bilinear), so that road the step moved and zoomed lies where it was in
    the first image; and which of those pixels land inside the frame, on road still at least
    WARP_MIN_DEPTH of its depth ahead after the step (bool, same shape: nearer, h magnifies
    the flow's error without bound)."""
    mx, my, w = mapped_rows(h, frame.shape[1], top, bottom)
    x_max, y_max = frame.shape[1] - 1, frame.shape[0] - 1
    inside = (w >= WARP_MIN_DEPTH) & (mx >= 0) & (mx <= x_max) & (my >= 0) & (my <= y_max)
    # Pixels that fall off sample the frame's nearest edge, so the image stays continuous
    # around the points kept (the flow's patches reach a few px past a point); the points
    # within WARP_EDGE_PX of a dropped pixel are dropped too.
    inside = cv2.erode(inside.astype(np.uint8), np.ones((2 * WARP_EDGE_PX + 1,) * 2, np.uint8)).astype(bool)
    mx = np.clip(np.nan_to_num(mx, nan=0.0, posinf=x_max, neginf=0.0), 0, x_max).astype(np.float32)
    my = np.clip(np.nan_to_num(my, nan=0.0, posinf=y_max, neginf=0.0), 0, y_max).astype(np.float32)
    return cv2.remap(frame, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), inside


def through_homography(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N, 2) points (px) mapped by the homography h."""
    q = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return q[:, :2] / q[:, 2:]


def matched_scale_corr(plane: RoadPlane, band: RoadBand, prev_band: np.ndarray, frame: np.ndarray,
                       p: np.ndarray, flow: np.ndarray) -> float:
    """``quality.match_corr`` at matched scale: the second ``frame`` (whole, unsmoothed) is
    first warped back onto the first by the road homography of the motion ``p`` (PARAMS) and
    smoothed there, then sampled where the ``flow`` (N, 2 px at the band's points; NaN: left
    out) says each point went, and correlated with ``prev_band`` (the first frame's smoothed
    band crop) at the points. The samples are those of the point-for-point statistic, but the
    blur covers the same patch of road in both frames: at 1 m a frame the near road's image
    grows by a third, and point for point a true match read 0.28-0.70 on textures the
    renderer did not make (bench/bench_renderer.py's gate table), here 0.99. A point is left
    out where the blur around its sample (WARP_EDGE_PX + 3 sigmas, in warped px) reaches past
    the frame's edge, or on road under WARP_MIN_DEPTH of its depth ahead after the step; NaN
    with fewer than 8 left. A ``p`` without a finite homography falls back to the
    point-for-point statistic."""
    h = plane.homography(p)
    if not np.isfinite(h).all() or abs(np.linalg.det(h)) < 1e-12:
        return quality.match_corr(prev_band, quality.smooth(frame[band.top:band.bottom]), band.crop_points, flow)
    crop_to_frame = h @ np.array([[1.0, 0.0, 0.0], [0.0, 1.0, band.top], [0.0, 0.0, 1.0]])
    shape = (frame.shape[1], band.bottom - band.top)
    warped = cv2.warpPerspective(frame, crop_to_frame, shape, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
    back = through_homography(np.linalg.inv(crop_to_frame), band.points + flow)
    depth = np.column_stack([back, np.ones(len(back))]) @ crop_to_frame[2]
    # The blur's reach around each sample, in warped px; its box's corners (and so, for a
    # homography of road still ahead, the whole box) must land inside the frame.
    reach = WARP_EDGE_PX + 3 * quality.BLUR_PX
    size = np.array([frame.shape[1] - 1, frame.shape[0] - 1])
    with np.errstate(invalid="ignore"):
        ok = (depth >= WARP_MIN_DEPTH) & ((back >= 0) & (back <= [shape[0] - 1, shape[1] - 1])).all(axis=1)
        corners = np.array([(-reach, -reach), (-reach, reach), (reach, -reach), (reach, reach)], dtype=float)
        landed = through_homography(crop_to_frame, (np.nan_to_num(back)[None] + corners[:, None]).reshape(-1, 2))
        ok &= ((landed >= 0) & (landed <= size)).all(axis=1).reshape(len(corners), -1).all(axis=0)
    return quality.match_corr(prev_band, quality.smooth(warped), band.crop_points,
                              np.where(ok[:, None], back - band.crop_points, np.nan))


def point_texture(band: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) texture (gray levels/px) at ``points`` (N, 2; x, y px in ``band``, a 2-D gray image
    already smoothed by quality.BLUR_PX, so sensor noise is mostly averaged out): the square
    root of the smaller eigenvalue of the gradient's outer product averaged over
    TEXTURE_BLOCK_PX, the gradient along the direction the window varies least in. An edge
    scores 0 as a flat patch does: it fixes the flow across it only."""
    eig = cv2.cornerMinEigenVal(np.ascontiguousarray(band, dtype=np.float32), TEXTURE_BLOCK_PX, 3)
    pts = np.asarray(points, dtype=np.float32)
    at = cv2.remap(eig, pts[:, :1], pts[:, 1:], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()
    return np.sqrt(np.clip(at, 0, None) / 4.0)  # OpenCV's value is 4x the eigenvalue in (gray levels/px)^2


def point_apertures(band: np.ndarray, points: np.ndarray) -> Apertures:
    """Each point's axes for the fit (``features.motion.Apertures``) from the gradient's outer
    product of ``band`` (smoothed, as for point_texture) averaged over TEXTURE_BLOCK_PX
    around ``points`` (N, 2; x, y px): the first axis along its larger eigenvector (across an
    edge), the flow along the second weighed by the smaller eigenvalue over the larger (1 on a
    flat patch, where both are 0; at least APERTURE_MIN_WEIGHT)."""
    img = np.ascontiguousarray(band, dtype=np.float32)
    gx, gy = (cv2.Sobel(img, cv2.CV_32F, dx, 1 - dx, ksize=3) / 8 for dx in (1, 0))  # gray levels/px
    block = (TEXTURE_BLOCK_PX, TEXTURE_BLOCK_PX)
    tensor = cv2.merge([cv2.boxFilter(a * b, -1, block) for a, b in ((gx, gx), (gx, gy), (gy, gy))])
    pts = np.asarray(points, dtype=np.float32)
    xx, xy, yy = cv2.remap(tensor, pts[:, :1], pts[:, 1:], cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3).astype(np.float64).T
    half_diff, mean = (xx - yy) / 2, (xx + yy) / 2
    spread = np.hypot(half_diff, xy)
    big, small = mean + spread, np.clip(mean - spread, 0, None)
    along = np.where(big > 1e-12, small / np.maximum(big, 1e-12), 1.0)
    theta = 0.5 * np.arctan2(2 * xy, xx - yy)  # the larger eigenvector's angle
    return Apertures.across(theta, np.maximum(along, APERTURE_MIN_WEIGHT))


def fit_points(texture: np.ndarray | None, masked: np.ndarray, min_texture: float) -> np.ndarray:
    """Bool (N,): the points whose flow enters the fit. Those not ``masked`` (PersistentOutliers)
    whose ``texture`` (point_texture; None: not measured) is at least ``min_texture``; all the
    unmasked ones when the gate is off (0), or when fewer than TEXTURED_MIN_SHARE of them or
    fewer than TEXTURED_MIN_POINTS pass (a band with little texture is better fitted whole
    than on a few specks)."""
    free = ~np.asarray(masked, bool)
    if texture is None or min_texture <= 0:
        return free
    passed = free & (texture >= min_texture)
    return passed if passed.sum() >= max(TEXTURED_MIN_SHARE * free.sum(), TEXTURED_MIN_POINTS) else free


class PhotoCheck:
    """The forward step a frame pair's road pixels support, by the frames alone. The smoothed
    gray levels of PATCH_PX x PATCH_PX pixels around each road-band grid point on the road
    itself (within ROAD_HALF_WIDTH_M of the camera's line: kerbs and roadside are not on the
    plane) and not masked (PersistentOutliers: a hood, a car ahead) are correlated with the
    next frame's where a motion's plane homography maps them. Works on band crops (rows
    top..bottom)."""

    def __init__(self, plane: RoadPlane, top: int):
        self.on = np.abs(plane.ground[:, 1]) < ROAD_HALF_WIDTH_M
        half = PATCH_PX // 2
        self.offsets = np.stack(np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1)), -1).reshape(-1, 2)
        self.plane, self.shift = plane, np.array([0.0, top])
        self.corr = -math.inf  # the correlation at the step ``forward`` last returned (-inf: none)

    def samples(self, masked: np.ndarray) -> np.ndarray:
        """(M, 2) px: the pixels around the grid points on the road and not ``masked`` (all
        unmasked ones if under 8 are on the road)."""
        use = self.on & ~masked
        if use.sum() < 8:
            use = ~masked
        return (self.plane.points[use][:, None, :] + self.offsets[None]).reshape(-1, 2).astype(np.float64)

    def correlation(self, p: np.ndarray, samples: np.ndarray, before: np.ndarray, next_crop: np.ndarray) -> float:
        """Correlation (-1 to 1; NaN without contrast) of ``before`` (the first crop's gray
        levels at ``samples``) with the next crop's where the motion p maps them."""
        after = through_homography(self.plane.homography(p), samples)
        return quality.correlation(before, quality.sample_gray(next_crop, after - self.shift))

    def forward(self, p: np.ndarray, fps: float, prev_crop: np.ndarray, next_crop: np.ndarray,
                masked: np.ndarray) -> float | None:
        """The forward step (m) the frames support with p's pitch and heave (the rest 0), if
        it is longer than p's own by more than PHOTO_MIN_CHANGE of it and beats it by PHOTO_MARGIN;
        None otherwise. PHOTO_SPEEDS_MPS are scanned, then the best is refined between its
        neighbours (golden section). ``masked`` (N,) grid points are left out. Only a longer
        step is taken: static texture the mask missed (a hood, an overlay, the codec's block
        edges) favours a standstill in the correlation as in the flow, so the scan's reading
        can be too short, not too long."""
        self.corr = -math.inf
        q = np.zeros(len(PARAMS))
        q[[_PITCH, _HEAVE]] = p[[_PITCH, _HEAVE]]
        samples = self.samples(masked)
        if len(samples) == 0:  # every point masked: nothing to correlate
            return None
        before = quality.sample_gray(prev_crop, samples - self.shift)

        def corr(step: float) -> float:
            q[_FORWARD] = step
            c = self.correlation(q, samples, before, next_crop)
            return c if np.isfinite(c) else -np.inf

        own = float(p[_FORWARD])
        grid = np.array(PHOTO_SPEEDS_MPS) / fps
        scores = np.array([corr(f) for f in grid])
        i = int(np.argmax(scores))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        g = (math.sqrt(5) - 1) / 2
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        ca, cb = corr(a), corr(b)
        for _ in range(PHOTO_REFINE):
            if ca >= cb:
                hi, b, cb = b, a, ca
                a = hi - g * (hi - lo)
                ca = corr(a)
            else:
                lo, a, ca = a, b, cb
                b = lo + g * (hi - lo)
                cb = corr(b)
        best, c_best = (a, ca) if ca >= cb else (b, cb)
        if scores[i] > c_best:
            best, c_best = grid[i], scores[i]
        c_own = corr(own)
        if not np.isfinite(c_best) or c_best <= c_own + PHOTO_MARGIN:
            return None
        if best <= own + PHOTO_MIN_CHANGE * abs(own):
            return None
        self.corr = float(c_best)
        return float(best)


class PersistentOutliers:
    """Which grid points to leave out of the fit. Per point, averaged over ``tau_s``: its
    residual against the fit (px) and its measured flow vector (px). A point is left out
    while its average residual stays above ``factor`` x the median one and ``floor_px``
    (a car driving ahead; the average starts at 0, so a first fit that is wrong does not
    mask the road), or while it stays still: average flow under ``still_px`` and under
    STILL_SHARE of what a road point at its depth shows, while the road moves by more
    than ``floor_px`` at the band's bottom. That is a hood or burned-in text, whose points
    a fit would otherwise explain as a standstill; a far road point at low speed moves
    little, but as much as its depth says, and stays in. ``depth_weight`` (N,) is each
    point's (s / s_bottom)^2, the share of the bottom row's forward flow it sees (1 for
    all without it). The flow is averaged as a vector, so a still point's noise averages
    out while the road's motion does not."""

    def __init__(self, n: int, fps: float, tau_s: float = MASK_TAU_S, factor: float = MASK_FACTOR,
                 floor_px: float = MASK_FLOOR_PX, still_px: float = STILL_PX, depth_weight: np.ndarray | None = None):
        self.resid, self.flow = np.full(n, np.nan), np.full((n, 2), np.nan)
        self.depth_weight = np.ones(n) if depth_weight is None else np.asarray(depth_weight, dtype=float)
        self.alpha = min(1.0, 1.0 / (tau_s * fps))
        self.factor, self.floor, self.still = factor, floor_px, still_px

    def masked(self) -> np.ndarray:
        if not np.isfinite(self.resid).any():
            return np.zeros(self.resid.size, bool)
        limit = max(self.floor, self.factor * finite_median(self.resid[np.isfinite(self.resid)]))
        wrong = np.nan_to_num(self.resid, nan=0.0) > limit
        moved = np.nan_to_num(np.hypot(*self.flow.T), nan=np.inf)
        # The road's forward flow grows as s^2 down the band: each point's average flow
        # scaled to the band's bottom row is what a road point anywhere would show.
        at_bottom = np.where(np.isfinite(moved), moved, 0.0) / self.depth_weight
        road = float(np.quantile(at_bottom, 0.9))
        still = (moved < self.still) & (moved < STILL_SHARE * self.depth_weight * road)
        return wrong | ((road > self.floor) & still)

    def update(self, resid: np.ndarray, flow: np.ndarray, where: np.ndarray | None = None) -> None:
        """One pair's residuals (N,; px, NaN = lost) and measured flow (N, 2; px), taken only at
        ``where`` (bool N,; default all): a point the fit did not use keeps its averages."""
        r = np.where(np.isfinite(resid), resid, 10 * self.floor)  # a lost track counts as a miss
        new_resid = np.nan_to_num(self.resid, nan=0.0) + self.alpha * (r - np.nan_to_num(self.resid, nan=0.0))
        f = np.where(np.isfinite(flow), flow, self.flow)  # a lost track keeps its average
        new_flow = np.where(np.isfinite(self.flow), self.flow + self.alpha * (f - self.flow), f)
        if where is None:
            self.resid, self.flow = new_resid, new_flow
        else:
            self.resid = np.where(where, new_resid, self.resid)
            self.flow = np.where(np.asarray(where)[:, None], new_flow, self.flow)


@dataclass(frozen=True)
class RoadBand:
    """Where the flow runs: the road band's grid points (N, 2; px), the crop of rows
    top..bottom around it (the band plus a margin for the flow's support), the band's
    rows within that crop, and the points in crop coordinates."""

    rows_px: tuple[float, float]
    points: np.ndarray
    top: int
    bottom: int
    band: slice
    crop_points: np.ndarray

    @classmethod
    def of(cls, k: Intrinsics, mount: Mount, cfg: MotionConfig) -> RoadBand:
        y0, y1 = road_rows(k, mount, cfg)
        points = grid(k.width, k.height, cfg.grid_step_px, y0, y1)
        top = int(max(0, np.floor(y0) - cfg.margin_px))
        bottom = int(min(k.height, np.ceil(y1) + cfg.margin_px))
        return cls((y0, y1), points, top, bottom, slice(int(y0) - top, int(math.ceil(y1)) - top),
                   points - np.array([0, top], dtype=np.float32))


def plausible(fit: Fit, fps: float) -> Fit:
    """``fit`` (per-pair steps at ``fps`` Hz), or a failed fit (NaN parameters and sd) if any
    rate exceeds MAX_RATES: a diverged solve (one read 4e13 m/s) would otherwise be the next
    pair's first guess and poison every band-limited trace of the video."""
    if np.isfinite(fit.p).all() and np.all(np.abs(fit.p) * fps <= np.array(MAX_RATES)):
        return fit
    nan = np.full(len(PARAMS), np.nan)
    return Fit(nan, nan.copy(), np.nan, fit.n_used)


class PairMeasurer:
    """Flow on the road band of a frame pair, then the rigid fit (steps 1-4 above)."""

    def __init__(self, k: Intrinsics, mount: Mount, cfg: MotionConfig, flow: Callable, fps: float):
        self.cfg, self.flow = cfg, flow
        road = RoadBand.of(k, mount, cfg)
        if road.points.shape[0] < 8:
            raise VideoError(f"the road band (rows {road.rows_px[0]:.0f}-{road.rows_px[1]:.0f} px) holds too few "
                             "grid points; check the camera tilt and the frame size")
        self.road_pts, self.top, self.bottom, self.crop_pts = road.points, road.top, road.bottom, road.crop_points
        self.plane = RoadPlane(self.road_pts, k, mount)
        s = mount.height_m / self.plane.ground[:, 0]  # h / forward distance of each point
        self.nearest_m = float(self.plane.ground[:, 0].min())  # m: the nearest road point's forward distance
        # each point's pixel in the band crop (clipped into it), where warped_crop says whether it landed
        self.crop_px = np.clip(self.crop_pts.astype(int), 0, [k.width - 1, self.bottom - self.top - 1])
        self.outliers = PersistentOutliers(len(self.road_pts), fps, depth_weight=(s / s.max()) ** 2)
        self.fps = fps
        self.prior = prior_precision(cfg, fps, mount.lever_m)
        self.last: np.ndarray | None = None  # the last pair's fit
        self.score = 0.0  # the share of points it explained (-1: the fit failed)
        self.started = False  # a pair has been measured
        self.since_search = 0  # pairs since the last search over speeds
        self.in_fit = np.ones(len(self.road_pts), bool)  # this pair's points the fit uses (steps 2-3)
        self.masked = np.zeros(len(self.road_pts), bool)  # this pair's persistent outliers (step 2)
        self.apertures: Apertures | None = None  # this pair's points' axes (aperture_weights)
        self.photo = PhotoCheck(self.plane, self.top) if cfg.photo_check_s > 0 else None
        far = FarField(k, mount, cfg) if cfg.far_field else None
        self.far = far if far is not None and len(far.points) >= FAR_MIN_POINTS else None
        self.far_flow = far_flow(cfg, flow) if self.far is not None else None
        self.since_photo = math.inf  # pairs since the last PhotoCheck (the first pair has one)
        self.photo_forward: float | None = None  # m: the forward step PhotoCheck holds, if any
        self.photo_guide: float | None = None  # m: that step where it may guide the next flow (photo_guides)
        self.warped = False  # the last pair tried both ways found the warped frame's flow better
        self.pair_warped = False  # this pair's flow ran through the warped frame
        self.since_warp_check = math.inf  # pairs since both ways were last tried

    def zoom(self, p: np.ndarray) -> float:
        """The step ``p``'s forward step over the nearest road point's depth: to first order,
        the share by which that point's image grows."""
        return abs(float(p[_FORWARD])) / self.nearest_m

    def warps(self, p: np.ndarray) -> bool:
        """Whether a trial from the first guess ``p`` also runs through the warped frame."""
        return self.cfg.predict and 0 < self.cfg.warp_zoom < self.zoom(p)

    def _flow(self, prev: np.ndarray, frame: np.ndarray, p_pred: np.ndarray, warp: bool = False) -> np.ndarray:
        """(N, 2) displacement (px) of each road point from ``prev`` to ``frame``: from the
        predicted motion's first guess, or (``warp``) through ``frame`` warped by it (the flow
        then finds what the prediction missed, between images of one scale)."""
        t, b = self.top, self.bottom
        h = self.plane.homography(p_pred) if self.cfg.predict and p_pred.any() else None
        if h is None or not np.isfinite(h).all():
            return self.flow(prev[t:b], frame[t:b], self.crop_pts)
        if warp:
            warped, inside = warped_crop(h, frame, t, b)
            rest = self.flow(prev[t:b], warped, self.crop_pts)
            landed = through_homography(h, self.road_pts + rest)
            off = ~inside[self.crop_px[:, 1], self.crop_px[:, 0]] | \
                ~((landed >= 0) & (landed <= [frame.shape[1] - 1, frame.shape[0] - 1])).all(axis=1)
            landed[off] = np.nan
            return landed - self.road_pts
        return self.flow(prev[t:b], frame[t:b], self.crop_pts, init=predicted_field(h, prev.shape[1], t, b))

    def measure(self, prev: np.ndarray, frame: np.ndarray, prev_smooth: np.ndarray | None = None,
                frame_smooth: np.ndarray | None = None) -> tuple[Fit, np.ndarray]:
        """The pair's fit and the measured flow it was fitted to (N, 2; px). ``prev_smooth`` and
        ``frame_smooth`` are the band crops (rows top..bottom) through quality.smooth if the
        caller has them; they are smoothed here otherwise. ``photo_forward`` is then the
        forward step (m) PhotoCheck holds for this pair, or None: the fit's own stands."""
        starts = [predicted_motion(self.last)]
        self.since_search += 1
        lost = self.score < SEARCH_BELOW and self.since_search >= SEARCH_EVERY_S * self.fps
        if self.cfg.predict and (not self.started or lost):
            # The first pair, or lost (poor or failed fits, at most every SEARCH_EVERY_S):
            # try every plausible speed.
            starts += [speed_hypothesis(v / self.fps) for v in SEARCH_SPEEDS_MPS]
            self.since_search = 0
        self.started = True
        masked = self.outliers.masked() if self.cfg.mask_persistent else np.zeros(len(self.road_pts), bool)
        self.masked = masked
        texture = band = None
        if self.cfg.min_point_texture > 0 or self.cfg.aperture_weights:
            band = quality.smooth(prev[self.top:self.bottom]) if prev_smooth is None else prev_smooth
        if self.cfg.min_point_texture > 0:
            texture = point_texture(band, self.crop_pts)
        self.in_fit = fit_points(texture, masked, self.cfg.min_point_texture)
        # the gate let too little texture through (it fits points under it): the band's tensors are its noise's
        fell_back = texture is not None and (self.in_fit & (texture < self.cfg.min_point_texture)).any()
        self.apertures = point_apertures(band, self.crop_pts) if self.cfg.aperture_weights and not fell_back else None
        fit, vec, score, self.pair_warped = max(self._trials(prev, frame, starts), key=lambda trial: trial[2])
        if np.isfinite(fit.p).all():
            rows = self._far_rows(prev, frame, fit) if self.far is not None else None
            joint = self._with_far_field(fit, vec, rows) if rows is not None else None
            fit = fit if joint is None else joint
            if self.apertures is not None:  # the far field's rows only where the joint fit took them
                fit = self._across_edges(fit, vec, rows if joint is not None else None)
        if self.cfg.mask_persistent and np.isfinite(fit.p).all():
            where = self.in_fit | masked
            if self.pair_warped:  # a point the warp dropped has no flow this pair, not a miss
                where &= np.isfinite(vec).all(axis=1)
            self.outliers.update(self.misses(fit, vec), vec, where=where)
        self.last = fit.p if np.isfinite(fit.p).all() else None
        self.score = score
        self._check_forward(fit, prev, frame, prev_smooth, frame_smooth)
        held = self.photo_guide
        if held is not None and self.last is not None and self.last[_FORWARD] * (1 + PHOTO_MIN_CHANGE) >= held:
            self.photo_guide = held = None  # the fit has caught up: its own step leads again (the car may brake)
        if self.cfg.photo_guides and self.cfg.predict and held is not None and self.last is not None:
            self.last = self.last.copy()  # the next pair starts from the held step (MotionConfig.photo_guides)
            self.last[_FORWARD] = held
        return fit, vec

    def _far_rows(self, prev: np.ndarray, frame: np.ndarray, fit: Fit) -> FarRows | None:
        """The far field's rows for the pair (``features.far_field``; the FOE from ``fit``), or
        None where too few."""
        texture = point_texture(quality.smooth(prev[:self.far.bottom]), self.far.points)
        return self.far.rows(self.far.measure(self.far_flow, prev, frame, texture), texture, fit.p)

    def _fitted(self, vec: np.ndarray) -> np.ndarray:
        """The flow ``vec`` (N, 2; px) with the points the fit leaves out (``in_fit``) NaN."""
        return np.where(~self.in_fit[:, None], np.nan, vec)

    def _with_far_field(self, fit: Fit, vec: np.ndarray, rows: FarRows) -> Fit | None:
        """The pair's fit again with the far field's ``rows``, or None where the joint fit fails."""
        self.plane.last_forward = float(fit.p[_FORWARD])
        joint = plausible(fit_motion(self.plane, self._fitted(vec), self.cfg, self.prior, extra=rows), self.fps)
        return joint if np.isfinite(joint.p).all() else None

    def _across_edges(self, fit: Fit, vec: np.ndarray, rows: FarRows | None) -> Fit:
        """``fit``'s pitch, roll and heave fitted again with each point's flow in its own axes
        (``apertures``) and the far field's ``rows`` (if any), the rest held; ``fit`` where that fails.
        The refit's sd (pitch, roll, heave) is conditional on the held parameters; the residual
        scale and points used stay ``fit``'s."""
        refit = plausible(fit_motion(self.plane, self._fitted(vec), self.cfg, self.prior, extra=rows,
                                     apertures=self.apertures, start=fit.p, free=APERTURE_FREE), self.fps)
        if not np.isfinite(refit.p).all():
            return fit
        return Fit(refit.p, np.where(APERTURE_FREE, refit.sd, fit.sd), fit.resid_px, fit.n_used)

    def _trials(self, prev: np.ndarray, frame: np.ndarray, starts: list[np.ndarray]) -> list[tuple]:
        """(fit, flow, score, warped) from each first guess: plain, and, where its step zooms the near
        road (``warps``), through the warped frame too on the first such pair, every
        WARP_CHECK_S and while lost; in between, only the way that won last."""
        self.since_warp_check += 1
        both = self.since_warp_check >= WARP_CHECK_S * self.fps or self.score < SEARCH_BELOW
        zooming = [self.warps(p0) for p0 in starts]
        out = []
        for p0, zooms in zip(starts, zooming, strict=True):
            ways = ((False, True) if both else (self.warped,)) if zooms else (False,)
            out += [(*self._trial(prev, frame, p0, warp), warp) for warp in ways]
        if both and any(zooming):
            self.warped, self.since_warp_check = max(out, key=lambda trial: trial[2])[3], 0
        return out

    def _check_forward(self, fit: Fit, prev, frame, prev_smooth, frame_smooth) -> None:
        """Every photo_check_s (and on the first pair), PhotoCheck's verdict on the fit's forward
        step, held until the next check; a failed fit drops it."""
        if self.photo is None or not np.isfinite(fit.p).all():
            self.photo_forward = self.photo_guide = None
            self.since_photo = math.inf  # the next good pair checks again
            return
        self.since_photo += 1
        if self.since_photo < self.cfg.photo_check_s * self.fps:
            return
        self.since_photo = 0
        crops = [quality.smooth(f[self.top:self.bottom]) if s is None else s
                 for f, s in ((prev, prev_smooth), (frame, frame_smooth))]
        self.photo_forward = self.photo.forward(fit.p, self.fps, *crops, self.masked)
        self.photo_guide = self.photo_forward if self.photo.corr >= PHOTO_GUIDE_MIN_CORR else None

    def misses(self, fit: Fit, vec: np.ndarray) -> np.ndarray:
        """Each point's distance (px) between its measured flow and the fit's."""
        return np.hypot(*(vec - np.column_stack(np.split(self.plane.flow(fit.p), 2))).T)

    def explained(self, fit: Fit, vec: np.ndarray) -> float:
        """The share of the points the fit used (``in_fit`` with flow: n_used) that it explains
        to 3 huber_px (0 when it used none; a failed fit explains none). A first guess's score
        (``_trial``) also counts fitted points without flow, as misses."""
        used = self.in_fit & np.isfinite(vec).all(axis=1)
        return float(np.mean(self.misses(fit, vec)[used] < 3 * self.cfg.huber_px)) if used.any() else 0.0

    def _trial(self, prev: np.ndarray, frame: np.ndarray, p0: np.ndarray,
               warp: bool = False) -> tuple[Fit, np.ndarray, float]:
        """Flow from the first guess p0 (through the frame warped by it: ``warp``) and its fit,
        scored by the share of points it explains."""
        vec = self._flow(prev, frame, p0, warp)
        self.plane.last_forward = float(p0[_FORWARD])
        fit = plausible(fit_motion(self.plane, self._fitted(vec), self.cfg, self.prior), self.fps)
        if not np.isfinite(fit.p).all():
            return fit, vec, -1.0
        return fit, vec, float(np.mean(self.misses(fit, vec)[self.in_fit] < 3 * self.cfg.huber_px))


class MotionStream:
    """The per-pair half of ``estimate_motion``, one frame at a time: ``push`` a frame and get
    the row (``MOTION_COLUMNS``) of the pair it closes, or None for the first frame. Row
    times are (i - 0.5) / fps for the i-th frame pushed; only the previous frame is kept.
    ``pipeline score --live`` feeds it frames as they arrive."""

    def __init__(self, fps: float, k: Intrinsics, mount: Mount, cfg: MotionConfig, flow: Callable | None = None,
                 paper_flow: Callable | None = None):
        self.k, self.cfg, self.fps, self.paper_flow = k, cfg, fps, paper_flow
        self.road = RoadBand.of(k, mount, cfg)
        self.full_pts = grid(k.width, k.height, cfg.grid_step_px)
        self.pair = PairMeasurer(k, mount, cfg, flow, fps) if flow is not None else None
        self.i, self.prev, self.prev_s, self.prev_tex = 0, None, None, np.nan

    def push(self, frame: np.ndarray) -> tuple | None:
        k, road, i = self.k, self.road, self.i
        if frame.shape != (k.height, k.width):
            raise VideoError(f"frame {i} is {frame.shape[1]}x{frame.shape[0]} px, the intrinsics "
                             f"are for {k.width}x{k.height}")
        frame_s = quality.smooth(frame[road.top:road.bottom])
        tex = quality.texture(frame_s[road.band])
        row = None
        if self.prev is not None:
            if self.pair is not None:
                fit, vec = self.pair.measure(self.prev, frame, self.prev_s, frame_s)
                inliers = self.pair.explained(fit, vec)
                # Through a warped frame a static overlay's points get no true flow: left out.
                seen = np.where(self.pair.masked[:, None], np.nan, vec) if self.pair.pair_warped else vec
                corr = (matched_scale_corr(self.pair.plane, road, self.prev_s, frame, fit.p, seen)
                        if self.cfg.matched_corr else quality.match_corr(self.prev_s, frame_s, road.crop_points, seen))
                p, sd, resid, n = fit.p, fit.sd, fit.resid_px, fit.n_used
                if self.pair.photo_forward is not None and self.pair.photo_forward > p[_FORWARD]:
                    p = p.copy()  # the held step never shortens a pair's own
                    p[_FORWARD] = self.pair.photo_forward
            else:
                p, sd = np.full(len(PARAMS), np.nan), np.full(len(PARAMS), np.nan)
                resid, n, inliers, corr = np.nan, 0, np.nan, np.nan
            d = float(np.nanmean(self.paper_flow(self.prev, frame, self.full_pts)[:, 1])) if self.paper_flow else np.nan
            row = ((i - 0.5) / self.fps, d, *p, resid, n, inliers, min(self.prev_tex, tex), corr,
                   p[_PITCH], p[_HEAVE], sd[_PITCH], sd[_HEAVE])
        self.i, self.prev, self.prev_s, self.prev_tex = i + 1, frame, frame_s, tex
        return row


def finish_motion(rows: list[tuple], fps: float, cfg: MotionConfig, clock: FrameClock | None = None,
                  smooth: bool = True) -> pd.DataFrame:
    """The motion table of ``MotionStream`` rows: put on ``clock``'s ticks if given
    (``features.timing.to_clock``), then pitch and heave smoothed (``cfg.smoother``; the raw
    fits stay in pitch_fit and heave_fit)."""
    motion = pd.DataFrame(rows, columns=MOTION_COLUMNS)
    if clock is not None and len(motion):
        motion = to_clock(motion, clock)
    if smooth and cfg.smoother and len(motion) >= 3 and np.isfinite(motion.pitch_fit.to_numpy()).any():
        for name in ("pitch", "heave"):
            rate, rate_sd = smooth_rate(motion[f"{name}_fit"].to_numpy() * fps,
                                        motion[f"{name}_sd"].to_numpy() * fps, fps)
            motion[name], motion[f"{name}_sd"] = rate / fps, rate_sd / fps
    return motion


def estimate_motion(frames: Iterable[np.ndarray], fps: float, k: Intrinsics, mount: Mount,
                    cfg: MotionConfig, flow: Callable | None = None, paper_flow: Callable | None = None,
                    progress: Callable[[int], None] | None = None, clock: FrameClock | None = None) -> pd.DataFrame:
    """Stream frames once and return one row per frame pair (``MOTION_COLUMNS``).

    t (s) is the midpoint (k + 0.5) / fps of the pair. With ``clock`` (frames of uneven
    times, the duplicates already left out), the pairs are put on its ticks first
    (``features.timing.to_clock``) and fps is the clock's. With ``flow``: pitch, yaw, roll
    (rad) and heave, forward, lateral (m) are the pair's rigid-motion increments fitted
    on the road band, pitch and heave smoothed (``cfg.smoother``; the raw fits are
    pitch_fit, heave_fit and the posterior standard deviations pitch_sd, heave_sd);
    resid_px is the fit's robust residual scale (px), n_used the points with flow that
    the fit used (not masked; textured, with the gate on), inlier_frac the share of those
    points the fit explains to 3 huber_px, and
    match_corr the flow's match correlation (``features.quality``). With ``paper_flow``,
    d_paper is the paper's grid-mean vertical flow (px) over the whole frame. Columns
    without their flow are NaN. texture (gray levels/px) is always measured. Only the
    previous frame is kept."""
    stream = MotionStream(fps, k, mount, cfg, flow, paper_flow)
    rows = []
    for frame in frames:
        row = stream.push(frame)
        if row is not None:
            rows.append(row)
            if progress:
                progress(1)
    return finish_motion(rows, fps, cfg, clock, smooth=flow is not None)
