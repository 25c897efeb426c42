"""Frames as they arrive: a camera, a device, a network stream or a file, for ``score --live``.

``open_source`` opens the source and reads its first frame (size and frame rate are known
before any work). ``LiveSource.frames(shrink)`` then starts a reader thread that decodes,
shrinks each frame to the flow's working size with ``shrink`` and hands it over through a
short queue. A live source (camera, device, stream, or a file with ``realtime``) never
waits for the consumer: when the queue is full the newest frame is dropped and counted,
so a slow machine loses frames, not time. A file read without ``realtime`` is read as
fast as it is consumed and loses nothing.

Each frame carries its stream time (s from the first frame: the container's presentation
time for files and streams, the arrival time for cameras), its arrival time on the
monotonic clock, from which latency is measured, and the quantizer its decoder reports
(features.codec; files and streams through PyAV, NaN for cameras and devices). The stream ends when the source ends,
fails, or stalls (no frame for ``stall_s``); ``end_reason`` says which.
"""

from __future__ import annotations

import math
import queue
import re
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from features.codec import export_quantizers, frame_qp
from features.video import FPS_RANGE, MIN_SIZE, VideoError, to_gray

#: URL schemes read by FFmpeg (through PyAV) as network streams.
STREAM_SCHEMES = ("rtsp", "rtsps", "rtmp", "http", "https", "udp", "tcp", "srt", "rtp")
#: After a hold, the backlog's room shrinks by one frame per this many arriving frames (see
#: LiveSource.release): a consumer 4/3 as fast as the source catches up without losing a frame.
DRAIN_EVERY = 3
#: s: a network stream that sends nothing for this long is given up (PyAV's read timeout).
READ_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class LiveFrame:
    """One frame as the consumer gets it: stream time (s), arrival on time.monotonic() (s),
    the shrunk uint8 gray image, and its quantizer (features.codec.frame_qp; NaN if none)."""

    t_s: float
    arrival_s: float
    image: np.ndarray
    qp: float = math.nan


def source_kind(spec: str) -> str:
    """``camera`` (an index such as 0), ``device`` (/dev/...), ``stream`` (a URL) or ``file``."""
    if re.fullmatch(r"\d{1,3}", spec):
        return "camera"
    if re.match(rf"({'|'.join(STREAM_SCHEMES)})://", spec, re.IGNORECASE):
        return "stream"
    if spec.startswith("/dev/"):
        return "device"
    return "file"


