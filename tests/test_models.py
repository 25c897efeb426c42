"""The classifier on data whose answer is known: separable windows, checkpoints, metrics."""

import numpy as np
import pandas as pd
import pytest
import torch

from models import checkpoint
from models.data import Inputs, Normaliser
from models.metrics import event_metrics, merge_events, window_metrics
from models.train import TrainConfig, predict_proba
from models.train import train as train_net
from pipeline.layout import CLASSES, DEFECTS

SCALARS = ("rms", "peak", "crest", "skewness", "speed")


def inputs(prefix=""):
    return Inputs(tuple(prefix + s for s in SCALARS), (prefix + "rms", prefix + "peak"),
                  tuple(tuple(f"{prefix}{stem}{i:02d}" for i in range(64)) for stem in ("trace_", "pitch_rate_trace_")))


def train(train_df, val_df, prefix="", cfg=None, **kw):
    return train_net(train_df, val_df, inputs(prefix), CLASSES, cfg or TrainConfig(), **kw)


def synthetic_windows(n_per_class=60, seed=0, prefix=""):
    """Windows whose class sets their level and shape: smooth quiet, rough noisy,
    bump an upward impulse, pothole a downward one."""
    rng = np.random.default_rng(seed)
    rows = []
    t = np.arange(64)
    for ci, c in enumerate(CLASSES):
        for _ in range(n_per_class):
            level = [0.1, 1.0, 0.3, 0.3][ci]
            trace = rng.normal(0, level, 64)
            if c in ("bump", "pothole"):
                sign = 1 if c == "bump" else -1
                trace += sign * 4 * np.exp(-0.5 * ((t - rng.integers(10, 54)) / 2) ** 2)
            row = {prefix + s: rng.normal(0, 1) for s in SCALARS}
            row[prefix + "rms"] = float(np.std(trace))
            row[prefix + "peak"] = float(np.max(np.abs(trace)))
            row |= {f"{prefix}trace_{i:02d}": v for i, v in enumerate(trace)}
            row |= {f"{prefix}pitch_rate_trace_{i:02d}": 0.1 * v for i, v in enumerate(trace)}
            row["label"] = c
            rows.append(row)
    return pd.DataFrame(rows).sample(frac=1, random_state=seed).reset_index(drop=True)


CFG = TrainConfig(epochs=40, patience=10, seed=3, ensemble=2)


def test_separable_classes_are_learned():
    tr = train(synthetic_windows(seed=0), synthetic_windows(20, seed=1), cfg=CFG)
    test = synthetic_windows(30, seed=2)
    pred = [CLASSES[i] for i in tr.predict_proba(test).argmax(axis=1)]
    m = window_metrics(list(test.label), pred, CLASSES)
    assert m["macro_f1"] > 0.9
    assert m["per_class"]["bump"]["f1"] > 0.85 and m["per_class"]["pothole"]["f1"] > 0.85


def test_the_imu_columns_train_the_same_way():
    tr = train(synthetic_windows(seed=0, prefix="imu_"), synthetic_windows(20, seed=1, prefix="imu_"), "imu_", CFG)
    assert tr.normaliser.scalars[0].startswith("imu_")
    test = synthetic_windows(30, seed=2, prefix="imu_")
    pred = [CLASSES[i] for i in tr.predict_proba(test).argmax(axis=1)]
    assert window_metrics(list(test.label), pred, CLASSES)["macro_f1"] > 0.9


def test_training_is_seeded():
    a = train(synthetic_windows(seed=0), synthetic_windows(20, seed=1), cfg=TrainConfig(epochs=3, seed=5, ensemble=2))
    b = train(synthetic_windows(seed=0), synthetic_windows(20, seed=1), cfg=TrainConfig(epochs=3, seed=5, ensemble=2))
    test = synthetic_windows(10, seed=2)
    np.testing.assert_array_equal(a.predict_proba(test), b.predict_proba(test))


def save(path, tr, card=None):
    path.write_bytes(checkpoint.to_bytes(tr.model, tr.normaliser, CLASSES, tr.config, card or {"method": "dis"}))


def test_checkpoint_round_trip_gives_identical_predictions(tmp_path):
    tr = train(synthetic_windows(seed=0), synthetic_windows(20, seed=1), cfg=TrainConfig(epochs=3, ensemble=2))
    path = tmp_path / "model.pt"
    save(path, tr)
    payload = torch.load(path, weights_only=True)
    assert payload["classes"] == list(CLASSES)
    model, norm, meta = checkpoint.load(path)
    test = synthetic_windows(10, seed=2)
    np.testing.assert_array_equal(predict_proba(model, norm, test), tr.predict_proba(test))
    assert meta["card"]["method"] == "dis"
    assert isinstance(norm, Normaliser) and norm.to_dict() == tr.normaliser.to_dict()


