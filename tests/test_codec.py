"""The quantizer a video was coded with (features.codec), and why it matters: at a high H.264
QP the encoder takes a camera's small motion out of the decoded frames."""

import cv2
import numpy as np
import pytest

from features.codec import H264_QP_LIMIT, Quantizers, codec_warning, frame_quantizers
from sim.video import VideoWriter

W, H, FPS, N = 160, 120, 30, 150
#: px: the texture's vertical shift per frame, a 2 Hz sway of half a pixel, as a pitching camera's.
SWAY = 0.5 * np.sin(2 * np.pi * 2.0 * np.arange(N) / FPS)


def swaying_frames():
    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur(rng.random((H + 40, W)).astype(np.float32), (0, 0), 3)
    tex = 25 + 200 * (tex - tex.min()) / (tex.max() - tex.min())
    for s in SWAY:
        g = cv2.warpAffine(tex, np.float32([[1, 0, 0], [0, 1, s + 20]]), (W, H), flags=cv2.INTER_CUBIC,
                           borderMode=cv2.BORDER_REFLECT)
        yield np.repeat(np.clip(g, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def written(path, codec, crf=None):
    w = VideoWriter(path, FPS, W, H, codec=codec, crf=crf)
    for f in swaying_frames():
        w.write(f)
    w.close()
    return path


def encoded(path, pix_fmt: str = "yuv420p", **options: str):
    """The swaying texture through PyAV's libx264 (preset superfast) with ``options``: "crf",
    or "b" an average bitrate (bits/s), as dashcams and phones code."""
    import av

    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=FPS, options={"preset": "superfast", **options})
        s.width, s.height, s.pix_fmt = W, H, pix_fmt
        for f in swaying_frames():
            c.mux(s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
        c.mux(s.encode())
    return path


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    root = tmp_path_factory.mktemp("codec")
    return {crf: written(root / f"crf{crf}.mp4", "h264lossy", crf) for crf in (20, 48)} | {
        0: written(root / "lossless.mp4", "h264")}


def test_the_blocks_quantizers_are_read_as_pyav_lays_them_out(videos):
    """frame_qp reads FFmpeg's block array directly: the mean of PyAV's own per-macroblock map
    (qp_map), frame by frame."""
    import av
    from av.sidedata.sidedata import Type

    from features.codec import export_quantizers, frame_qp

    with av.open(str(videos[48])) as c:
        stream = c.streams.video[0]
        export_quantizers(stream)
        for frame in c.decode(stream):
            codec, qp = frame_qp(frame)
            assert codec == "h264" and qp == np.mean(frame.side_data.get(Type.VIDEO_ENC_PARAMS).qp_map())


def test_the_quantizer_of_every_frame_is_read_back(videos, tmp_path):
    mild, harsh = frame_quantizers(videos[20]), frame_quantizers(videos[48])
    for q in (mild, harsh):
        assert q.codec == "h264" and q.judged and q.qp.size == N and np.isfinite(q.qp).all()
    # x264's constant quality moves each frame's QP with its content (about CRF +-6 here).
    assert np.all(np.abs(mild.qp - 20) <= 8) and np.all(np.abs(harsh.qp - 48) <= 8), (mild.qp, harsh.qp)
    assert np.ptp(harsh.qp) > 0
    assert np.all(frame_quantizers(videos[0]).qp == 0)  # the simulator's lossless H.264
    # Coded to a bitrate, the rate control sets the QP: a starved stream reads high, a generous
    # one low, although the stream's starting QP (the same 26 for both) says nothing.
    starved = frame_quantizers(encoded(tmp_path / "8k.mp4", b="8000"))
    generous = frame_quantizers(encoded(tmp_path / "2M.mp4", b="2000000"))
    assert np.median(starved.qp) > H264_QP_LIMIT > np.median(generous.qp) + 15, (starved.qp, generous.qp)
    assert codec_warning(starved) is not None and codec_warning(generous) is None


def test_a_high_quantizer_takes_the_small_motion_out_of_the_frames(videos, load_bench):
    """Why the limit exists, measured as bench_codec_qp measures it (no flow, only the decoded
    frames): at CRF 48 the encoder keeps next to none of a half-pixel sway that lossless and
    CRF 20 video keep most of. The sway moves the texture down the image as a nose-up pitch
    would (pitch = -sway / fy, fy 1 px)."""
    follow = load_bench("bench_codec_qp").frame_follow
    (lossless, r), mild, harsh = (follow(videos[c], slice(0, H), -SWAY, 1.0, FPS) for c in (0, 20, 48))
    assert lossless > 0.8 and r > 0.95, (lossless, r)
    assert mild[0] > 0.6 * lossless and harsh[0] < 0.25 * mild[0], (lossless, mild, harsh)


def test_only_video_coded_at_or_over_the_limit_is_warned_about(videos):
    assert codec_warning(frame_quantizers(videos[20])) is None
    assert codec_warning(frame_quantizers(videos[0])) is None
    q = frame_quantizers(videos[48])
    line = codec_warning(q)
    assert line.startswith(f"H.264 quantizer QP {H264_QP_LIMIT:g} or more (median over 1 s) on "), line
    assert f"(median QP {np.median(q.qp):.0f})" in line
    record = q.record()
    assert record["qp_median"] == np.median(q.qp) and record["over_limit_share"] >= 0.9
    assert record["warning"] == line and record["qp_limit"] == H264_QP_LIMIT


def test_the_limit_is_judged_on_a_running_median_not_on_single_frames():
    """B-frames coded coarser than the frames around them do not count alone; a second of
    coarse frames does."""
    fps = 30.0
    spikes = np.where(np.arange(300) % 3 == 2, H264_QP_LIMIT + 6, H264_QP_LIMIT - 6)  # every third frame
    assert Quantizers("h264", spikes, fps).over_share() == 0.0
    stretch = np.full(300, H264_QP_LIMIT - 6)
    stretch[100:160] = H264_QP_LIMIT + 2  # 2 s of 10 s
    share = Quantizers("h264", stretch, fps).over_share()
    assert abs(share - 0.2) <= 1 / 30 and codec_warning(Quantizers("h264", stretch, fps)) is not None
    assert Quantizers("mpeg", stretch, fps).over_share() is None
    brief = np.full(1800, H264_QP_LIMIT - 6)
    brief[600:690] = H264_QP_LIMIT  # 3 s of 60 s: the limit itself counts, 5 % is too little to warn
    assert 0.03 <= Quantizers("h264", brief, fps).over_share() <= 0.05
    assert codec_warning(Quantizers("h264", brief, fps)) is None
    # The running median spans 1 s at the stream's rate: 12 coarse frames are 0.4 s at 30 Hz,
    # too short to count, and 1.2 s at 10 Hz, which counts.
    burst = np.full(300, H264_QP_LIMIT - 6)
    burst[100:112] = H264_QP_LIMIT + 6
    assert Quantizers("h264", burst, 30.0).over_share() == 0.0
    assert Quantizers("h264", burst, 10.0).over_share() > 0.01


def test_the_steps_under_coarse_frames_are_marked():
    """coarse_at marks the times whose frames' running median is at or above the limit:
    2 s coded at QP 48 inside 10 s at QP 30, read at score's 20 Hz steps."""
    fps = 30.0
    qp = np.full(300, 30.0)
    qp[90:150] = 48.0  # 3-5 s
    t = np.arange(200) / 20.0
    marked = Quantizers("h264", qp, fps).coarse_at(t)
    assert marked[(t > 3.0) & (t < 4.95)].all()  # the median's edge may fall a frame either side
    assert not marked[(t < 2.95) | (t > 5.0)].any()
    assert not Quantizers("mpeg", qp, fps).coarse_at(t).any()  # not on the H.264 scale
    assert not Quantizers("", np.empty(0), fps).coarse_at(t).any()
    # Times past the last frame take the last frame's.
    assert Quantizers("h264", np.full(30, 48.0), fps).coarse_at(np.array([0.0, 5.0])).all()


def test_the_marking_follows_the_frames_true_times(tmp_path):
    """A video that drops every third tick of its first 6 s, its frames at ticks 6-7 s coded at
    QP 48 (x264 zones) and the rest at CRF 20: on the clock of its presentation times (the one
    score's flow reads it on, features.extract.uneven_clock) the steps marked are those at
    6-7 s, not where the frames' index would put them."""
    from fractions import Fraction

    import av

    from features.extract import uneven_clock

    rng = np.random.default_rng(2)
    ticks = [k for k in range(8 * FPS) if k >= 6 * FPS or k % 3]
    coarse = [i for i, k in enumerate(ticks) if 6 * FPS <= k < 7 * FPS]
    path = tmp_path / "dropped.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=FPS, options={"preset": "superfast", "crf": "20",
                                                      "x264-params": f"zones={coarse[0]},{coarse[-1]},q=48"})
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.time_base = Fraction(1, 90000)
        for k in ticks:
            img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            frame = av.VideoFrame.from_ndarray(cv2.GaussianBlur(img, (0, 0), 2), format="rgb24")
            frame.pts, frame.time_base = int(round(k * 90000 / FPS)), Fraction(1, 90000)
            c.mux(s.encode(frame))
        c.mux(s.encode())
    t = np.arange(160) / 20.0
    clock = uneven_clock(path)
    assert clock is not None and clock.dropped == 59  # 60 ticks dropped, the first before the clock starts
    marked = frame_quantizers(path, clock=clock).coarse_at(t)
    assert marked[(t > 6.1) & (t < 6.9)].all() and not marked[(t < 5.9) | (t > 7.1)].any(), t[marked]
    # Taken as evenly spaced (score under --fps) the same frames sit 2 s early.
    naive = frame_quantizers(path, FPS).coarse_at(t)
    assert naive[(t > 4.1) & (t < 4.9)].all() and not naive[t > 5.1].any(), t[naive]


