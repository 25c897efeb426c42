"""Video writing. Measured on a rendered 320x240 drive (README "Video codec"):

| codec | writer | ms/frame | MB/s | grey error (levels, mean / max) |
| h264 (default) | PyAV libx264 yuv444p qp 0 | 2.5 | 1.4 | 0.14 / 1 |
| h264rgb | PyAV libx264rgb qp 0 | 2.4 | 3.1 | 0 / 0 (bit-exact) |
| ffv1 | OpenCV FFV1 (.mkv) | 4.5-6.7 | 1.7 | 0 / 0 |
| mp4v | OpenCV MPEG-4 part 2 | 1.5 | 0.3 | lossy |

``h264`` is lossless in luma, which is all the optical flow reads, at half the size of
RGB-lossless. Every codec here is read back by OpenCV's bundled FFmpeg.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sim import OutputError

#: codec name -> (file extension, backend)
CODECS = {"h264": (".mp4", "av"), "h264rgb": (".mp4", "av"), "ffv1": (".mkv", "cv2"),
          "mp4v": (".mp4", "cv2")}
DEFAULT_CODEC = "h264"
_AV = {"h264": ("libx264", "yuv444p"), "h264rgb": ("libx264rgb", "rgb24")}


def video_name(codec: str) -> str:
    return "video" + CODECS[codec][0]


class VideoWriter:
    """Writes RGB uint8 frames of (height, width, 3) to ``path`` at ``fps``."""

    def __init__(self, path: Path, fps: int, width: int, height: int, codec: str = DEFAULT_CODEC):
        if codec not in CODECS:
            raise ValueError(f"unknown codec {codec!r}; allowed: {', '.join(CODECS)}")
        self.path, self.size, self.codec = Path(path), (width, height), codec
        self.frames = 0
        if CODECS[codec][1] == "av":
            import av

            self._container = av.open(str(self.path), "w")
            encoder, pix_fmt = _AV[codec]
            self._stream = self._container.add_stream(
                encoder, rate=int(fps), options={"qp": "0", "preset": "ultrafast"})
            self._stream.width, self._stream.height = width, height
            self._stream.pix_fmt = pix_fmt
        else:
            fourcc = {"ffv1": "FFV1", "mp4v": "mp4v"}[codec]
            self._cv = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*fourcc), fps, self.size)
            if not self._cv.isOpened():
                raise OutputError(f"OpenCV cannot write {codec} video to {self.path}")

    def write(self, rgb: np.ndarray) -> None:
        if rgb.shape[1::-1] != self.size:
            raise ValueError(f"frame is {rgb.shape[1]}x{rgb.shape[0]}, writer expects {self.size}")
        if self.codec in _AV:
            import av

            for packet in self._stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                self._container.mux(packet)
        else:
            self._cv.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> None:
        if self.codec in _AV:
            for packet in self._stream.encode():
                self._container.mux(packet)
            self._container.close()
        else:
            self._cv.release()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
