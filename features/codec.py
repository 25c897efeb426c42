"""How hard a video was compressed: the quantizer its decoder reports per frame, read without
optical flow.

At a high H.264 quantizer the encoder drops the small frame-to-frame shifts a camera's pitch
and heave make (a fraction of a pixel): coding them costs more bits than the error they leave.
The decoded frames then move less than the camera did, and no flow can read back what is not
in them. ``bench/bench_codec_qp.py`` measures it on the shift suite: at ``H264_QP_LIMIT`` or above
the far field of the decoded frames itself follows the true pitch at a fraction of its size,
and the camera's a_z loses most of its amplitude.

FFmpeg's decoders export the quantizers as frame side data (``export_side_data venc_params``):
H.264 the QP (0-51 at 8 bits) of every macroblock; MPEG-1/2/4 part 2 (OpenCV's ``mp4v``) its
blocks' quantizer on another scale, reported but not judged; VP9 its blocks on a scale of its
own, not read (its codec is named, its figures NaN); most other codecs (FFV1, HEVC, AV1)
nothing.
The frame's figure is the mean over its blocks, so it follows the rate control whether the
encoder aims at a constant quality (CRF) or a bitrate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from features.timing import FrameClock
from features.video import decoded

#: H.264 QP, a frame's mean over its blocks and then the median over SMOOTH_S: at this or
#: above the codec keeps too little of the camera's small motion to measure
#: (bench/bench_codec_qp.py: on the shift suite's drives of median QP 42-51 the decoded frames
#: follow a fifth of the true pitch, at 41 or less nearly all of it). Found on the simulator's
#: encoder (x264 superfast, B-frames); others keep the motion to QP 45 and lose it from 46
#: (bench/bench_codec_settings.py), so for them the limit is cautious.
H264_QP_LIMIT = 42.0
#: s: the running median's span, so that B-frames (coded coarser than the P-frames they sit
#: between) and keyframes (finer) do not count alone.
SMOOTH_S = 1.0
#: Warn when at least this share of a video's frames is coded at or above the limit.
MIN_OVER_SHARE = 0.1

#: Bytes into FFmpeg's AVVideoBlockParams (int src_x, src_y, w, h; int32 delta_qp) of the
#: block's QP offset from the frame's.
_DELTA_QP_AT = 16
#: FFmpeg's AVVideoEncParamsType names, as PyAV reports them, to the names used here.
_CODECS = {"H264": "h264", "MPEG2": "mpeg", "VP9": "vp9"}


@dataclass(frozen=True)
class Quantizers:
    """A video's quantizer per decoded frame: ``qp`` the mean over the frame's blocks (NaN
    where the decoder exported none); ``codec`` the scale it is on ("h264", "mpeg"; "vp9" with
    NaN figures), "" when the decoder exports none; ``times`` each frame's time (s from the
    first frame) on the clock the flow reads it at, or None for frames at i / ``fps`` (Hz)."""

    codec: str
    qp: np.ndarray
    fps: float = 30.0
    times: np.ndarray | None = None

    @property
    def judged(self) -> bool:
        """True if the quantizers are on the H.264 scale H264_QP_LIMIT is measured on."""
        return self.codec == "h264" and bool(np.isfinite(self.qp).any())

    def frame_times(self) -> np.ndarray:
        """Each frame's time (s from the first frame)."""
        return np.asarray(self.times, float) if self.times is not None else np.arange(self.qp.size) / self.fps

    @cached_property
    def smoothed(self) -> np.ndarray:
        """Per frame, the median of the quantizers of the frames within SMOOTH_S centred on it
        (in time, so a variable frame rate or dropped frames do not stretch it; frames without
        one are left out of it; NaN where no frame near has one). Computed once: the warning,
        the record and the steps' marks all read it."""
        import pandas as pd

        q = pd.Series(self.qp, index=pd.to_timedelta(self.frame_times(), unit="s"))
        return q.rolling(pd.Timedelta(seconds=SMOOTH_S), center=True, min_periods=1).median().to_numpy()

    def over_share(self) -> float | None:
        """Share of the frames with a quantizer whose smoothed one is at or above
        H264_QP_LIMIT; None unless judged."""
        if not self.judged:
            return None
        return float(np.mean(self.smoothed[np.isfinite(self.qp)] >= H264_QP_LIMIT))

    def coarse_at(self, t: np.ndarray) -> np.ndarray:
        """Per time ``t`` (s from the first frame): True where the frame nearest in time has a
        smoothed quantizer at or above H264_QP_LIMIT, so the codec left too little of the
        camera's motion there to read a smooth road as measured; False at a NaN time, and
        everywhere unless judged (quantizers not read, or not on the H.264 scale)."""
        t = np.asarray(t, float)
        if not self.judged:
            return np.zeros(t.shape, bool)
        ft, smooth, x = self.frame_times(), self.smoothed, np.nan_to_num(t)
        frame = np.zeros(t.shape, int)
        if len(ft) > 1:
            right = np.clip(np.searchsorted(ft, x), 1, len(ft) - 1)
            frame = np.where(x - ft[right - 1] <= ft[right] - x, right - 1, right)
        return np.isfinite(t) & (np.nan_to_num(smooth[frame], nan=0.0) >= H264_QP_LIMIT)

    def record(self) -> dict:
        """The figures score writes to calibration.json."""
        finite = self.qp[np.isfinite(self.qp)]
        return {"codec": self.codec or None, "frames": int(self.qp.size),
                "qp_median": float(np.median(finite)) if finite.size else None,
                "qp_limit": H264_QP_LIMIT if self.judged else None, "over_limit_share": self.over_share(),
                "warning": codec_warning(self)}


