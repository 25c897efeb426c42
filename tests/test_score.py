"""train -> score end to end on a small bumpy dataset, and scoring's input errors."""

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from conftest import PRESETS, remux_index_first

from models.events import SD_GATES
from pipeline import layout
from pipeline.cli import main
from pipeline.scoring import standstill_warning
from pipeline.train import THRESHOLDS, pick_gate, pick_threshold

BUMPY = """
[drive]
duration_s = 14.0
speed_mps = [9.0, 12.0]
vehicles = ["sedan"]
[camera]
width = 160
height = 120
[road]
rough_fraction = 0.0
defect_mix = { bump = 1.0, hump = 0.0, pothole = 0.0 }
[sim]
defect_gap_s = [3.5, 4.5]
[split]
val_fraction = 0.2
test_fraction = 0.2
""" + PRESETS


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("bumpy")
    (root / "bumpy.toml").write_text(BUMPY)
    data, model = root / "data", root / "model"
    assert main(["generate", "--out", str(data), "--drives", "8", "--seed", "3", "--config",
                 str(root / "bumpy.toml"), "--workers", "2"]) == 0
    assert main(["features", "--data", str(data), "--method", "dis", "--workers", "2"]) == 0
    assert main(["train", "--data", str(data), "--out", str(model)]) == 0
    return data, model


def test_training_writes_model_metrics_and_confusion(trained):
    _, model = trained
    m = json.loads((model / "metrics.json").read_text())
    for who in ("camera", "imu"):
        assert set(m[who]["step"]["per_class"]) == {"smooth", "rough", "bump", "pothole"}
        # Bumps on smooth road, 2 held-out drives: both models find the bumps at their
        # front-axle time; a model that learned nothing finds none (its peaks stay under the
        # threshold) or flags every step.
        assert m[who]["event"]["bump"]["f1"] >= 0.8, m[who]["event"]
        assert m[who]["event"]["time_error_s"]["median"] <= 0.15, m[who]["event"]
        assert len(m[who]["step"]["confusion"]) == 4
        # The val figures of every threshold tried are on record, and the rules took the
        # highest within one standard error of the best.
        tried = m[who]["val_thresholds"]
        assert [t["threshold"] for t in tried] == list(THRESHOLDS)
        assert m[who]["rules"]["threshold"] == pick_threshold(tried, m[who]["val_f1_se"])
    # The camera's sd gate was chosen on val the same way; the IMU has no pitch uncertainty to gate.
    gates = m["camera"]["val_sd_gates"]
    assert [g["sd_gate"] for g in gates] == list(SD_GATES)
    assert m["camera"]["rules"]["sd_gate"] == pick_gate(gates, m["camera"]["val_f1_se"])
    assert m["imu"]["val_sd_gates"] == [] and m["imu"]["rules"]["sd_gate"] == 0.0
    assert (model / "model.pt").is_file() and (model / "imu_model.pt").is_file()
    assert (model / "confusion.png").stat().st_size > 10_000


