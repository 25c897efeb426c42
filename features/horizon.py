"""Self-calibration: the camera's downward tilt and roll from the first seconds of driving.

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

Roll (about the optical axis, right side down > 0): under forward translation a point's flow
is (p - FOE) Tz / Z, and over a plane the inverse depth 1 / Z is linear in the normalised image
coordinates, a x + b y + c; its zero line is the horizon, at angle -roll, so roll = atan(a / b).
Per pair the plane is fitted (Huber IRLS) to the radial flow of the points below the horizon,
each weighted by its distance from the FOE (the flow's share that depth sets), and the roll is
the median over pairs. The tilt then comes from the FOE turned back by the roll: the car's
forward direction lies at -tan(tilt) on the unrolled camera's y axis, whatever the camera yaw.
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
    road_margin: road points for the roll lie at least this far below the horizon (normalised image
      units, about rad; the first pass takes the FOE's row as the horizon).
    min_road_points: road points needed per pair for its roll.
    max_roll_se_deg: largest standard error (deg) of the median roll for a reliable roll.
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
    road_margin: float = field(default=0.03, metadata={"range": (0.0, 0.5)})
    min_road_points: int = field(default=30, metadata={"range": (4, 100000)})
    max_roll_se_deg: float = field(default=0.5, metadata={"range": (0.01, 20.0)})


@dataclass(frozen=True)
class TiltEstimate:
    """The estimated downward tilt (deg, below the horizon; nan when none), the horizon / FOE
    row (px, in k's frame), the robust spread of the per-pair tilts (deg, 1.4826 MAD), the
    number of pairs used, and whether to trust it (``why`` says why not; empty when reliable).
    The roll likewise (deg, right side down > 0; its spread, pairs, trust and reason apart);
    ``roll_used_deg`` is the roll the tilt was computed with (given, else the estimate if
    reliable, else 0)."""

    tilt_deg: float
    horizon_row_px: float
    spread_deg: float
    n_pairs: int
    reliable: bool
    why: str = ""
    roll_deg: float = math.nan
    roll_spread_deg: float = math.nan
    roll_n_pairs: int = 0
    roll_reliable: bool = False
    roll_why: str = "not estimated"
    roll_used_deg: float = 0.0


def foe(x: np.ndarray, y: np.ndarray, u: np.ndarray, v: np.ndarray, huber: float = 2.0,
        passes: int = 6) -> tuple[float, float]:
    """Focus of expansion (xf, yf) px of flow (u, v) px at points (x, y) px: robust least squares
    on (x - xf) v - (y - yf) u = 0 with unit directions, so each point weighs the same."""
    m = np.hypot(u, v)
    uu, vv = u / m, v / m
    sol, _ = huber_lstsq(np.column_stack([vv, -uu]), x * vv - y * uu, huber, passes)
    return float(sol[0]), float(sol[1])


def huber_lstsq(a: np.ndarray, b: np.ndarray, huber: float, passes: int) -> tuple[np.ndarray, np.ndarray]:
    """(solution, weights) of a x = b by least squares reweighted with Huber weights at
    ``huber`` robust scales (1.4826 MAD of the residuals), ``passes`` times."""
    w = np.ones(len(b))
    sol = np.zeros(a.shape[1])
    for _ in range(passes):
        sol, *_ = np.linalg.lstsq(a * w[:, None], b * w, rcond=None)
        res = np.abs(a @ sol - b)
        w = 1.0 / np.maximum(1.0, res / (huber * (1.4826 * np.median(res) + 1e-12)))
    return sol, w


def inverse_depth_plane(xn: np.ndarray, yn: np.ndarray, u: np.ndarray, v: np.ndarray, foe_n: tuple[float, float],
                        huber: float = 2.0, passes: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """(a, b, c), weights: the plane q = a x + b y + c (per frame) of the inverse depth that
    flow (u, v) (normalised units per frame) at normalised points (x, y) implies about the FOE
    (normalised): Huber IRLS on (p - FOE) . f / |p - FOE| = |p - FOE| q (units of flow)."""
    dx, dy = xn - foe_n[0], yn - foe_n[1]
    r = np.hypot(dx, dy) + 1e-12
    return huber_lstsq(r[:, None] * np.column_stack([xn, yn, np.ones_like(xn)]), (dx * u + dy * v) / r, huber,
                       passes)


def pair_roll(xn: np.ndarray, yn: np.ndarray, u: np.ndarray, v: np.ndarray, foe_n: tuple[float, float],
              cfg: TiltConfig) -> float:
    """The roll (deg) one pair's flow implies (nan if too few road points): the angle of the
    zero line of its inverse-depth plane, fitted to the points ``cfg.road_margin`` below the
    horizon (first the FOE's row, then the fitted line)."""
    below = yn > foe_n[1] + cfg.road_margin
    for _ in range(2):
        if below.sum() < cfg.min_road_points:
            return math.nan
        (a, b, c), _ = inverse_depth_plane(xn[below], yn[below], u[below], v[below], foe_n, cfg.huber,
                                           cfg.irls_passes)
        norm = math.hypot(a, b)
        if not norm > 0:
            return math.nan
        # distance below the zero line (the side where the inverse depth grows; b < 0 reversing)
        below = (a * xn + b * yn + c) * np.sign(b) / norm > cfg.road_margin
    return math.degrees(math.atan2(a * np.sign(b), abs(b)))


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
                  cfg: TiltConfig = TiltConfig(), roll_deg: float | None = None) -> TiltEstimate:
    """The camera's downward tilt and roll (deg) from undistorted uint8 gray ``frames`` at k's
    size, using the first ``cfg.seconds`` s at ``fps`` frames/s. The tilt is computed with
    ``roll_deg`` if given, else with the roll found if it is reliable (else none)."""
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
    xn, yn = (xs - k.cx) / k.fx, (ys - k.cy) / k.fy
    cols, rows, rolls = [], [], []
    for p in range(len(flow)):
        m = band & good[p] & (mag[p] > cfg.min_flow_px)
        if m.sum() < cfg.min_points or np.median(mag[p, m]) < cfg.min_pair_flow_px:
            continue
        xf, yf = foe(xs[m], ys[m], flow[p, m, 0], flow[p, m, 1], cfg.huber, cfg.irls_passes)
        cols.append(xf)
        rows.append(yf)
        rolls.append(pair_roll(xn[m], yn[m], flow[p, m, 0] / k.fx, flow[p, m, 1] / k.fy,
                               ((xf - k.cx) / k.fx, (yf - k.cy) / k.fy), cfg))
    if not rows:
        return _unreliable("no frame pair with enough moving texture (car stopped, or a featureless view)")
    roll, roll_spread, n_roll, roll_why = _median_roll(np.array(rolls), cfg)
    used = roll_deg if roll_deg is not None else (roll if not roll_why else 0.0)
    rows_px, cols_px = np.array(rows), np.array(cols)
    row = float(np.median(rows_px))
    if used == 0:
        tilts = np.degrees(np.arctan((k.cy - rows_px) / k.fy))
        tilt = math.degrees(math.atan((k.cy - row) / k.fy))
    else:  # the FOE in the unrolled camera: y_t = x sin r + y cos r (normalised)
        sr, cr = math.sin(math.radians(used)), math.cos(math.radians(used))
        tilts = np.degrees(np.arctan(-(sr * (cols_px - k.cx) / k.fx + cr * (rows_px - k.cy) / k.fy)))
        tilt = math.degrees(math.atan(-(sr * (float(np.median(cols_px)) - k.cx) / k.fx
                                        + cr * (row - k.cy) / k.fy)))
    spread, why = _doubts(tilts, cfg.min_pairs, cfg.max_se_deg, "usable frame pairs", "tilts")
    return TiltEstimate(tilt, row, spread, len(rows), not why, "; ".join(why), roll, roll_spread, n_roll,
                        not roll_why, roll_why, float(used))


def _median_roll(rolls: np.ndarray, cfg: TiltConfig) -> tuple[float, float, int, str]:
    """(roll deg, its spread deg, pairs, why not reliable) from the per-pair rolls (nan: none)."""
    rolls = rolls[np.isfinite(rolls)]
    if not len(rolls):
        return math.nan, math.nan, 0, "no frame pair with enough road below the horizon"
    spread, why = _doubts(rolls, cfg.min_pairs, cfg.max_roll_se_deg, "frame pairs with road below the horizon",
                          "rolls")
    return float(np.median(rolls)), spread, len(rolls), "; ".join(why)


def _doubts(values: np.ndarray, min_pairs: int, max_se_deg: float, counted: str,
            scattered: str) -> tuple[float, list[str]]:
    """The robust spread (deg, 1.4826 x the median absolute deviation) of per-pair values, and
    why their median is not to be trusted: fewer than ``min_pairs`` of them, or a standard
    error of the median (1.2533 x spread / sqrt(n)) above ``max_se_deg``."""
    spread = float(1.4826 * np.median(np.abs(values - np.median(values))))
    se = 1.2533 * spread / math.sqrt(len(values))
    why = []
    if len(values) < min_pairs:
        why.append(f"only {len(values)} {counted} (< {min_pairs})")
    if se > max_se_deg:
        why.append(f"per-pair {scattered} too scattered (standard error {se:.2f} deg > {max_se_deg})")
    return spread, why
