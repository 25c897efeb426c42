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
from tqdm import tqdm

from features.extract import DEFAULT_METHOD, METHODS
from features.motion import MotionConfig
from features.quality import QualityConfig
from features.windows import (
    FEATURE_SCHEMA_VERSION,
    WindowConfig,
    magnitude_feature_names,
    scalar_feature_names,
    trace_feature_names,
)
from models import checkpoint
from models.data import Inputs
from models.metrics import event_metrics, merge_events, window_metrics
from models.train import TrainConfig, train
from pipeline import layout
from pipeline.card import ModelCard, TrainingData
from pipeline.config import ConfigError, from_dict, read_toml, to_dict
from pipeline.dataset import Dataset
from pipeline.io import InputError, atomic_write_bytes, atomic_write_text, file_sha256, parquet_metadata, save_png
from pipeline.judge import EVENT_TOLERANCE_S, true_events
from pipeline.outputs import ResultSet

CLASSES, DEFECTS = layout.CLASSES, layout.DEFECTS


@dataclasses.dataclass(frozen=True)
class WindowTable:
    """A method's windows and what they were made with (from the file's metadata)."""

    path: Path
    df: pd.DataFrame
    meta: dict[str, str]

    @property
    def window_config(self) -> WindowConfig:
        return from_dict(WindowConfig, json.loads(self.meta["window"]))


def load_windows(ds: Dataset, method: str) -> WindowTable:
    """The windows of ``method``, refused if another roadvib made them or they lack their
    metadata; labels and splits are checked against the registry."""
    path = layout.WINDOWS.at(ds.root, method=method)
    meta = parquet_metadata(path)
    if not meta:
        raise InputError(f"{path}: missing or unreadable (run `pipeline features --data {ds.root} --method {method}`)")
    df = layout.WINDOWS.read(ds.root, method=method)
    missing = [k for k in ("window", "motion", "quality", "calibration", "dataset") if k not in meta]
    if missing:
        raise InputError(f"{path}: no {', '.join(missing)} in its metadata (made by an older roadvib); "
                         "rerun `pipeline features`")
    if meta["dataset"] != ds.info.identity:
        raise InputError(f"{path}: made from another dataset ({meta['dataset']}, this one is {ds.info.identity}); "
                         "rerun `pipeline features`")
    bad = sorted(set(df.label) - set(CLASSES)) or sorted(set(df.split) - set(layout.SPLITS))
    if bad:
        raise InputError(f"{path}: unknown label or split {bad[0]!r}")
    unknown_drives = sorted(set(df.drive_id) - set(ds.ids()))
    if unknown_drives:
        raise InputError(f"{path}: drive {unknown_drives[0]} is not in the manifest; rerun `pipeline features`")
    return WindowTable(path, df, meta)


def model_inputs(prefix: str, trace_len: int) -> Inputs:
    """The window columns the camera (prefix "") or IMU ("imu_") network reads."""
    return Inputs(tuple(scalar_feature_names(prefix)), tuple(magnitude_feature_names(prefix)),
                  tuple(tuple(t) for t in trace_feature_names(trace_len, prefix)))


def evaluate(model, df: pd.DataFrame, truth: pd.DataFrame, min_windows: int = 1) -> tuple[dict, pd.DataFrame]:
    p = model.predict_proba(df)
    out = df[["drive_id", "t_start", "t_end", "label"]].copy()
    out["pred"] = [CLASSES[i] for i in p.argmax(axis=1)]
    out["confidence"] = p.max(axis=1)
    events = merge_events(out, DEFECTS, "pred", "confidence", min_windows)
    return {"window": window_metrics(list(out.label), list(out.pred), CLASSES),
            "event": event_metrics(events, truth, DEFECTS, EVENT_TOLERANCE_S),
            "n_windows": int(len(out)), "n_true_events": int(len(truth)), "n_pred_events": int(len(events))}, out


def choose_min_windows(model, val: pd.DataFrame, truth: pd.DataFrame, choices=(1, 2, 3)) -> int:
    """The shortest run of defect windows that counts as an event, chosen on the val split
    by mean event F1 over bump and pothole (ties: the smaller)."""
    if val.empty:
        return 1
    _, scored = evaluate(model, val, truth)
    scores = [np.mean([event_metrics(merge_events(scored, DEFECTS, "pred", "confidence", k), truth, DEFECTS,
                                     EVENT_TOLERANCE_S)[c]["f1"] for c in DEFECTS]) for k in choices]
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


OUTPUTS = tuple(Path(a.path).name for a in layout.MODEL_FILES)


def make_card(ds: Dataset, wt: WindowTable, method: str, inputs_from: str, inputs: Inputs, min_windows: int,
              n_train: int) -> ModelCard:
    """The card of a model trained on ``wt``: everything score needs to redo its inputs."""
    meta = wt.meta
    return ModelCard(
        card_version=layout.MODEL.schema, roadvib_version=layout.package_version(), inputs_from=inputs_from,
        method=method, units=meta.get("units", ""), feature_schema=FEATURE_SCHEMA_VERSION,
        intrinsics=ds.typical_camera(), mount=ds.median_mount(),
        motion=from_dict(MotionConfig, json.loads(meta["motion"])), windows=wt.window_config,
        quality=from_dict(QualityConfig, json.loads(meta["quality"])), calibration=json.loads(meta["calibration"]),
        classes=CLASSES, defects=DEFECTS,
        scalars=inputs.scalars, log_scalars=inputs.log_scalars, traces=inputs.traces,
        min_event_windows=min_windows, event_tolerance_s=EVENT_TOLERANCE_S,
        training_data=TrainingData(root=str(ds.root.resolve()), identity=ds.info.identity, n_drives=len(ds.drives),
                                   n_train_windows=n_train, fps=float(ds.drives.fps.median())))


