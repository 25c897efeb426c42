"""The camera's rotation from the scene above the horizon, as extra rows of the road fit.

Over the road band, a pitch moves every point by about the same amount and a heave by an
amount that grows towards the bottom of the image: the two are nearly collinear there, so
flow noise trades between them (the road fit needs a prior on the heave,
``MotionConfig.heave_prior_mps``). Buildings, trees and the far road above the horizon pin
the rotation on their own. Their depth is unknown, but under a translation t a static point
p moves straight away from the focus of expansion (FOE, the image of t) by an amount set by
its depth; its flow's component perpendicular to that line is the rotation's alone:

    n . flow = n . J_rot(p) (pitch, yaw, roll),    n a unit vector perpendicular to p - FOE.

The FOE is the image of the pair's fitted translation (forward, lateral, heave), or of the
car's forward axis where the fit reads a step too short to trust (FOE_STEP_M). An error in
it leaks into a point's perpendicular component in proportion to that point's radial flow
(its inverse depth times the forward step), so a near point counts for less (FOE_SD_PX).
The sky has no texture and is left out by the texture gate; traffic, overlays and swaying
scenery are outliers the robust fit weighs down.

``FarField`` holds the grid points of the band and their rotation Jacobian;
``FarField.measure`` runs the flow at its textured points (``far_flow``: the road band's
method, or pyramidal Lucas-Kanade; ``MotionConfig.far_flow``), and ``FarField.rows`` turns one pair's
flow there into the rows ``features.motion.fit_motion`` adds to the road's
(``MotionConfig.far_field``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from features.flow import LucasKanade
from features.motion import (
    FAR_FLOW_METHODS,
    PARAMS,
    Intrinsics,
    MotionConfig,
    Mount,
    body_rotation,
    camera_from_world,
    grid,
    road_rows,
)

#: The far band: from this many fy (px per rad) above the horizon down to FAR_GAP_FY above it
#: (0.45 fy is 24 degrees; 0.25 read the same pitch on 8 drives).
FAR_SPAN_FY = 0.45
FAR_GAP_FY = 0.02
#: px: how far the FOE may be off (the body's pitch angle moves it, the fitted heave is noisy).
FOE_SD_PX = 3.0
#: px: points nearer the FOE than this are left out (their perpendicular is undefined).
FOE_CLEAR_PX = 10.0
#: m per pair: a fitted step shorter than this does not set the FOE; the car's forward axis does.
FOE_STEP_M = 0.02
#: Least rows of the far band's crop: DIS needs a few pyramid levels.
MIN_CROP_ROWS = 32
#: Least texture (gray levels/px, ``point_texture`` on the smoothed band) of a far point: well
#: above codec noise on the sky, which has nothing to match.
FAR_MIN_TEXTURE = 0.5
#: Least far points with texture for the rows to be used at all.
FAR_MIN_POINTS = 20
#: ``MotionConfig.far_flow`` (FAR_FLOW_METHODS): "lk" tracks the textured points alone
#: (pyramidal Lucas-Kanade, a FAR_LK_WINDOW_PX window, FAR_LK_LEVELS levels above the frame);
#: "road" runs the road band's own method (an instance of its own) over the whole band. The
#: far points move almost as a pure rotation moves them, which a patch tracker follows well: on
#: bench_fidelity's 102 held-out drives "lk" read a_z and the pitch rate as well as DIS did
#: (r 0.792 and 0.976 against 0.788 and 0.974) with a lower noise floor (still road, lossy
#: video: 0.127 against 0.173 m/s^2), the whole estimator in about 0.8x DIS's time at 320x240
#: and 640x480 (bench_stage_speed: 0.77 and 0.81, 0.69-0.93 over repetitions).
FAR_LK_WINDOW_PX = 15
FAR_LK_LEVELS = 3
_ROT = [PARAMS.index(n) for n in ("pitch", "yaw", "roll")]


def far_flow(cfg: MotionConfig, road_flow):
    """The far band's flow method by ``cfg.far_flow`` (FAR_FLOW_METHODS). "road" gives the road
    band's method an instance of its own: one OpenCV DIS object fed crops of two sizes, one of
    them with a first guess, crashed (segmentation fault)."""
    if cfg.far_flow == "lk":
        return LucasKanade(winsize=FAR_LK_WINDOW_PX, levels=FAR_LK_LEVELS)
    if cfg.far_flow != "road":
        raise ValueError(f"far_flow: {cfg.far_flow!r} is none of {', '.join(FAR_FLOW_METHODS)}")
    return dataclasses.replace(road_flow) if dataclasses.is_dataclass(road_flow) else road_flow


@dataclass(frozen=True)
class FarRows:
    """Rows for ``fit_motion``: ``a`` (M, 6) px per unit of PARAMS (0 for the translations),
    the measured ``z`` (M,) px, and each row's ``weight`` in (0, 1] before the robust one: a
    near point's share of the FOE's error (``FOE_SD_PX``) against ``MotionConfig.huber_px``."""

    a: np.ndarray
    z: np.ndarray
    weight: np.ndarray


class FarField:
    """Grid points above the horizon (``points``; px, frame and crop coordinates alike: the
    flow runs on rows 0..``bottom``) and their rotation flow per radian
    (``jacobian``: (2N, 3) for pitch, yaw, roll, u stacked over v: RoadPlane's conventions,
    for points at infinity)."""

    def __init__(self, k: Intrinsics, mount: Mount, cfg: MotionConfig):
        self.k, self.mount, self.cfg = k, mount, cfg
        self.r_cw = camera_from_world(mount)
        # the horizon's row (s = 0; for a rolled camera its lowest across the width)
        horizon = road_rows(k, mount, dataclasses.replace(cfg, s_min=0.0))[0]
        bottom = horizon - FAR_GAP_FY * k.fy
        top = max(0.0, bottom - FAR_SPAN_FY * k.fy)
        self.points = grid(k.width, k.height, cfg.grid_step_px, top, bottom) \
            if bottom + cfg.margin_px >= MIN_CROP_ROWS else np.zeros((0, 2), np.float32)
        # the flow runs on rows 0..bottom: from the frame's top (as bench_fidelity measured it) to
        # a margin below the band, so the points need no crop coordinates
        self.bottom = int(min(k.height, math.ceil(bottom) + cfg.margin_px)) if len(self.points) else 0
        self.jacobian = self._rotation_jacobian()

    def _rotation_flow(self, rot: np.ndarray) -> np.ndarray:
        k, pts = self.k, self.points.astype(float)
        rays_c = np.column_stack([(pts[:, 0] - k.cx) / k.fx, (pts[:, 1] - k.cy) / k.fy, np.ones(len(pts))])
        pc = (rays_c @ self.r_cw) @ (self.r_cw @ rot.T).T
        return np.concatenate([k.fx * pc[:, 0] / pc[:, 2] + k.cx - pts[:, 0],
                               k.fy * pc[:, 1] / pc[:, 2] + k.cy - pts[:, 1]])

    def _rotation_jacobian(self, step: float = 1e-5) -> np.ndarray:
        if not len(self.points):
            return np.zeros((0, 3))
        base = self._rotation_flow(np.eye(3))
        return np.column_stack([(self._rotation_flow(body_rotation(*(np.eye(3)[i] * step))) - base) / step
                                for i in range(3)])

    def foe(self, p: np.ndarray) -> np.ndarray | None:
        """The image (px) of the line of the translation of ``p`` (PARAMS; forwards or
        backwards, the same point), or of the car's forward axis where the step is shorter
        than FOE_STEP_M: a fit that reads the car as still may be wrong (codec-frozen road),
        and a still car's flow has no radial part to lose. None if the line is parallel to
        the image plane."""
        t_w = np.array([p[PARAMS.index("forward")], p[PARAMS.index("lateral")], p[PARAMS.index("heave")]])
        if np.linalg.norm(t_w) < FOE_STEP_M:
            t_w = np.array([1.0, 0.0, 0.0])
        c = self.r_cw @ t_w
        if abs(c[2]) < 1e-9:
            return None
        return np.array([self.k.fx * c[0] / c[2] + self.k.cx, self.k.fy * c[1] / c[2] + self.k.cy])

    def measure(self, flow, prev: np.ndarray, frame: np.ndarray, texture: np.ndarray) -> np.ndarray:
        """(N, 2) flow (px) by ``flow`` (``far_flow``) from ``prev`` to ``frame`` (whole gray
        frames) at the points whose ``texture`` (``point_texture`` on the smoothed band) is at
        least FAR_MIN_TEXTURE; NaN at the others, and everywhere where fewer than
        FAR_MIN_POINTS have it."""
        out = np.full((len(self.points), 2), np.nan)
        sel = np.asarray(texture) >= FAR_MIN_TEXTURE
        if sel.sum() >= FAR_MIN_POINTS:
            b = self.bottom
            out[sel] = flow(prev[:b], frame[:b], self.points[sel])
        return out

    def rows(self, flow: np.ndarray, texture: np.ndarray, p: np.ndarray) -> FarRows | None:
        """The rows of one pair: ``flow`` (N, 2; px) at ``points``, their ``texture``, and the
        pair's road fit ``p`` (PARAMS): the FOE, and the rotation the rows are linearised
        about (exact there). None where too few points have texture and flow."""
        n = len(self.points)
        foe = self.foe(p) if n and np.isfinite(p).all() else None
        if foe is None:
            return None
        ok = np.isfinite(flow).all(axis=1) & (np.asarray(texture) >= FAR_MIN_TEXTURE)
        rot0 = np.asarray(p, float)[_ROT]
        # the rotation flow at rot0 beyond its linear part, so a p near rot0 is read exactly
        exact = self._rotation_flow(body_rotation(*rot0)) - self.jacobian @ rot0
        d = self.points - foe
        dist = np.hypot(d[:, 0], d[:, 1])
        ok &= dist > FOE_CLEAR_PX
        d, dist = d[ok], dist[ok]
        fl = flow[ok] - np.column_stack([exact[:n][ok], exact[n:][ok]])
        nrm = np.column_stack([-d[:, 1], d[:, 0]]) / dist[:, None]
        ju, jv = self.jacobian[:n][ok], self.jacobian[n:][ok]
        z = np.einsum("ij,ij->i", nrm, fl)
        a3 = nrm[:, :1] * ju + nrm[:, 1:] * jv
        if len(z) < FAR_MIN_POINTS:
            return None
        # the flow along the line, without the rotation's: inverse depth x the step
        rot_flow = np.column_stack([ju @ rot0, jv @ rot0])
        radial = np.abs(np.einsum("ij,ij->i", d, fl - rot_flow)) / dist**2
        a = np.zeros((len(z), len(PARAMS)))
        a[:, _ROT] = a3
        return FarRows(a, z, 1.0 / (1.0 + (radial * FOE_SD_PX / self.cfg.huber_px) ** 2))
