"""Optical flow between two grayscale frames, four methods behind one contract.

``method(prev, nxt, points, init=None) -> (N, 2)`` returns the flow (dx, dy) in px at
``points`` (an (N, 2) array of x, y pixel coordinates) moving from ``prev`` to ``nxt``.
Frames are 2-D arrays of the same shape, uint8 or float32 (0-255). ``init`` is an
optional (H, W, 2) float32 first guess of the dense flow (px): every method starts its
search there, so a large but predictable motion costs no more than a small one. Dense
methods (farneback, hs, dis) also expose ``dense(prev, nxt, init=None) -> (H, W, 2)``;
``lk`` tracks only the points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


def check_pair(prev: np.ndarray, nxt: np.ndarray) -> None:
    """ValueError unless both frames are 2-D, equal in shape and uint8 or float32."""
    for name, img in (("prev", prev), ("nxt", nxt)):
        if not isinstance(img, np.ndarray) or img.ndim != 2:
            raise ValueError(f"{name}: expected a 2-D grayscale array, got shape {np.shape(img)}")
        if img.dtype not in (np.uint8, np.float32):
            raise ValueError(f"{name}: expected uint8 or float32, got {img.dtype}")
        if min(img.shape) < 16:
            raise ValueError(f"{name}: frame of {img.shape} is too small for optical flow")
    if prev.shape != nxt.shape:
        raise ValueError(f"frames differ in shape: {prev.shape} and {nxt.shape}")
    if prev.dtype != nxt.dtype:
        raise ValueError(f"frames differ in dtype: {prev.dtype} and {nxt.dtype}")


def as_uint8(img: np.ndarray) -> np.ndarray:
    return img if img.dtype == np.uint8 else np.clip(img, 0, 255).astype(np.uint8)


def sample(field_: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear sample of an (H, W, 2) flow field at (N, 2) points (x, y px)."""
    pts = np.asarray(points, dtype=np.float32)
    map_x = pts[:, 0].reshape(-1, 1)
    map_y = pts[:, 1].reshape(-1, 1)
    out = cv2.remap(field_.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 2)


