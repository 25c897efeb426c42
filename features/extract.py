"""The reusable core: one video in, its camera motion out.

``video_motion`` streams any video OpenCV can read (fps from the container unless
given; intrinsics from the dataset or from a stated default field of view) through one
named estimator. ``pipeline features`` runs it on generated drives and ``pipeline score``
on real ones.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

from features.flow import Farneback, make_flow
from features.motion import Intrinsics, MotionConfig, Mount
from features.road_tracker import estimate_motion
from features.timing import FrameClock, frame_clock
from features.video import VideoError, VideoInfo, frame_times, gray_frames, prefetched, probe, small_gray_frames

DEFAULT_FOVY_DEG = 60.0


@dataclass(frozen=True)
class Method:
    """A named estimator: the flow behind the rigid-motion fit (None for the paper's
    grid mean alone) and whether the paper's full-frame Farneback grid mean is computed."""

    name: str
    flow: str | None
    flow_params: dict = field(default_factory=dict)
    paper: bool = False

    @property
    def units(self) -> str:
        return "px/s^2" if self.flow is None else "m/s^2"

    def make(self) -> tuple[Callable | None, Callable | None]:
        fit = make_flow(self.flow, **self.flow_params) if self.flow else None
        return fit, (Farneback() if self.paper else None)


METHODS = {
    "paper": Method("paper", None, paper=True),
    "dis": Method("dis", "dis", {"preset": "medium"}),
    "farneback": Method("farneback", "farneback", {"levels": 4, "winsize": 21}),
    "lk": Method("lk", "lk"),
    "hs": Method("hs", "hs"),
}
DEFAULT_METHOD = "dis"


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; allowed: {', '.join(METHODS)}")
    return METHODS[name]


def video_camera(path, intrinsics: Intrinsics | None, cfg: MotionConfig,
                 strict: bool = True) -> tuple[VideoInfo, Intrinsics, Intrinsics]:
    """A video's ``probe`` info, its camera (``intrinsics_for``) and the pinhole the flow runs
    on (``working_intrinsics``)."""
    info = probe(path)
    k = intrinsics_for(info, intrinsics, strict=strict)
    return info, k, working_intrinsics(k, cfg)


def intrinsics_for(info: VideoInfo, intrinsics: Intrinsics | None, fovy_deg: float = DEFAULT_FOVY_DEG,
                   strict: bool = True) -> Intrinsics:
    """The intrinsics to use for a video: the given ones, rescaled if the video is a
    uniformly resized version of their frame size; a pinhole of ``fovy_deg`` if none are
    given, or (``strict=False``) if the video comes from another camera shape."""
    if intrinsics is None:
        return Intrinsics.from_fov(info.width, info.height, fovy_deg)
    if (intrinsics.width, intrinsics.height) == (info.width, info.height):
        return intrinsics
    s = info.width / intrinsics.width
    if abs(info.height - intrinsics.height * s) > 1:
        if not strict:
            return Intrinsics.from_fov(info.width, info.height, fovy_deg)
        raise VideoError(f"{info.path}: {info.width}x{info.height} px does not match the "
                         f"intrinsics' {intrinsics.width}x{intrinsics.height} px")
    return intrinsics.scaled(s)


def working_intrinsics(k: Intrinsics, cfg: MotionConfig) -> Intrinsics:
    """The pinhole the flow and the motion fit run on: ``k`` without its lens distortion
    (frames are undistorted first), shrunk to at most ``cfg.max_height_px`` rows."""
    pinhole = dataclasses.replace(k, k1=0.0, k2=0.0)
    return pinhole.scaled(cfg.max_height_px / k.height) if k.height > cfg.max_height_px else pinhole


