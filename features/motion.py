"""From optical flow to camera motion and vertical acceleration.

Two motion models:

- ``paper``: Algorithm 1 of the paper as written. D_k is the mean vertical flow (px) over
  a regular grid on the whole frame between frames k and k+1; v = diff(D)/dt and
  a = diff(v)/dt, in px/s^2. (D_k is already a displacement per frame, i.e. a velocity, so
  this "acceleration" is a third derivative of image position.)
- ``ours``: a rigid-motion fit per frame pair. Road points below the horizon are on a
  plane at the camera height h, so their depth follows from their image row; their flow
  (both components) is the sum of

    pitch, yaw, roll (rad): rotation flow, the same at every depth;
    heave dh (m):           translation flow, proportional to 1/depth;
    forward dX (m):         translation flow that grows towards the bottom of the image,

  solved by robust (Huber) Gauss-Newton on the exact projection of the plane (a
  linearised model misreads a 0.4 m forward step at 4 m as 3 mm of heave), with rows from
  the scene above the horizon that fix the rotation alone (``features.far_field``). The
  streaming, prediction and smoothing around the fit are in ``features.road_tracker``.
  Pitch rate and heave velocity are then differentiated in the frequency domain within a band, giving the camera mount's
  vertical acceleration in m/s^2 and the pitch rate in rad/s.

Image coordinates are x right, y down (px) about the principal point; the camera is tilted
down by ``tilt_deg``, then turned about its own optical axis by ``roll_deg`` (right side down > 0).
Angles are right-handed about the car's axes: pitch > 0 is nose down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from features.signal import band_derivative, nyquist_cap
from features.wheelbase import front_heave

if TYPE_CHECKING:
    from features.far_field import FarRows

#: Bump when the motion model changes, so cached motion from an older model is redone.
MOTION_MODEL_VERSION = "15"
MOTION_COLUMNS = ["t", "d_paper", "pitch", "yaw", "roll", "heave", "forward", "lateral", "resid_px",
                  "n_used", "inlier_frac", "texture", "match_corr", "pitch_fit", "heave_fit", "pitch_sd", "heave_sd"]


#: Motion columns in metres: the road-plane fit measures translation in units of the camera
#: height (the flow depends on t / h only), so these scale with the height assumed.
TRANSLATION_COLUMNS = ("heave", "forward", "lateral", "heave_fit", "heave_sd")


def scale_translation(motion: pd.DataFrame, factor: float) -> pd.DataFrame:
    """The motion of a camera ``factor`` times as high as the one assumed (same video)."""
    out = motion.copy()
    for c in TRANSLATION_COLUMNS:
        out[c] = out[c] * factor
    return out


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in px for frames of width x height px, and the lens's radial
    distortion (OpenCV's k1, k2 at this focal length; 0 for a pinhole)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    k1: float = 0.0
    k2: float = 0.0

    @classmethod
    def from_fov(cls, width: int, height: int, fovy_deg: float) -> Intrinsics:
        """Square pixels about the image centre from a vertical field of view (deg)."""
        fy = (height / 2) / math.tan(math.radians(fovy_deg) / 2)
        return cls(fx=fy, fy=fy, cx=width / 2, cy=height / 2, width=width, height=height)

    def scaled(self, s: float) -> Intrinsics:
        return Intrinsics(self.fx * s, self.fy * s, self.cx * s, self.cy * s,
                          int(round(self.width * s)), int(round(self.height * s)), self.k1, self.k2)


@dataclass(frozen=True)
class Mount:
    """Where the camera sits: height above the road (m), downward tilt (deg), how far
    ahead of the pitch centre it is (m; used by the pitch-only acceleration term), and its
    roll about its own optical axis after the tilt (deg; right side down > 0, so the picture
    turns anticlockwise: sim.variety's convention)."""

    height_m: float = 1.5
    tilt_deg: float = 8.0
    lever_m: float = 2.4
    roll_deg: float = 0.0


#: ``MotionConfig.far_flow``'s choices (features.far_field.far_flow).
FAR_FLOW_METHODS = ("lk", "road")


@dataclass(frozen=True)
class MotionConfig:
    """Grid spacing (px); the road band used by the fit, as the range of s = h / depth
    (0 at the horizon; 0.35 is about 3 h ahead); Huber threshold (px); IRLS passes; and
    the rows (px) kept above and below the band when the flow is computed on a crop."""

    grid_step_px: int = field(default=8, metadata={"range": (2, 64)})
    s_min: float = field(default=0.06, metadata={"range": (0.0, 1.0)})
    s_max: float = field(default=0.35, metadata={"range": (0.05, 2.0)})
    huber_px: float = field(default=0.3, metadata={"range": (0.01, 10.0)})
    irls_passes: int = field(default=5, metadata={"range": (1, 20)})
    margin_px: int = field(default=16, metadata={"range": (0, 256)})
    # Working resolution: taller videos are shrunk to this many rows (px) before the flow, so
    # 720p and 1080p cost about what 360p does.
    max_height_px: int = field(default=360, metadata={"range": (48, 4320)})
    # Ego-motion prediction: each pair's flow starts from the road-plane motion the last pair
    # implied (forward, lateral, yaw) as a first guess; speeds are searched when lost.
    predict: bool = True
    # Grid points that stay still while the road moves (hood, burned-in text), or whose
    # residual stays large (a car ahead), are left out of the fit (features.road_tracker).
    mask_persistent: bool = True
    # Rauch-Tung-Striebel smoothing of the pitch and heave rates, each pair weighted by its
    # fit's own uncertainty (see features.smoother).
    smoother: bool = True
    # The scene above the horizon (buildings, trees, the far road) joins each pair's fit: the
    # component of its flow perpendicular to the line from the focus of expansion is the
    # rotation's alone, whatever the depth, so it pins the pitch that the road band confuses
    # with the heave (features.far_field; bench_fidelity measures it against "no far field").
    far_field: bool = True
    # The far field's flow (features.far_field.FAR_FLOW_METHODS): "lk" tracks its textured
    # points (pyramidal Lucas-Kanade): a lower noise floor at less cost than "road", which runs
    # the road band's method over the whole band (bench_fidelity; models trained before "lk"
    # became the default ran "road").
    far_flow: str = field(default="lk", metadata={"choices": FAR_FLOW_METHODS})
    # A Gaussian prior (sd, m/s; 0 = none) in each pair's fit on the body's heave rate at the
    # pitch centre: the camera's heave plus lever x pitch rate. Over the road band, heave flow
    # (~ s) and pitch flow (uniform) are nearly collinear, so flow noise trades between them:
    # without it, the pitch rate's error followed the fitted heave at r 0.73-0.95 on the
    # worst held-out drives. The simulator's bodies heave at 0.02-0.27 m/s (sd) there; the
    # camera's own heave, lever x pitch included, is left free. The price: a real body heave
    # is read low by a share that grows with the fit's residual scale, at which the prior is
    # weighed (at 30 fps about 20 % at the 0.3 px floor, about 80 % at 1 px), and the pitch
    # beside it low in proportion; bench_fidelity measures the net (pitch rate r against the
    # gyro 0.66 -> 0.86 on held-out drives). The first reweighting pass weighs the prior at
    # the start point's residual, so it needs irls_passes >= 3 to settle. The prior is
    # per tick of the clock and in units of the assumed camera height: a pair bridging
    # dropped frames (up to 3 ticks: 3x the step) or a height rescaled from GPS sees it too tight.
    heave_prior_mps: float = field(default=0.1, metadata={"range": (0.0, 10.0)})
    # Least texture (gray levels/px; 0 = off) a grid point needs for its flow to enter the fit:
    # the weaker direction's gradient on the smoothed band (features.road_tracker.point_texture).
    # On flat, dark or codec-smoothed road the flow has nothing to match and returns its first
    # guess, the predicted motion, whose pitch and heave are 0: such points pull the fit's pitch
    # and heave towards 0 (bench_fidelity measures it against the variant "no texture gate").
    # 0.1 was chosen on the demo run's train drives; the bundled model is trained with it.
    min_point_texture: float = field(default=0.1, metadata={"range": (0.0, 100.0)})
    # Every this many s (0 = never; and on the first pair) the forward step is checked against
    # the frames themselves (features.road_tracker.PhotoCheck): on flat or codec-smoothed road
    # the flow stays near still whatever it starts from, and the fit reads a fraction of the
    # speed while its pitch and heave hold (bench/bench_codec_freeze.py). Where a scan of the
    # forward step (the fit's pitch and heave kept) finds a step over 20 % longer that
    # correlates the road's pixels of the two frames better than the fit's own, that step is
    # the pairs' ``forward`` (the speed) until the next check, unless a pair's own is longer;
    # pitch, heave and the fit's statistics stay the flow's (the next pair's first guess too,
    # unless ``photo_guides``).
    photo_check_s: float = field(default=0.5, metadata={"range": (0.0, 60.0)})
    # The step PhotoCheck holds is also the next pairs' first guess (with ``predict``) while it
    # is over 20 % longer than the fit's own and the check correlated the frames at least 0.2
    # there (features.road_tracker.PHOTO_GUIDE_MIN_CORR). On a periodic road the flow can match
    # a neighbouring block or read the road as still; the fit explains its points as well as
    # the true motion, so from its own first guess it stays locked pair after pair while the
    # check reads the true step (bench/bench_raytraced_fidelity.py, pavers).
    photo_guides: bool = True
    # After the fit (and its far-field refit), its pitch, roll and heave are fitted again with
    # each road point's flow in its own axes: across the edge of the first frame around it (the
    # strongest gradient's direction), and along the edge, weighed by the smaller over the larger
    # eigenvalue of the gradient's outer product (features.road_tracker.point_apertures);
    # forward, lateral and yaw are held. A patch on an edge fixes the flow across it only; along
    # it DIS returns what its search drifted to, often a standstill (a paver joint running along
    # the road). Off: on ray-traced pavers and asphalt it lifts a_z r by 0.027 and 0.010 (paired,
    # 24 drives each), but on MuJoCo's held-out drives the gain is within noise, a dusk drive's
    # noise floor triples, and the motion stage takes about a sixth longer
    # (bench/bench_raytraced_fidelity.py, bench/bench_fidelity.py: "flow along an edge weighed down").
    aperture_weights: bool = False
    # Where the predicted step grows the nearest road point's image by more than this share
    # (0 = never), the flow also runs on the second frame warped by the predicted motion, and
    # the trial that explains more points wins (features.road_tracker): the flow's patches
    # match by translation, and at high speed or a low frame rate the near road zooms between
    # frames. 0.1 is about 0.43 m per frame on a camera 1.5 m high: 13 m/s at 30 fps.
    warp_zoom: float = field(default=0.1, metadata={"range": (0.0, 10.0)})
    # The flow-quality statistic (match_corr, features.quality) at matched scale: the second
    # frame warped back onto the first by the pair's fitted road homography before both are
    # blurred and sampled (features.road_tracker.matched_scale_corr). Point for point, the
    # near road's image grows between frames at speed and a true match reads low on real-world
    # textures (0.28-0.70 at 0.94-1.5 m a frame, bench/bench_renderer.py), so the gate marks
    # good pairs unusable; at matched scale it reads 0.99 there and about 0 on noise.
    matched_corr: bool = True


#: MotionConfig fields added after model cards and features files were first written, each with
#: the value that computes what the estimator did before it existed: a card or a features file's
#: metadata without the field was made at it.
MOTION_FIELDS_ADDED = {"heave_prior_mps": 0.0, "min_point_texture": 0.0, "photo_check_s": 0.0, "warp_zoom": 0.0,
                       "far_field": False, "far_flow": "road", "matched_corr": False,
                       "photo_guides": False, "aperture_weights": False}
#: Those of MOTION_FIELDS_ADDED added since MOTION_MODEL_VERSION last changed: a motion identity
#: leaves each out while it holds its old value, so a setting added switched off keeps every
#: cached motion file valid. Empty it when the version changes (each then always counts).
MOTION_FIELDS_UNHASHED: tuple[str, ...] = ("far_field", "far_flow", "matched_corr", "photo_guides", "aperture_weights")
#: Settings read only while a switch is on (setting -> that switch): a motion identity leaves
#: each out while its switch is off, since the motion is the same whatever its value.
MOTION_FIELDS_NEEDS = {"far_flow": "far_field", "photo_guides": "photo_check_s"}


def grid(width: int, height: int, step: int, y_from: float = 0.0, y_to: float | None = None) -> np.ndarray:
    """(N, 2) grid of (x, y) px with spacing ``step``, half a step in from the borders."""
    y_to = height if y_to is None else y_to
    xs = np.arange(step / 2, width, step)
    ys = np.arange(step / 2, height, step)
    ys = ys[(ys >= y_from) & (ys < y_to)]
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float32)


