"""`pipeline train`: the per-step road-defect detector on camera features, with an IMU twin.

Reads every drive's cached motion and acceleration (``DATA/features/<method>/``, checked
through ``windows.parquet``'s metadata) as labeled step sequences (pipeline.sequences);
trains on the train split, keeping the epochs that score best on val; picks the event
threshold, then the camera's gate on its own pitch uncertainty (EventRules.sd_gate), on
val; judges the test split (pipeline.judge). Writes ``MODEL/model.pt``
(camera), ``imu_model.pt`` (the same network on the IMU, as the reference),
``metrics.json``, ``confusion.png`` and ``config.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from features.extract import DEFAULT_METHOD, METHODS
from features.motion import MotionConfig
from features.quality import QualityConfig
from features.steps import CAMERA_CHANNELS, IMU_CHANNELS, MIN_USABLE, STEP_HZ, STEP_SCHEMA_VERSION
from features.windows import WindowConfig
from models import checkpoint
from models.events import SD_GATES, EventRules
from models.metrics import f1_standard_error
from models.train import StepPrediction, TrainConfig, train
from pipeline import layout
from pipeline.card import ModelCard, TrainingData, with_added_motion
from pipeline.config import ConfigError, from_dict, to_dict
from pipeline.dataset import Dataset
from pipeline.io import InputError, atomic_write_bytes, atomic_write_text, file_sha256, parquet_metadata, save_png
from pipeline.judge import EVENT_TOLERANCE_S, event_counts, judge, step_truth
from pipeline.outputs import ResultSet
from pipeline.scoring import decode, steps_rel_sd
from pipeline.sequences import drive_sequence, true_defects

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


#: Event thresholds tried on the val split (the least peak defect probability).
THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
INPUT_CHANNELS = {"camera": CAMERA_CHANNELS, "imu": IMU_CHANNELS}
#: The motion signals whose gain training varies (TrainConfig.gain_jitter), where a kind has them.
SIGNALS = ("a_z", "pitch_rate", "roll_rate", "heave_rate", "pitch_rate_fit", "heave_rate_fit")


def sequences(ds: Dataset, wt: WindowTable, method: str, kind: str, ids: list[str]) -> list[pd.DataFrame]:
    quality = from_dict(QualityConfig, json.loads(wt.meta["quality"]))
    return [drive_sequence(ds, did, method, kind, quality, wt.window_config.band_hz) for did in ids]


def predict_events(predict, seqs: list[pd.DataFrame], rules: EventRules,
                   preds: list[StepPrediction] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(judged steps, events) of labeled sequences through ``predict`` (df -> StepPrediction)."""
    steps, events = [], []
    for k, seq in enumerate(seqs):
        p = preds[k] if preds is not None else predict(seq)
        t = seq.t.to_numpy()
        usable = seq.usable.to_numpy() >= MIN_USABLE if "usable" in seq else np.ones(len(seq), bool)
        table, labels = decode(t, p, usable, seq.speed.to_numpy(), layout.CLASSES, layout.DEFECTS, rules,
                               steps_rel_sd(seq))
        steps.append(step_truth(seq).assign(drive_id=seq.drive_id.iloc[0], pred=labels,
                                            iri_m_km=np.where(usable, p.iri_m_km, np.nan)))
        events.append(table.assign(drive_id=seq.drive_id.iloc[0]))
    return pd.concat(steps, ignore_index=True), pd.concat(events, ignore_index=True)


def val_figure(res: dict) -> float:
    """What training keeps the best epoch of: the mean of the class-blind defect event F1
    and the step macro-F1."""
    return 0.5 * (res["event"]["defect"]["f1"] + res["step"]["macro_f1"])


def choose_threshold(predict, seqs: list[pd.DataFrame], truth: pd.DataFrame,
                     rules: EventRules | None = None,
                     preds: list[StepPrediction] | None = None) -> tuple[EventRules, list[dict], float]:
    """The rules (default: EventRules()) with the threshold ``pick_threshold`` takes on
    ``seqs``; what each of THRESHOLDS scored there (threshold, event_f1,
    false_per_smooth_hour), so a model's metrics show how close the choice was; and the
    bootstrap standard error over drives of the best threshold's class-blind event F1.
    ``preds``: ``predict`` of each sequence, if the caller has them."""
    rules = rules or EventRules()
    if not seqs:
        return rules, [], 0.0
    preds = preds if preds is not None else [predict(s) for s in seqs]
    tried, events = val_tries(preds, seqs, truth, rules, "threshold", THRESHOLDS)
    top = max(tried, key=lambda t: t["event_f1"])["threshold"]
    se = f1_standard_error(event_counts(events[top], truth, [s.drive_id.iloc[0] for s in seqs]))
    return dataclasses.replace(rules, threshold=pick_threshold(tried, se)), tried, se


