"""Self-calibration: the camera's downward tilt from the first seconds of driving.

Under forward translation every static scene point (road, kerbs, buildings) flows along the
line through the focus of expansion (FOE), which lies on the horizon row
y_h = cy - fy * tan(tilt). Per frame pair, dense DIS flow is sampled on a grid; points are kept
where the image has texture (minimum eigenvalue of the structure tensor) and the flow is
forward-backward consistent, and points that stay still over the stretch (hood, burned-in
text) are dropped. The FOE (xf, yf) then solves (x - xf) v - (y - yf) u = 0 for the unit flow
directions (u, v) by reweighted least squares (Huber weights). The tilt comes from the median
yf over pairs; its standard error from their spread says whether it can be trusted.

Pitch and yaw add a near-uniform flow per pair that moves its FOE; they oscillate about zero,
so the median over a few hundred pairs cancels them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from features.motion import Intrinsics


@dataclass(frozen=True)
class TiltConfig:
    """Knobs of ``estimate_tilt``.

    seconds: length of the stretch used, from the first frame (s).
    grid_step_px: spacing of the flow samples (px).
    top_frac: rows above this fraction of the height are ignored (sky, far, rotation-dominated).
    min_flow_px: a point's flow must exceed this (px per frame pair).
    min_pair_flow_px: a pair is used only when its points' median flow exceeds this (px; slow or stopped car).
    min_texture: minimum eigenvalue of the 5x5 structure tensor (OpenCV's cornerMinEigenVal units).
    fb_max_px: forward-backward error allowed (px), scaled up by |flow| / 3 for long flows.
    still_px, still_share: a point is static when its flow is below still_px in more than still_share
      of the pairs where it is measurable.
    min_points: points needed per pair.
    huber: Huber threshold in robust scale units; irls_passes: reweighting passes.
    min_pairs: pairs needed for a reliable estimate.
    max_se_deg: largest standard error (deg) of the median tilt for a reliable estimate.
    max_pairs: at most this many pairs are used, evenly spaced (bounds the cost at high fps).
    """

    seconds: float = field(default=8.0, metadata={"range": (1.0, 120.0)})
    grid_step_px: int = field(default=8, metadata={"range": (2, 64)})
    top_frac: float = field(default=0.3, metadata={"range": (0.0, 0.9)})
    min_flow_px: float = field(default=0.3, metadata={"range": (0.0, 10.0)})
    min_pair_flow_px: float = field(default=0.5, metadata={"range": (0.0, 20.0)})
    min_texture: float = field(default=2e-5, metadata={"range": (0.0, 1.0)})
    fb_max_px: float = field(default=0.3, metadata={"range": (0.01, 10.0)})
    still_px: float = field(default=0.2, metadata={"range": (0.0, 5.0)})
    still_share: float = field(default=0.3, metadata={"range": (0.0, 1.0)})
    min_points: int = field(default=15, metadata={"range": (3, 10000)})
    huber: float = field(default=2.0, metadata={"range": (0.5, 10.0)})
    irls_passes: int = field(default=6, metadata={"range": (1, 30)})
    min_pairs: int = field(default=30, metadata={"range": (1, 10000)})
    max_se_deg: float = field(default=0.7, metadata={"range": (0.01, 20.0)})
    max_pairs: int = field(default=120, metadata={"range": (2, 100000)})


@dataclass(frozen=True)
class TiltEstimate:
    """The estimated downward tilt (deg, below the horizon; nan when none), the horizon / FOE
    row (px, in k's frame), the robust spread of the per-pair tilts (deg, 1.4826 MAD), the
    number of pairs used, and whether to trust it (``why`` says why not; empty when reliable)."""

    tilt_deg: float
    horizon_row_px: float
    spread_deg: float
    n_pairs: int
    reliable: bool
    why: str = ""


def foe(x: np.ndarray, y: np.ndarray, u: np.ndarray, v: np.ndarray, huber: float = 2.0,
        passes: int = 6) -> tuple[float, float]:
    """Focus of expansion (xf, yf) px of flow (u, v) px at points (x, y) px: robust least squares
    on (x - xf) v - (y - yf) u = 0 with unit directions, so each point weighs the same."""
    m = np.hypot(u, v)
    uu, vv = u / m, v / m
    a = np.column_stack([vv, -uu])
    b = x * vv - y * uu
    w = np.ones(len(b))
    sol = np.zeros(2)
    for _ in range(passes):
        sol, *_ = np.linalg.lstsq(a * w[:, None], b * w, rcond=None)
        res = np.abs(a @ sol - b)
        s = 1.4826 * np.median(res) + 1e-9
        w = 1.0 / np.maximum(1.0, res / (huber * s))
    return float(sol[0]), float(sol[1])


def _pair_samples(frames: list[np.ndarray], step: int, stride: int):
    """Per used pair: flow (N, 2) px, forward-backward error (N,) px and texture (N,) at grid points."""
    h, w = frames[0].shape
    ys, xs = np.mgrid[step // 2:h:step, step // 2:w:step]
    gx, gy = xs.astype(np.float32), ys.astype(np.float32)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flows, fbs, texs = [], [], []
    for i in range(0, len(frames) - 1, stride):
        a, b = frames[i], frames[i + 1]
        fwd = dis.calc(a, b, None)
        bwd = dis.calc(b, a, None)
        p = fwd[ys, xs]
        back = cv2.remap(bwd, gx + p[..., 0], gy + p[..., 1], cv2.INTER_LINEAR)
        flows.append(p.reshape(-1, 2))
        fbs.append(np.hypot(*(p + back).reshape(-1, 2).T))
        texs.append(cv2.cornerMinEigenVal(a, 5)[ys, xs].ravel())
    # px coordinates of the samples: the centre of px i is at i + 0.5 (as in Intrinsics)
    return xs.ravel() + 0.5, ys.ravel() + 0.5, np.array(flows), np.array(fbs), np.array(texs)


def _unreliable(why: str, n: int = 0, tilt: float = math.nan, row: float = math.nan,
                spread: float = math.nan) -> TiltEstimate:
    return TiltEstimate(tilt, row, spread, n, False, why)


def estimate_tilt(frames: Iterable[np.ndarray], k: Intrinsics, fps: float,
                  cfg: TiltConfig = TiltConfig()) -> TiltEstimate:
    """The camera's downward tilt (deg) from undistorted uint8 gray ``frames`` at k's size,
    using the first ``cfg.seconds`` s at ``fps`` frames/s."""
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be a positive number, not {fps}")
    n = max(2, int(round(cfg.seconds * fps)) + 1)
    used = []
    for f in itertools.islice(frames, n):
        if f.shape != (k.height, k.width):
            raise ValueError(f"frame of {f.shape[1]}x{f.shape[0]} px does not match the intrinsics' "
                             f"{k.width}x{k.height} px")
        used.append(np.ascontiguousarray(f, dtype=np.uint8))
    if len(used) < 3:
        return _unreliable(f"only {len(used)} frames")
    stride = max(1, math.ceil((len(used) - 1) / cfg.max_pairs))
    xs, ys, flow, fb, tex = _pair_samples(used, cfg.grid_step_px, stride)
    mag = np.hypot(flow[..., 0], flow[..., 1])
    good = (tex > cfg.min_texture) & (fb < cfg.fb_max_px * np.maximum(1.0, mag / 3.0))
    static = (good & (mag < cfg.still_px)).sum(0) > cfg.still_share * np.maximum(good.sum(0), 1)
    band = (ys > cfg.top_frac * k.height) & ~static
    rows = []
    for p in range(len(flow)):
        m = band & good[p] & (mag[p] > cfg.min_flow_px)
        if m.sum() < cfg.min_points or np.median(mag[p, m]) < cfg.min_pair_flow_px:
            continue
        rows.append(foe(xs[m], ys[m], flow[p, m, 0], flow[p, m, 1], cfg.huber, cfg.irls_passes)[1])
    if not rows:
        return _unreliable("no frame pair with enough moving texture (car stopped, or a featureless view)")
    rows_px = np.array(rows)
    row = float(np.median(rows_px))
    tilts = np.degrees(np.arctan((k.cy - rows_px) / k.fy))
    tilt = math.degrees(math.atan((k.cy - row) / k.fy))
    spread = float(1.4826 * np.median(np.abs(tilts - np.median(tilts))))
    se = 1.2533 * spread / math.sqrt(len(rows))
    why = []
    if len(rows) < cfg.min_pairs:
        why.append(f"only {len(rows)} usable frame pairs (< {cfg.min_pairs})")
    if se > cfg.max_se_deg:
        why.append(f"per-pair tilts too scattered (standard error {se:.2f} deg > {cfg.max_se_deg})")
    return TiltEstimate(tilt, row, spread, len(rows), not why, "; ".join(why))