def undistorter(k: Intrinsics) -> Callable[[np.ndarray], np.ndarray]:
    """A function mapping a frame of a lens with radial distortion (k.k1, k.k2) to the
    pinhole image of the same intrinsics (one remap, ~0.4 ms at 320x240)."""
    cam = np.array([[k.fx, 0.0, k.cx - 0.5], [0.0, k.fy, k.cy - 0.5], [0.0, 0.0, 1.0]])  # OpenCV: centre of px 0
    maps = cv2.initUndistortRectifyMap(cam, np.array([k.k1, k.k2, 0.0, 0.0]), None, cam, (k.width, k.height),
                                       cv2.CV_16SC2)
    return lambda frame: cv2.remap(frame, *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def working_frames(path, k: Intrinsics, pinhole: Intrinsics, decoder: str = "auto",
                   prefetch: bool = True) -> Iterator[np.ndarray]:
    """Gray frames of the video at ``path`` (of intrinsics ``k``) as the flow sees them, at the
    size of ``pinhole`` (``working_intrinsics``) and undistorted. A video at its working size
    is decoded by OpenCV exactly as before; a larger one is shrunk while it decodes
    (``features.video.small_gray_frames``; ``decoder="opencv"``: OpenCV's decode, cvtColor and
    INTER_AREA, the older path) and undistorted after shrinking. ``prefetch`` decodes on a
    background thread, overlapping the flow."""
    size = (pinhole.width, pinhole.height)
    if size == (k.width, k.height):
        frames = gray_frames(path)
    elif decoder == "opencv":
        frames = (cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in gray_frames(path))
    elif decoder == "auto":
        frames = small_gray_frames(path, size)
    else:
        raise ValueError(f"unknown decoder {decoder!r}; allowed: auto, opencv")
    if k.k1 or k.k2:  # the lens of k, at the working size
        frames = map(undistorter(dataclasses.replace(pinhole, k1=k.k1, k2=k.k2)), frames)
    return prefetched(frames) if prefetch else frames


def uneven_clock(path) -> FrameClock | None:
    """The clock of a video whose presentation times drop or repeat frames; None for an
    evenly timed one (or one whose times cannot be read)."""
    times = frame_times(path)
    if times is None:
        return None
    clock = frame_clock(times)
    return None if clock.regular else clock


def video_motion(path, method: Method | str, *, intrinsics: Intrinsics | None = None, mount: Mount = Mount(),
                 fps: float | None = None, cfg: MotionConfig = MotionConfig(), min_frames: int = 8,
                 strict_intrinsics: bool = True, info: VideoInfo | None = None, complete: bool = True,
                 progress: Callable[[int], None] | None = None,
                 true_times: bool = True) -> tuple[pd.DataFrame, VideoInfo, Intrinsics]:
    """Camera motion of the video at ``path`` (see ``features.road_tracker.estimate_motion``) by
    ``method`` (a Method or a name in METHODS);
    ``info`` is the video's ``probe`` result if the caller already has it. With
    ``complete``, a video that decodes fewer frames than its container lists (truncated)
    is an error; otherwise the frames that decode are used. With ``true_times``, a video
    whose presentation times drop or repeat frames is put on a constant clock (the returned
    info says its rate and how many frames were dropped or repeated; features.timing);
    without, frame i is at i / fps (a given --fps overrides the container's times).
    """
    method = get_method(method) if isinstance(method, str) else method
    info = info or probe(path, fps)
    k = intrinsics_for(info, intrinsics, strict=strict_intrinsics)
    fit, paper = method.make()
    pinhole = working_intrinsics(k, cfg)
    frames = working_frames(path, k, pinhole)
    clock = uneven_clock(path) if true_times else None
    if clock is not None:  # true frame times: dropped frames leave ticks empty, duplicates are left out
        info = dataclasses.replace(info, fps=clock.fps, n_frames=clock.n_ticks, dropped_frames=clock.dropped,
                                   duplicate_frames=clock.duplicates)
        frames = (f for f, keep in zip(frames, clock.keep, strict=False) if keep)
    motion = estimate_motion(frames, info.fps, pinhole, mount, cfg, flow=fit, paper_flow=paper, progress=progress,
                             clock=clock)
    n_read = len(motion) + 1
    if n_read < min_frames:
        raise VideoError(f"{path}: {n_read} frames; at least {min_frames} are needed")
    if complete and info.n_frames and n_read < info.n_frames:
        raise VideoError(f"{path}: only {n_read} of the {info.n_frames} frames the container lists "
                         "decode; the file is truncated or corrupt")
    return motion, info, pinhole