def val_tries(preds: list[StepPrediction], seqs: list[pd.DataFrame], truth: pd.DataFrame, rules: EventRules,
              rule: str, values: tuple[float, ...]) -> tuple[list[dict], dict]:
    """(tried, events): ``rules`` with the event rule ``rule`` at each of ``values``, judged on
    ``seqs`` (their predictions ``preds``): per value {rule, event_f1, false_per_smooth_hour},
    and the events it reported, keyed by the value."""
    tried, events = [], {}
    for v in values:
        steps, events[v] = predict_events(None, seqs, dataclasses.replace(rules, **{rule: v}), preds)
        m = judge(steps, events[v], truth)
        tried.append({rule: v, "event_f1": m["event"]["defect"]["f1"],
                      "false_per_smooth_hour": m["false_events_per_smooth_hour"]})
    return tried, events


def pick_threshold(tried: list[dict], se: float) -> float:
    """The one-standard-error rule (as CART prunes trees): the highest threshold whose val
    event F1 is within ``se`` (the bootstrap standard error of the best F1 over val drives)
    of the best; a higher threshold reports fewer false events on smooth road. A heuristic
    margin, not a paired test: two thresholds on the same drives differ by less noise."""
    top = max(t["event_f1"] for t in tried)
    return max(t["threshold"] for t in tried if t["event_f1"] >= top - se - 1e-9)


def choose_gate(preds: list[StepPrediction], seqs: list[pd.DataFrame], truth: pd.DataFrame, rules: EventRules,
                se: float) -> tuple[EventRules, list[dict]]:
    """``rules`` with the sd_gate ``pick_gate`` takes on ``seqs`` (with their predictions
    ``preds``) within ``se`` of the best event F1, and what each of SD_GATES scored there
    (sd_gate, event_f1, false_per_smooth_hour); unchanged, with nothing tried, where the
    sequences carry no pitch uncertainty (the IMU's)."""
    if not seqs or any("pitch_sd" not in s for s in seqs):
        return rules, []
    tried, _ = val_tries(preds, seqs, truth, rules, "sd_gate", SD_GATES)
    return dataclasses.replace(rules, sd_gate=pick_gate(tried, se)), tried


def pick_gate(tried: list[dict], se: float) -> float:
    """Of the gates whose val event F1 is within ``se`` of the best, the one that reports the
    fewest false events per smooth hour; of equals, the loosest (0, no gate, loosest of all)."""
    top = max(t["event_f1"] for t in tried)
    near = [t for t in tried if t["event_f1"] >= top - se - 1e-9]

    def key(t):
        false = t["false_per_smooth_hour"]
        return (math.inf if false is None else false, -(t["sd_gate"] or math.inf))

    return min(near, key=key)["sd_gate"]


def confusion_figure(path: Path, results: dict[str, dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.4 * len(results), 4.8), constrained_layout=True)
    for ax, (name, res) in zip(np.atleast_1d(axes), results.items(), strict=True):
        cm = np.array(res["step"]["confusion"])
        norm = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
        ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
        for i in range(len(CLASSES)):
            for j in range(len(CLASSES)):
                ax.text(j, i, f"{cm[i, j]}\n{norm[i, j]:.0%}", ha="center", va="center",
                        color="white" if norm[i, j] > 0.5 else "black", fontsize=8)
        ev = res["event"]
        ax.set(xticks=range(len(CLASSES)), yticks=range(len(CLASSES)), xticklabels=CLASSES, yticklabels=CLASSES,
               xlabel="predicted (per step)", ylabel="true",
               title=f"{name}: step macro-F1 {res['step']['macro_f1']:.2f}\nevent F1 bump {ev['bump']['f1']:.2f}, "
                     f"pothole {ev['pothole']['f1']:.2f}, any defect {ev['defect']['f1']:.2f}")
    fig.suptitle(f"Per-step confusion on the held-out split ({STEP_HZ:g} steps/s)")
    save_png(fig, path)
    plt.close(fig)


