"""Video writing.

Default ``h264rgb``: lossless H.264 in RGB (libx264rgb, qp 0, ultrafast) through PyAV,
~0.9 ms a 320x240 frame and bit-exact, read back by OpenCV. ``ffv1`` (lossless,
Matroska) and ``mp4v`` (lossy MPEG-4) go through OpenCV's own writer; FFV1 costs ~6-7 ms a
frame, which is most of a drive's budget. See README "Video codec" for the measurements.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

#: codec name -> (file extension, backend)
CODECS = {"h264rgb": (".mp4", "av"), "ffv1": (".mkv", "cv2"), "mp4v": (".mp4", "cv2")}


def video_name(codec: str) -> str:
    return "video" + CODECS[codec][0]


class VideoWriter:
    """Writes RGB uint8 frames of (height, width, 3) to ``path`` at ``fps``."""

    def __init__(self, path: Path, fps: int, width: int, height: int, codec: str = "h264rgb"):
        if codec not in CODECS:
            raise ValueError(f"unknown codec {codec!r}; allowed: {', '.join(CODECS)}")
        self.path, self.size, self.codec = Path(path), (width, height), codec
        self.frames = 0
        if CODECS[codec][1] == "av":
            import av

            self._container = av.open(str(self.path), "w")
            self._stream = self._container.add_stream(
                "libx264rgb", rate=int(fps), options={"qp": "0", "preset": "ultrafast"})
            self._stream.width, self._stream.height = width, height
            self._stream.pix_fmt = "rgb24"
        else:
            fourcc = {"ffv1": "FFV1", "mp4v": "mp4v"}[codec]
            self._cv = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*fourcc), fps, self.size)
            if not self._cv.isOpened():
                raise RuntimeError(f"OpenCV cannot write {codec} video to {self.path}")

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape[1::-1] != self.size:
            raise ValueError(f"frame is {rgb.shape[1]}x{rgb.shape[0]}, writer expects {self.size}")
        if self.codec == "h264rgb":
            import av

            for packet in self._stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                self._container.mux(packet)
        else:
            self._cv.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> None:
        if self.codec == "h264rgb":
            for packet in self._stream.encode():
                self._container.mux(packet)
            self._container.close()
        else:
            self._cv.release()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
