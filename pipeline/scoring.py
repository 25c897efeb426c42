"""Scoring one video with a trained model: the core of `pipeline score` and `pipeline evaluate`.

The model's card says how training turned videos into step sequences; the video is
streamed once through exactly that estimator. Steps whose optical flow is unusable (no
texture, incoherent motion) are ``unknown``, never guessed. The acceleration, per-step
class probabilities, the events (bumps and potholes at their front-axle time with their
size, rough stretches with their IRI) and a PNG report are written to OUT as one result set.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from features.extract import get_method, video_motion
from features.motion import Intrinsics, Mount, acceleration
from features.quality import mask_unusable, quality_summary
from features.steps import FRONT_HALF_S, MIN_USABLE, camera_steps
from features.video import VideoError, VideoInfo, probe
from models import checkpoint
from models.events import EventRules, defect_events, rough_stretches
from models.train import StepPrediction, predict_steps
from pipeline import layout
from pipeline.card import ModelCard
from pipeline.io import InputError, atomic_write_text, file_sha256
from pipeline.outputs import ResultSet

OUTPUTS = tuple(Path(a.path).name for a in layout.SCORE_FILES)


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """A known camera for a video: its intrinsics (px) and mount, used instead of the model
    card's training camera (``pipeline evaluate`` knows each drive's)."""

    intrinsics: Intrinsics
    mount: Mount


@dataclasses.dataclass
class LoadedModel:
    net: object
    normaliser: object
    card: ModelCard
    path: Path


def load_model(model_dir: Path | None) -> LoadedModel:
    """The camera model of ``model_dir`` (None: the bundled default) and its checked card,
    or one InputError line."""
    if model_dir is None:
        model_dir = layout.BUNDLED_MODEL_DIR
        if not layout.MODEL.at(model_dir).is_file():
            raise InputError(f"{model_dir}: this install has no bundled model; build it with `pipeline bundle` "
                             "or pass --model")
    path = layout.MODEL.at(Path(model_dir))
    try:
        net, norm, payload = checkpoint.load(path)
    except checkpoint.CheckpointError as exc:
        raise InputError(str(exc)) from None
    card = ModelCard.from_dict(payload.get("card"), path)
    if card.inputs_from != "camera":
        raise InputError(f"{path}: a model of {card.inputs_from} features cannot score a video")
    if list(norm.channels) != list(card.channels):
        raise InputError(f"{path}: the card's input columns differ from the network's; retrain with `pipeline train`")
    return LoadedModel(net, norm, card, path)


#: s: the shortest video a score reads (the network needs some context around a step).
MIN_SCORE_S = 2.0


def _check_length(video: Path, info: VideoInfo) -> None:
    if info.n_frames and info.n_frames / info.fps < MIN_SCORE_S + 1 / info.fps:
        raise VideoError(f"{video}: {info.n_frames} frames at {info.fps:g} Hz is shorter than the "
                         f"{MIN_SCORE_S:g} s a score needs")


def estimate(video: Path, info: VideoInfo, card: ModelCard, progress: bool,
             camera: CameraSpec | None = None) -> tuple[pd.DataFrame, pd.DataFrame, list[str]]:
    """(motion, acceleration, warnings) of the video, exactly as the card's training did.
    A video of another frame shape comes from another camera: a pinhole of the default
    field of view then stands in for the training camera's intrinsics."""
    intrinsics, mount = (card.intrinsics, card.mount) if camera is None else (camera.intrinsics, camera.mount)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=max(info.n_frames - 1, 0) or None, unit="frame", desc="score")
    try:
        motion, info, k = video_motion(video, get_method(card.method), intrinsics=intrinsics, mount=mount,
                                       fps=info.fps, cfg=card.motion, strict_intrinsics=False, info=info,
                                       complete=False, progress=bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    warnings = []
    if info.n_frames and len(motion) + 1 < info.n_frames:
        warnings.append(f"{video}: only {len(motion) + 1} of the {info.n_frames} frames the container lists "
                        "decode (truncated?); scored what decodes")
    acc = acceleration(motion, info.fps, mount, card.calibration_obj(), fy=k.fy)
    acc = mask_unusable(acc, motion, card.quality)
    if (line := quality_summary(motion, acc["usable"].to_numpy(), card.quality)) is not None:
        warnings.append(f"{video}: {line}")
    return motion, acc, warnings


def detect(model: LoadedModel, acc: pd.DataFrame, motion: pd.DataFrame, fps: float, duration_s: float,
           name: str, rules: EventRules | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(steps, events): the bumps and potholes at their front-axle times and the rough
    stretches with their IRI, by the card's event rules (or ``rules``); per step the class
    probabilities, severity and IRI, and the label the events give it (``unknown`` where
    the flow is unusable)."""
    card = model.card
    rules = rules or card.rules
    steps = camera_steps(acc, motion, duration_s, fps)
    if len(steps) < 2:
        raise VideoError(f"{name}: {duration_s:.2f} s is shorter than the {MIN_SCORE_S:g} s a score needs")
    pred = predict_steps(model.net, model.normaliser, steps)
    usable = steps.usable.to_numpy() >= MIN_USABLE
    probs = np.where(usable[:, None], pred.probs, np.nan)
    t, speed = steps.t.to_numpy(), steps.speed.to_numpy()
    events, labels = decode(t, pred, usable, speed, card.classes, card.defects, rules)
    out = pd.DataFrame({"t": t, "label": labels,
                        "confidence": np.where(usable, pred.probs.max(axis=1), np.nan), "usable": usable,
                        "severity_cm": np.where(usable, pred.severity_cm, np.nan),
                        "iri_m_km": np.where(usable, pred.iri_m_km, np.nan), "speed": speed})
    for i, c in enumerate(card.classes):
        out[f"p_{c}"] = probs[:, i]
    return out, events


def decode(t: np.ndarray, pred: StepPrediction, usable: np.ndarray, speed: np.ndarray, classes: tuple[str, ...],
           defects: tuple[str, ...], rules: EventRules) -> tuple[pd.DataFrame, np.ndarray]:
    """(events, step labels) of one video's per-step outputs: its defect events and rough
    stretches as one table (event_table), and the label each step gets from them
    (event_labels). Score and train's judging both decode through here."""
    events = event_table(defect_events(t, pred.probs, classes, pred.severity_cm, speed, usable, rules, defects),
                         rough_stretches(t, pred.probs, classes, pred.iri_m_km, speed, usable, rules))
    return events, event_labels(t, usable, events)


def event_labels(t: np.ndarray, usable: np.ndarray, events: pd.DataFrame) -> np.ndarray:
    """Each step's label as the reported events give it, defined as the training labels are
    (features.steps): a defect's class within FRONT_HALF_S of its time, rough inside a rough
    stretch, else smooth; ``unknown`` where the flow is unusable."""
    label = np.full(len(t), "smooth", dtype=object)
    for e in events[events.label == "rough"].itertuples():
        label[(t >= e.start_s) & (t < e.end_s)] = "rough"
    for e in events[events.label != "rough"].itertuples():
        # Half-open, as a crossing between steps labels them (features.steps): 6 steps, not 7.
        label[(t >= e.t_s - FRONT_HALF_S - 1e-9) & (t < e.t_s + FRONT_HALF_S - 1e-9)] = e.label
    label[~np.asarray(usable, bool)] = layout.UNKNOWN
    return label


def event_table(defects: pd.DataFrame, rough: pd.DataFrame) -> pd.DataFrame:
    """Defect events and rough stretches as one table of layout.EVENT_COLUMNS, by start."""
    parts = [p.reindex(columns=layout.EVENT_COLUMNS) for p in (defects, rough) if len(p)]
    if not parts:
        return pd.DataFrame({c: pd.Series(dtype=object if c == "label" else float) for c in layout.EVENT_COLUMNS})
    table = pd.concat(parts, ignore_index=True).sort_values("start_s", kind="stable").reset_index(drop=True)
    return table.astype({c: float for c in layout.EVENT_COLUMNS if c != "label"})


def score_video(video: Path, model_dir: Path | None, out: Path, fps: float | None = None, progress: bool = True,
                force: bool = False, camera: CameraSpec | None = None, threshold: float | None = None) -> dict:
    """Score ``video`` into ``out`` with the model of ``model_dir`` (None: the bundled one);
    ``threshold`` replaces the card's least defect probability for an event. A truncated
    video is scored as far as it decodes (``warnings`` says so). The model, the video and
    the output folder are all checked before the video is streamed."""
    video, out = Path(video), Path(out)
    model = load_model(model_dir)
    rules = model.card.rules if threshold is None else dataclasses.replace(model.card.rules, threshold=threshold)
    info = probe(video, fps)
    _check_length(video, info)
    identity = json.dumps({"video": file_sha256(video), "model": file_sha256(model.path), "fps": fps,
                           "camera": None if camera is None else dataclasses.asdict(camera),
                           "rules": dataclasses.asdict(rules), "version": layout.package_version()},
                          sort_keys=True)
    with ResultSet(out, OUTPUTS, identity, force) as rs:
        if rs.complete:
            return {"video": str(video), "complete": True, "out": str(out)}
        t0 = time.perf_counter()
        motion, acc, warnings = estimate(video, info, model.card, progress, camera)
        duration = (len(motion) + 1) / info.fps
        steps, events = detect(model, acc, motion, info.fps, duration, video.stem, rules)
        wall = time.perf_counter() - t0
        write_outputs(rs, video, model.card, acc, steps, events, info.fps, rules)
    return {"video": str(video), "complete": False, "fps": info.fps, "duration_s": duration,
            "n_steps": int(len(steps)), "events": events, "wall_s": wall, "rtf": duration / wall,
            "label_share": steps.label.value_counts(normalize=True).to_dict(), "warnings": warnings,
            "model": str(model.path)}


def write_outputs(rs: ResultSet, video: Path, card: ModelCard, acc: pd.DataFrame, steps: pd.DataFrame,
                  events: pd.DataFrame, fps: float, rules: EventRules) -> None:
    def name(a: layout.Artifact) -> str:
        return Path(a.path).name

    layout.SCORE_ACCEL.write_to(acc[[c for c, _ in layout.SCORE_ACCEL.columns]], rs.path(name(layout.SCORE_ACCEL)),
                                {"units": card.units})
    layout.SCORE_STEPS.write_to(steps, rs.path(name(layout.SCORE_STEPS)))
    atomic_write_text(rs.path(name(layout.SCORE_EVENTS)), events.to_csv(index=False, float_format="%.3f"))
    from pipeline.report import score_report

    score_report(rs.path(name(layout.SCORE_REPORT)), video.name, acc, fps, steps, events, card.units,
                 rules.threshold)


