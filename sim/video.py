"""Video writing. Lossless FFV1 in Matroska by default; mp4v is the lossy option."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

CODECS = {"ffv1": ("FFV1", ".mkv"), "mp4v": ("mp4v", ".mp4")}


def video_name(codec: str) -> str:
    return "video" + CODECS[codec][1]


class VideoWriter:
    """Writes RGB uint8 frames of (height, width, 3) to ``path`` at ``fps``."""

    def __init__(self, path: Path, fps: float, width: int, height: int, codec: str = "ffv1"):
        fourcc, _ = CODECS[codec]
        self.path = Path(path)
        self.size = (width, height)
        self._w = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*fourcc), fps, self.size)
        if not self._w.isOpened():
            raise RuntimeError(f"OpenCV cannot write {codec} video to {self.path}")
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape[1::-1] != self.size:
            raise ValueError(f"frame is {rgb.shape[1]}x{rgb.shape[0]}, writer expects {self.size}")
        self._w.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> None:
        self._w.release()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
