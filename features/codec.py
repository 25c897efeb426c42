"""How hard a video was compressed: the quantizer its decoder reports per frame, read without
optical flow.

At a high H.264 quantizer the encoder drops the small frame-to-frame shifts a camera's pitch
and heave make (a fraction of a pixel): coding them costs more bits than the error they leave.
The decoded frames then move less than the camera did, and no flow can read back what is not
in them. ``bench/bench_codec_qp.py`` measures it on the shift suite: above ``H264_QP_LIMIT``
the far field of the decoded frames itself follows the true pitch at a fraction of its size,
and the camera's a_z loses most of its amplitude.

FFmpeg's decoders export the quantizers as frame side data (``export_side_data venc_params``):
H.264 its QP (0-51) per frame and per macroblock; MPEG-1/2/4 part 2 (OpenCV's ``mp4v``) a qscale (1-31) on
another scale, which is reported but not judged; most other codecs (FFV1, HEVC) nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: H.264 QP of a frame (its slice QP, before per-block offsets): at this or above the codec
#: keeps too little of the camera's small motion to measure (bench/bench_codec_qp.py: every
#: drive of the shift suite coded at 40-48 read at least 15 % low, median 75 %; none of the
#: training range, 18-35, did).
H264_QP_LIMIT = 40.0
#: Warn when at least this share of a video's frames is coded at or above the limit.
MIN_OVER_SHARE = 0.1

#: FFmpeg's AVVideoEncParamsType names, as PyAV reports them, to the names used here.
_CODECS = {"H264": "h264", "MPEG2": "mpeg", "VP9": "vp9"}


@dataclass(frozen=True)
class Quantizers:
    """A video's quantizer per decoded frame: ``qp`` the frame's own (H.264: the slice QP;
    NaN where the decoder exported none); ``codec`` the scale it is on ("h264", "mpeg", "vp9"),
    "" when the decoder exports none."""

    codec: str
    qp: np.ndarray

    @property
    def judged(self) -> bool:
        """True if the quantizers are on the H.264 scale H264_QP_LIMIT is measured on."""
        return self.codec == "h264" and bool(np.isfinite(self.qp).any())

    def over_share(self) -> float | None:
        """Share of the frames coded at or above H264_QP_LIMIT; None unless judged."""
        if not self.judged:
            return None
        q = self.qp[np.isfinite(self.qp)]
        return float(np.mean(q >= H264_QP_LIMIT))

    def record(self) -> dict:
        """The figures score writes to calibration.json."""
        finite = self.qp[np.isfinite(self.qp)]
        return {"codec": self.codec or None, "frames": int(self.qp.size),
                "qp_median": float(np.median(finite)) if finite.size else None,
                "qp_limit": H264_QP_LIMIT if self.judged else None, "over_limit_share": self.over_share(),
                "warning": codec_warning(self)}


def frame_quantizers(path: str | Path) -> Quantizers:
    """The quantizers of every frame of ``path`` (one extra decode: about 2 ms per 1280x720
    frame, against about 100 ms for the flow). A video PyAV cannot open gives no quantizers (codec "")."""
    import av
    from av.sidedata.sidedata import Type

    qp, codec = [], ""
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError, ValueError):
        return Quantizers("", np.empty(0))
    try:
        stream = container.streams.video[0]
        stream.codec_context.options = {"export_side_data": "venc_params"}
        stream.thread_type = "AUTO"
        for packet in container.demux(stream):
            try:
                frames = packet.decode()
            except av.FFmpegError:
                continue
            for frame in frames:
                params = frame.side_data.get(Type.VIDEO_ENC_PARAMS)
                if params is None:
                    qp.append(np.nan)
                    continue
                codec = codec or _CODECS.get(params.codec_type.name, params.codec_type.name.lower())
                # H.264's slice QP is the frame's own; MPEG's lives in its blocks' qscale.
                mpeg = codec == "mpeg" and params.nb_blocks
                qp.append(float(np.mean(params.qp_map())) if mpeg else float(params.qp))
    except (av.FFmpegError, OSError, IndexError):
        pass  # a read error ends the stream, as in the flow's reader
    finally:
        container.close()
    return Quantizers(codec, np.asarray(qp, float))


def pairs_over_limit(q: Quantizers, n_pairs: int) -> np.ndarray:
    """Per frame pair (frames i and i + 1, ``n_pairs`` of them): True where its second frame,
    the one coded against the first and so carrying the pair's motion, was coded at or above
    H264_QP_LIMIT. All False unless the quantizers are judged; pairs past the quantizers
    (a decoder that read fewer frames) are False."""
    out = np.zeros(n_pairs, bool)
    if q.judged:
        later = q.qp[1:n_pairs + 1]
        out[:later.size] = later >= H264_QP_LIMIT
    return out


def codec_warning(q: Quantizers) -> str | None:
    """One line when at least MIN_OVER_SHARE of the frames are coded at or above
    H264_QP_LIMIT, else None."""
    share = q.over_share()
    if share is None or share < MIN_OVER_SHARE:
        return None
    return (f"H.264 quantizer QP {H264_QP_LIMIT:g} or more on {share:.0%} of the frames (median QP "
            f"{np.nanmedian(q.qp):.0f}): the codec dropped most of the camera's small motion there, so defects are "
            "missed, the road reads smoother than it is, and steps that read smooth are reported unknown "
            "(bench/bench_codec_qp.py); record at a higher bitrate")