OUTPUTS = tuple(Path(a.path).name for a in layout.MODEL_FILES)


def make_card(ds: Dataset, wt: WindowTable, method: str, kind: str, rules: EventRules, n_train: int,
              recipe: dict) -> ModelCard:
    """The card of a model trained on ``wt``'s dataset: everything score needs to redo its inputs."""
    meta = wt.meta
    channels = INPUT_CHANNELS[kind]
    return ModelCard(
        card_version=layout.MODEL.schema, roadvib_version=layout.package_version(), inputs_from=kind,
        method=method, units=meta.get("units", ""), step_schema=STEP_SCHEMA_VERSION, step_hz=STEP_HZ,
        intrinsics=ds.typical_camera(), mount=ds.median_mount(),
        motion=from_dict(MotionConfig, with_added_motion(json.loads(meta["motion"]))),
        quality=from_dict(QualityConfig, json.loads(meta["quality"])), calibration=json.loads(meta["calibration"]),
        classes=CLASSES, defects=DEFECTS, channels=tuple(channels),
        log_channels=tuple(c for c, log in channels.items() if log), rules=rules,
        imu_band_hz=tuple(wt.window_config.band_hz),
        event_tolerance_s=EVENT_TOLERANCE_S,
        training_data=TrainingData(root=str(ds.root.resolve()), identity=ds.info.identity, n_drives=len(ds.drives),
                                   n_train_steps=n_train, fps=float(ds.drives.fps.median()),
                                   config=json.dumps(recipe, sort_keys=True)))


def train_stage(root: Path, out: Path, method: str = DEFAULT_METHOD, cfg: TrainConfig = TrainConfig(),
                with_imu: bool = True, force: bool = False, progress: bool = True, recipe: dict | None = None) -> dict:
    """Train the camera (and IMU reference) detectors into ``out`` as one result set;
    ``force`` replaces an earlier model there. A rerun after a kill finishes the job.
    ``recipe`` (plain data: how the dataset was made) goes into the cards."""
    root, out = Path(root), Path(out)
    check_method(method)
    ds = Dataset.open(root)
    wt = load_windows(ds, method)
    recipe = recipe or {"dataset": ds.info.identity}
    # the grids the rules are chosen from on val: a model chosen from others is not this result
    identity = json.dumps({"windows": file_sha256(wt.path), "train": to_dict(cfg), "imu": with_imu,
                           "recipe": recipe, "version": layout.package_version(),
                           "choices": {"thresholds": THRESHOLDS, "sd_gates": SD_GATES}}, sort_keys=True)
    names = OUTPUTS if with_imu else tuple(n for n in OUTPUTS if n != Path(layout.IMU_MODEL.path).name)
    with ResultSet(out, names, identity, force) as rs:
        if rs.complete:
            return json.loads(layout.METRICS.at(out).read_text())
        metrics = _train_into(rs, ds, wt, method, cfg, with_imu, progress, recipe)
    return metrics


