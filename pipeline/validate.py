"""`pipeline validate DATA`: check that a dataset is whole and readable.

Every file must open and carry its schema version; the manifest and the drive folders
must agree; each video must hold the frames the manifest says. Each problem is printed
with its path, and the exit status is 1 if there is any.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import pandas as pd

from pipeline import layout
from pipeline.io import InputError, read_parquet


def count_frames(video: Path) -> int:
    cap = cv2.VideoCapture(str(video))
    n = 0
    try:
        while cap.grab():
            n += 1
    finally:
        cap.release()
    return n


def validate(root: Path) -> list[str]:
    """Problems found in the dataset at ``root``, as "path: what is wrong" lines."""
    root = Path(root)
    problems: list[str] = []
    try:
        info = layout.InfoJson.load(root)
    except InputError as exc:
        return [str(exc)]
    try:
        drives = read_parquet(root / layout.DRIVES_PATH, layout.SCHEMAS["drives"])
    except InputError as exc:
        return [str(exc)]
    if len(drives) != info.n_drives:
        problems.append(f"{root / layout.INFO_PATH}: says {info.n_drives} drives, the manifest lists {len(drives)}")
    listed = set(drives.drive_id)
    for d in drives.itertuples():
        ddir = layout.drive_dir(root, d.drive_id)
        if not ddir.is_dir():
            problems.append(f"{ddir}: in the manifest but missing")
            continue
        try:
            meta = json.loads((ddir / layout.DRIVE_META).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            problems.append(f"{ddir / layout.DRIVE_META}: unreadable ({exc})")
            continue
        if meta.get("identity") != f"{info.config_hash}-{info.seed}":
            problems.append(f"{ddir / layout.DRIVE_META}: made with other settings than {layout.INFO_PATH}")
        for table in layout.DRIVE_TABLES:
            try:
                read_parquet(ddir / f"{table}.parquet", layout.SCHEMAS[table], columns=[])
            except InputError as exc:
                problems.append(str(exc))
        video = ddir / info.video
        if not video.is_file():
            problems.append(f"{video}: missing")
        elif (n := count_frames(video)) != d.n_frames:
            problems.append(f"{video}: {n} frames, the manifest says {d.n_frames}")
    drives_dir = root / "drives"
    for p in sorted(drives_dir.iterdir()) if drives_dir.is_dir() else []:
        if p.name.startswith(".tmp-"):
            problems.append(f"{p}: a half-written drive left by an interrupted run (rerun generate)")
        elif p.is_dir() and not p.name.startswith(".") and p.name not in listed:
            problems.append(f"{p}: a drive folder the manifest does not list")
    return problems


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check a dataset: files, schemas, manifest against folders")
    p.add_argument("data", type=Path)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    problems = validate(args.data)
    for line in problems:
        print(line)
    n = len(pd.read_parquet(args.data / layout.DRIVES_PATH)) if not problems else None
    print(f"{args.data}: " + (f"valid, {n} drives" if not problems else f"{len(problems)} problem(s)"))
    return 1 if problems else 0