def test_on_a_clock_each_frame_sits_at_its_tick_and_a_duplicate_counts_for_nothing(videos):
    """On a FrameClock (features.timing) frame k is at its tick; a second frame on one tick,
    which the flow leaves out, gives no quantizer."""
    from features.timing import FrameClock

    slots = np.concatenate([np.arange(10), [9], np.arange(10, N - 1) + 2])  # frame 10 repeats tick 9
    clock = FrameClock(1 / FPS, slots, slots != np.concatenate([[-1], slots[:-1]]))
    q = frame_quantizers(videos[48], clock=clock)
    assert np.isnan(q.qp[10]) and np.isfinite(np.delete(q.qp, 10)).all()
    np.testing.assert_allclose(q.frame_times(), slots / FPS)


def test_ten_bit_video_is_read_on_the_eight_bit_scale(tmp_path):
    """FFmpeg reports 10-bit H.264's QP 12 higher; at the same CRF it must read as 8-bit does
    and not be warned about."""
    for crf in ("20", "30"):
        ten = frame_quantizers(encoded(tmp_path / f"ten{crf}.mp4", "yuv420p10le", crf=crf))
        eight = frame_quantizers(encoded(tmp_path / f"eight{crf}.mp4", crf=crf))
        assert abs(np.median(ten.qp) - np.median(eight.qp)) <= 1.5, (crf, np.median(ten.qp), np.median(eight.qp))
        assert codec_warning(ten) is None