class LiveSource:
    """An open source; see the module docstring. ``width``, ``height`` (px) and ``fps`` (Hz,
    nominal) are the source's; ``dropped`` counts frames lost because the consumer was
    behind; ``frames_read`` those decoded; ``depth`` is how many frames may wait."""

    def __init__(self, spec: str, kind: str, reader: Iterator[tuple[float | None, object]], first,
                 fps: float, to_array: Callable[[object, tuple[int, int]], np.ndarray], close: Callable[[], None],
                 realtime: bool, stall_s: float, depth: int,
                 quantizer: Callable[[object], tuple[str, float]] | None = None):
        self.spec, self.kind, self.fps = spec, kind, fps
        self._reader, self._first, self._to_array, self._close = reader, first, to_array, close
        self._quantizer = quantizer
        self.codec = ""  # the quantizers' scale (features.codec), once a frame reported one
        h, w = to_array(first[1], None).shape[:2]
        self.width, self.height = int(w), int(h)
        self.live = kind != "file" or realtime
        self.realtime, self.stall_s = realtime, stall_s
        self.fixed_rate = False  # True: frame i is at i / fps, whatever its timestamp (--fps)
        self._queue: queue.Queue = queue.Queue()
        self.depth = self.capacity = depth  # frames queued at most (capacity: for now, see hold)
        self._holding = False
        self._arrivals_since_release = 0
        self._stop = threading.Event()
        self.dropped = 0
        self.frames_read = 0
        self.end_reason = ""
        self._thread: threading.Thread | None = None

    def hold(self, seconds: float) -> None:
        """Queue up to ``seconds`` of frames instead of dropping them, while the consumer is
        busy with a one-off task (a self-calibration), until ``release``."""
        self.capacity = max(self.depth, int(math.ceil(seconds * self.fps)))
        self._holding = True

    def release(self) -> None:
        """End a hold: the backlog may stay as it is now, and then shrinks by one frame per
        DRAIN_EVERY frames that arrive, so it is gone within DRAIN_EVERY times as many frames as
        it holds; a consumer too slow to catch up that fast loses frames instead of falling
        further behind."""
        self.capacity = max(self.depth, self._queue.qsize() + self.depth)
        self._arrivals_since_release = 0
        self._holding = False

    def stop(self) -> None:
        """Ask the reader to stop; ``frames`` ends at its next frame."""
        self._stop.set()

    def close(self) -> None:
        """Stop, and release the source now if no reader has started (the reader releases it
        when it ends)."""
        self._stop.set()
        if self._thread is None:
            self._close()
            self._close = lambda: None

    def frames(self, size: tuple[int, int], transform: Callable[[np.ndarray], np.ndarray] | None = None,
               stop: threading.Event | None = None) -> Iterator[LiveFrame]:
        """Frames shrunk to ``size`` (width, height px; area filter) and then ``transform``ed
        (an undistortion), until the source ends or stalls, or ``stop`` (or ``self.stop()``)
        is set."""
        self._thread = threading.Thread(target=self._read, args=(size, transform), daemon=True)
        self._thread.start()
        last = time.monotonic()
        try:
            while not self._stop.is_set() and not (stop is not None and stop.is_set()):
                try:
                    item = self._queue.get(timeout=0.1)
                except queue.Empty:
                    if time.monotonic() - last > self.stall_s:
                        self.end_reason = f"stalled: no frame for {self.stall_s:g} s"
                        return
                    continue
                if item is None:
                    return
                yield item
                last = time.monotonic()  # a stall is counted from when the consumer asks again
            self.end_reason = self.end_reason or "stopped"
        finally:
            self._stop.set()

    def _read(self, size: tuple[int, int], transform) -> None:
        t0 = wall0 = None
        count = 0
        try:
            items = _chain_first(self._first, self._reader)
            for t, raw in items:
                if self._stop.is_set():
                    break
                arrival = time.monotonic()
                t = count / self.fps if t is None or self.fixed_rate else t
                t0 = t if t0 is None else t0
                if self.realtime:  # a recording standing in for a camera
                    wall0 = arrival if wall0 is None else wall0
                    wait = wall0 + (t - t0) - arrival
                    if wait > 0 and self._stop.wait(wait):
                        break
                    arrival = time.monotonic()
                image = self._to_array(raw, size)
                if transform is not None:
                    image = transform(image)
                self.frames_read += 1
                count += 1
                codec, qp = self._quantizer(raw) if self._quantizer is not None else ("", math.nan)
                self.codec = self.codec or codec
                frame = LiveFrame(t - t0, arrival, image, qp)
                if not self._holding and self.capacity > self.depth:  # after a hold: see release
                    self._arrivals_since_release += 1
                    if self._arrivals_since_release % DRAIN_EVERY == 0:
                        self.capacity -= 1
                if self.live and self._queue.qsize() >= self.capacity:
                    self.dropped += 1  # the consumer is behind: a live source does not wait
                    continue
                while not self.live and self._queue.qsize() >= self.capacity and not self._stop.is_set():
                    time.sleep(0.005)  # a file is read as fast as it is consumed
                self._queue.put(frame)
            self.end_reason = self.end_reason or "the source ended"
        except Exception as exc:  # a network or device error ends the stream, with the reason
            # FFmpeg reads a stream's closed connection as an I/O error: for a stream that is its end.
            what = "the stream closed" if self.kind == "stream" else "the source failed"
            self.end_reason = self.end_reason or f"{what} ({_first_line(exc)})"
        finally:
            self._close()
            self._queue.put(None)


def _chain_first(first, rest: Iterator) -> Iterator:
    yield first
    yield from rest