def road_rows(k: Intrinsics, mount: Mount, cfg: MotionConfig) -> tuple[float, float]:
    """Image rows (px) bounding the road band s_min <= s <= s_max. A rolled camera sees
    s vary along a row: the band's top moves down until s >= s_min across the whole width
    (no point nears the horizon), its bottom stays (moving it too puts a hood in the band:
    on bench_tilt's large-roll drives that raised the fit residual)."""
    b = math.radians(mount.tilt_deg)
    # s = u cos b + sin b with u = (y - cy) / fy
    def row(s):
        return k.cy + k.fy * (s - math.sin(b)) / math.cos(b)
    if mount.roll_deg == 0:
        return max(0.0, row(cfg.s_min)), min(float(k.height), row(cfg.s_max))
    # rolled: u = x sin r + y cos r (x, y normalised), so a row's u spans +-|sin r| x_edge
    r = math.radians(mount.roll_deg)
    x_edge = max(k.cx, k.width - k.cx) / k.fx
    top = k.cy + k.fy * ((cfg.s_min - math.sin(b)) / math.cos(b) + abs(math.sin(r)) * x_edge) / math.cos(r)
    return max(0.0, top), min(float(k.height), row(cfg.s_max))


def _rot(axis: int, a: float) -> np.ndarray:
    """Right-handed rotation by ``a`` rad about axis 0 (x), 1 (y) or 2 (z)."""
    c, s = math.cos(a), math.sin(a)
    if axis == 0:
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == 1:
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: World (car) axes x forward, y left, z up, to camera axes x right, y down, z forward.
_WORLD_TO_LEVEL_CAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
PARAMS = ("pitch", "yaw", "roll", "heave", "forward", "lateral")
#: Finite-difference steps for the Jacobian: rad for rotations, m for translations.
_STEPS = np.array([1e-5, 1e-5, 1e-5, 1e-4, 1e-3, 1e-4])