def test_scoring_a_generated_drive_finds_its_bump(trained, tmp_path, capsys):
    data, model = trained
    drives = pd.read_parquet(data / "meta" / "drives.parquet")
    test = drives[drives.split == "test"].drive_id.iloc[0]
    out = tmp_path / "scored"
    assert main(["score", str(data / "drives" / test / "video.mp4"), "--model", str(model), "--out", str(out)]) == 0
    assert "events" in capsys.readouterr().out
    acc = pd.read_parquet(out / "acceleration.parquet")
    assert list(acc.columns) == [c for c, _ in layout.SCORE_ACCEL.columns]
    assert acc.usable.all()  # a rendered drive has texture everywhere
    steps = pd.read_parquet(out / "steps.parquet")
    assert {c for c, _ in layout.SCORE_STEPS.columns} <= set(steps)
    np.testing.assert_allclose(steps[["p_smooth", "p_rough", "p_bump", "p_pothole"]].sum(axis=1), 1, atol=1e-5)
    events = pd.read_csv(out / "events.csv")
    assert tuple(events.columns) == layout.EVENT_COLUMNS
    truth = pd.read_parquet(data / "drives" / test / "events.parquet")
    bumps = truth[truth.label == "bump"]
    found = events[events.label == "bump"]
    assert len(found) >= 1 and (found.end_s - found.start_s <= 1.5 + 1e-9).all()
    # Every true bump is reported once, within 0.3 s of its front-axle crossing, with a
    # height within 3 cm (bumps here are 5-10 cm); the rear axle's hit is not a second event.
    for b in bumps[bumps.t_front < 12.0].itertuples():
        near = found[(found.t_s - b.t_front).abs() <= 0.3]
        assert len(near) == 1, (b.t_front, found)
        assert abs(near.severity_cm.iloc[0] - 100 * b.amplitude_m) <= 3.0, (b.amplitude_m, near)
    assert (out / "report.png").stat().st_size > 10_000
    codec = json.loads((out / "calibration.json").read_text())["codec"]
    assert codec["codec"] == "h264" and codec["qp_median"] == 0 and codec["warning"] is None  # lossless
    assert not steps.codec_limited.any()
    # The estimator's pitch uncertainty per step, and the video's floor: their median.
    assert steps.noise_floor.nunique() == 1 and (steps.pitch_sd > 0).all()
    assert steps.noise_floor.iloc[0] == pytest.approx(steps.pitch_sd[steps.usable].median())
    # --sd-gate 1 drops every event near which the pitch sd reaches the video's median (half
    # the steps do); a gate of 100 none, as the card's 0; under 1 is refused before any work.
    rel = steps.pitch_sd / steps.noise_floor
    reach = [bool((rel[(steps.t - e.t_s).abs() <= 0.3 + 1e-9] >= 1.0).any()) for e in found.itertuples()]
    counts = {}
    for gate in ("1", "100"):
        again = tmp_path / f"gate{gate}"
        assert main(["-q", "score", str(data / "drives" / test / "video.mp4"), "--model", str(model), "--out",
                     str(again), "--sd-gate", gate]) == 0
        counts[gate] = int((pd.read_csv(again / "events.csv").label == "bump").sum())
    assert counts == {"1": len(found) - sum(reach), "100": len(found)} and any(reach), (counts, reach)
    capsys.readouterr()
    assert main(["score", str(data / "drives" / test / "video.mp4"), "--model", str(model), "--out",
                 str(tmp_path / "x"), "--sd-gate", "0.5"]) == 2
    assert "error: --sd-gate: 0.5; give 0 (no gate) or at least 1" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_heavily_compressed_video_is_warned_about(trained, tmp_path, capsys):
    """The same drive re-encoded at CRF 48: the codec took most of the camera's motion out,
    and score says so on stderr and in calibration.json (features.codec)."""
    from features.codec import H264_QP_LIMIT
    from features.video import gray_frames
    from pipeline.scoring import event_labels
    from sim.video import VideoWriter

    data, model = trained
    drives = pd.read_parquet(data / "meta" / "drives.parquet")
    test = drives[drives.split == "test"].iloc[0]
    lossy = tmp_path / "lossy.mp4"
    w = VideoWriter(lossy, int(test.fps), int(test.width), int(test.height), codec="h264lossy", crf=48)
    for f in gray_frames(data / "drives" / test.drive_id / "video.mp4"):
        w.write(np.repeat(f[..., None], 3, axis=2))
    w.close()
    assert main(["score", str(lossy), "--model", str(model), "--out", str(tmp_path / "scored")]) == 0
    printed = capsys.readouterr()
    err = printed.err
    assert f"warning: {lossy}: H.264 quantizer QP {H264_QP_LIMIT:g} or more (median over 1 s) on " in err, err
    codec = json.loads((tmp_path / "scored" / "calibration.json").read_text())["codec"]
    assert codec["qp_median"] > H264_QP_LIMIT and codec["over_limit_share"] >= 0.9 and codec["warning"] in err
    # Per step: the steps under the coarse frames are marked, and score prints their share;
    # their labels stay the model's reading.
    steps = layout.SCORE_STEPS.read(tmp_path / "scored")
    share = steps.codec_limited.mean()
    assert share == pytest.approx(codec["over_limit_share"], abs=0.05)
    line = f"codec-limited (H.264 QP {H264_QP_LIMIT:g} or more; smooth there is not measured): {share:.0%} of the time"
    assert line in printed.out, printed.out
    events = pd.read_csv(tmp_path / "scored" / "events.csv")
    np.testing.assert_array_equal(steps.label, event_labels(steps.t.to_numpy(), steps.usable.to_numpy(), events))
    assert (steps.label[steps.codec_limited] == "smooth").any()  # not turned unknown