def frame_quantizers(path: str | Path, fps: float | None = None,
                     progress: Callable[[int], object] | None = None, clock: FrameClock | None = None) -> Quantizers:
    """The quantizer of every frame of ``path``: the mean over its blocks of the QP each was
    coded with (H.264: the picture's QP with its slice and macroblock offsets). One extra
    decode: about 0.17, 0.38 and 1.1 ms per 320x240, 640x480 and 1280x720 frame. A video PyAV
    cannot open or decode gives no quantizers (codec ""); a frame without them is NaN.
    Decoded frame k is at its tick of ``clock`` (features.extract.uneven_clock: where score's
    flow puts the frames of a video that drops or repeats frames), else at k / ``fps`` (Hz;
    default the stream's rate). ``progress`` is called with 1 per decoded frame."""
    import av

    qp, codec, rate = [], "", 30.0
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError, ValueError):
        return Quantizers("", np.empty(0))
    try:
        stream = container.streams.video[0]
        if stream.codec_context is None:  # no decoder for it
            return Quantizers("", np.empty(0))
        rate = float(fps or stream.average_rate or stream.guessed_rate or 30.0)
        export_quantizers(stream)
        for frame in decoded(container, stream):
            name, value = frame_qp(frame)
            codec = codec or name
            qp.append(value)
            if progress is not None:
                progress(1)
    except (av.FFmpegError, OSError, IndexError):
        pass  # a read error ends the stream, as in the flow's reader
    finally:
        container.close()
    qp = np.asarray(qp, float)
    if clock is None:
        return Quantizers(codec, qp, rate)
    qp[:len(clock.keep)][~clock.keep[:len(qp)]] = np.nan  # a second frame on a tick: the flow leaves it out
    return Quantizers(codec, qp, rate, clock_times(clock, len(qp)))


def export_quantizers(stream) -> None:
    """Have the decoder of a PyAV video ``stream`` (not yet decoding) export each frame's block
    quantizers (frame_qp). It decodes on slice threads: with frame threads FFmpeg hands some
    frames another frame's side data."""
    stream.codec_context.options = {"export_side_data": "venc_params"}
    stream.thread_type = "SLICE"


def frame_qp(frame) -> tuple[str, float]:
    """(codec, quantizer) of a PyAV frame decoded after export_quantizers: the mean over its
    blocks of the QP each was coded with (H.264: the picture's QP with its slice and macroblock
    offsets; of more than 8 bits put on the 8-bit scale, FFmpeg adding 6 per extra bit);
    ("", NaN) for a frame without them."""
    from av.sidedata.sidedata import Type

    params = frame.side_data.get(Type.VIDEO_ENC_PARAMS)
    if params is None:
        return "", np.nan
    codec = _CODECS.get(params.codec_type.name, params.codec_type.name.lower())
    if codec not in ("h264", "mpeg") or not params.nb_blocks:  # VP9's blocks are on another scale
        return codec, np.nan
    # The blocks' own QPs, read straight from FFmpeg's array of AVVideoBlockParams (PyAV's
    # qp_map builds an object per block: 1 ms a 1280x720 frame against 0.02 ms): ``params.qp``
    # alone is the stream's starting QP (H.264's pic_init_qp), the same on every frame
    # whatever the rate control did.
    raw = np.frombuffer(params, np.uint8)
    start, size, n = params.blocks_offset, params.block_size, params.nb_blocks
    if size < _DELTA_QP_AT + 4 or len(raw) < start + n * size:  # not the layout this reads
        return codec, np.nan
    delta = raw[start:start + n * size].reshape(n, size)[:, _DELTA_QP_AT:_DELTA_QP_AT + 4]
    value = params.qp + float(np.mean(np.ascontiguousarray(delta).view(np.int32)))
    if codec == "h264":
        value -= 6 * (frame.format.components[0].bits - 8)
    return codec, value


def clock_times(clock: FrameClock, n: int) -> np.ndarray:
    """Times (s) of the first ``n`` decoded frames on ``clock``: each frame's tick, and past the
    ticks the clock lists (a container that times fewer frames than decode) one tick each."""
    ticks = np.asarray(clock.slots[:n], float)
    extra = ticks[-1] + 1 + np.arange(n - len(ticks)) if len(ticks) else np.arange(n, dtype=float)
    return np.concatenate([ticks, extra]) * clock.period_s


def codec_warning(q: Quantizers) -> str | None:
    """One line when at least MIN_OVER_SHARE of the frames are coded at or above
    H264_QP_LIMIT, else None."""
    share = q.over_share()
    if share is None or share < MIN_OVER_SHARE:
        return None
    return (f"H.264 quantizer QP {H264_QP_LIMIT:g} or more (median over {SMOOTH_S:g} s) on {share:.0%} of the "
            f"video (median QP {np.nanmedian(q.qp):.0f}): the codec dropped most of the camera's small motion there, "
            "so defects are missed and the road reads smoother than it is (bench/bench_codec_qp.py); record at a "
            "higher bitrate")