def camera_from_world(mount: Mount) -> np.ndarray:
    """(3, 3) rotation from the car's axes (x forward, y left, z up) to the mounted camera's
    (x right, y down, z forward): tilted down by tilt_deg, then rolled about its optical axis."""
    r_cw = _rot(0, -math.radians(mount.tilt_deg)).T @ _WORLD_TO_LEVEL_CAMERA
    if mount.roll_deg != 0:  # then about the tilted optical axis: the camera's x turns towards its y
        r_cw = _rot(2, -math.radians(mount.roll_deg)) @ r_cw
    return r_cw


def body_rotation(pitch: float, yaw: float, roll: float) -> np.ndarray:
    """(3, 3) rotation of the car by pitch (nose down > 0), yaw (left > 0), roll (right side
    down > 0), rad."""
    return _rot(2, yaw) @ _rot(1, pitch) @ _rot(0, roll)


class RoadPlane:
    """Grid points on the road band, back-projected onto the road plane, and the exact
    image motion a finite rigid motion of the camera gives them."""

    def __init__(self, points: np.ndarray, k: Intrinsics, mount: Mount):
        self.points, self.k, self.mount = np.asarray(points, dtype=float), k, mount
        self.r_cw = camera_from_world(mount)
        rays_c = np.column_stack([(self.points[:, 0] - k.cx) / k.fx, (self.points[:, 1] - k.cy) / k.fy,
                                  np.ones(len(self.points))])
        rays_w = rays_c @ self.r_cw  # rows: R_cw^T r
        depth = mount.height_m / -rays_w[:, 2]
        self.ground = np.array([0.0, 0.0, mount.height_m]) + rays_w * depth[:, None]
        self._jac: np.ndarray | None = None
        self._jac_forward = 0.0
        self.last_forward = 0.0  # m, the latest fit's forward step: the next fit starts there

    def flow(self, p: np.ndarray) -> np.ndarray:
        """(vx; vy) in px, stacked to length 2N, for parameters p = PARAMS: the car pitches
        (nose down > 0), yaws (left > 0) and rolls (right side down > 0) by p[0:3] rad and the
        camera moves up, forward and left by p[3:6] m."""
        pitch, yaw, roll, heave, forward, lateral = p
        body = body_rotation(pitch, yaw, roll)
        r = self.r_cw @ body.T
        centre = np.array([forward, lateral, self.mount.height_m + heave])
        pc = (self.ground - centre) @ r.T
        k = self.k
        u = k.fx * pc[:, 0] / pc[:, 2] + k.cx - self.points[:, 0]
        v = k.fy * pc[:, 1] / pc[:, 2] + k.cy - self.points[:, 1]
        return np.concatenate([u, v])

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        base = self.flow(p)
        cols = []
        for i, h in enumerate(_STEPS):
            q = p.copy()
            q[i] += h
            cols.append((self.flow(q) - base) / h)
        return np.column_stack(cols)

    def jacobian_near(self, p: np.ndarray, forward_tol_m: float = 0.05) -> np.ndarray:
        """The Jacobian at the forward step of ``p``, reused while the forward step stays
        within ``forward_tol_m`` (it is what makes the model nonlinear; the small
        rotations and heave barely change the Jacobian)."""
        f = float(p[4]) if np.isfinite(p[4]) else 0.0
        if self._jac is None or abs(f - self._jac_forward) > forward_tol_m:
            q = np.zeros(len(PARAMS))
            q[4] = f
            self._jac, self._jac_forward = self.jacobian(q), f
        return self._jac

    def homography(self, p: np.ndarray) -> np.ndarray:
        """The 3x3 homography (px, this frame's image to the next's) that the rigid motion
        ``p`` gives the road plane (z = 0): x ~ K R [e1 e2 -C] (X, Y, 1) before and after."""
        pitch, yaw, roll, heave, forward, lateral = p
        k = np.array([[self.k.fx, 0.0, self.k.cx], [0.0, self.k.fy, self.k.cy], [0.0, 0.0, 1.0]])

        def plane_to_image(r, centre):
            return k @ r @ np.column_stack([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], -centre])

        before = plane_to_image(self.r_cw, np.array([0.0, 0.0, self.mount.height_m]))
        body = body_rotation(pitch, yaw, roll)
        after = plane_to_image(self.r_cw @ body.T, np.array([forward, lateral, self.mount.height_m + heave]))
        return after @ np.linalg.inv(before)