#: Two timings that the flow reads differently (features.extract.uneven_clock): 10 s at 30 fps
#: then 12.5 s at 24 fps, as a phone slows its rate in the dark (no interval spans two ticks,
#: so frame k is read at k / fps, away from its presentation time); and 30 fps with every
#: third tick of the first 15 s dropped (the frames are read on their ticks).
TIMINGS = {
    "variable rate": np.concatenate([np.arange(300) / 30.0, 10.0 + np.arange(300) / 24.0]),
    "dropped ticks": np.array([k / 30.0 for k in range(675) if k >= 450 or k % 3]),
}


@pytest.mark.parametrize("timing", TIMINGS)
def test_the_marks_lie_where_the_flow_reads_the_frames(tmp_path, timing):
    """Frames from 450 on for about 2 s coded at QP 48 (x264 zones, which x264 widens by a few
    frames), the rest at CRF 20: the steps marked codec_limited are where the flow reads those
    frames, whichever way it times them."""
    from fractions import Fraction

    import av

    from features.codec import H264_QP_LIMIT, frame_quantizers
    from pipeline.scoring import score_video

    times = TIMINGS[timing]
    path = tmp_path / "timed.mkv"  # Matroska keeps 1 ms times: 24 fps frames stay 42 ms apart
    rng = np.random.default_rng(3)
    road = cv2.GaussianBlur(rng.random((len(times) + 240, 320)).astype(np.float32), (0, 0), 2.0)
    road = (255 * (road - road.min()) / np.ptp(road)).astype(np.uint8)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30, options={"preset": "superfast", "crf": "20",
                                                     "x264-params": "zones=450,509,q=48"})
        s.width, s.height, s.pix_fmt = 320, 240, "yuv420p"
        s.codec_context.time_base = s.time_base = Fraction(1, 120)  # holds both 1/30 and 1/24 s
        for k, t in enumerate(times):
            img = cv2.cvtColor(road[k:k + 240], cv2.COLOR_GRAY2RGB)  # the road slides by 1 px a frame
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts, frame.time_base = int(round(t * 120)), Fraction(1, 120)
            c.mux(s.encode(frame))
        c.mux(s.encode())
    res = score_video(path, None, tmp_path / "out", progress=False)
    by_index = np.arange(len(times)) / res["fps"]
    read_at, other = (by_index, times) if timing == "variable rate" else (times, by_index)  # the flow's, the other
    assert abs(read_at[450] - other[450]) > 1.0  # the two part by more than a second there
    steps = layout.SCORE_STEPS.read(tmp_path / "out")
    t, marked = steps.t.to_numpy(), steps.codec_limited.to_numpy()
    coarse = np.flatnonzero(frame_quantizers(path).qp >= H264_QP_LIMIT)
    assert 440 <= coarse[0] <= 460 and coarse[-1] - coarse[0] < 90
    a, b = read_at[coarse[0]], read_at[coarse[-1]]
    assert marked[(t > a + 0.15) & (t < b - 0.15)].all(), (a, b, t[marked])
    assert not marked[(t < a - 0.3) | (t > b + 0.3)].any(), (a, b, t[marked])


