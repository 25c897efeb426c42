"""Streaming grayscale frames from any video OpenCV can read, with clear errors.

Frames are yielded one at a time, so a video is never held in memory. The frame rate
comes from the container unless one is given; a missing or absurd rate is an error, and
so is a frame too small for optical flow. Raw elementary streams (``.h264``, ``.mjpeg``,
image pipes) store no rate: FFmpeg reports 25 Hz for them, which is a guess, so they need
``fps``. Colour (BGR, BGRA) and grayscale frames are all turned into uint8 gray. Videos
larger than the flow's working resolution are decoded by PyAV straight to small gray frames
(``small_gray_frames``), and ``prefetched`` overlaps decoding with the work on each frame.
"""

from __future__ import annotations

import itertools
import queue
import re
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

FPS_RANGE = (1.0, 1000.0)
MIN_SIZE = (64, 48)  # px, width x height: below this the flow pyramid has nothing to track
# FFmpeg demuxers of streams without timestamps, for which the reported rate is a default.
RATELESS_FORMATS = {"h264", "hevc", "mjpeg", "rawvideo", "image2", "image2pipe", "m4v", "mpegvideo"}


class VideoError(ValueError):
    """A video is missing, unreadable, empty, too short or has no usable frame rate."""


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    fps: float  # Hz
    width: int  # px
    height: int  # px
    n_frames: int  # from the container; may be 0 when the container does not say
    # Frames the presentation times show missing from the constant clock of ``fps``, and
    # second frames on one tick (left out); see features.timing.
    dropped_frames: int = 0
    duplicate_frames: int = 0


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
        n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
    finally:
        cap.release()
    if fps is None and (fmt := _rateless_format(path)):
        raise VideoError(f"{path}: a raw {fmt} stream stores no frame rate (FFmpeg guesses {rate:g} Hz); "
                         "give the true rate with --fps")
    if not (FPS_RANGE[0] <= rate <= FPS_RANGE[1]) or rate != rate:
        where = "--fps" if fps is not None else "the container's frame rate"
        raise VideoError(f"{path}: {where} is {rate:g} Hz; give a rate in "
                         f"[{FPS_RANGE[0]:g}, {FPS_RANGE[1]:g}] Hz with --fps")
    h, w = frame.shape[:2]
    if w < MIN_SIZE[0] or h < MIN_SIZE[1]:
        raise VideoError(f"{path}: {w}x{h} px is too small for optical flow; at least "
                         f"{MIN_SIZE[0]}x{MIN_SIZE[1]} px are needed")
    n = int(n) if 0 < n < 1e9 else 0  # raw streams report garbage counts
    return VideoInfo(path=path, fps=rate, width=w, height=h, n_frames=n)


def _rateless_format(path: Path) -> str | None:
    """The demuxer name if ``path`` is a raw stream with no stored frame rate."""
    import av

    try:
        with av.open(str(path)) as c:
            names = set(c.format.name.split(","))
    except (av.FFmpegError, OSError, ValueError):
        return None
    return next(iter(sorted(names & RATELESS_FORMATS)), None) or next(
        (n for n in sorted(names) if n.endswith("_pipe")), None)


def to_gray(frame: np.ndarray) -> np.ndarray:
    """uint8 grayscale from a BGR, BGRA or already-gray frame; 16-bit frames keep their
    high byte, float frames are read as [0, 1] or [0, 255]."""
    if frame.ndim == 2:
        gray = frame
    elif frame.shape[2] == 4:
        gray = cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
    else:
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    if gray.dtype == np.uint16:  # a fixed scale: a per-frame stretch would flicker and break the flow
        gray = (gray >> 8).astype(np.uint8)
    elif gray.dtype != np.uint8:
        gray = np.asarray(gray, dtype=np.float32)
        scale = 255.0 if np.nanmax(gray, initial=0.0) <= 1.0 else 1.0  # floats in [0, 1] or [0, 255]
        gray = np.clip(np.nan_to_num(gray * scale), 0, 255).astype(np.uint8)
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


def small_gray_frames(path: str | Path, size: tuple[int, int]) -> Iterator[np.ndarray]:
    """Yield uint8 grayscale frames shrunk to ``size`` (width, height px) for a video larger
    than the working resolution: PyAV decodes on frame threads and swscale converts and scales
    in one pass with its area filter (bilinear and bicubic alias, and the flow's fidelity drops
    with them; bench/bench_hd.py). Packets that fail to decode are skipped, as OpenCV skips
    them. A video PyAV cannot open or decode, or one with a display rotation (which OpenCV
    applies and swscale would not), goes through OpenCV's decode, cvtColor and INTER_AREA."""
    import av

    try:
        container = av.open(str(path))
        stream = container.streams.video[0]
    except (av.FFmpegError, OSError, ValueError, IndexError):
        container = None
    first = None
    if container is not None:
        stream.thread_type = "AUTO"
        frames = decoded(container, stream)
        first = next(frames, None)
    if first is None or getattr(first, "rotation", 0):
        if container is not None:
            container.close()
        yield from (cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in gray_frames(path))
        return
    try:
        for frame in itertools.chain([first], frames):
            yield frame.reformat(width=size[0], height=size[1], format="gray", interpolation="AREA").to_ndarray()
    finally:
        container.close()