def norm_cols(a: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.einsum("ij,ij->j", a, a))
    return np.where(n > 0, n, 1.0)


@dataclass(frozen=True)
class Fit:
    """One pair's rigid-motion fit: parameters p (PARAMS; rad, rad, rad, m, m, m), their
    standard errors sd (same units; from the robust residual scale and the reweighted
    normal equations, the prior's information included), the robust residual scale (px)
    and the points with flow."""

    p: np.ndarray
    sd: np.ndarray
    resid_px: float
    n_used: int


def prior_precision(cfg: MotionConfig, fps: float, lever_m: float) -> np.ndarray:
    """(6, 6) precision of the fit's zero-mean Gaussian prior on one pair's PARAMS at ``fps``
    Hz (units 1 / PARAMS units squared): the body's heave step at the pitch centre, heave +
    lever_m x pitch, has sd ``cfg.heave_prior_mps / fps`` (m); nothing else is constrained."""
    a = np.zeros(len(PARAMS))
    if cfg.heave_prior_mps > 0:
        a[PARAMS.index("heave")], a[PARAMS.index("pitch")] = 1.0, lever_m
        a /= cfg.heave_prior_mps / fps
    return np.outer(a, a)


def residual_scale(r: np.ndarray, floor: float = 0.0) -> float:
    """The robust scale of residuals ``r`` (1.4826 x their median absolute value, a normal
    sd's estimate), at least ``floor`` (``floor`` for no residuals)."""
    return max(floor, 1.4826 * finite_median(np.abs(r)))


