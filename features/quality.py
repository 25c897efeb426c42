"""Is there usable optical flow? Per frame pair statistics, and the guard that keeps
featureless or incoherent video from being scored with confidence.

Both statistics are taken on the road band the motion fit uses, after a Gaussian blur of
``BLUR_PX`` (sensor noise averages out; the road's texture survives):

- ``texture`` (gray levels/px): the median gradient magnitude of the band, the lower of
  the pair's two frames. 0 for black, constant or blown-out frames: there is nothing for
  the flow to follow.
- ``match_corr`` (-1 to 1): the correlation, across the road grid points, between the
  first frame at each point and the second frame where the flow says the point went. A
  real correspondence gives about 0.9-1 (0.98-1 for a still camera: zero flow is true);
  flow through independent noise, which has texture but nothing to match, about 0.1.
  With ``MotionConfig.matched_corr`` (the default) the second frame is first warped back
  onto the first by the pair's fitted road homography and blurred there
  (``features.road_tracker.matched_scale_corr``), so the blur covers the same road in both:
  point for point a true match fell to 0.28-0.70 at 0.94-1.5 m a frame on textures finer
  than MuJoCo's (bench/bench_renderer.py), at matched scale it stays 0.99.

The rigid fit's own statistics do not separate these cases per pair: on rendered drives
with sigma-8 sensor noise the fit leaves resid_px 0.3-1.5 px (5th-95th percentile) and
16-88 % inliers, on white noise 0.4-2.3 px and 6-84 %. So they are recorded
(``inlier_frac``) but not used to decide.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

#: Gaussian blur (px, sigma) applied before both statistics.
BLUR_PX = 2.0
QUALITY_COLUMNS = ("texture", "match_corr")


def smooth(img: np.ndarray) -> np.ndarray:
    """The frame (or band) as float32 gray levels, blurred by BLUR_PX."""
    return cv2.GaussianBlur(img.astype(np.float32), (0, 0), BLUR_PX)


def texture(band: np.ndarray) -> float:
    """Median gradient magnitude (gray levels/px) of a smoothed band (Sobel / 8)."""
    gx = cv2.Sobel(band, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(band, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy).ravel()
    return float(np.partition(mag, mag.size // 2)[mag.size // 2]) / 8.0  # np.median is 10x slower


def sample_gray(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples (M,) of ``img`` at ``pts`` (M, 2; x, y px), edges replicated."""
    pts = np.asarray(pts, dtype=np.float32)
    width = 1024  # remap's maps are images, under 32767 px a side: M samples as rows of this many
    padded = np.zeros((-(-len(pts) // width) * width, 2), np.float32)
    padded[:len(pts)] = pts
    grid = padded.reshape(-1, width, 2)
    out = cv2.remap(img, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()[:len(pts)]


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two samples; NaN without contrast in either."""
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt(np.dot(a, a) * np.dot(b, b)))
    return float(np.dot(a, b)) / den if den > 1e-6 * a.size else float("nan")


def match_corr(prev: np.ndarray, nxt: np.ndarray, points: np.ndarray, flow: np.ndarray) -> float:
    """Correlation between smoothed ``prev`` at ``points`` (N, 2; x, y px) and smoothed
    ``nxt`` at ``points + flow``. Points with NaN flow are left out; NaN with fewer than 8
    points left or no contrast in either sample."""
    ok = np.isfinite(flow).all(axis=1)
    if ok.sum() < 8:
        return float("nan")
    p = np.asarray(points, dtype=np.float32)[ok]
    return correlation(sample_gray(prev, p), sample_gray(nxt, p + flow[ok].astype(np.float32)))


@dataclass(frozen=True)
class QualityConfig:
    """Least texture (gray levels/px) and match correlation a usable pair has; the least
    share of usable pairs a usable window has; the share of unusable pairs above which
    ``quality_summary`` warns.

    Measured per pair on 8 s rendered drives at 320x240 and 160x120 (80 road grid points),
    dis medium: texture is 0.000 on black, grey and black mp4v frames, at least 0.12 on
    a drive darkened to 10 % and 0.7-5.9 on drives as rendered, blurred, re-encoded, with
    sigma-8 noise or overexposed. match_corr is at least 0.87 on every such drive, a frozen
    frame, a still noisy camera and a 5 m/s drive, and at most 0.49 on white noise, mp4v
    white noise and noise on a blank frame. Fewer grid points widen the noise's spread.
    farneback and lk agree; hs fits white noise so well that 23 % of its pairs reach 0.41
    to 0.77, which the window rule (min_share) still rejects. These were measured point for
    point; at matched scale (``MotionConfig.matched_corr``, the default) tests/test_quality.py
    checks the same cases: true matches, a still camera and noisy mp4v usable, white noise
    incoherent."""

    min_texture: float = field(default=0.05, metadata={"range": (0.0, 10.0)})
    min_match_corr: float = field(default=0.65, metadata={"range": (-1.0, 1.0)})
    min_share: float = field(default=0.8, metadata={"range": (0.0, 1.0)})
    warn_share: float = field(default=0.05, metadata={"range": (0.0, 1.0)})


REASONS = {
    "no_texture": "no texture in the road band: black, blank or overexposed frames, or a covered lens",
    "incoherent": "the flow matches nothing from frame to frame: noise, or frames that change completely",
}


def pair_problems(motion: pd.DataFrame, cfg: QualityConfig = QualityConfig()) -> pd.DataFrame:
    """Per frame pair, one bool column per reason in REASONS (a textureless pair is not
    also called incoherent). A NaN match_corr (no fitted flow, e.g. the paper's method)
    is not judged."""
    missing = [c for c in QUALITY_COLUMNS if c not in motion]
    if missing:
        raise ValueError(f"motion lacks {', '.join(missing)}: it predates the flow-quality "
                         "statistics; compute it again")
    tex = motion.texture.to_numpy(dtype=float)
    corr = motion.match_corr.to_numpy(dtype=float)
    no_texture = ~(tex >= cfg.min_texture)
    # A pair whose tracks were all lost has no match_corr: incoherent, unless the method fits
    # no flow at all (the paper's: no pitch anywhere), whose missing match_corr is not judged.
    fitted = np.isfinite(motion.pitch.to_numpy(dtype=float)).any() if "pitch" in motion else True
    incoherent = (corr < cfg.min_match_corr) | (fitted & ~np.isfinite(corr))
    return pd.DataFrame({"no_texture": no_texture, "incoherent": ~no_texture & incoherent})


def usable_pairs(motion: pd.DataFrame, cfg: QualityConfig = QualityConfig()) -> np.ndarray:
    """Bool per frame pair (row of ``motion``): the pair carries usable optical flow."""
    return ~pair_problems(motion, cfg).any(axis=1).to_numpy()


def mask_unusable(acc: pd.DataFrame, motion: pd.DataFrame, cfg: QualityConfig = QualityConfig()) -> pd.DataFrame:
    """``acc`` (one row per pair of ``motion``) with a ``usable`` column and ``a_z`` blanked
    (NaN) where the pair has no usable flow: training's and scoring's windows are both made
    from this trace, so neither reads numbers the other would not."""
    usable = usable_pairs(motion, cfg)
    return acc.assign(usable=usable, a_z=acc.a_z.where(usable))


def window_usable(t_pairs: np.ndarray, usable: np.ndarray, starts: np.ndarray, length_s: float,
                  min_share: float) -> np.ndarray:
    """Bool per window [start, start + length_s) (s): at least ``min_share`` of the pairs
    whose time ``t_pairs`` (s, increasing) falls inside are usable. Empty windows are not."""
    t = np.asarray(t_pairs, dtype=float)
    u = np.asarray(usable, dtype=bool)
    if t.shape != u.shape:
        raise ValueError(f"t_pairs and usable differ in shape: {t.shape} and {u.shape}")
    starts = np.asarray(starts, dtype=float)
    lo = np.searchsorted(t, starts, side="left")
    hi = np.searchsorted(t, starts + length_s, side="left")
    good = np.concatenate([[0], np.cumsum(u)])
    n = hi - lo
    share = np.divide(good[hi] - good[lo], n, out=np.zeros(len(starts)), where=n > 0)
    return (n > 0) & (share >= min_share)


def quality_summary(motion: pd.DataFrame, usable: np.ndarray, cfg: QualityConfig = QualityConfig()) -> str | None:
    """One warning line if more than ``cfg.warn_share`` of the pairs are unusable, naming
    the reasons by their share of all pairs; None otherwise."""
    usable = np.asarray(usable, dtype=bool)
    if usable.size == 0 or np.mean(~usable) <= cfg.warn_share:
        return None
    problems = pair_problems(motion, cfg)[~usable]
    shares = {k: problems[k].sum() / usable.size for k in REASONS}
    shares = {k: v for k, v in sorted(shares.items(), key=lambda kv: -kv[1]) if v > 0}
    if len(shares) == 1:
        why = REASONS[next(iter(shares))]
    else:
        why = "; ".join(f"{v:.0%}: {REASONS[k]}" for k, v in shares.items()) or "other causes"
    return f"{np.mean(~usable):.0%} of frame pairs carry no usable optical flow ({why})"
