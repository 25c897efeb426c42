"""Dashcam imaging: what a real camera does to the rendered pinhole frame.

Per drive, ``sample_imaging`` draws an ``ImagingDraw`` (every value a plain field) from the
ranges of an ``ImagingConfig``; ``FrameEffects`` applies it frame by frame, in physical order:
lens (radial distortion, or a plain resize from the capped render size), motion blur,
exposure gain with auto-exposure drift, contrast and gamma, vignetting, sensor noise, the
car's hood and the burned-in timestamp. ``IMAGING_OFF`` returns every frame untouched.

Pixel coordinates are continuous with the image's top-left corner at (0, 0), so pixel
(i, j) has its centre at (i + 0.5, j + 0.5) and a centred principal point is (w / 2, h / 2),
as in ``features.motion.Intrinsics``. The lens is OpenCV's radial model,
``r_d = r_u (1 + k1 r_u^2 + k2 r_u^4)`` in normalised coordinates, so ``cv2.projectPoints`` and
``cv2.undistortPoints`` with distortion (k1, k2, 0, 0) agree with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime

import cv2
import numpy as np

from sim.video import X264_PRESETS

HOOD_COLOURS = {"black": (18, 18, 20), "grey": (78, 80, 84), "silver": (150, 152, 156),
                "white": (212, 212, 208), "red": (118, 20, 24), "blue": (24, 40, 98)}
STAMP_FORMATS = {"iso": "%Y-%m-%d %H:%M:%S", "slash": "%Y/%m/%d %H:%M:%S", "dotted": "%d.%m.%Y %H:%M:%S"}
STAMP_COLOURS = {"white": (235, 235, 235), "yellow": (240, 215, 40)}
STAMP_CORNERS = ("tl", "tr", "bl", "br")
_STAMP_EPOCH = (1451606400.0, 1767225600.0)  # 2016-01-01 .. 2026-01-01 (UTC, s)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class ImagingConfig:
    """Per-drive sampling ranges. Gray levels are 0-255 display values; a ``*_prob`` is the
    share of drives that get the feature. ``enabled = false`` draws ``IMAGING_OFF``."""

    enabled: bool = True
    lens_prob: float = field(default=0.6, metadata={"range": (0.0, 1.0)})
    barrel: tuple[float, float] = field(default=(0.02, 0.15), metadata={"range": (0.0, 0.3)})
    k2_share: tuple[float, float] = field(default=(0.0, 0.4), metadata={"range": (0.0, 0.6)})
    noise_sigma: tuple[float, float] = field(default=(0.5, 6.0), metadata={"range": (0.0, 30.0)})
    shot_share: tuple[float, float] = field(default=(0.3, 0.9), metadata={"range": (0.0, 1.0)})
    exposure_s: tuple[float, float] = field(default=(0.0005, 0.02), metadata={"range": (0.0, 0.2)})
    gain: tuple[float, float] = field(default=(0.8, 1.25), metadata={"range": (0.1, 4.0)})
    contrast: tuple[float, float] = field(default=(0.85, 1.2), metadata={"range": (0.2, 3.0)})
    gamma: tuple[float, float] = field(default=(0.85, 1.2), metadata={"range": (0.3, 3.0)})
    ae_drift: tuple[float, float] = field(default=(0.0, 0.12), metadata={"range": (0.0, 1.0)})
    ae_tau_s: tuple[float, float] = field(default=(1.0, 8.0), metadata={"range": (0.05, 120.0)})
    vignetting: tuple[float, float] = field(default=(0.0, 0.35), metadata={"range": (0.0, 0.95)})
    hood_prob: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    hood_share: tuple[float, float] = field(default=(0.05, 0.18), metadata={"range": (0.0, 0.5)})
    hood_curve: tuple[float, float] = field(default=(0.0, 0.5), metadata={"range": (0.0, 1.0)})
    hood_texture: tuple[float, float] = field(default=(0.5, 4.0), metadata={"range": (0.0, 30.0)})
    hood_colours: tuple[str, ...] = field(default=tuple(HOOD_COLOURS), metadata={"choices": tuple(HOOD_COLOURS)})
    stamp_prob: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    stamp_corners: tuple[str, ...] = field(default=STAMP_CORNERS, metadata={"choices": STAMP_CORNERS})
    stamp_scale: tuple[float, float] = field(default=(0.025, 0.05), metadata={"range": (0.01, 0.2)})
    stamp_box_prob: float = field(default=0.5, metadata={"range": (0.0, 1.0)})
    stamp_formats: tuple[str, ...] = field(default=tuple(STAMP_FORMATS), metadata={"choices": tuple(STAMP_FORMATS)})
    stamp_colours: tuple[str, ...] = field(default=tuple(STAMP_COLOURS), metadata={"choices": tuple(STAMP_COLOURS)})
    lossy_prob: float = field(default=1.0, metadata={"range": (0.0, 1.0)})
    crf: tuple[float, float] = field(default=(18.0, 35.0), metadata={"range": (1.0, 51.0)})
    presets: tuple[str, ...] = field(default=("ultrafast", "superfast", "veryfast"), metadata={"choices": X264_PRESETS})


@dataclass(frozen=True)
class ImagingDraw:
    """One drive's imaging. The defaults are the identity (``IMAGING_OFF``).

    barrel: the image corner is pulled in by this share of its radius (0 = pinhole);
    k2_share: share of the corner's distortion that the r^4 term gives back (see lens_coefficients);
    noise_sigma: sensor noise std at mid-grey (128) in gray levels, of which ``shot_share`` of the
    variance grows with the signal; exposure_s: shutter time (s), blurs; gain, contrast, gamma: tone
    curve; ae_drift, ae_tau_s: auto-exposure log-gain random walk (stationary std, time constant s);
    vignetting: share by which the corners are darkened; hood_share: hood height at the centre
    (share of the frame); hood_curve: share of that height lost at the sides; hood_texture: its
    static noise (gray levels); stamp_scale: text height (share of the frame);
    stamp_start_s: the first frame's time (Unix s, UTC); crf: H.264 CRF, 0 = keep the configured
    (lossless) codec; preset: x264 preset."""

    barrel: float = 0.0
    k2_share: float = 0.0
    noise_sigma: float = 0.0
    shot_share: float = 0.0
    exposure_s: float = 0.0
    gain: float = 1.0
    contrast: float = 1.0
    gamma: float = 1.0
    ae_drift: float = 0.0
    ae_tau_s: float = 1.0
    vignetting: float = 0.0
    hood: bool = False
    hood_share: float = 0.0
    hood_curve: float = 0.0
    hood_texture: float = 0.0
    hood_colour: str = "black"
    stamp: bool = False
    stamp_corner: str = "bl"
    stamp_scale: float = 0.03
    stamp_box: bool = False
    stamp_format: str = "iso"
    stamp_colour: str = "white"
    stamp_start_s: float = 0.0
    crf: int = 0
    preset: str = ""


IMAGING_OFF = ImagingDraw()


def sample_imaging(cfg: ImagingConfig, rng: np.random.Generator) -> ImagingDraw:
    """One drive's draw. Every value is drawn whether or not its feature is on, in a fixed
    order, so changing one probability or range leaves the other values of a seed alone."""
    if not cfg.enabled:
        return IMAGING_OFF

    def u(lo_hi: tuple[float, float]) -> float:
        return float(rng.uniform(*lo_hi))

    def pick(options: tuple[str, ...]) -> str:
        return str(options[int(rng.integers(len(options)))])

    lens, barrel, k2_share = rng.random() < cfg.lens_prob, u(cfg.barrel), u(cfg.k2_share)
    tone = {k: u(getattr(cfg, k)) for k in ("noise_sigma", "shot_share", "exposure_s", "gain", "contrast",
                                            "gamma", "ae_drift", "ae_tau_s", "vignetting")}
    hood = {"hood": bool(rng.random() < cfg.hood_prob), "hood_share": u(cfg.hood_share),
            "hood_curve": u(cfg.hood_curve), "hood_texture": u(cfg.hood_texture),
            "hood_colour": pick(cfg.hood_colours)}
    stamp = {"stamp": bool(rng.random() < cfg.stamp_prob), "stamp_corner": pick(cfg.stamp_corners),
             "stamp_scale": u(cfg.stamp_scale), "stamp_box": bool(rng.random() < cfg.stamp_box_prob),
             "stamp_format": pick(cfg.stamp_formats), "stamp_colour": pick(cfg.stamp_colours),
             "stamp_start_s": u(_STAMP_EPOCH)}
    lossy = rng.random() < cfg.lossy_prob
    crf, preset = int(rng.integers(round(cfg.crf[0]), round(cfg.crf[1]) + 1)), pick(cfg.presets)
    return ImagingDraw(barrel=barrel if lens else 0.0, k2_share=k2_share if lens else 0.0, **tone, **hood,
                       **stamp, crf=crf if lossy else 0, preset=preset if lossy else "")


# ---------------------------------------------------------------- lens


def _radial(r: np.ndarray, k1: float, k2: float) -> np.ndarray:
    r2 = r * r
    return r * (1 + k1 * r2 + k2 * r2 * r2)


def _unradial(rd: np.ndarray, k1: float, k2: float) -> np.ndarray:
    """The undistorted radius whose distorted radius is ``rd`` (Newton, to machine precision)."""
    r = np.array(rd, dtype=float)
    for _ in range(60):
        r2 = r * r
        slope = 1 + 3 * k1 * r2 + 5 * k2 * r2 * r2
        step = (_radial(r, k1, k2) - rd) / np.where(slope > 0, slope, np.nan)
        r = np.maximum(r - step, 0.0)
        if np.all(np.abs(step) <= 1e-14 * np.maximum(r, 1.0)):
            return r
    raise ValueError(f"lens (k1={k1:g}, k2={k2:g}) cannot be inverted here: the radial model folds over")


def distort_points(xy: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                   k1: float, k2: float) -> np.ndarray:
    """Normalised undistorted coordinates (N, 2) -> distorted pixel coordinates (N, 2)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    r = np.hypot(xy[:, 0], xy[:, 1])
    scale = np.where(r > 0, _radial(r, k1, k2) / np.where(r > 0, r, 1), 1.0)
    return np.column_stack([fx * xy[:, 0] * scale + cx, fy * xy[:, 1] * scale + cy])