def finite_median(x: np.ndarray) -> float:
    """np.median of a 1-D array that holds no NaN (NaN if empty), the same value (the mean of
    the two middle values for an even count), by one partition: np.median's checks cost
    most of it on the few hundred residuals of a fit, which runs some 10 times a frame pair."""
    n = x.size
    if n == 0:
        return float("nan")
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return float((part[k - 1] + part[k]) / 2)


def robust_weights(r: np.ndarray, scale: float, it: int) -> np.ndarray:
    """IRLS weights of residuals ``r`` at ``scale`` after pass ``it`` (from 0): Huber's for the
    first two passes from the least-squares start, then Tukey's biweight, which gives a far
    outlier no weight at all."""
    if it < 2:
        return np.minimum(1.0, scale / np.maximum(np.abs(r), 1e-9))
    return np.clip(1 - (r / (4.685 * scale)) ** 2, 0, None) ** 2


@dataclass(frozen=True)
class Apertures:
    """Each road point's axes for the fit (MotionConfig.aperture_weights): ``axes`` (N, 2, 2),
    rows the unit directions (x, y px) across the edge of the first frame around it (the
    strongest gradient's) and along it, and ``along`` (N,), the weight (0-1) of the flow
    along the edge, the weight across being 1."""

    axes: np.ndarray
    along: np.ndarray

    @classmethod
    def across(cls, theta: np.ndarray, along: np.ndarray) -> Apertures:
        """Axes whose first lies at the angle ``theta`` (N,; rad, from x towards y) across each
        point's edge, the second at a right angle to it, along the edge."""
        c, s = np.cos(theta), np.sin(theta)
        return cls(np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], 1), np.asarray(along, dtype=float))

    def rotate(self, x: np.ndarray) -> np.ndarray:
        """Stacked flow rows (2N,: all dx then all dy; or (2N, k) columns of them) in the points'
        axes, stacked the same way: all across components, then all along."""
        n = len(self.along)
        if x.shape[0] != 2 * n:
            raise ValueError(f"expected {2 * n} stacked rows (2 a point), got {x.shape[0]}")
        xy = x.reshape(2, n, -1)
        return np.einsum("nij,jnk->ink", self.axes, xy).reshape(x.shape)

    def row_weights(self) -> np.ndarray:
        """(2N,) static weight of each rotated row: 1 across, ``along`` along."""
        return np.concatenate([np.ones_like(self.along), self.along])