def test_garbage_and_damaged_checkpoints_are_one_line_errors(tmp_path):
    tr = train(synthetic_windows(seed=0), synthetic_windows(20, seed=1), cfg=TrainConfig(epochs=1, ensemble=1))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(checkpoint.CheckpointError, match="not a roadvib checkpoint") as err:
        checkpoint.load(bad)
    assert "\n" not in str(err.value) and "weights_only" not in str(err.value)
    with pytest.raises(checkpoint.CheckpointError, match="no such"):
        checkpoint.load(tmp_path / "none.pt")
    path = tmp_path / "model.pt"
    save(path, tr)
    payload = torch.load(path, weights_only=True)
    for damage in ("missing key", "wrong shape", "missing tensor", "old version"):
        p = dict(payload, state_dict=dict(payload["state_dict"]))
        if damage == "missing key":
            del p["normaliser"]
        elif damage == "wrong shape":
            name = next(iter(p["state_dict"]))
            p["state_dict"][name] = torch.zeros(3, 3)
        elif damage == "missing tensor":
            del p["state_dict"][next(iter(p["state_dict"]))]
        else:
            p["checkpoint_version"] = 1
        torch.save(p, tmp_path / "damaged.pt")
        with pytest.raises(checkpoint.CheckpointError, match="retrain") as err:
            checkpoint.load(tmp_path / "damaged.pt")
        assert "\n" not in str(err.value), damage


def test_a_missing_input_column_is_an_error_not_dropped():
    df = synthetic_windows(5).drop(columns=["crest"])
    with pytest.raises(ValueError, match="crest"):
        Normaliser.fit(df, inputs())


def test_window_metrics_by_hand():
    m = window_metrics(["bump", "bump", "smooth", "rough"], ["bump", "smooth", "smooth", "rough"], CLASSES)
    assert m["per_class"]["bump"] == pytest.approx(
        {"precision": 1.0, "recall": 0.5, "f1": 2 / 3, "support": 2, "tp": 1, "fp": 0, "fn": 1})
    assert m["per_class"]["smooth"]["precision"] == 0.5
    assert m["confusion"][2] == [1, 0, 1, 0]  # true bump: one called smooth, one bump
    assert m["macro_f1"] == pytest.approx(np.mean([2 / 3, 1.0, 2 / 3]))  # pothole absent


def test_events_merge_runs_and_match_within_tolerance():
    w = pd.DataFrame({"drive_id": "d", "t_start": np.arange(0, 10, 0.5)})
    w["t_end"] = w.t_start + 2
    w["pred"] = "smooth"
    w.loc[4:7, "pred"] = "bump"  # 2.0-5.5 s
    w.loc[12:13, "pred"] = "pothole"  # 6.0-8.5 s
    w["conf"] = 0.8
    ev = merge_events(w, DEFECTS, "pred", "conf")
    assert list(ev.label) == ["bump", "pothole"]
    assert (ev.start_s.iloc[0], ev.end_s.iloc[0]) == (2.0, 5.5)
    truth = pd.DataFrame({"drive_id": ["d", "d", "d"], "label": ["bump", "pothole", "pothole"],
                          "t_front": [4.0, 9.2, 12.0]})
    m = event_metrics(ev, truth, DEFECTS, 0.5)
    assert m["bump"]["f1"] == 1.0
    assert m["pothole"]["tp"] == 0 and m["pothole"]["fn"] == 2  # 9.2 is 0.7 s past the event
    assert event_metrics(ev, truth, DEFECTS, 1.0)["pothole"]["tp"] == 1


def test_single_window_blips_can_be_dropped():
    w = pd.DataFrame({"drive_id": "d", "t_start": np.arange(0, 10, 0.5)})
    w["t_end"] = w.t_start + 2
    w["pred"] = "smooth"
    w.loc[3, "pred"] = "pothole"  # one window only
    w.loc[10:13, "pred"] = "bump"
    assert list(merge_events(w, DEFECTS, "pred", min_windows=1).label) == ["pothole", "bump"]
    assert list(merge_events(w, DEFECTS, "pred", min_windows=2).label) == ["bump"]
