"""`pipeline score A.mp4 B.mp4 DIR --out OUT`: many videos, one folder each.

Folders are searched recursively for video files. Each video is scored into OUT/<name>/ as
`pipeline score` scores one (so a rerun skips what is done and redoes what is not), with
its GPS track if one sits beside it with the same stem (A.gpx, A.nmea or A.csv) or in
``--gps DIR``. A video that fails is recorded in OUT/summary.csv with its error, and the
others go on. OUT/events.geojson merges every video's positioned events, each with its
``video`` (path) and ``out`` (folder). Both describe the videos of this call.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pandas as pd

from features.steps import STEP_HZ
from features.video import VideoError
from pipeline import layout
from pipeline.config import ConfigError
from pipeline.geojson import merge, write_geojson
from pipeline.io import InputError, atomic_write_text
from pipeline.outputs import check_out_dir, folder_lock
from pipeline.scoring import GpsInput, codec_limited_share, score_video

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".mts", ".m2ts", ".ts", ".webm", ".mpg", ".mpeg",
                  ".wmv", ".flv", ".3gp")
GPS_SUFFIXES = (".gpx", ".nmea", ".nma", ".csv")
#: The errors a bad video raises, recorded as they read; any other is recorded with its type
#: (and the batch goes on either way).
VIDEO_FAILURES = (InputError, VideoError, ConfigError, OSError)


@dataclasses.dataclass(frozen=True)
class BatchItem:
    video: Path
    name: str  # its folder under OUT
    gps: Path | None


def find_videos(inputs: list[Path]) -> list[Path]:
    """The videos named or found (recursively, by suffix) in the folders named, in order,
    each once; a missing path is an InputError."""
    found: list[Path] = []
    for p in inputs:
        if p.is_dir():
            found += sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in VIDEO_SUFFIXES
                            and not any(part.startswith(".") for part in f.relative_to(p).parts))
        elif p.is_file():
            found.append(p)
        else:
            raise InputError(f"{p}: no such video file or folder")
    seen, out = set(), []
    for f in found:
        if (key := f.resolve()) not in seen:
            seen.add(key)
            out.append(f)
    if not out:
        raise InputError(f"{', '.join(map(str, inputs))}: no video files (suffixes {' '.join(VIDEO_SUFFIXES)})")
    return out


def sidecar_gps(video: Path, gps_dir: Path | None) -> Path | None:
    """A readable track with the video's stem, in ``gps_dir`` if given, else beside the
    video. A same-stem file that is no track (say a phone's sensor export, ``x.csv``) is
    passed over with a warning on stderr, so the video is still scored."""
    from pipeline.gps import read_track

    where = gps_dir if gps_dir is not None else video.parent
    for suffix in GPS_SUFFIXES:
        for cand in (where / (video.stem + suffix), where / (video.stem + suffix.upper())):
            if cand.is_file():
                try:
                    read_track(cand)
                except InputError as exc:
                    print(f"warning: {video}: the file beside it is no GPS track, scored without one ({exc})",
                          file=sys.stderr)
                    continue
                return cand
    return None


def plan_batch(inputs: list[Path], gps_dir: Path | None) -> list[BatchItem]:
    """One item per video; folder names are the stems, made unique by the parent folders'
    names where stems repeat (DCIM/100/F1.MP4 and DCIM/101/F1.MP4 -> 100_F1, 101_F1)."""
    videos = find_videos(inputs)
    names = [v.stem for v in videos]
    depth = 1
    while len(set(names)) < len(names) and depth < 8:
        names = ["_".join([*v.parent.parts[-depth:], v.stem]) if names.count(n) > 1 else n
                 for v, n in zip(videos, names, strict=True)]
        depth += 1
    if len(set(names)) < len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(f"{dup}: several videos would share one output folder; score them separately")
    return [BatchItem(v, n, sidecar_gps(v, gps_dir)) for v, n in zip(videos, names, strict=True)]


def summary_row(item: BatchItem, out: Path, res: dict | None, error: str) -> dict:
    """One BATCH_SUMMARY row. A video an earlier run scored is read back from its folder
    (its rtf is then unknown: no work was done)."""
    folder = out / item.name
    row = {"video": str(item.video), "out": str(folder), "status": "failed" if error else "scored", "error": error,
           "warnings": "", "gps": str(item.gps) if item.gps else ""}
    if res is None:
        return _checked(row)
    if res.get("complete"):
        steps = layout.SCORE_STEPS.read(folder)
        ev = pd.read_csv(layout.SCORE_EVENTS.at(folder))
        calibration = json.loads(layout.SCORE_CALIBRATION.at(folder).read_text())
        row.update(status="already scored", duration_s=len(steps) / STEP_HZ,
                   warnings=" | ".join(saved_warnings(calibration)),
                   unknown_share=float((steps.label == layout.UNKNOWN).mean()) if len(steps) else 0.0,
                   codec_limited_share=codec_limited_share(steps))
    else:
        ev = res["events"]
        row.update(duration_s=res["duration_s"], rtf=res["rtf"], warnings=" | ".join(res["warnings"]),
                   unknown_share=float(res["label_share"].get(layout.UNKNOWN, 0.0)),
                   codec_limited_share=res["codec_limited_share"])
    row.update(bumps=int((ev.label == "bump").sum()), potholes=int((ev.label == "pothole").sum()),
               rough_stretches=int((ev.label == "rough").sum()))
    return _checked(row)


def saved_warnings(calibration: dict) -> list[str]:
    """The warnings a scored folder's calibration.json keeps: the camera's and, from results
    that record it, the codec's (features.codec)."""
    codec = (calibration.get("codec") or {}).get("warning")
    return [*calibration["camera"]["warnings"], *([codec] if codec else [])]


def _checked(row: dict) -> dict:
    extra = set(row) - {c for c, _ in layout.BATCH_SUMMARY.columns}
    if extra:
        raise ValueError(f"summary row has columns the registry does not: {sorted(extra)}")
    return row


def score_batch(items: list[BatchItem], out: Path, score_kwargs: dict, gps_offset_s: float = 0.0,
                progress: bool = True) -> pd.DataFrame:
    """Score every item into OUT/<name>/; write summary.csv after each video and the merged
    events.geojson at the end. Returns the summary."""
    check_out_dir(out)
    rows = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), unit="video", desc="score videos")
    with folder_lock(out):
        for item in items:
            res, error = None, ""
            gps = GpsInput(item.gps, gps_offset_s) if item.gps else None
            try:
                res = score_video(item.video, out=out / item.name, gps=gps, progress=False, **score_kwargs)
            except Exception as exc:  # noqa: BLE001 - one video's failure, of any kind, must not stop the rest
                error = " ".join(str(exc).split()) or type(exc).__name__
                if not isinstance(exc, VIDEO_FAILURES):
                    error = f"{type(exc).__name__}: {error}"
                if str(item.video) not in error:
                    error = f"{item.video}: {error}"
                print(f"error: {error}", file=sys.stderr)
            for w in (res or {}).get("warnings", []):
                print(f"warning: {w}", file=sys.stderr)
            rows.append(summary_row(item, out, res, error))
            write_summary(out, rows)
            if bar is not None:
                bar.update()
        if bar is not None:
            bar.close()
        merged = [out / it.name / layout.SCORE_EVENTS_GEOJSON.path for it in items]
        present = [(p, {"video": str(it.video), "out": it.name}) for p, it in zip(merged, items, strict=True)
                   if p.is_file()]
        write_geojson(layout.BATCH_EVENTS.at(out), merge([p for p, _ in present], [e for _, e in present]))
    return pd.DataFrame(rows)


def write_summary(out: Path, rows: list[dict]) -> None:
    cols = [c for c, _ in layout.BATCH_SUMMARY.columns]
    table = pd.DataFrame(rows).reindex(columns=cols)
    atomic_write_text(layout.BATCH_SUMMARY.at(out), table.to_csv(index=False, float_format="%.3f"))