def fit_motion(plane: RoadPlane, flow: np.ndarray, cfg: MotionConfig, prior: np.ndarray | None = None,
               extra: FarRows | None = None, apertures: Apertures | None = None,
               start: np.ndarray | None = None, free: np.ndarray | None = None) -> Fit:
    """Robust fit of PARAMS to the measured flow (N, 2; px) at the plane's points:
    Gauss-Newton on the exact projective model, reweighted (Huber, then Tukey).
    NaN flow (lost tracks, masked points) is ignored. ``prior`` is the (6, 6) precision of a
    zero-mean Gaussian prior on the parameters (``prior_precision``): it is weighed against
    the flow at the fit's own residual scale (px), as a maximum a posteriori estimate would,
    and enters the standard errors too. ``extra``: linear rows a p = z (px) with prior
    weights (``features.far_field.FarRows``), reweighted the same way at their own residual
    scale; the returned residual scale is the road's. ``apertures``: each point's flow is fitted
    in its own axes, the component along its edge weighed down (``Apertures``); the residual
    scale is then the components' across. ``start``: the parameters to start from (else 0, the
    forward step ``plane.last_forward``); ``free``: bool (6,), the parameters fitted, the rest
    held at ``start`` (their sd is then 0, and the free ones' sd is conditional on them)."""
    if extra is not None and not len(extra.z):
        extra = None
    b = np.concatenate([flow[:, 0], flow[:, 1]])
    ok = np.isfinite(b)
    n_used = int(ok.reshape(2, -1).all(axis=0).sum())
    if ok.sum() < 12:
        nan = np.full(len(PARAMS), np.nan)
        return Fit(nan, nan.copy(), np.nan, n_used)
    if apertures is None:
        def axes(x):
            return x
        static, across = np.ones(ok.sum()), slice(None)
    else:
        axes = apertures.rotate
        ok = np.tile(ok.reshape(2, -1).all(axis=0), 2)  # a point with either component NaN is left out
        if ok.sum() < 12:
            nan = np.full(len(PARAMS), np.nan)
            return Fit(nan, nan.copy(), np.nan, n_used)
        b = axes(np.where(ok, b, 0.0))
        static = apertures.row_weights()[ok]
        across = np.arange(len(b))[ok] < len(b) // 2  # the rows the residual scale is taken over
    b = b[ok]
    if start is None:
        p = np.zeros(len(PARAMS))
        p[4] = plane.last_forward  # start from the last pair's forward step: the car keeps its speed
    else:
        p = np.array(start, dtype=float)
    free = np.ones(len(PARAMS), bool) if free is None else np.asarray(free, bool)
    w = static.copy()
    r = b - axes(plane.flow(p))[ok]
    precision = np.zeros((len(PARAMS), len(PARAMS))) if prior is None else np.asarray(prior, dtype=float)
    scale = residual_scale(r[across], cfg.huber_px)
    if extra is not None:
        r_x = extra.z - extra.a @ p
        scale_x = residual_scale(r_x, cfg.huber_px)
        w_x = extra.weight.copy()
    jac = None
    for it in range(cfg.irls_passes):
        if plane.jacobian_near(p) is not jac:  # the Jacobian is reused while the forward step holds
            jac = plane.jacobian_near(p)
            # Weighted normal equations, columns scaled to unit norm (rotations are ~f px/rad,
            # translations ~10-100 px/m): 6 x 6, well conditioned. The prior, in px^2 at the
            # residual scale, pulls what it constrains towards 0 (Gauss-Newton on the MAP objective).
            jac_ok = axes(jac)[ok]
            scale_cols = norm_cols(jac_ok)
            jn = jac_ok / scale_cols
        jw = jn * w[:, None]
        lam = precision * scale**2 / np.outer(scale_cols, scale_cols)
        normal = jw.T @ jn + lam + 1e-9 * np.eye(len(PARAMS))
        rhs = jw.T @ r - lam @ (p * scale_cols)
        if extra is not None:  # the extra rows at their own residual scale, in the road's px^2
            xn = extra.a / scale_cols
            xw = xn * (w_x * (scale / scale_x) ** 2)[:, None]
            normal, rhs = normal + xw.T @ xn, rhs + xw.T @ r_x
        step = np.zeros(len(PARAMS))
        step[free] = np.linalg.solve(normal[np.ix_(free, free)], rhs[free])
        p = p + step / scale_cols
        r = b - axes(plane.flow(p))[ok]
        scale = residual_scale(r[across], cfg.huber_px)
        w = static * robust_weights(r, scale, it)
        if extra is not None:
            r_x = extra.z - extra.a @ p
            scale_x = residual_scale(r_x, cfg.huber_px)
            w_x = extra.weight * robust_weights(r_x, scale_x, it)
    plane.last_forward = float(p[4])
    resid = residual_scale(r[across])
    # Standard errors: residual scale over the effective (weighted) information, the prior's
    # and the extra rows' included.
    jw = jn * w[:, None]
    noise = max(resid, 1e-3)
    info = jw.T @ jn + precision * noise**2 / np.outer(scale_cols, scale_cols) + 1e-12 * np.eye(len(PARAMS))
    if extra is not None:
        noise_x = max(residual_scale(r_x), 1e-3)
        xn = extra.a / scale_cols
        info = info + (xn * (w_x * (noise / noise_x) ** 2)[:, None]).T @ xn
    sd = np.zeros(len(PARAMS))
    sd[free] = noise * np.sqrt(np.clip(np.diag(np.linalg.pinv(info[np.ix_(free, free)])), 0, None)) / scale_cols[free]
    return Fit(p, sd, resid, n_used)


