"""`pipeline validate DATA`: check that a dataset is whole, readable and consistent.

The same checks the stages run on read, collected instead of stopping at the first:
``info.json`` and the manifest typed and consistent; every drive folder's files opening
with their schema and columns, its events' labels known, its video matching the
fingerprint recorded at generate (frames counted from packets, size, rate, content hash);
no drive folder the manifest does not list; each featured method
(``features/<method>/``) having its motion and acceleration for every drive and a windows
table of the current feature schema; no temporary file of an interrupted run left. Each
problem is printed with its path, and the exit status is 1 if there is any.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from pipeline import layout
from pipeline.dataset import Dataset, read_drive_meta
from pipeline.io import InputError, is_temp


def validate(root: Path, progress: bool = False) -> list[str]:
    """Problems found in the dataset at ``root``, as "path: what is wrong" lines."""
    root = Path(root)
    try:
        ds = Dataset.open(root)
    except InputError as exc:
        return [str(exc)]
    problems: list[str] = []
    for did in tqdm(ds.ids(), unit="drive", desc="validate", disable=not progress):
        problems += validate_drive(ds, did)
    drives_dir = root / "drives"
    listed = set(ds.ids())
    for p in sorted(drives_dir.iterdir()) if drives_dir.is_dir() else []:
        if p.is_dir() and not p.name.startswith(".") and p.name not in listed:
            problems.append(f"{p}: a drive folder the manifest does not list")
    for method_dir in sorted((root / "features").glob("*/")):
        problems += validate_features(root, method_dir.name, ds.ids())
    problems += [f"{p}: left half-written by an interrupted run (rerun the stage that writes it)"
                 for p in sorted(root.rglob(".*.tmp")) if is_temp(p)]
    return problems


def validate_drive(ds: Dataset, did: str) -> list[str]:
    ddir = ds.drive_dir(did)
    if not ddir.is_dir():
        return [f"{ddir}: in the manifest but missing"]
    problems = []
    meta = read_drive_meta(ds.root, did)
    if meta is None:
        problems.append(f"{layout.DRIVE_META.at(ds.root, drive_id=did)}: missing, unreadable or of another schema")
    elif meta.get("identity") != ds.info.identity:
        problems.append(f"{layout.DRIVE_META.at(ds.root, drive_id=did)}: made with other settings than "
                        f"{layout.INFO.path}")
    checks = [*(lambda t=t: t.read(ds.root, drive_id=did) for t in layout.DRIVE_TABLES),
              lambda: ds.events(did), lambda: ds.check_video(did)]
    if meta is not None and "gps" in meta:  # a drive made with [gps]: its fixes and its GPX
        from pipeline.gps import read_track

        checks += [lambda: layout.GPS.read(ds.root, drive_id=did),
                   lambda: read_track(layout.TRACK_GPX.at(ds.root, drive_id=did))]
    for check in checks:
        try:
            check()
        except InputError as exc:
            problems.append(str(exc))
    return problems


def validate_features(root: Path, method: str, drive_ids: list[str]) -> list[str]:
    """Problems in one method's ``features/<method>/`` folder."""
    problems = []
    for artifact in (layout.MOTION, layout.ACCEL):
        for did in drive_ids:
            try:
                artifact.read(root, method=method, drive_id=did)
            except InputError as exc:
                problems.append(str(exc))
    try:
        layout.WINDOWS.read(root, method=method)
    except InputError as exc:
        problems.append(f"{exc} (rerun `pipeline features`)")
    return problems


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check a dataset: files, schemas, fingerprints, manifest against folders")
    p.add_argument("data", type=Path, help="dataset folder")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    problems = validate(args.data, progress=not getattr(args, "quiet", False))
    for line in problems:
        print(line)
    if problems:
        print(f"{args.data}: {len(problems)} problem(s)")
        return 1
    if not getattr(args, "quiet", False):
        print(f"{args.data}: valid, {len(Dataset.open(args.data).drives)} drives")
    return 0
