"""True frame times: dropped and repeated frames put back on a constant clock (features.timing)."""

from fractions import Fraction

import cv2
import numpy as np
import pandas as pd
import pytest

from features.extract import get_method, video_motion
from features.motion import MOTION_COLUMNS, Intrinsics, MotionConfig, Mount
from features.timing import MAX_BRIDGE, frame_clock, to_clock
from features.video import frame_times

FPS = 30.0
DROPPED = (20, 21, 45)  # ticks with no frame: a gap of 2 and one of 1


def test_the_clock_finds_drops_and_duplicates_through_jitter():
    rng = np.random.default_rng(0)
    ticks = np.array([k for k in range(100) if k not in (10, 11, 50)])
    t = ticks / FPS + rng.uniform(-0.003, 0.003, len(ticks))
    t = np.sort(np.append(t, 70 / FPS + 0.004))  # a second frame on tick 70
    clock = frame_clock(rng.permutation(t))
    assert clock.period_s == pytest.approx(1 / FPS, rel=0.01)
    assert (clock.n_ticks, clock.dropped, clock.duplicates) == (100, 3, 1)
    np.testing.assert_array_equal(clock.slots[clock.keep], ticks)
    assert frame_clock(np.arange(50) / FPS).regular


def test_to_clock_shares_a_bridged_pair_and_blanks_a_long_gap():
    ticks = np.array([0, 1, 3, 4, 4 + MAX_BRIDGE + 1, 4 + MAX_BRIDGE + 2])
    clock = frame_clock(ticks / FPS)
    span = np.diff(ticks)
    motion = pd.DataFrame({c: np.ones(len(span)) for c in MOTION_COLUMNS})
    motion["forward"] = 0.5 * span  # a car at 15 m/s moves 0.5 m a tick
    motion["resid_px"] = 0.3
    out = to_clock(motion, clock)
    assert len(out) == ticks[-1]
    np.testing.assert_allclose(out.t, (np.arange(ticks[-1]) + 0.5) / FPS)
    gap = np.zeros(len(out), bool)
    gap[4:4 + MAX_BRIDGE + 1] = True
    np.testing.assert_allclose(out.forward[~gap], 0.5)
    assert out.forward[gap].isna().all() and (out.n_used[gap] == 0).all()
    assert (out.resid_px[~gap] == 0.3).all()


def _texture():
    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur(rng.random((400, 480)).astype(np.float32), (0, 0), 2.0)
    return ((base - base.min()) / np.ptp(base) * 255).astype(np.uint8)


def write_timed(path, ticks, shifts):
    """An H.264 video whose frame at tick k (pts k / FPS) is a texture shifted down by
    sum(shifts[:k]) px: a known pitch per tick."""
    import av

    base, offsets = _texture(), np.concatenate([[0], np.cumsum(shifts)])
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=int(FPS))
        s.width, s.height, s.pix_fmt = 320, 240, "yuv420p"
        s.time_base = Fraction(1, 90000)
        s.options = {"crf": "12"}
        for k in ticks:
            img = cv2.warpAffine(base, np.float32([[1, 0, -80], [0, 1, offsets[k] - 80]]), (320, 240),
                                 flags=cv2.INTER_CUBIC)
            frame = av.VideoFrame.from_ndarray(cv2.cvtColor(img, cv2.COLOR_GRAY2RGB), format="rgb24")
            frame.pts, frame.time_base = int(round(k * 90000 / FPS)), Fraction(1, 90000)
            for pkt in s.encode(frame):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    root = tmp_path_factory.mktemp("vfr")
    shifts = 0.6 * np.sin(np.arange(59) * 0.4)
    write_timed(root / "even.mp4", range(60), shifts)
    write_timed(root / "dropped.mp4", [k for k in range(60) if k not in DROPPED], shifts)
    return root / "even.mp4", root / "dropped.mp4", shifts


def test_a_video_with_dropped_frames_keeps_its_true_times(videos):
    even, dropped, shifts = videos
    times = frame_times(dropped)
    np.testing.assert_allclose(times, [k / FPS for k in range(60) if k not in DROPPED], atol=1e-4)
    k = Intrinsics.from_fov(320, 240, 60.0)
    kw = {"intrinsics": k, "mount": Mount(), "cfg": MotionConfig(), "fps": FPS}
    m_even, info_even, _ = video_motion(even, get_method("dis"), **kw)
    m_drop, info, _ = video_motion(dropped, get_method("dis"), **kw)
    assert (info.dropped_frames, info.duplicate_frames, info.n_frames) == (3, 0, 60)
    assert info_even.dropped_frames == 0 and info.fps == pytest.approx(FPS)
    assert len(m_drop) == len(m_even) == 59
    np.testing.assert_allclose(m_drop.t, m_even.t)
    pitch_even = -m_even.pitch_fit.to_numpy() * k.fy
    pitch_drop = -m_drop.pitch_fit.to_numpy() * k.fy
    assert np.corrcoef(pitch_even, shifts)[0, 1] > 0.99
    # Away from the gaps the rows are the same motion; across them the pair's motion is shared out.
    near = np.zeros(59, bool)
    for d in DROPPED:
        near[max(d - 2, 0):d + 2] = True
    err_even = np.median(np.abs(pitch_even - shifts))
    assert np.median(np.abs(pitch_drop[~near] - shifts[~near])) < 1.5 * err_even + 0.01, err_even
    for a, b in ((19, 22), (44, 46)):  # the pairs spanning ticks 19-22 and 44-46
        np.testing.assert_allclose(pitch_drop[a:b], shifts[a:b].mean(), atol=0.1)
    # Read as evenly spaced (the old way) every frame after the first gap would be 2-3 ticks early.
    m_naive, _, _ = video_motion(dropped, get_method("dis"), true_times=False, **kw)
    assert len(m_naive) == 56