def paper_acceleration(d: np.ndarray, fps: float) -> np.ndarray:
    """Algorithm 1, steps 4-5: v_i = (d_{i+1} - d_i) fps, a_i = (v_{i+1} - v_i) fps (px/s^2).
    a_i belongs to time (i + 1.5) / fps, since d_i spans frames i and i + 1."""
    return np.diff(np.diff(d) * fps) * fps


#: Calibration bands (Hz). Below ~1.5 Hz the translation flow resolves body bounce; above
#: it the pitch (rotation) flow carries the camera-mount acceleration far more cleanly.
BANDS = ((0.5, 1.5), (1.5, 3.0), (3.0, 5.0), (5.0, 8.0), (8.0, 14.0))


@dataclass(frozen=True)
class Calibration:
    """a_z = sum over bands b of gain_pitch[b] * P_b + gain_heave[b] * H_b (m/s^2), where
    P_b = -lever * pitch acceleration and H_b = translation (heave) acceleration, both
    restricted to band b; with ``wheelbase_m`` > 0 (m) also + gain_wheelbase[b] * W_b, the
    acceleration in band b of the heave the pitch implies through that wheelbase
    (features.wheelbase.front_heave). The default, for videos without an IMU to fit against,
    takes the translation estimate in the lowest band and the pitch estimate above it."""

    bands: tuple[tuple[float, float], ...] = BANDS
    gain_pitch: tuple[float, ...] = (0.0, 1.0, 1.0, 1.0, 1.0)
    gain_heave: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 0.0)
    fitted_on: tuple[str, ...] = ()
    # 0 = no wheelbase term, as in every calibration fitted before it (their a_z is unchanged).
    gain_wheelbase: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    wheelbase_m: float = 0.0

    @property
    def uses_wheelbase(self) -> bool:
        return self.wheelbase_m > 0

    def coefficients(self) -> np.ndarray:
        """The gains in the column order of ``band_components`` for this calibration."""
        gains = [self.gain_pitch, self.gain_heave, *([self.gain_wheelbase] if self.uses_wheelbase else [])]
        return np.ravel(np.column_stack(gains))

    def to_dict(self) -> dict:
        return {"bands": [list(b) for b in self.bands], "gain_pitch": list(self.gain_pitch),
                "gain_heave": list(self.gain_heave), "gain_wheelbase": list(self.gain_wheelbase),
                "wheelbase_m": self.wheelbase_m, "fitted_on": list(self.fitted_on)}

    @classmethod
    def from_dict(cls, d: dict) -> Calibration:
        bands = tuple(tuple(b) for b in d["bands"])
        return cls(bands=bands, gain_pitch=tuple(d["gain_pitch"]), gain_heave=tuple(d["gain_heave"]),
                   fitted_on=tuple(d.get("fitted_on", ())),
                   gain_wheelbase=tuple(d.get("gain_wheelbase", (0.0,) * len(bands))),
                   wheelbase_m=float(d.get("wheelbase_m", 0.0)))


def components_per_band(wheelbase_m: float) -> int:
    """Columns per band of ``band_components``: P_b, H_b, and W_b with a wheelbase (m) > 0."""
    return 3 if wheelbase_m > 0 else 2


def band_components(motion: pd.DataFrame, fps: float, mount: Mount,
                    bands: tuple[tuple[float, float], ...] = BANDS, wheelbase_m: float = 0.0) -> np.ndarray:
    """Columns P_b, H_b (m/s^2) for each band, interleaved: (n, 2 * len(bands)); with
    ``wheelbase_m`` > 0 (m) P_b, H_b, W_b: (n, 3 * len(bands)), W_b from the camera's own
    speed (the forward step). See Calibration."""
    pitch_rate = motion.pitch.to_numpy() * fps
    heave_rate = motion.heave.to_numpy() * fps
    n = len(pitch_rate)
    per_band = components_per_band(wheelbase_m)
    front = None  # the pitch-implied heave (m), only with the wheelbase term
    if per_band == 3:
        front = (front_heave(pitch_rate, motion.forward.to_numpy() * fps, fps, wheelbase_m)
                 if np.isfinite(pitch_rate).any() else np.zeros(n))
    cols = []
    for lo, hi in bands:
        hi = nyquist_cap(hi, fps)
        if lo >= hi:  # the band lies above this frame rate's Nyquist frequency: nothing to see
            cols += [np.zeros(n)] * per_band
            continue
        cols.append(-mount.lever_m * band_derivative(pitch_rate, fps, lo, hi))
        cols.append(band_derivative(heave_rate, fps, lo, hi))
        if per_band == 3:
            cols.append(band_derivative(front, fps, lo, hi, order=2))
    return np.column_stack(cols)


