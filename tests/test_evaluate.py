"""`pipeline evaluate`: the score code path on every drive, judged with known answers."""

import json

import numpy as np
import pandas as pd
import pytest

from pipeline import layout
from pipeline.cli import main
from pipeline.judge import judge


def windows_of(labels, preds, hop=0.5, length=2.0, drive="d"):
    t = np.arange(len(labels)) * hop
    return pd.DataFrame({"drive_id": drive, "t_start": t, "t_end": t + length, "label": labels, "pred": preds})


def test_judge_by_hand():
    # 20 windows: 16 smooth, 4 bump (a crossing at 5.1 s); two unknown predictions.
    labels = ["smooth"] * 8 + ["bump"] * 4 + ["smooth"] * 8
    preds = ["smooth"] * 6 + ["unknown"] * 2 + ["bump"] * 4 + ["smooth"] * 8
    w = windows_of(labels, preds)
    truth = pd.DataFrame({"drive_id": ["d", "d"], "label": ["bump", "pothole"], "t_front": [5.1, 20.0]})
    events = pd.DataFrame({"drive_id": ["d", "d"], "start_s": [4.0, 8.0], "end_s": [7.5, 9.0],
                           "label": ["bump", "pothole"], "confidence": [0.9, 0.6]})
    m = judge(w, events, truth, hop_s=0.5)
    assert m["unknown_share"] == pytest.approx(2 / 20)
    assert m["window"]["per_class"]["bump"]["f1"] == 1.0 and m["window"]["confusion"][0][0] == 14
    assert m["event"]["bump"]["f1"] == 1.0
    assert (m["event"]["pothole"]["tp"], m["event"]["pothole"]["fp"], m["event"]["pothole"]["fn"]) == (0, 1, 1)
    assert m["event"]["any"]["precision"] == 0.5 and m["event"]["any"]["recall"] == 0.5
    assert m["time_error_s"]["median"] == pytest.approx(abs(5.75 - 5.1))  # the span's middle
    # The pothole event's middle (8.5 s) lies on smooth windows: one false event in
    # 16 smooth windows x 0.5 s of road.
    assert m["false_events_per_smooth_hour"] == pytest.approx(1 / (16 * 0.5 / 3600))


def test_class_blind_events_forgive_the_wrong_class():
    w = windows_of(["smooth"] * 4 + ["bump"] * 4, ["smooth"] * 4 + ["pothole"] * 4)
    truth = pd.DataFrame({"drive_id": ["d"], "label": ["bump"], "t_front": [2.6]})
    events = pd.DataFrame({"drive_id": ["d"], "start_s": [2.0], "end_s": [5.5], "label": ["pothole"],
                           "confidence": [0.7]})
    m = judge(w, events, truth, hop_s=0.5)
    assert m["event"]["bump"]["f1"] == 0.0 and m["event"]["any"]["f1"] == 1.0


@pytest.fixture(scope="module")
def model(featured_tiny, tmp_path_factory):
    root = tmp_path_factory.mktemp("evalmodel")
    (root / "t.toml").write_text("[train]\nepochs = 2\nensemble = 1\n")
    assert main(["-q", "train", "--data", str(featured_tiny), "--out", str(root / "m"),
                 "--config", str(root / "t.toml")]) == 0
    return root / "m"


def test_evaluate_scores_exactly_as_score_does_and_resumes(featured_tiny, model, tmp_path, capsys):
    out = tmp_path / "eval"
    assert main(["evaluate", str(featured_tiny), "--model", str(model), "--split", "all", "--out", str(out)]) == 0
    assert "metrics.json" in capsys.readouterr().out
    m = json.loads(layout.EVAL_METRICS.at(out).read_text())
    assert m["schema"] == layout.EVAL_METRICS.schema and m["n_drives"] == 3
    assert {"speed_mps", "vehicle", "fps", "size"} <= set(m["slices"])
    slices = pd.read_csv(layout.EVAL_SLICES.at(out))
    layout.EVAL_SLICES.check(slices, "slices.csv")
    assert slices.query("factor == 'all'").n_drives.item() == 3
    # The slices of one factor split the drives between them.
    assert slices.query("factor == 'vehicle'").n_drives.sum() == 3

    # One drive through `pipeline score` gives the same windows, to the bit.
    did = "drive_00002"
    direct = tmp_path / "direct"
    assert main(["-q", "score", str(layout.drive_dir(featured_tiny, did) / "video.mp4"), "--model", str(model),
                 "--out", str(direct)]) == 0
    pd.testing.assert_frame_equal(layout.SCORE_WINDOWS.read(direct),
                                  layout.SCORE_WINDOWS.read(out / layout.EVAL_DRIVE.format(drive_id=did)))

    # A rerun scores nothing again.
    stamps = {p: p.stat().st_mtime_ns for p in (out / "drives").rglob("*.parquet")}
    assert main(["-q", "evaluate", str(featured_tiny), "--model", str(model), "--split", "all",
                 "--out", str(out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in (out / "drives").rglob("*.parquet")} == stamps


def test_evaluate_refuses_a_bad_model_before_scoring(featured_tiny, tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "model.pt").write_bytes(b"\0" * 100)
    assert main(["evaluate", str(featured_tiny), "--model", str(bad), "--out", str(tmp_path / "e")]) == 2
    assert "not a roadvib checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()