def train_stage(root: Path, out: Path, method: str = DEFAULT_METHOD, cfg: TrainConfig = TrainConfig(),
                with_imu: bool = True, force: bool = False, progress: bool = True) -> dict:
    """Train the camera (and IMU reference) classifiers into ``out`` as one result set;
    ``force`` replaces an earlier model there. A rerun after a kill finishes the job."""
    root, out = Path(root), Path(out)
    check_method(method)
    ds = Dataset.open(root)
    wt = load_windows(ds, method)
    identity = json.dumps({"windows": file_sha256(wt.path), "train": to_dict(cfg), "imu": with_imu,
                           "version": layout.package_version()}, sort_keys=True)
    names = OUTPUTS if with_imu else tuple(n for n in OUTPUTS if n != Path(layout.IMU_MODEL.path).name)
    with ResultSet(out, names, identity, force) as rs:
        if rs.complete:
            return json.loads(layout.METRICS.at(out).read_text())
        metrics = _train_into(rs, ds, wt, method, cfg, with_imu, progress)
    return metrics


def _train_into(rs: ResultSet, ds: Dataset, wt: WindowTable, method: str, cfg: TrainConfig, with_imu: bool,
                progress: bool) -> dict:
    windows = wt.df
    splits = {s: windows[windows.split == s] for s in layout.SPLITS}
    if splits["train"].empty:
        raise InputError(f"{ds.root}: no train windows; generate more drives")
    evaluated = splits["test"] if len(splits["test"]) else splits["val"]
    truth = true_events(ds, evaluated)
    val_truth = true_events(ds, splits["val"])
    trace_len = wt.window_config.trace_len
    results = {}
    for name, prefix in [("camera", ""), ("imu", "imu_")][: 2 if with_imu else 1]:
        inputs = model_inputs(prefix, trace_len)
        try:
            inputs.check(windows.columns)
        except ValueError as exc:
            raise InputError(f"{wt.path}: {exc}") from None
        t0 = time.perf_counter()
        with tqdm(total=cfg.epochs * cfg.ensemble, unit="epoch", desc=f"train {name}", disable=not progress) as bar:
            trained = train(splits["train"], splits["val"], inputs, CLASSES, cfg, progress=bar.update)
        min_windows = choose_min_windows(trained, splits["val"], val_truth)
        res, _ = evaluate(trained, evaluated, truth, min_windows)
        res |= {"best_epoch": trained.best_epoch, "epochs_run": len(trained.history),
                "train_s": time.perf_counter() - t0, "min_event_windows": min_windows, "history": trained.history}
        results[name] = res
        card = make_card(ds, wt, method, name, inputs, min_windows, len(splits["train"]))
        file = layout.MODEL if name == "camera" else layout.IMU_MODEL
        atomic_write_bytes(rs.path(Path(file.path).name),
                           checkpoint.to_bytes(trained.model, trained.normaliser, CLASSES, cfg, card.to_dict()))
    metrics = {"schema": layout.METRICS.schema, "method": method,
               "evaluated_split": "test" if len(splits["test"]) else "val",
               "event_tolerance_s": EVENT_TOLERANCE_S,
               "windows": {s: int(len(d)) for s, d in splits.items()},
               "labels_train": splits["train"].label.value_counts().to_dict(), **results}
    atomic_write_text(rs.path(Path(layout.METRICS.path).name), json.dumps(metrics, indent=2))
    atomic_write_text(rs.path(Path(layout.TRAIN_CONFIG.path).name),
                      json.dumps({"train": dataclasses.asdict(cfg), "method": method, "data": str(ds.root)}, indent=2))
    confusion_figure(rs.path(Path(layout.CONFUSION.path).name), results)
    return metrics


def check_method(method: str) -> None:
    if method not in METHODS:
        raise ConfigError(f"--method: unknown method {method!r}; allowed: {', '.join(METHODS)}")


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
    p.add_argument("--data", required=True, type=Path, help="dataset folder with `pipeline features` run on it")
    p.add_argument("--out", required=True, type=Path, help="model folder to write")
    p.add_argument("--method", default=DEFAULT_METHOD, choices=tuple(METHODS),
                   help="whose windows to train on (features/<method>/windows.parquet)")
    p.add_argument("--config", type=Path, help="TOML with a [train] table (example: pipeline/configs/train.toml)")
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
    metrics = train_stage(args.data, args.out, args.method, cfg, force=args.force,
                          progress=not getattr(args, "quiet", False))
    if getattr(args, "quiet", False):
        return 0
    print_metrics(metrics)
    print(f"model, metrics.json and confusion.png in {args.out}")
    return 0

