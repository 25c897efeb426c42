"""The quantizer a video was coded with (features.codec), and why it matters: at a high H.264
QP the encoder takes a camera's small motion out of the decoded frames."""

import cv2
import numpy as np
import pytest

from features.codec import H264_QP_LIMIT, codec_warning, frame_quantizers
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


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    root = tmp_path_factory.mktemp("codec")
    return {crf: written(root / f"crf{crf}.mp4", "h264lossy", crf) for crf in (20, 48)} | {
        0: written(root / "lossless.mp4", "h264")}




def test_the_quantizer_of_every_frame_is_read_back(videos):
    for crf in (20, 48):
        q = frame_quantizers(videos[crf])
        assert q.codec == "h264" and q.judged and q.qp.size == N
        assert np.median(q.qp) == crf  # x264's constant-quality frames are coded at the CRF
    assert np.all(frame_quantizers(videos[0]).qp == 0)  # the simulator's lossless H.264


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
    assert line.startswith(f"H.264 quantizer QP {H264_QP_LIMIT:g} or more on 100% of the frames (median QP 48)")
    record = q.record()
    assert record["qp_median"] == 48 and record["over_limit_share"] == 1.0 and record["warning"] == line


def test_other_codecs_are_reported_but_not_judged(tmp_path):
    mpeg = frame_quantizers(written(tmp_path / "v.mp4", "mp4v"))
    assert mpeg.codec == "mpeg" and not mpeg.judged and mpeg.qp.size == N
    assert 1 <= np.median(mpeg.qp) <= 31  # MPEG-4 part 2's qscale
    assert codec_warning(mpeg) is None and mpeg.record()["qp_limit"] is None
    ffv1 = frame_quantizers(written(tmp_path / "v.mkv", "ffv1"))
    assert ffv1.codec == "" and ffv1.record()["qp_median"] is None and codec_warning(ffv1) is None
    (tmp_path / "junk.mp4").write_bytes(b"this is no video")
    assert frame_quantizers(tmp_path / "junk.mp4").qp.size == 0


def test_a_batch_rerun_keeps_the_codec_warning_of_an_earlier_score():
    from pipeline.batch import saved_warnings

    camera = {"camera": {"warnings": ["tilt: the card's"]}}
    assert saved_warnings(camera) == ["tilt: the card's"]  # results scored before the codec record
    assert saved_warnings(camera | {"codec": {"warning": None}}) == ["tilt: the card's"]
    assert saved_warnings(camera | {"codec": {"warning": "H.264 quantizer"}}) == ["tilt: the card's", "H.264 quantizer"]


def test_steps_coded_over_the_limit_are_not_claimed_smooth():
    """Pairs over the limit in the first half: its smooth steps turn unknown, the bump and the
    rough step read there stay, the second half is untouched."""
    import pandas as pd

    from features.codec import Quantizers, pairs_over_limit
    from features.steps import STEP_HZ
    from pipeline.scoring import smooth_unclaimed

    fps, n_frames = 30, 121  # 4 s
    qp = np.where(np.arange(n_frames) <= 60, 46.0, 30.0)
    q = Quantizers("h264", qp)
    over = pairs_over_limit(q, n_frames - 1)
    assert over[:60].all() and not over[60:].any()  # pair i is judged by frame i + 1
    assert not pairs_over_limit(Quantizers("mpeg", qp), n_frames - 1).any()
    acc = pd.DataFrame({"t": (np.arange(n_frames - 1) + 0.5) / fps})
    t = (np.arange(int(4 * STEP_HZ)) + 0.5) / STEP_HZ
    labels = np.full(len(t), "smooth", dtype=object)
    labels[[1, 3]] = ["bump", "rough"]
    out = smooth_unclaimed(pd.DataFrame({"t": t, "label": labels}), acc, q)
    first = t < 1.9
    assert (out.label[first & (labels == "smooth")] == "unknown").all()
    assert list(out.label[[1, 3]]) == ["bump", "rough"]
    assert (out.label[t > 2.1] == "smooth").all()
