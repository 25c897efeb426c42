"""`pipeline validate DATA`: check that a dataset is whole and readable.

Every file must open and carry its schema version; the manifest and the drive folders
must agree; each video must hold the frames the manifest says; each featured method
(``features/<method>/``) must have its motion and acceleration for every drive and a
windows table of the current feature schema; no temporary file of an interrupted run
may be left. Each problem is printed with its path, and the exit status is 1 if there
is any.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import pandas as pd

from features.windows import FEATURE_SCHEMA_VERSION
from pipeline import layout
from pipeline.io import InputError, is_temp, read_parquet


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
        if p.is_dir() and not p.name.startswith(".") and p.name not in listed:
            problems.append(f"{p}: a drive folder the manifest does not list")
    for method_dir in sorted((root / "features").glob("*/")):
        problems += validate_features(method_dir, list(drives.drive_id))
    problems += [f"{p}: left half-written by an interrupted run (rerun the stage that writes it)"
                 for p in sorted(root.rglob(".*.tmp")) if is_temp(p)]
    return problems


def validate_features(method_dir: Path, drive_ids: list[str]) -> list[str]:
    """Problems in one method's ``features/<method>/`` folder."""
    problems = []
    for kind, schema in (("motion", "motion/1"), ("accel", "accel/1")):
        for did in drive_ids:
            try:
                read_parquet(method_dir / kind / f"{did}.parquet", schema, columns=[])
            except InputError as exc:
                problems.append(str(exc))
    windows = method_dir / "windows.parquet"
    try:
        read_parquet(windows, FEATURE_SCHEMA_VERSION, columns=[])
    except InputError as exc:
        problems.append(f"{exc} (rerun `pipeline features`)")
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