def write_video(path, n_frames, size=(160, 120), fps=30.0):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    rng = np.random.default_rng(0)
    for _ in range(n_frames):
        w.write((rng.random((size[1], size[0], 3)) * 255).astype(np.uint8))
    w.release()


@pytest.mark.parametrize("make, message", [
    (lambda p: p.write_bytes(b"this is no video"), "not a video OpenCV can read"),
    (lambda p: p.write_bytes(b""), "not a video OpenCV can read"),
    (lambda p: write_video(p, 20), "shorter than the 2 s a score needs"),
    (lambda p: None, "no such video file"),
])
def test_bad_videos_get_a_clear_error_and_exit_2(trained, tmp_path, capsys, make, message):
    _, model = trained
    video = tmp_path / "in.mp4"
    make(video)
    out = tmp_path / "out"
    assert main(["score", str(video), "--model", str(model), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_absurd_fps_is_refused(trained, tmp_path, capsys):
    _, model = trained
    video = tmp_path / "ok.mp4"
    write_video(video, 90)
    assert main(["score", str(video), "--model", str(model), "--out", str(tmp_path / "o"), "--fps", "0"]) == 2
    assert "give a rate" in capsys.readouterr().err


def test_a_model_of_another_step_schema_is_refused(trained, tmp_path, capsys):
    import torch

    _, model = trained
    payload = torch.load(model / "model.pt", weights_only=True)
    payload["card"]["step_schema"] = "steps/0"
    other = tmp_path / "old"
    other.mkdir()
    torch.save(payload, other / "model.pt")
    video = tmp_path / "ok.mp4"
    write_video(video, 90)
    assert main(["score", str(video), "--model", str(other), "--out", str(tmp_path / "o")]) == 2
    assert "retrain" in capsys.readouterr().err


def moving_texture(n_frames, size=(160, 120), seed=0):
    """BGR frames of a blurred random texture sliding down by a few px per frame."""
    w, h = size
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur((rng.random((h + 40, w)) * 255).astype(np.uint8), (0, 0), 1.5)
    for i in range(n_frames):
        y = int(round(20 + 8 * np.sin(2 * np.pi * 1.5 * i / 30)))
        yield cv2.cvtColor(base[y:y + h], cv2.COLOR_GRAY2BGR)


def write_ffv1(path, frames, size, fps=30.0, color=True):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, size, color)
    assert w.isOpened()
    for f in frames:
        w.write(f if color else cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    w.release()


def write_faststart_h264(path, frames, size, fps=30):
    """H.264 as the generator writes it, then remuxed with the index first."""
    from sim.video import VideoWriter

    plain = path.with_name("plain-" + path.name)
    with VideoWriter(plain, fps, *size, codec="h264") as w:
        for f in frames:
            w.write(f)
    remux_index_first(plain, path)


def score(video, model, out, *extra):
    return main(["score", str(video), "--model", str(model), "--out", str(out), *extra])


def test_grayscale_and_colour_videos_score_alike(trained, tmp_path):
    _, model = trained
    for color in (True, False):
        write_ffv1(tmp_path / f"{color}.mkv", moving_texture(150), (160, 120), color=color)
        assert score(tmp_path / f"{color}.mkv", model, tmp_path / f"out{color}") == 0
    a = pd.read_parquet(tmp_path / "outTrue" / "acceleration.parquet")
    b = pd.read_parquet(tmp_path / "outFalse" / "acceleration.parquet")
    pd.testing.assert_frame_equal(a, b)


def test_odd_resolution_is_scored_with_a_pinhole_of_its_own_shape(trained, tmp_path):
    _, model = trained
    write_ffv1(tmp_path / "odd.mkv", moving_texture(150, (161, 121)), (161, 121))
    assert score(tmp_path / "odd.mkv", model, tmp_path / "out") == 0
    acc = pd.read_parquet(tmp_path / "out" / "acceleration.parquet")
    assert len(acc) == 149 and np.isfinite(acc.a_z).all()


def test_truncated_video_is_scored_as_far_as_it_decodes_with_a_warning(trained, tmp_path, capsys):
    _, model = trained
    whole = tmp_path / "whole.mp4"
    write_faststart_h264(whole, moving_texture(150), (160, 120))
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size * 2 // 3])  # index first: frames decode
    assert score(cut, model, tmp_path / "out") == 0
    err = capsys.readouterr().err
    assert "of the 150 frames the container lists decode" in err
    assert 60 < len(pd.read_parquet(tmp_path / "out" / "acceleration.parquet")) < 149


@pytest.mark.parametrize("make, extra, message", [
    # mp4v writes its index last: cut in half, nothing is left to read.
    (lambda p: (write_video(p, 90), p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])), [],
     "not a video OpenCV can read"),
    # A wiped header: FFmpeg can only sniff a raw MPEG-4 stream in what is left.
    (lambda p: (write_video(p, 90), p.write_bytes(b"\0" * 64 + p.read_bytes()[64:])), [],
     "a raw m4v stream stores no frame rate"),
    (lambda p: write_video(p, 1), [], "shorter than the 2 s a score needs"),
    (lambda p: write_video(p, 90, size=(48, 32)), [], "too small for optical flow"),
    (lambda p: write_video(p, 90, fps=5000.0), [], "the container's frame rate is 5000 Hz"),
    (lambda p: p.write_bytes(b"".join(cv2.imencode(".jpg", f)[1].tobytes() for f in moving_texture(90))), [],
     "stores no frame rate"),
])
def test_more_bad_videos_get_a_clear_error(trained, tmp_path, capsys, make, extra, message):
    _, model = trained
    video = tmp_path / "in.mp4"
    make(video)
    out = tmp_path / "out"
    assert score(video, model, out, *extra) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_a_raw_stream_is_scored_once_its_rate_is_given(trained, tmp_path):
    _, model = trained
    video = tmp_path / "cam.mjpeg"
    video.write_bytes(b"".join(cv2.imencode(".jpg", f)[1].tobytes() for f in moving_texture(90)))
    assert score(video, model, tmp_path / "out", "--fps", "30") == 0
    assert len(pd.read_parquet(tmp_path / "out" / "acceleration.parquet")) == 89