def open_source(spec: str, fps: float | None = None, realtime: bool = False, stall_s: float = READ_TIMEOUT_S,
                depth: int = 8) -> LiveSource:
    """Open ``spec`` (see ``source_kind``) and read its first frame, or one VideoError line.
    ``fps`` (Hz) replaces a missing or wrong rate, and frame i is then at i / fps."""
    kind = source_kind(spec)
    if kind == "file" and not Path(spec).is_file():
        raise VideoError(f"{spec}: no such video file, camera index, device or stream URL")
    if realtime and kind != "file":
        raise VideoError(f"{spec}: --realtime paces a file; a {kind} is live already")
    quantizer = None
    if kind in ("camera", "device"):
        reader, first, rate, to_array, close = _open_opencv(spec, kind)
    else:
        reader, first, rate, to_array, close = _open_pyav(spec, kind)
        quantizer = frame_qp
    rate = float(fps) if fps is not None else rate
    if not (math.isfinite(rate) and FPS_RANGE[0] <= rate <= FPS_RANGE[1]):
        close()
        raise VideoError(f"{spec}: the source states no usable frame rate ({rate:g} Hz); give --fps")
    source = LiveSource(spec, kind, reader, first, rate, to_array, close, realtime, stall_s, depth, quantizer)
    source.fixed_rate = fps is not None
    if source.width < MIN_SIZE[0] or source.height < MIN_SIZE[1]:
        close()
        raise VideoError(f"{spec}: {source.width}x{source.height} px is too small for optical flow "
                         f"(at least {MIN_SIZE[0]}x{MIN_SIZE[1]})")
    return source


def _open_pyav(spec: str, kind: str):
    """A file or network stream through PyAV: (reader, first item, rate, to_array, close)."""
    import av

    try:
        container = av.open(spec, timeout=(2 * READ_TIMEOUT_S, READ_TIMEOUT_S) if kind == "stream" else None)
    except (av.FFmpegError, OSError, ValueError) as exc:
        raise VideoError(f"{spec}: cannot open the {kind} ({_first_line(exc)})") from None
    try:
        stream = container.streams.video[0]
    except IndexError:
        container.close()
        raise VideoError(f"{spec}: the {kind} has no video") from None
    export_quantizers(stream)
    rate = float(stream.average_rate or stream.guessed_rate or 0.0)

    def frames():
        try:
            for packet in container.demux(stream):
                for frame in packet.decode():
                    yield frame.time, frame
        except (av.FFmpegError, OSError):  # a stream's end: first the frames the decoder's threads hold
            for frame in stream.codec_context.decode(None):
                yield frame.time, frame
            raise

    reader = frames()
    try:
        first = next(reader)
    except (StopIteration, av.FFmpegError, OSError):
        container.close()
        raise VideoError(f"{spec}: the {kind} sends no readable frame") from None

    def to_array(frame, size):
        if size is None:
            return np.empty((frame.height, frame.width), np.uint8)
        return frame.reformat(width=size[0], height=size[1], format="gray", interpolation="AREA").to_ndarray()

    return reader, first, rate, to_array, container.close


def _open_opencv(spec: str, kind: str):
    """A camera index or a device through OpenCV; frames are timed by their arrival."""
    quiet = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # its warnings would add lines to ours
    try:
        cap = cv2.VideoCapture(int(spec) if kind == "camera" else spec)
    finally:
        cv2.utils.logging.setLogLevel(quiet)
    if not cap.isOpened():
        raise VideoError(f"{spec}: cannot open the {kind}")
    ok, image = cap.read()
    if not ok or image is None:
        cap.release()
        raise VideoError(f"{spec}: the {kind} sends no frame")
    rate = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    t_first = time.monotonic()

    def frames():
        while True:
            ok, img = cap.read()
            if not ok or img is None:
                return
            yield time.monotonic() - t_first, img

    def to_array(img, size):
        gray = to_gray(img)
        if size is None or (gray.shape[1], gray.shape[0]) == tuple(size):
            return gray
        return cv2.resize(gray, size, interpolation=cv2.INTER_AREA)

    return frames(), (0.0, image), rate, to_array, cap.release


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0][:200] if text else type(exc).__name__