#: The most the calibration scales least squares' gains up to the IMU's RMS: a fit that
#: explains under half of the target's amplitude is mostly noise, not worth amplifying.
MAX_RMS_FACTOR = 2.0


def fit_calibration(components: list[np.ndarray], targets: list[np.ndarray], names: list[str],
                    bands: tuple[tuple[float, float], ...] = BANDS, ridge: float = 1e-5,
                    wheelbase_m: float = 0.0) -> Calibration:
    """Band gains mapping each drive's components to its IMU target (camera-mount acc_z,
    band-passed, at the pair times): least squares (ridge keeps an empty band tame), then
    all scaled by one common factor, at most MAX_RMS_FACTOR, so the calibrated a_z has the
    target's RMS over the fitted samples. Least squares alone shrinks the estimate by its
    correlation R with the target (about a third on varied drives), reading every bump low;
    the factor 1 / R leaves each band's share, and so the correlation, as least squares chose
    them, but raises the per-sample error (mean square 2 - 2R instead of 1 - R^2 of the
    target's variance) and the noise on smooth road with the signal. ``wheelbase_m`` (m): the
    one the components' W_b were computed with (0: they have none)."""
    x = np.vstack(components)
    y = np.concatenate(targets)
    ok = np.isfinite(x).all(axis=1) & np.isfinite(y)
    x, y = x[ok], y[ok]
    per_band = components_per_band(wheelbase_m)
    if x.shape[1] != per_band * len(bands):
        raise ValueError(f"{x.shape[1]} component columns for {len(bands)} bands at wheelbase {wheelbase_m:g} m")
    if y.size < 4 * x.shape[1]:
        raise ValueError(f"{y.size} samples are too few to calibrate {x.shape[1]} gains")
    norm = np.sqrt(np.mean(x**2, axis=0)) + 1e-12
    xn = x / norm
    c = np.linalg.solve(xn.T @ xn + ridge * y.size * np.eye(x.shape[1]), xn.T @ y) / norm
    with np.errstate(all="ignore"):
        factor = np.sqrt(np.mean(y**2) / np.mean((x @ c) ** 2))
    if np.isfinite(factor) and factor > 0:
        c = c * min(float(factor), MAX_RMS_FACTOR)
    return Calibration(bands=bands, gain_pitch=tuple(float(v) for v in c[0::per_band]),
                       gain_heave=tuple(float(v) for v in c[1::per_band]), fitted_on=tuple(names),
                       gain_wheelbase=tuple(float(v) for v in c[2::per_band]) if per_band == 3 else (0.0,) * len(bands),
                       wheelbase_m=float(wheelbase_m))


def acceleration(motion: pd.DataFrame, fps: float, mount: Mount,
                 calibration: Calibration = Calibration(), fy: float | None = None) -> pd.DataFrame:
    """Per frame pair: t (s), pitch_rate and roll_rate (rad/s), speed (m/s, from the forward
    step), a_z (m/s^2, camera mount, within the calibration bands) and a_z_px (the paper's
    px/s^2, time-aligned, NaN at the ends).
    Columns are NaN where the motion lacks the estimate. For the paper's motion alone
    (no rigid fit), a_z is its px/s^2 trace and, given the focal length ``fy`` (px), the
    grid-mean flow D (px per frame) read as a rotation gives the pitch rate -D fps / fy."""
    out = pd.DataFrame({"t": motion.t.to_numpy(), "pitch_rate": motion.pitch.to_numpy() * fps,
                        "roll_rate": motion.roll.to_numpy() * fps, "speed": motion.forward.to_numpy() * fps})
    if np.isfinite(motion.pitch.to_numpy()).any():
        out["a_z"] = (band_components(motion, fps, mount, calibration.bands, calibration.wheelbase_m)
                      @ calibration.coefficients())
    else:
        out["a_z"] = np.nan
    d = motion.d_paper.to_numpy()
    a_px = np.full(len(d), np.nan)
    if np.isfinite(d).sum() >= 3:
        # a_i sits at (i + 1.5) / fps and pair k at (k + 0.5) / fps: a_i lands on k = i + 1.
        a = paper_acceleration(d, fps)
        a_px[1:1 + a.size] = a
    out["a_z_px"] = a_px
    if not np.isfinite(motion.pitch.to_numpy()).any():
        out["a_z"] = a_px
        if fy is not None:
            out["pitch_rate"] = -d * fps / fy
    return out
