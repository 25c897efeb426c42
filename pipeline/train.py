"""`pipeline train`: the road-condition classifier on camera features, with an IMU twin.

Reads ``DATA/features/<method>/windows.parquet``; trains on the train split with early
stopping on val; evaluates on test. Writes ``MODEL/model.pt`` (camera), ``imu_model.pt``
(the same network on the ``imu_`` columns, as the reference), ``metrics.json``,
``confusion.png`` and ``config.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from features.extract import DEFAULT_METHOD
from features.windows import FEATURE_SCHEMA_VERSION
from models import checkpoint
from models.data import CLASSES
from models.metrics import event_metrics, merge_events, window_metrics
from models.train import TrainConfig, train
from pipeline import layout
from pipeline.config import ConfigError, from_dict, read_toml
from pipeline.features import features_dir, load_dataset
from pipeline.io import (
    InputError,
    atomic_write_text,
    parquet_metadata,
    read_parquet,
    refuse_overwrite,
    save_png,
)

EVENT_TOLERANCE_S = 0.5


def load_windows(root: Path, method: str) -> tuple[pd.DataFrame, dict]:
    path = features_dir(root, method) / "windows.parquet"
    meta = parquet_metadata(path)
    if not meta:
        raise InputError(f"{path}: missing or unreadable (run `pipeline features --data {root} --method {method}`)")
    if meta.get("feature_schema") != FEATURE_SCHEMA_VERSION:
        raise InputError(f"{path}: feature schema {meta.get('feature_schema')}, this roadvib needs "
                         f"{FEATURE_SCHEMA_VERSION}; rerun `pipeline features`")
    return read_parquet(path, FEATURE_SCHEMA_VERSION), meta


def true_events(root: Path, windows: pd.DataFrame) -> pd.DataFrame:
    """Bump and pothole events of the windowed drives whose front axle crosses inside the
    span the windows cover."""
    rows = []
    for did, g in windows.groupby("drive_id"):
        ev = read_parquet(layout.drive_dir(root, did) / "events.parquet", layout.SCHEMAS["events"])
        ev = ev[ev.label.isin(["bump", "pothole"]) & (ev.t_front >= g.t_start.min()) & (ev.t_front < g.t_end.max())]
        rows.append(ev.assign(drive_id=did)[["drive_id", "label", "t_front", "x_start", "kind"]])
    return pd.concat(rows, ignore_index=True) if rows else pd.DataFrame(columns=["drive_id", "label", "t_front"])


def evaluate(model, df: pd.DataFrame, truth: pd.DataFrame, min_windows: int = 1) -> tuple[dict, pd.DataFrame]:
    p = model.predict_proba(df)
    out = df[["drive_id", "t_start", "t_end", "label"]].copy()
    out["pred"] = [CLASSES[i] for i in p.argmax(axis=1)]
    out["confidence"] = p.max(axis=1)
    events = merge_events(out, "pred", "confidence", min_windows)
    return {"window": window_metrics(list(out.label), list(out.pred), CLASSES),
            "event": event_metrics(events, truth, EVENT_TOLERANCE_S),
            "n_windows": int(len(out)), "n_true_events": int(len(truth)), "n_pred_events": int(len(events))}, out


def choose_min_windows(model, val: pd.DataFrame, truth: pd.DataFrame, choices=(1, 2, 3)) -> int:
    """The shortest run of defect windows that counts as an event, chosen on the val split
    by mean event F1 over bump and pothole (ties: the smaller)."""
    if val.empty:
        return 1
    _, scored = evaluate(model, val, truth)
    scores = [np.mean([event_metrics(merge_events(scored, "pred", "confidence", k), truth,
                                     EVENT_TOLERANCE_S)[c]["f1"] for c in ("bump", "pothole")]) for k in choices]
    return int(choices[int(np.argmax(scores))])


def confusion_figure(path: Path, results: dict[str, dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 4.6), constrained_layout=True)
    for ax, (name, res) in zip(np.atleast_1d(axes), results.items(), strict=True):
        cm = np.array(res["window"]["confusion"])
        norm = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
        ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
        for i in range(len(CLASSES)):
            for j in range(len(CLASSES)):
                ax.text(j, i, f"{cm[i, j]}\n{norm[i, j]:.0%}", ha="center", va="center",
                        color="white" if norm[i, j] > 0.5 else "black", fontsize=8)
        ax.set(xticks=range(len(CLASSES)), yticks=range(len(CLASSES)), xticklabels=CLASSES, yticklabels=CLASSES,
               xlabel="predicted", ylabel="true",
               title=f"{name}: macro-F1 {res['window']['macro_f1']:.2f}, event F1 bump "
                     f"{res['event']['bump']['f1']:.2f} pothole {res['event']['pothole']['f1']:.2f}")
    save_png(fig, path)
    plt.close(fig)


OUTPUTS = ("model.pt", "imu_model.pt", "metrics.json", "config.json", "confusion.png")


def train_stage(root: Path, out: Path, method: str = DEFAULT_METHOD, cfg: TrainConfig = TrainConfig(),
                with_imu: bool = True, force: bool = False) -> dict:
    """Train the camera (and IMU reference) classifiers; ``force`` replaces an earlier model in ``out``."""
    root, out = Path(root), Path(out)
    refuse_overwrite(out, OUTPUTS, force)
    info, drives = load_dataset(root)
    windows, meta = load_windows(root, method)
    splits = {s: windows[windows.split == s] for s in ("train", "val", "test")}
    if splits["train"].empty:
        raise InputError(f"{root}: no train windows; generate more drives")
    evaluated = splits["test"] if len(splits["test"]) else splits["val"]
    truth = true_events(root, evaluated)
    val_truth = true_events(root, splits["val"])
    if "calibration" not in meta:
        raise InputError(f"{features_dir(root, method) / 'windows.parquet'}: no calibration in its metadata "
                         "(made by an older roadvib); rerun `pipeline features`")
    calibration = json.loads(meta["calibration"])
    mounts = drives[["cam_height_m", "cam_tilt_deg", "cam_lever_m"]].median()
    extra = {"method": method, "units": meta.get("units", ""), "window": json.loads(meta["window"]),
             "calibration": calibration, "fps": info.fps,
             "intrinsics": {k: getattr(info, k) for k in ("fx", "fy", "cx", "cy", "width", "height")},
             "mount": {"height_m": float(mounts.cam_height_m), "tilt_deg": float(mounts.cam_tilt_deg),
                       "lever_m": float(mounts.cam_lever_m)},
             "dataset": {"root": str(root), "config_hash": info.config_hash, "seed": info.seed}}
    results, timings = {}, {}
    for name, prefix in [("camera", ""), ("imu", "imu_")][: 2 if with_imu else 1]:
        t0 = time.perf_counter()
        trained = train(splits["train"], splits["val"], prefix, cfg)
        timings[name] = time.perf_counter() - t0
        min_windows = choose_min_windows(trained, splits["val"], val_truth)
        res, _ = evaluate(trained, evaluated, truth, min_windows)
        res |= {"best_epoch": trained.best_epoch, "epochs_run": len(trained.history), "train_s": timings[name],
                "min_event_windows": min_windows}
        results[name] = res
        file = out / ("model.pt" if name == "camera" else "imu_model.pt")
        checkpoint.save(file, trained.model, trained.normaliser, cfg, FEATURE_SCHEMA_VERSION,
                        extra | {"inputs": name, "history": trained.history, "min_event_windows": min_windows})
    metrics = {"method": method, "evaluated_split": "test" if len(splits["test"]) else "val",
               "event_tolerance_s": EVENT_TOLERANCE_S,
               "windows": {s: int(len(d)) for s, d in splits.items()},
               "labels_train": splits["train"].label.value_counts().to_dict(), **results}
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    atomic_write_text(out / "config.json", json.dumps({"train": dataclasses.asdict(cfg), "method": method,
                                                       "data": str(root)}, indent=2))
    confusion_figure(out / "confusion.png", results)
    return metrics


def print_metrics(m: dict) -> None:
    print(f"{'':>8} {'macro-F1':>8} " + " ".join(f"{c:>8}" for c in CLASSES) + "  event F1 bump  pothole")
    for name in ("camera", "imu"):
        if name not in m:
            continue
        w, e = m[name]["window"], m[name]["event"]
        print(f"{name:>8} {w['macro_f1']:8.3f} " + " ".join(f"{w['per_class'][c]['f1']:8.3f}" for c in CLASSES)
              + f"  {e['bump']['f1']:13.3f} {e['pothole']['f1']:8.3f}")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the road-condition classifier (camera, plus the IMU reference)")
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path, help="model folder")
    p.add_argument("--method", default=DEFAULT_METHOD)
    p.add_argument("--config", type=Path, help="TOML with the [train] fields")
    p.add_argument("--force", action="store_true", help="replace a model already in --out")
    p.set_defaults(run=run)


def load_train_config(path: Path | None) -> TrainConfig:
    """The [train] table of a TOML file (other tables are refused: they belong to other stages)."""
    if path is None:
        return TrainConfig()
    data = read_toml(path)
    for key in data:
        if key != "train":
            raise ConfigError(f"{key}: unknown table; allowed: train")
    return from_dict(TrainConfig, data.get("train", {}), "train")


def run(args: argparse.Namespace) -> int:
    cfg = load_train_config(args.config)
    metrics = train_stage(args.data, args.out, args.method, cfg, force=args.force)
    print_metrics(metrics)
    print(f"model, metrics.json and confusion.png in {args.out}")
    return 0