def undistort_points(uv: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                     k1: float, k2: float) -> np.ndarray:
    """Distorted pixel coordinates (N, 2) -> normalised undistorted coordinates (N, 2)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    xd, yd = (uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy
    rd = np.hypot(xd, yd)
    scale = np.where(rd > 0, _unradial(rd, k1, k2) / np.where(rd > 0, rd, 1), 1.0)
    return np.column_stack([xd * scale, yd * scale])


def _corner_radius(width: int, height: int, fovy_deg: float) -> float:
    f = (height / 2) / math.tan(math.radians(fovy_deg) / 2)
    return math.hypot(width / 2, height / 2) / f


def lens_coefficients(barrel: float, k2_share: float, width: int, height: int,
                      fovy_deg: float) -> tuple[float, float]:
    """(k1, k2) of a lens that pulls the image corner in by ``barrel`` of its radius, the r^4
    term giving back ``k2_share`` of the r^2 term there. Square pixels about the centre, centre
    focal length from ``fovy_deg``. For barrel <= 0.3 and k2_share <= 0.6 the radial model's
    slope stays >= 0.1 over the image (it never folds)."""
    if not (0 <= barrel < 1 and 0 <= k2_share < 1):
        raise ValueError(f"lens: barrel {barrel:g} and k2_share {k2_share:g} must lie in [0, 1)")
    if barrel == 0:
        return 0.0, 0.0
    ru = _corner_radius(width, height, fovy_deg) / (1 - barrel)
    a = -barrel / (1 - k2_share)
    return a / ru**2, -k2_share * a / ru**4


def pinhole_fov_covering(width: int, height: int, fx: float, fy: float, k1: float, k2: float,
                         cx: float | None = None, cy: float | None = None) -> tuple[float, float]:
    """(fovx, fovy) in degrees of the narrowest pinhole centred on the principal point that
    sees every pixel of the distorted image (its outer edges included)."""
    cx, cy = width / 2 if cx is None else cx, height / 2 if cy is None else cy
    xs, ys = np.linspace(0, width, 4 * width + 1), np.linspace(0, height, 4 * height + 1)
    border = np.concatenate([np.column_stack([xs, np.full_like(xs, y)]) for y in (0, height)]
                            + [np.column_stack([np.full_like(ys, x), ys]) for x in (0, width)])
    xy = np.abs(undistort_points(border, fx, fy, cx, cy, k1, k2))
    return tuple(float(2 * math.degrees(math.atan(m))) for m in xy.max(axis=0))


def distortion_maps(width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                    k1: float, k2: float, src_fx: float, src_fy: float, src_cx: float,
                    src_cy: float) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps (float32, height x width) that make the distorted image from a pinhole
    render with intrinsics ``src_*`` (which must cover it: see pinhole_fov_covering). The
    inverse radial scale is interpolated from 4097 exact radii (error far below float32's)."""
    xd = ((np.arange(width) + 0.5 - cx) / fx)[None, :]
    yd = ((np.arange(height) + 0.5 - cy) / fy)[:, None]
    rd = np.sqrt(xd * xd + yd * yd)
    grid = np.linspace(0.0, rd.max(), 4097)
    ru = _unradial(grid, k1, k2)
    scale = np.interp(rd, grid[1:], ru[1:] / grid[1:])  # ru / rd, continuous at 0
    # remap indexes pixel centres at integers: continuous coordinate - 0.5
    map_x = (src_fx * xd * scale + (src_cx - 0.5)).astype(np.float32)
    map_y = (src_fy * yd * scale + (src_cy - 0.5)).astype(np.float32)
    return map_x, map_y