def test_an_earlier_result_is_kept_unless_forced(trained, tmp_path, capsys):
    _, model = trained
    video, other = tmp_path / "v.mkv", tmp_path / "w.mkv"
    write_ffv1(video, moving_texture(90), (160, 120))
    write_ffv1(other, moving_texture(90, seed=1), (160, 120))
    out = tmp_path / "out"
    assert score(video, model, out) == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    capsys.readouterr()
    assert score(video, model, out) == 0  # the same inputs: the result is already complete
    assert "nothing to do" in capsys.readouterr().out
    assert score(other, model, out) == 2  # another video's results are not mixed in
    assert "from other inputs (video changed); pass --force" in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    assert score(other, model, out, "--force") == 0
    assert all(p.stat().st_mtime_ns > before[p.name] for p in out.iterdir() if p.name in score_files())


def score_files():
    return {Path(a.path).name for a in layout.SCORE_FILES}


def test_a_standstill_video_is_warned_about():
    t = np.arange(200) / 20.0
    parked = pd.DataFrame({"t": t, "usable": True, "speed": np.full(200, 1e-14)})
    line = standstill_warning(parked, 1.0)
    assert line.startswith("the camera reads a standstill (under 1 m/s) on 100% of the usable video")
    assert "--gps" in line
    assert "GPS receiver's speed" in standstill_warning(parked, 1.0, gps=True)
    # driving, with a short stop and an unusable stretch that reads nothing: no warning
    driving = parked.assign(speed=np.where(t < 3.0, 0.2, 15.0), usable=t < 9.0)
    assert standstill_warning(driving, 1.0) is None
    # half the usable steps still (NaN speeds count as still): warned
    half = parked.assign(speed=np.where(t < 5.0, np.nan, 15.0))
    assert "on 50% of the usable video" in standstill_warning(half, 1.0)
