"""`pipeline score VIDEO --model MODEL --out OUT [--fps F]`: road defects in any video.

The video is streamed once through the model's estimator; the acceleration, per-window
class probabilities, merged events and a PNG report are written to OUT.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from features.extract import get_method, video_motion
from features.motion import Calibration, Intrinsics, MotionConfig, Mount, acceleration
from features.video import VideoError, probe
from features.windows import FEATURE_SCHEMA_VERSION, WindowConfig, camera_windows, window_starts
from models import checkpoint
from models.data import CLASSES
from models.metrics import merge_events
from models.train import predict_proba
from pipeline.io import InputError, atomic_write_text, refuse_overwrite, write_parquet

OUTPUTS = ("acceleration.parquet", "windows.parquet", "events.csv", "report.png")


def score_video(video: Path, model_dir: Path, out: Path, fps: float | None = None, progress: bool = True,
                force: bool = False) -> dict:
    """Score ``video``; a truncated video is scored as far as it decodes (``warnings`` says so)."""
    video, model_dir, out = Path(video), Path(model_dir), Path(out)
    refuse_overwrite(out, OUTPUTS, force)
    try:
        model, norm, meta = checkpoint.load(model_dir / "model.pt", FEATURE_SCHEMA_VERSION)
    except checkpoint.CheckpointError as exc:
        raise InputError(str(exc)) from None
    extra = meta["extra"]
    wcfg = WindowConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in extra["window"].items()})
    info = probe(video, fps)
    if info.n_frames and info.n_frames / info.fps < wcfg.length_s + 1 / info.fps:
        raise VideoError(f"{video}: {info.n_frames} frames at {info.fps:g} Hz is shorter than one "
                         f"{wcfg.length_s:g} s window")
    method = get_method(extra["method"])
    k = Intrinsics(**extra["intrinsics"])
    mount = Mount(**extra["mount"])
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=max(info.n_frames - 1, 0) or None, unit="frame", desc="score")
    # A video of another frame shape comes from another camera: a pinhole of the default
    # field of view then stands in for the training camera's intrinsics.
    motion, info, k_used = video_motion(video, method, intrinsics=k, mount=mount, fps=fps, cfg=MotionConfig(),
                                        strict_intrinsics=False, info=info, complete=False,
                                        progress=bar.update if bar is not None else None)
    if bar is not None:
        bar.close()
    warnings = []
    if info.n_frames and len(motion) + 1 < info.n_frames:
        warnings.append(f"{video}: only {len(motion) + 1} of the {info.n_frames} frames the container lists "
                        "decode (truncated?); scored what decodes")
    duration = (len(motion) + 1) / info.fps
    starts = window_starts(duration, wcfg)
    if len(starts) == 0:
        raise VideoError(f"{video}: {duration:.2f} s is shorter than one {wcfg.length_s:g} s window")
    acc = acceleration(motion, info.fps, mount, Calibration.from_dict(extra["calibration"]), fy=k_used.fy)
    feats = camera_windows(acc, info.fps, starts, wcfg)
    ok = feats[feats.columns[0]].notna().to_numpy()
    probs = np.full((len(starts), len(CLASSES)), np.nan)
    if ok.any():
        probs[ok] = predict_proba(model, norm, feats[ok])
    windows = pd.DataFrame({"t_start": starts, "t_end": starts + wcfg.length_s})
    windows["label"] = [CLASSES[int(np.argmax(p))] if np.isfinite(p).all() else "unknown" for p in probs]
    for i, c in enumerate(CLASSES):
        windows[f"p_{c}"] = probs[:, i]
    windows["confidence"] = np.nanmax(np.where(np.isfinite(probs), probs, -1), axis=1)
    events = merge_events(windows.assign(drive_id=video.stem), "label", "confidence",
                          int(extra.get("min_event_windows", 1)))
    events = events[["start_s", "end_s", "label", "confidence"]]
    wall = time.perf_counter() - t0

    out.mkdir(parents=True, exist_ok=True)
    write_parquet(acc[["t", "a_z", "a_z_px", "pitch_rate"]], out / "acceleration.parquet", "score_accel/1",
                  {"units": method.units})
    write_parquet(windows.drop(columns="confidence"), out / "windows.parquet", "score_windows/1")
    atomic_write_text(out / "events.csv", events.to_csv(index=False, float_format="%.3f"))
    from pipeline.report import score_report

    score_report(out / "report.png", video.name, acc, info.fps, windows, events, method.units)
    return {"video": str(video), "fps": info.fps, "duration_s": duration, "n_windows": int(len(windows)),
            "events": events, "wall_s": wall, "rtf": duration / wall,
            "label_share": windows.label.value_counts(normalize=True).to_dict(), "warnings": warnings}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("score", help="score a drive video for bumps, potholes and rough road")
    p.add_argument("video", type=Path)
    p.add_argument("--model", required=True, type=Path, help="folder from `pipeline train`")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--fps", type=float, help="frame rate (Hz) if the container's is missing or wrong")
    p.add_argument("--force", action="store_true", help="replace an earlier result in --out")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    res = score_video(args.video, args.model, args.out, args.fps, force=args.force)
    for w in res["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    ev = res["events"]
    print(f"{res['video']}: {res['duration_s']:.1f} s at {res['fps']:g} fps, {res['n_windows']} windows, "
          f"scored at {res['rtf']:.1f}x real time")
    print("road: " + ", ".join(f"{k} {v:.0%}" for k, v in sorted(res["label_share"].items())))
    print(f"{len(ev)} events" + (":" if len(ev) else ""))
    for e in ev.itertuples():
        print(f"  {e.start_s:7.2f}-{e.end_s:7.2f} s  {e.label:8s} confidence {e.confidence:.2f}")
    print(f"wrote acceleration.parquet, windows.parquet, events.csv, report.png in {args.out}")
    return 0