def render_size(width: int, height: int, max_pixels: int | None) -> tuple[int, int]:
    """The (width, height) to render at: the output size, or the same aspect scaled down to at
    most ``max_pixels`` (software GL costs about its pixel count)."""
    if max_pixels is not None and max_pixels < 1:
        raise ValueError(f"max_pixels must be at least 1, got {max_pixels}")
    if max_pixels is None or width * height <= max_pixels:
        return width, height
    h = max(int(math.sqrt(max_pixels * height / width)), 1)
    while h > 1 and round(h * width / height) * h > max_pixels:
        h -= 1
    return max(int(round(h * width / height)), 1), h


def resize_to(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """``rgb`` at (width, height): bilinear when enlarging, pixel-area average when shrinking."""
    if rgb.shape[1] == width and rgb.shape[0] == height:
        return rgb
    shrink = width * height < rgb.shape[0] * rgb.shape[1]
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


# ---------------------------------------------------------------- per-frame effects


class FrameEffects:
    """Applies one drive's ``ImagingDraw`` to rendered frames: ``apply(rgb, frame_index)``.

    Render at ``render_wh`` with a camera of ``render_fovy_deg`` (both equal the output's
    ``width, height`` and ``fovy_deg`` unless the lens or ``max_pixels`` change them).
    ``fovy_deg`` sets the output's focal length at the image centre. Frame ``i`` depends only
    on ``rng``'s state at construction, on rendered frame ``i`` and (for blur, when the last
    call was for ``i - 1``) on rendered frame ``i - 1``: the same seed gives the same video.

    Motion blur blends each frame with the previous one: over a shutter of s = exposure_s * fps
    frame intervals, the mean of the linear interpolation between the two frames weighs the
    previous one by s / 2. It follows each pixel's true motion (radial from the focus of
    expansion, which no single directional kernel can), costs one blend, and commutes with
    the lens remap, so it runs at render size. Large motions ghost rather than smear.
    """

    def __init__(self, draw: ImagingDraw, width: int, height: int, fps: float,
                 rng: np.random.Generator, fovy_deg: float = 60.0, max_pixels: int | None = None):
        if width < 2 or height < 2 or not fps > 0 or not 0 < fovy_deg < 180:
            raise ValueError(f"bad camera for FrameEffects: {width}x{height} px, {fps} fps, fovy {fovy_deg} deg")
        self.draw, self.size, self.fps = draw, (width, height), float(fps)
        self.off = not (draw.barrel or draw.exposure_s or draw.ae_drift or draw.vignetting or draw.noise_sigma
                        or draw.hood or draw.stamp or (draw.gain, draw.contrast, draw.gamma) != (1, 1, 1))
        self.k1, self.k2 = lens_coefficients(draw.barrel, draw.k2_share, width, height, fovy_deg)
        self.render_wh = render_size(width, height, max_pixels)
        self.render_fovy_deg = float(fovy_deg)
        self._maps = None
        if self.k1 or self.k2:
            f = (height / 2) / math.tan(math.radians(fovy_deg) / 2)
            fovx, fovy = pinhole_fov_covering(width, height, f, f, self.k1, self.k2)
            rw, rh = self.render_wh
            t = max(math.tan(math.radians(fovy) / 2), math.tan(math.radians(fovx) / 2) * rh / rw)
            self.render_fovy_deg = 2 * math.degrees(math.atan(t))
            sf = (rh / 2) / t
            maps = distortion_maps(width, height, f, f, width / 2, height / 2, self.k1, self.k2,
                                   sf, sf, rw / 2, rh / 2)
            self._maps = cv2.convertMaps(*maps, cv2.CV_16SC2)
        self._blur = min(draw.exposure_s * self.fps, 1.0) / 2
        self._prev: tuple[int, np.ndarray] | None = None
        self._seed = int(rng.integers(2**63))
        self._ae = np.zeros(0)
        self._vignette = self._vignette_map() if draw.vignetting > 0 else None
        self._bank = self._noise_bank(rng) if draw.noise_sigma > 0 else None
        self._hood = self._hood_pixels(rng) if draw.hood else None
        self._stamp_box = self._stamp_layout() if draw.stamp else None
        self._stamp_cache: tuple[int, np.ndarray, np.ndarray] | None = None

    # -- static parts, built once
    def _vignette_map(self) -> np.ndarray:
        w, h = self.size
        x, y = np.meshgrid(np.arange(w) + 0.5 - w / 2, np.arange(h) + 0.5 - h / 2)
        rho2 = (x * x + y * y) / ((w / 2 - 0.5) ** 2 + (h / 2 - 0.5) ** 2)  # 1 at the corner pixel centres
        fall = (1 - self.draw.vignetting * rho2).astype(np.float32)  # cos^4 law to second order
        return cv2.merge([fall, fall, fall])

    _PAD, _BANKS = 16, 3

    def _noise_bank(self, rng: np.random.Generator) -> list[np.ndarray]:
        """Unit Gaussian noise in 1/32 steps (int8). Frame i reads bank i % 3 at a random
        offset: consecutive frames are independent, and a fresh draw per frame would cost
        ~28 ms at 1280x720."""
        w, h = self.size
        buf = np.empty((h + self._PAD, w + self._PAD, 3), np.float32)
        banks = []
        for _ in range(self._BANKS):
            rng.standard_normal(dtype=np.float32, out=buf)
            buf *= 32
            banks.append(np.clip(buf, -127, 127, out=buf).round().astype(np.int8))
        return banks

    def _hood_pixels(self, rng: np.random.Generator) -> tuple[int, np.ndarray, np.ndarray]:
        """(first row, mask, pixels) of the hood: a curved edge, a sky reflection that fades
        down the paint, and static texture."""
        w, h = self.size
        d = self.draw
        depth = d.hood_share * h
        edge = h - depth * (1 - d.hood_curve * ((np.arange(w) + 0.5) * 2 / w - 1) ** 2)
        top = int(min(max(np.floor(edge.min()), 0), h))
        rows = np.arange(top, h)[:, None] + 0.5
        mask = (rows >= edge[None, :]).astype(np.uint8)
        fade = np.clip((rows - edge[None, :]) / max(depth, 1.0), 0, 1)
        shade = 0.8 + 0.45 * (1 - fade) ** 3
        base = np.array(HOOD_COLOURS[d.hood_colour], float)
        img = shade[..., None] * base + rng.normal(0, d.hood_texture, (h - top, w, 1))
        return top, mask, np.clip(np.rint(img), 0, 255).astype(np.uint8)

    def _stamp_font(self) -> tuple[float, int, int]:
        text_h = max(self.draw.stamp_scale * self.size[1], 6.0)
        scale = text_h / cv2.getTextSize("0", _FONT, 1.0, 1)[0][1]
        return scale, max(1, int(round(scale * 1.6))), int(round(text_h))

    def _stamp_layout(self) -> tuple[int, int, int, int]:
        """(x, y, width, height) of the stamp's box: fits every digit in every place."""
        scale, thick, text_h = self._stamp_font()
        sample = datetime(2000, 1, 1).strftime(STAMP_FORMATS[self.draw.stamp_format])
        widest = max(cv2.getTextSize(sample.translate(str.maketrans("0123456789", d * 10)), _FONT, scale,
                                     thick + 2)[0][0] for d in "0123456789")
        pad = max(2, text_h // 3)
        bw, bh = widest + 2 * pad, text_h + 2 * pad + thick
        w, h = self.size
        margin = max(2, h // 50)
        x = margin if self.draw.stamp_corner[1] == "l" else w - margin - bw
        y = margin if self.draw.stamp_corner[0] == "t" else h - margin - bh
        return max(x, 0), max(y, 0), min(bw, w), min(bh, h)

    def stamp_text(self, frame_index: int) -> str:
        """The timestamp shown on frame ``frame_index``: changes once per second."""
        t = math.floor(self.draw.stamp_start_s + frame_index / self.fps)
        return datetime.fromtimestamp(t, tz=UTC).strftime(STAMP_FORMATS[self.draw.stamp_format])

    def _stamp_patch(self, frame_index: int) -> tuple[np.ndarray, np.ndarray]:
        second = math.floor(self.draw.stamp_start_s + frame_index / self.fps)
        if self._stamp_cache is None or self._stamp_cache[0] != second:
            x, y, bw, bh = self._stamp_box
            scale, thick, text_h = self._stamp_font()
            patch = np.full((bh, bw, 3), 16, np.uint8)
            mask = np.zeros((bh, bw), np.uint8)  # 1 where the stamp is drawn
            org, text = (max(2, text_h // 3), bh - max(2, text_h // 3) - thick // 2), self.stamp_text(frame_index)
            colour = STAMP_COLOURS[self.draw.stamp_colour]
            if self.draw.stamp_box:
                mask[:] = 1
                cv2.putText(patch, text, org, _FONT, scale, colour, thick, cv2.LINE_AA)
            else:  # outlined text, no blending with the scene: every drawn pixel is opaque
                cv2.putText(patch, text, org, _FONT, scale, (16, 16, 16), thick + 2, cv2.LINE_8)
                cv2.putText(patch, text, org, _FONT, scale, colour, thick, cv2.LINE_8)
                cv2.putText(mask, text, org, _FONT, scale, 1, thick + 2, cv2.LINE_8)
            self._stamp_cache = (second, patch, mask)
        return self._stamp_cache[1], self._stamp_cache[2]

    def overlay_mask(self) -> np.ndarray:
        """bool (height, width): pixels of the hood and the timestamp's box, which show no scene
        motion (a flow estimator should ignore them)."""
        w, h = self.size
        out = np.zeros((h, w), bool)
        if self._hood is not None:
            top, mask, _ = self._hood
            out[top:] = mask.astype(bool)
        if self._stamp_box is not None:
            x, y, bw, bh = self._stamp_box
            out[y:y + bh, x:x + bw] = True
        return out

    # -- per frame
    def _ae_gain(self, frame_index: int) -> float:
        """Auto-exposure gain: exp(ae_drift * y), y a smooth stationary unit-variance random
        walk, Gaussian noise low-passed twice with time constant ae_tau_s (a single pass, an
        Ornstein-Uhlenbeck walk, would flicker from frame to frame)."""
        d = self.draw
        if d.ae_drift <= 0:
            return 1.0
        if frame_index >= len(self._ae):
            n = max(2 * len(self._ae), frame_index + 1, 256)
            z = np.random.default_rng([self._seed, 1]).standard_normal((n, 2))
            a = math.exp(-1 / (self.fps * d.ae_tau_s))
            x, y = z[0, 0], (z[0, 0] + a * z[0, 1]) / (1 + a)  # a stationary start
            walk = np.empty(n)
            for i in range(n):
                if i:
                    x = a * x + math.sqrt(1 - a * a) * z[i, 0]
                    y = a * y + (1 - a) * x
                walk[i] = y
            self._ae = np.exp(d.ae_drift * walk * (1 + a) / math.sqrt(1 + a * a))
        return float(self._ae[frame_index])

    def _tone_lut(self, frame_index: int) -> np.ndarray:
        d = self.draw
        v = np.clip(np.arange(256) / 255 * d.gain * self._ae_gain(frame_index), 0, 1) ** d.gamma
        return (np.clip(0.5 + d.contrast * (v - 0.5), 0, 1) * 255).astype(np.float32)

    def apply(self, rgb: np.ndarray, frame_index: int) -> np.ndarray:
        """Frame ``frame_index`` (uint8 RGB at render_wh) as the dashcam records it (at the
        output size). With IMAGING_OFF and no resize, ``rgb`` itself is returned."""
        rw, rh = self.render_wh
        if rgb.shape != (rh, rw, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"frame is {rgb.shape} {rgb.dtype}, expected ({rh}, {rw}, 3) uint8")
        if self.off:
            return resize_to(rgb, *self.size)
        frame = rgb
        if self._blur > 0:
            prev = self._prev
            self._prev = (frame_index, rgb.copy())
            if prev is not None and prev[0] == frame_index - 1:
                frame = cv2.addWeighted(rgb, 1 - self._blur, prev[1], self._blur, 0)
        if self._maps is not None:
            frame = cv2.remap(frame, *self._maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        else:
            frame = resize_to(frame, *self.size)
        frame = self._photometric(frame, frame_index)
        if self._hood is not None:
            top, mask, pixels = self._hood
            cv2.copyTo(pixels, mask, frame[top:])  # in place: 0.01 ms, np.copyto(where=) 2 ms at 720p
        if self._stamp_box is not None:
            x, y, bw, bh = self._stamp_box
            patch, mask = self._stamp_patch(frame_index)
            cv2.copyTo(patch, mask, frame[y:y + bh, x:x + bw])
        return frame

    def _photometric(self, frame: np.ndarray, frame_index: int) -> np.ndarray:
        """Tone curve, vignetting and sensor noise (a new array)."""
        d = self.draw
        lut, vig = self._tone_lut(frame_index), self._vignette
        if self._bank is None:  # whole gray levels, then one pass per effect
            toned = cv2.LUT(frame, np.rint(lut).astype(np.uint8))
            return toned if vig is None else cv2.multiply(toned, vig, dtype=cv2.CV_8U)
        y = cv2.LUT(frame, lut) if vig is None else cv2.multiply(cv2.LUT(frame, lut), vig)
        w, h = self.size
        ox, oy = np.random.default_rng([self._seed, 2, frame_index]).integers(0, self._PAD + 1, 2)
        unit = self._bank[frame_index % self._BANKS][oy:oy + h, ox:ox + w]
        var_mid = d.noise_sigma**2
        if d.shot_share > 0:  # variance = read + shot_gain * signal, sigma at 128 as drawn
            sd = cv2.sqrt(cv2.addWeighted(y, d.shot_share * var_mid / 128, y, 0.0, (1 - d.shot_share) * var_mid))
            noise = cv2.multiply(unit, sd, scale=1 / 32, dtype=cv2.CV_32F)
        else:
            noise = unit.astype(np.float32) * np.float32(d.noise_sigma / 32)
        return cv2.add(y, noise, dtype=cv2.CV_8U)