def decoded(container, stream) -> Iterator:
    """PyAV frames of ``stream``; a packet that fails to decode is skipped and a read error ends
    the stream, as in OpenCV's reader."""
    import av

    packets = container.demux(stream)
    while True:
        try:
            packet = next(packets)
        except (StopIteration, av.FFmpegError, OSError):
            return
        try:
            yield from packet.decode()
        except av.FFmpegError:
            continue


#: mm: the 35 mm-equivalent focal lengths a tag may plausibly hold (8 mm fisheye to 300 mm tele).
FOCAL_35MM_RANGE = (8.0, 300.0)


def focal_length_35mm(path: str | Path) -> float | None:
    """The lens's 35 mm-equivalent focal length (mm) if the container or the video stream
    carries one (phones do: QuickTime's ``com.apple.quicktime.camera.focal_length.35mm_equivalent``;
    EXIF-style ``FocalLengthIn35mmFormat``); None otherwise."""
    import av

    try:
        with av.open(str(path)) as c:
            tags = {**dict(c.metadata), **(dict(c.streams.video[0].metadata) if c.streams.video else {})}
    except (av.FFmpegError, OSError, ValueError):
        return None
    for key, value in tags.items():
        k = key.lower().replace("_", "").replace(".", "")
        if "focal" in k and "35mm" in k:
            match = re.search(r"\d+(\.\d+)?", str(value))
            if match and FOCAL_35MM_RANGE[0] <= float(match.group()) <= FOCAL_35MM_RANGE[1]:
                return float(match.group())
    return None


def frame_times(path: str | Path) -> np.ndarray | None:
    """Presentation times (s from the first frame, sorted) of the video frames of ``path``,
    read from the packets without decoding; None if PyAV cannot read them or a packet has
    no timestamp (then the frames are taken as evenly spaced)."""
    import av

    try:
        with av.open(str(path)) as c:
            if not c.streams.video:
                return None
            s = c.streams.video[0]
            pts = [p.pts for p in c.demux(s) if p.size and not p.is_discard]
            base = float(s.time_base) if s.time_base else 0.0
    except (av.FFmpegError, OSError, ValueError):
        return None
    if len(pts) < 2 or any(v is None for v in pts) or base <= 0:
        return None
    t = np.sort(np.asarray(pts, dtype=float)) * base
    return t - t[0]


@dataclass(frozen=True)
class ContainerInfo:
    """What a video's container says, read without decoding: frames counted from packets,
    size (px) and the stream's average frame rate (Hz, 0 if it stores none)."""

    n_frames: int
    width: int
    height: int
    fps: float


def container_info(path: str | Path) -> ContainerInfo:
    """Count the video packets of ``path`` with PyAV (30-46x faster than decoding every frame,
    bench/bench_validate.py)."""
    import av

    try:
        with av.open(str(path)) as c:
            if not c.streams.video:
                raise VideoError(f"{path}: holds no video stream")
            s = c.streams.video[0]
            n = sum(1 for p in c.demux(s) if p.size)
            rate = float(s.average_rate) if s.average_rate else 0.0
            return ContainerInfo(n, s.codec_context.width, s.codec_context.height, rate)
    except (av.FFmpegError, OSError, ValueError) as exc:
        raise VideoError(f"{path}: not a readable video ({type(exc).__name__})") from None


def prefetched(items: Iterable, depth: int = 4) -> Iterator:
    """``items`` produced on a background thread, at most ``depth`` ahead of the consumer,
    so decoding overlaps the work on each item (libav and OpenCV release the GIL). The
    producer's exception is raised to the consumer; closing the iterator stops the thread."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def produce() -> None:
        it = iter(items)
        try:
            for item in it:
                while not stop.is_set():
                    try:
                        q.put((item, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put((done, None))
        except BaseException as exc:  # handed to the consumer
            q.put((done, exc))
        finally:
            if hasattr(it, "close"):
                it.close()  # e.g. a decoder generator releases its container here

    worker = threading.Thread(target=produce, name="prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item, exc = q.get()
            if item is done:
                if exc is not None:
                    raise exc
                return
            yield item
    finally:
        stop.set()
        while worker.is_alive():  # unblock a producer waiting on a full queue
            try:
                q.get_nowait()
            except queue.Empty:
                worker.join(0.05)
