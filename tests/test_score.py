"""train -> score end to end on a small bumpy dataset, and scoring's input errors."""

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main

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
"""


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
        assert set(m[who]["window"]["per_class"]) == {"smooth", "rough", "bump", "pothole"}
        assert 0 <= m[who]["window"]["macro_f1"] <= 1 and "bump" in m[who]["event"]
        assert len(m[who]["window"]["confusion"]) == 4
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
    assert list(acc.columns) == ["t", "a_z", "a_z_px", "pitch_rate"]
    w = pd.read_parquet(out / "windows.parquet")
    assert {"t_start", "t_end", "label", "p_smooth", "p_rough", "p_bump", "p_pothole"} <= set(w)
    np.testing.assert_allclose(w[["p_smooth", "p_rough", "p_bump", "p_pothole"]].sum(axis=1), 1, atol=1e-5)
    events = pd.read_csv(out / "events.csv")
    assert list(events.columns) == ["start_s", "end_s", "label", "confidence"]
    truth = pd.read_parquet(data / "drives" / test / "events.parquet")
    bumps = truth[truth.label == "bump"].t_front.to_numpy()
    found = events[events.label == "bump"]
    assert len(found) >= 1
    # Every true bump lies within 0.5 s of a scored bump event.
    for t in bumps[bumps < 12.0]:
        assert ((found.start_s - 0.5 <= t) & (t <= found.end_s + 0.5)).any(), t
    assert (out / "report.png").stat().st_size > 10_000


def write_video(path, n_frames, size=(160, 120), fps=30.0):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    rng = np.random.default_rng(0)
    for _ in range(n_frames):
        w.write((rng.random((size[1], size[0], 3)) * 255).astype(np.uint8))
    w.release()


@pytest.mark.parametrize("make, message", [
    (lambda p: p.write_bytes(b"this is no video"), "not a video OpenCV can read"),
    (lambda p: p.write_bytes(b""), "not a video OpenCV can read"),
    (lambda p: write_video(p, 20), "shorter than one 2 s window"),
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


def test_a_model_of_another_feature_schema_is_refused(trained, tmp_path, capsys):
    import torch

    _, model = trained
    payload = torch.load(model / "model.pt", weights_only=True)
    payload["feature_schema"] = "windows/0"
    other = tmp_path / "old"
    other.mkdir()
    torch.save(payload, other / "model.pt")
    video = tmp_path / "ok.mp4"
    write_video(video, 90)
    assert main(["score", str(video), "--model", str(other), "--out", str(tmp_path / "o")]) == 2
    assert "retrain" in capsys.readouterr().err