def _train_into(rs: ResultSet, ds: Dataset, wt: WindowTable, method: str, cfg: TrainConfig, with_imu: bool,
                progress: bool, recipe: dict) -> dict:
    ids = {s: ds.ids(s) for s in layout.SPLITS}
    if not ids["train"]:
        raise InputError(f"{ds.root}: no train drives; generate more drives")
    evaluated = "test" if ids["test"] else "val"
    truth = {s: true_defects(ds, ids[s]) for s in ("val", evaluated)}
    results = {}
    for kind in ("camera", "imu")[: 2 if with_imu else 1]:
        seqs = {s: sequences(ds, wt, method, kind, ids[s]) for s in layout.SPLITS}
        channels = INPUT_CHANNELS[kind]
        val = seqs["val"] or seqs["train"]
        val_truth = truth["val"] if seqs["val"] else true_defects(ds, ids["train"])

        def val_score(predict, val=val, val_truth=val_truth) -> float:
            return val_figure(judge(*predict_events(predict, val, EventRules()), val_truth))

        t0 = time.perf_counter()
        with tqdm(total=cfg.epochs * cfg.ensemble, unit="epoch", desc=f"train {kind}", disable=not progress) as bar:
            trained = train(seqs["train"], seqs["val"], list(channels), [c for c, log in channels.items() if log],
                            CLASSES, cfg, progress=bar.update, val_score=val_score,
                            jitter_channels=[c for c in SIGNALS if c in channels])
        preds = [trained.predict(s) for s in val]
        rules, tried, f1_se = choose_threshold(trained.predict, val, val_truth, preds=preds)
        rules, gates = choose_gate(preds, val, val_truth, rules, f1_se)
        res = judge(*predict_events(trained.predict, seqs[evaluated], rules), truth[evaluated])
        n_train = int(sum(len(s) for s in seqs["train"]))
        res |= {"best_epoch": trained.best_epoch, "epochs_run": len(trained.history),
                "train_s": time.perf_counter() - t0, "rules": dataclasses.asdict(rules), "val_thresholds": tried,
                "val_sd_gates": gates, "val_f1_se": f1_se,
                "history": trained.history}
        results[kind] = res
        card = make_card(ds, wt, method, kind, rules, n_train, recipe)
        file = layout.MODEL if kind == "camera" else layout.IMU_MODEL
        atomic_write_bytes(rs.path(Path(file.path).name),
                           checkpoint.to_bytes(trained.model, trained.normaliser, CLASSES, cfg, card.to_dict()))
    metrics = {"schema": layout.METRICS.schema, "method": method, "evaluated_split": evaluated,
               "event_tolerance_s": EVENT_TOLERANCE_S, "step_hz": STEP_HZ,
               "drives": {s: len(v) for s, v in ids.items()}, **results}
    atomic_write_text(rs.path(Path(layout.METRICS.path).name), json.dumps(metrics, indent=2))
    atomic_write_text(rs.path(Path(layout.TRAIN_CONFIG.path).name),
                      json.dumps({"train": dataclasses.asdict(cfg), "method": method, "data": str(ds.root),
                                  "recipe": recipe}, indent=2))
    confusion_figure(rs.path(Path(layout.CONFUSION.path).name), results)
    return metrics


def check_method(method: str) -> None:
    if method not in METHODS:
        raise ConfigError(f"--method: unknown method {method!r}; allowed: {', '.join(METHODS)}")


def print_metrics(m: dict) -> None:
    print(f"held-out split: {m['evaluated_split']}; per-step F1 at {m['step_hz']:g} steps/s, events within "
          f"{m['event_tolerance_s']:g} s of the front-axle crossing")
    print(f"{'':>8} {'macro-F1':>8} " + " ".join(f"{c:>8}" for c in CLASSES)
          + "  event F1 bump  pothole  defect  severity err (cm)")
    for name in ("camera", "imu"):
        if name not in m:
            continue
        w, e = m[name]["step"], m[name]["event"]
        sev = e.get("severity", {}).get("median_abs_error_cm")
        print(f"{name:>8} {w['macro_f1']:8.3f} " + " ".join(f"{w['per_class'][c]['f1']:8.3f}" for c in CLASSES)
              + f"  {e['bump']['f1']:13.3f} {e['pothole']['f1']:8.3f} {e['defect']['f1']:7.3f}  "
              + ("-" if sev is None else f"{sev:.1f}"))


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the road-defect detector (camera, plus the IMU reference)")
    p.add_argument("--data", required=True, type=Path, help="dataset folder with `pipeline features` run on it")
    p.add_argument("--out", required=True, type=Path, help="model folder to write")
    p.add_argument("--method", default=DEFAULT_METHOD, choices=tuple(METHODS),
                   help="whose windows to train on (features/<method>/windows.parquet)")
    p.add_argument("--config", type=Path, help="recipe TOML; its [train] table is read (example: "
                   "pipeline/configs/train.toml)")
    p.add_argument("--force", action="store_true", help="replace a model already in --out")
    p.set_defaults(run=run)


def load_train_config(path: Path | None) -> TrainConfig:
    """The [train] table of a recipe TOML (its [data] table is `pipeline bundle`'s; other
    tables are refused: they belong to other stages)."""
    from pipeline.bundle import load_recipe

    return load_recipe(path).train if path is not None else TrainConfig()


def run(args: argparse.Namespace) -> int:
    cfg = load_train_config(args.config)
    metrics = train_stage(args.data, args.out, args.method, cfg, force=args.force,
                          progress=not getattr(args, "quiet", False))
    if getattr(args, "quiet", False):
        return 0
    print_metrics(metrics)
    print(f"model, metrics.json and confusion.png in {args.out}")
    return 0

