"""Video writing. Measured on a rendered 320x240 drive (README "Video codec"):

| codec | writer | ms/frame | MB/s | grey error (levels, mean / max) |
| h264 (default) | PyAV libx264 yuv444p qp 0 | 2.5 | 1.4 | 0.14 / 1 |
| h264rgb | PyAV libx264rgb qp 0 | 2.4 | 3.1 | 0 / 0 (bit-exact) |
| ffv1 | OpenCV FFV1 (.mkv) | 4.5-6.7 | 1.7 | 0 / 0 |
| mp4v | OpenCV MPEG-4 part 2 | 1.5 | 0.3 | lossy |
| h264lossy crf 18 | PyAV libx264 yuv420p superfast | 1.7 | 0.22 | 2.3 mean |
| h264lossy crf 23 | same | 1.7 | 0.12 | 3.3 mean |
| h264lossy crf 28 | same | 1.3 | 0.064 | 4.7 mean |
| h264lossy crf 35 | same | 1.1 | 0.021 | 7.4 mean |
| h264lossy crf 23 | ultrafast / veryfast / fast / medium | 0.8 / 2.8 / 5.5 / 6.2 | 0.18 / 0.09 | 3.5-3.1 mean |

``h264`` is lossless in luma, which is all the optical flow reads, at half the size of
RGB-lossless. ``h264lossy`` is what dashcams record: 4:2:0 chroma, constant quality ``crf``,
a keyframe every second (ms/frame is CPU time, libx264's threads included). At 1280x720,
crf 23 costs 6.8 / 16 / 30 ms/frame (ultrafast / superfast / veryfast) for 1.2 / 0.77 /
0.61 MB/s. Every codec here is read back by OpenCV's bundled FFmpeg.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sim import OutputError

#: codec name -> (file extension, backend)
CODECS = {"h264": (".mp4", "av"), "h264rgb": (".mp4", "av"), "ffv1": (".mkv", "cv2"),
          "mp4v": (".mp4", "cv2"), "h264lossy": (".mp4", "av")}
DEFAULT_CODEC = "h264"
_AV = {"h264": ("libx264", "yuv444p"), "h264rgb": ("libx264rgb", "rgb24"), "h264lossy": ("libx264", "yuv420p")}
DEFAULT_CRF, DEFAULT_PRESET = 23, "superfast"
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow")


def video_name(codec: str) -> str:
    return "video" + CODECS[codec][0]


def _av_options(codec: str, fps: int, width: int, height: int, crf: int | None,
                preset: str | None) -> dict[str, str]:
    """libx264 options: lossless (qp 0) or, for ``h264lossy``, constant quality ``crf`` (0-51,
    higher is smaller and worse) at ``preset`` with a keyframe every second, as dashcams record."""
    if codec != "h264lossy":
        return {"qp": "0", "preset": "ultrafast"}
    crf, preset = DEFAULT_CRF if crf is None else crf, DEFAULT_PRESET if preset is None else preset
    if not 0 <= crf <= 51:
        raise ValueError(f"crf {crf} is outside the allowed range [0, 51]")
    if preset not in X264_PRESETS:
        raise ValueError(f"unknown x264 preset {preset!r}; allowed: {', '.join(X264_PRESETS)}")
    if width % 2 or height % 2:
        raise ValueError(f"h264lossy (yuv420p) needs an even frame size, got {width}x{height}")
    return {"crf": str(int(crf)), "preset": preset, "g": str(max(int(fps), 1))}


class VideoWriter:
    """Writes RGB uint8 frames of (height, width, 3) to ``path`` at ``fps``. ``crf`` and
    ``preset`` set the quality of ``h264lossy`` (defaults DEFAULT_CRF, DEFAULT_PRESET)."""

    def __init__(self, path: Path, fps: int, width: int, height: int, codec: str = DEFAULT_CODEC,
                 crf: int | None = None, preset: str | None = None):
        if codec not in CODECS:
            raise ValueError(f"unknown codec {codec!r}; allowed: {', '.join(CODECS)}")
        if codec != "h264lossy" and (crf is not None or preset is not None):
            raise ValueError(f"crf and preset apply only to codec h264lossy, not {codec!r}")
        self.path, self.size, self.codec = Path(path), (width, height), codec
        self.frames = 0
        if CODECS[codec][1] == "av":
            import av

            options = _av_options(codec, fps, width, height, crf, preset)
            self._container = av.open(str(self.path), "w")
            encoder, pix_fmt = _AV[codec]
            self._stream = self._container.add_stream(encoder, rate=int(fps), options=options)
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
