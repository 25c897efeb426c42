"""Scoring one video with a trained model: the core of `pipeline score` and `pipeline evaluate`.

The model's card says how training turned videos into windows; the video is streamed once
through exactly that estimator. Windows whose optical flow is unusable (no texture,
incoherent motion) are ``unknown``, never guessed. The acceleration, per-window class
probabilities, merged events and a PNG report are written to OUT as one result set.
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
from features.quality import mask_unusable, quality_summary, window_usable
from features.video import VideoError, VideoInfo, probe
from features.windows import camera_windows, window_starts
from models import checkpoint
from models.metrics import merge_events
from models.train import predict_proba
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


def load_model(model_dir: Path) -> LoadedModel:
    """The camera model of ``model_dir`` and its checked card, or one InputError line."""
    path = layout.MODEL.at(model_dir)
    try:
        net, norm, payload = checkpoint.load(path)
    except checkpoint.CheckpointError as exc:
        raise InputError(str(exc)) from None
    card = ModelCard.from_dict(payload.get("card"), path)
    if card.inputs_from != "camera":
        raise InputError(f"{path}: a model of {card.inputs_from} features cannot score a video")
    if list(norm.scalars) != list(card.scalars) or [list(t) for t in norm.traces] != [list(t) for t in card.traces]:
        raise InputError(f"{path}: the card's input columns differ from the network's; retrain with `pipeline train`")
    return LoadedModel(net, norm, card, path)


def _check_length(video: Path, info: VideoInfo, card: ModelCard) -> None:
    length = card.windows.length_s
    if info.n_frames and info.n_frames / info.fps < length + 1 / info.fps:
        raise VideoError(f"{video}: {info.n_frames} frames at {info.fps:g} Hz is shorter than one {length:g} s window")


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


def classify(model: LoadedModel, acc: pd.DataFrame, fps: float, duration_s: float, name: str) -> tuple[pd.DataFrame,
                                                                                                     pd.DataFrame]:
    """(windows, events): class probabilities per window, ``unknown`` where the flow is
    unusable, and the merged defect events."""
    card, wcfg = model.card, model.card.windows
    starts = window_starts(duration_s, wcfg)
    if len(starts) == 0:
        raise VideoError(f"{name}: {duration_s:.2f} s is shorter than one {wcfg.length_s:g} s window")
    usable = window_usable(acc.t.to_numpy(), acc.usable.to_numpy(), starts, wcfg.length_s, card.quality.min_share)
    feats = camera_windows(acc, fps, starts, wcfg)
    # A window with too few finite samples has an empty feature row; with none anywhere, no columns.
    ok = (feats["rms"].notna().to_numpy() if "rms" in feats else np.zeros(len(starts), bool)) & usable
    probs = np.full((len(starts), len(card.classes)), np.nan)
    if ok.any():
        probs[ok] = predict_proba(model.net, model.normaliser, feats[ok])
    windows = pd.DataFrame({"t_start": starts, "t_end": starts + wcfg.length_s})
    windows["label"] = [card.classes[int(np.argmax(p))] if good else layout.UNKNOWN
                        for p, good in zip(probs, ok, strict=True)]
    for i, c in enumerate(card.classes):
        windows[f"p_{c}"] = probs[:, i]
    windows["confidence"] = np.where(ok, np.nanmax(np.where(ok[:, None], probs, 0.0), axis=1), np.nan)
    windows["usable"] = usable
    events = merge_events(windows.assign(drive_id=name), card.defects, "label", "confidence", card.min_event_windows)
    return windows, events[["start_s", "end_s", "label", "confidence"]]


def score_video(video: Path, model_dir: Path, out: Path, fps: float | None = None, progress: bool = True,
                force: bool = False, camera: CameraSpec | None = None) -> dict:
    """Score ``video`` into ``out``; a truncated video is scored as far as it decodes
    (``warnings`` says so). The model, the video and the output folder are all checked
    before the video is streamed."""
    video, model_dir, out = Path(video), Path(model_dir), Path(out)
    model = load_model(model_dir)
    info = probe(video, fps)
    _check_length(video, info, model.card)
    identity = json.dumps({"video": file_sha256(video), "model": file_sha256(model.path), "fps": fps,
                           "camera": None if camera is None else dataclasses.asdict(camera),
                           "version": layout.package_version()}, sort_keys=True)
    with ResultSet(out, OUTPUTS, identity, force) as rs:
        if rs.complete:
            return {"video": str(video), "complete": True, "out": str(out)}
        t0 = time.perf_counter()
        motion, acc, warnings = estimate(video, info, model.card, progress, camera)
        duration = (len(motion) + 1) / info.fps
        windows, events = classify(model, acc, info.fps, duration, video.stem)
        wall = time.perf_counter() - t0
        write_outputs(rs, video, model.card, acc, windows, events, info.fps)
    return {"video": str(video), "complete": False, "fps": info.fps, "duration_s": duration,
            "n_windows": int(len(windows)), "events": events, "wall_s": wall, "rtf": duration / wall,
            "label_share": windows.label.value_counts(normalize=True).to_dict(), "warnings": warnings}


def write_outputs(rs: ResultSet, video: Path, card: ModelCard, acc: pd.DataFrame, windows: pd.DataFrame,
                  events: pd.DataFrame, fps: float) -> None:
    def name(a: layout.Artifact) -> str:
        return Path(a.path).name

    layout.SCORE_ACCEL.write_to(acc[[c for c, _ in layout.SCORE_ACCEL.columns]], rs.path(name(layout.SCORE_ACCEL)),
                                {"units": card.units})
    layout.SCORE_WINDOWS.write_to(windows, rs.path(name(layout.SCORE_WINDOWS)))
    atomic_write_text(rs.path(name(layout.SCORE_EVENTS)), events.to_csv(index=False, float_format="%.3f"))
    from pipeline.report import score_report

    score_report(rs.path(name(layout.SCORE_REPORT)), video.name, acc, fps, windows, events, card.units)


