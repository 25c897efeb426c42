"""The fast path for videos above the working resolution (features.video.small_gray_frames),
checked against OpenCV's decode, cvtColor(BGR2GRAY) and INTER_AREA on short videos written here."""

from __future__ import annotations

import threading

import av
import cv2
import numpy as np
import pytest

from features.extract import working_frames, working_intrinsics
from features.motion import Intrinsics, MotionConfig
from features.video import VideoError, gray_frames, prefetched, small_gray_frames

#: Gray levels: the most the mean absolute difference to OpenCV's path may be. Measured: 1.12 on
#: H.264 yuv420p (nearly all of it a constant +1.1 offset: swscale and OpenCV expand the
#: limited-range luma differently; 0.41 without it, max 3), 0.22 on ffv1 yuv444p, 0.04 on raw gray.
MAX_MAD = 1.5
MAX_MAD_WITHOUT_OFFSET = 0.6


def pattern(i: int, w: int, h: int) -> np.ndarray:
    """An RGB texture moving 3 px down and 2 px right per frame."""
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.random((h + 80, w + 60)).astype(np.float32), (0, 0), 3.0)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)  # full contrast
    y, x = 3 * i, 2 * i
    g = base[y:y + h, x:x + w]
    return np.dstack([g, 255 - g, (g // 2) + 60])


def write_video(path, w: int, h: int, n: int = 20, codec: str = "libx264", pix_fmt: str = "yuv420p",
                options: dict | None = None):
    with av.open(str(path), "w") as c:
        s = c.add_stream(codec, rate=30, options=options or {})
        s.width, s.height, s.pix_fmt = w, h, pix_fmt
        for i in range(n):
            frame = av.VideoFrame.from_ndarray(pattern(i, w, h), format="rgb24")
            for p in s.encode(frame):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def opencv_small(path, size):
    return [cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in gray_frames(path)]


def mad(a: list[np.ndarray], b: list[np.ndarray]) -> float:
    return float(np.mean([np.abs(x.astype(np.int16) - y).mean() for x, y in zip(a, b, strict=True)]))


@pytest.mark.parametrize(("w", "h", "codec", "pix_fmt", "size"), [
    (1280, 720, "libx264", "yuv420p", (640, 360)),   # HD H.264, as dashcams write it
    (721, 483, "ffv1", "yuv444p", (537, 360)),       # odd size, shrunk by a non-integer factor
    (800, 600, "rawvideo", "gray", (480, 360)),      # grayscale raw frames
])
def test_small_frames_match_opencv(tmp_path, w, h, codec, pix_fmt, size):
    path = write_video(tmp_path / ("v.mp4" if codec == "libx264" else "v.mkv"), w, h, codec=codec, pix_fmt=pix_fmt)
    fast, ref = list(small_gray_frames(path, size)), opencv_small(path, size)
    assert len(fast) == len(ref) == 20
    assert all(f.shape == (size[1], size[0]) and f.dtype == np.uint8 for f in fast)
    assert mad(fast, ref) < MAX_MAD
    offset = np.mean([f.mean() - r.mean() for f, r in zip(fast, ref, strict=True)])
    assert np.mean([np.abs(f - r.astype(float) - offset).mean() for f, r in zip(fast, ref, strict=True)]) \
        < MAX_MAD_WITHOUT_OFFSET
    moved = np.abs(fast[0].astype(int) - fast[10]).mean()  # the frames are not all alike
    assert moved > 4 * MAX_MAD


def test_truncated_video_gives_the_frames_opencv_gives(tmp_path):
    path = write_video(tmp_path / "v.mkv", 1280, 720, n=30, options={"g": "10"})
    cut = tmp_path / "cut.mkv"  # Matroska: readable up to the cut
    data = path.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    n_ref = len(opencv_small(cut, (640, 360)))
    assert 0 < n_ref < 30
    assert sum(1 for _ in small_gray_frames(cut, (640, 360))) == n_ref


def test_a_file_pyav_cannot_open_falls_back_to_opencv(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 100)
    with pytest.raises(VideoError, match="not a video OpenCV can read"):
        next(small_gray_frames(junk, (640, 360)))


def test_a_video_at_its_working_size_decodes_exactly_as_before(tmp_path):
    path = write_video(tmp_path / "v.mp4", 320, 240)
    k = Intrinsics.from_fov(320, 240, 60.0)
    pinhole = working_intrinsics(k, MotionConfig())
    new = list(working_frames(path, k, pinhole))
    old = list(gray_frames(path))
    assert len(new) == len(old) == 20
    assert all(np.array_equal(a, b) for a, b in zip(new, old, strict=True))


def test_working_frames_of_hd_are_at_the_working_size_with_both_decoders(tmp_path):
    path = write_video(tmp_path / "v.mp4", 1280, 720)
    k = Intrinsics.from_fov(1280, 720, 60.0)
    pinhole = working_intrinsics(k, MotionConfig())
    fast = list(working_frames(path, k, pinhole))
    old = list(working_frames(path, k, pinhole, decoder="opencv", prefetch=False))
    assert (pinhole.width, pinhole.height) == (640, 360)
    assert [f.shape for f in fast] == [f.shape for f in old] == [(360, 640)] * 20
    assert mad(fast, old) < MAX_MAD
    with pytest.raises(ValueError, match="unknown decoder"):
        working_frames(path, k, pinhole, decoder="gpu")


def test_prefetched_keeps_order_raises_the_producers_error_and_stops_when_closed():
    assert list(prefetched(iter(range(50)), depth=3)) == list(range(50))

    def failing():
        yield 1
        raise VideoError("broken at frame 2")

    it = prefetched(failing())
    assert next(it) == 1
    with pytest.raises(VideoError, match="broken at frame 2"):
        next(it)

    closed = threading.Event()

    def endless():
        try:
            i = 0
            while True:
                yield i
                i += 1
        finally:
            closed.set()

    it = prefetched(endless(), depth=2)
    assert [next(it) for _ in range(5)] == [0, 1, 2, 3, 4]
    it.close()
    assert closed.wait(2.0)


def test_a_rotated_video_is_upright_as_opencv_reads_it(tmp_path):
    path = tmp_path / "phone.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 1280, 720, "yuv420p"
        s.set_display_rotation(90)
        for i in range(20):
            for p in s.encode(av.VideoFrame.from_ndarray(pattern(i, 1280, 720), format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    ref = list(gray_frames(path))
    h, w = ref[0].shape
    assert (w, h) == (720, 1280)  # OpenCV applies the rotation; PyAV's frames would be 1280x720
    size = (round(w * 360 / h), 360)
    fast, small = list(small_gray_frames(path, size)), [cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in ref]
    assert len(fast) == len(small) == 20
    assert mad(fast, small) < MAX_MAD
