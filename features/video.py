"""Streaming grayscale frames from any video OpenCV can read, with clear errors.

Frames are yielded one at a time, so a video is never held in memory. The frame rate
comes from the container unless one is given; a missing or absurd rate is an error.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

FPS_RANGE = (1.0, 1000.0)


class VideoError(ValueError):
    """A video is missing, unreadable, empty, too short or has no usable frame rate."""


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    fps: float  # Hz
    width: int  # px
    height: int  # px
    n_frames: int  # from the container; may be 0 when the container does not say


def probe(path: str | Path, fps: float | None = None) -> VideoInfo:
    """Open ``path`` and read its size and frame rate (Hz); ``fps`` overrides the rate."""
    path = Path(path)
    if not path.is_file():
        raise VideoError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise VideoError(f"{path}: not a video OpenCV can read")
        ok, frame = cap.read()
        if not ok or frame is None:
            raise VideoError(f"{path}: the video has no readable frames")
        rate = float(fps) if fps is not None else float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    finally:
        cap.release()
    if not (FPS_RANGE[0] <= rate <= FPS_RANGE[1]) or rate != rate:
        where = "--fps" if fps is not None else "the container's frame rate"
        raise VideoError(f"{path}: {where} is {rate:g} Hz; give a rate in "
                         f"[{FPS_RANGE[0]:g}, {FPS_RANGE[1]:g}] Hz with --fps")
    return VideoInfo(path=path, fps=rate, width=frame.shape[1], height=frame.shape[0], n_frames=max(n, 0))


def to_gray(frame: np.ndarray) -> np.ndarray:
    """uint8 grayscale from a BGR, BGRA or already-gray frame."""
    if frame.ndim == 2:
        gray = frame
    elif frame.shape[2] == 4:
        gray = cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
    else:
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if gray.dtype != np.uint8:
        gray = cv2.normalize(gray, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return gray


def gray_frames(path: str | Path) -> Iterator[np.ndarray]:
    """Yield uint8 grayscale frames."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise VideoError(f"{path}: not a video OpenCV can read")
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield to_gray(frame)
    finally:
        cap.release()