class DenseFlow:
    """Base for dense methods: ``dense`` gives the field; calling samples it."""

    name = "dense"

    def dense(self, prev: np.ndarray, nxt: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover

    def __call__(self, prev: np.ndarray, nxt: np.ndarray, points: np.ndarray,
                 init: np.ndarray | None = None) -> np.ndarray:
        return sample(self.dense(prev, nxt, init), points)


def check_init(init: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray | None:
    """A writable float32 copy of the initial flow, ValueError unless it is (H, W, 2)."""
    if init is None:
        return None
    if init.shape != (*shape, 2):
        raise ValueError(f"init: expected a {shape[1]}x{shape[0]}x2 flow field, got shape {init.shape}")
    return np.array(init, dtype=np.float32, order="C")


@dataclass
class Farneback(DenseFlow):
    """OpenCV Farneback. Defaults are the paper's (0.5, 3, 15, 3, 5, 1.2)."""

    pyr_scale: float = 0.5
    levels: int = 3
    winsize: int = 15
    iterations: int = 3
    poly_n: int = 5
    poly_sigma: float = 1.2
    name = "farneback"

    def dense(self, prev, nxt, init=None):
        check_pair(prev, nxt)
        init = check_init(init, prev.shape)
        flags = 0 if init is None else cv2.OPTFLOW_USE_INITIAL_FLOW
        return cv2.calcOpticalFlowFarneback(as_uint8(prev), as_uint8(nxt), init, self.pyr_scale,
                                            self.levels, self.winsize, self.iterations, self.poly_n,
                                            self.poly_sigma, flags)


@dataclass
class DIS(DenseFlow):
    """OpenCV Dense Inverse Search, preset ultrafast / fast / medium."""

    preset: str = "medium"
    finest_scale: int | None = None  # pyramid level of the output: 0 = full resolution
    name = "dis"
    _dis: object = field(default=None, init=False, repr=False)

    def dense(self, prev, nxt, init=None):
        check_pair(prev, nxt)
        init = check_init(init, prev.shape)
        if self._dis is None:
            presets = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
                       "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
                       "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}
            self._dis = cv2.DISOpticalFlow_create(presets[self.preset])
            if self.finest_scale is not None:
                self._dis.setFinestScale(self.finest_scale)
        a, b = np.ascontiguousarray(as_uint8(prev)), np.ascontiguousarray(as_uint8(nxt))  # DIS needs them so
        return self._dis.calc(a, b, init)  # a given field is the first guess


@dataclass
class LucasKanade:
    """Pyramidal Lucas-Kanade (OpenCV) at the given points. Lost tracks are NaN."""

    winsize: int = 21
    levels: int = 3
    name = "lk"

    def __call__(self, prev, nxt, points, init=None):
        check_pair(prev, nxt)
        init = check_init(init, prev.shape)
        p0 = np.asarray(points, dtype=np.float32).reshape(-1, 1, 2)
        guess = None if init is None else (p0 + sample(init, points).reshape(-1, 1, 2)).astype(np.float32)
        p1, status, _ = cv2.calcOpticalFlowPyrLK(
            as_uint8(prev), as_uint8(nxt), p0, guess, winSize=(self.winsize, self.winsize),
            maxLevel=self.levels, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
            flags=0 if init is None else cv2.OPTFLOW_USE_INITIAL_FLOW)
        flow = (p1 - p0).reshape(-1, 2).astype(np.float64)
        flow[status.ravel() == 0] = np.nan
        return flow


@dataclass
class HornSchunck(DenseFlow):
    """Horn-Schunck on an image pyramid, vectorised (numpy, OpenCV filters).

    alpha: smoothness weight (intensity units); iterations per level; levels: coarse to
    fine, each warping the second frame by the flow so far (handles a few px of motion).
    """

    alpha: float = 8.0
    iterations: int = 60
    levels: int = 3
    name = "hs"

    _avg = np.array([[1, 2, 1], [2, 0, 2], [1, 2, 1]], dtype=np.float32) / 12

    def _level(self, a: np.ndarray, b: np.ndarray, u: np.ndarray, v: np.ndarray):
        h, w = a.shape
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        warped = cv2.remap(b, gx + u, gy + v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        ix = (cv2.Sobel(a, cv2.CV_32F, 1, 0, ksize=3) + cv2.Sobel(warped, cv2.CV_32F, 1, 0, ksize=3)) / 16
        iy = (cv2.Sobel(a, cv2.CV_32F, 0, 1, ksize=3) + cv2.Sobel(warped, cv2.CV_32F, 0, 1, ksize=3)) / 16
        it = warped - a
        du = np.zeros_like(a)
        dv = np.zeros_like(a)
        denom = self.alpha**2 + ix**2 + iy**2
        for _ in range(self.iterations):
            ub = cv2.filter2D(du, -1, self._avg, borderType=cv2.BORDER_REPLICATE)
            vb = cv2.filter2D(dv, -1, self._avg, borderType=cv2.BORDER_REPLICATE)
            common = (ix * ub + iy * vb + it) / denom
            du = ub - ix * common
            dv = vb - iy * common
        return u + du, v + dv

    def dense(self, prev, nxt, init=None):
        check_pair(prev, nxt)
        init = check_init(init, prev.shape)
        a0 = cv2.GaussianBlur(prev.astype(np.float32), (5, 5), 1.0)
        b0 = cv2.GaussianBlur(nxt.astype(np.float32), (5, 5), 1.0)
        pyr = [(a0, b0)]
        for _ in range(self.levels - 1):
            a, b = pyr[-1]
            if min(a.shape) < 32:
                break
            pyr.append((cv2.pyrDown(a), cv2.pyrDown(b)))
        u = v = None
        for a, b in reversed(pyr):
            if u is None and init is not None:  # the first guess, at the coarsest level's scale
                s = a.shape[1] / prev.shape[1]
                u = cv2.resize(init[..., 0], a.shape[::-1], interpolation=cv2.INTER_AREA) * s
                v = cv2.resize(init[..., 1], a.shape[::-1], interpolation=cv2.INTER_AREA) * s
            elif u is None:
                u = np.zeros_like(a)
                v = np.zeros_like(a)
            else:
                u = cv2.resize(u, a.shape[::-1]) * 2
                v = cv2.resize(v, a.shape[::-1]) * 2
            u, v = self._level(a, b, u, v)
        return np.dstack([u, v])


METHODS = {"farneback": Farneback, "dis": DIS, "lk": LucasKanade, "hs": HornSchunck}


def make_flow(name: str, **params):
    if name not in METHODS:
        raise ValueError(f"unknown flow method {name!r}; allowed: {', '.join(METHODS)}")
    return METHODS[name](**params)