def test_other_codecs_are_reported_but_not_judged(tmp_path):
    mpeg = frame_quantizers(written(tmp_path / "v.mp4", "mp4v"))
    assert mpeg.codec == "mpeg" and not mpeg.judged and mpeg.qp.size == N
    assert np.isfinite(mpeg.qp).all() and np.median(mpeg.qp) > 0  # MPEG-4 part 2's quantizer
    assert codec_warning(mpeg) is None and mpeg.record()["qp_limit"] is None
    ffv1 = frame_quantizers(written(tmp_path / "v.mkv", "ffv1"))
    assert ffv1.codec == "" and ffv1.record()["qp_median"] is None and codec_warning(ffv1) is None
    (tmp_path / "junk.mp4").write_bytes(b"this is no video")
    assert frame_quantizers(tmp_path / "junk.mp4").qp.size == 0
    import av

    with av.open(str(tmp_path / "sound.wav"), "w") as c:  # a file with no video stream
        a = c.add_stream("pcm_s16le", rate=8000)
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 800), np.int16), format="s16", layout="mono")
        frame.sample_rate = 8000
        c.mux(a.encode(frame))
        c.mux(a.encode())
    sound = frame_quantizers(tmp_path / "sound.wav")
    assert sound.codec == "" and sound.qp.size == 0 and sound.record()["warning"] is None


def test_a_batch_rerun_keeps_the_codec_warning_of_an_earlier_score():
    from pipeline.batch import saved_warnings

    camera = {"camera": {"warnings": ["tilt: the card's"]}}
    assert saved_warnings(camera) == ["tilt: the card's"]  # results scored before the codec record
    assert saved_warnings(camera | {"codec": {"warning": None}}) == ["tilt: the card's"]
    assert saved_warnings(camera | {"codec": {"warning": "H.264 quantizer"}}) == ["tilt: the card's", "H.264 quantizer"]

