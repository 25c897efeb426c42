"""The on-disk dataset layout, defined once, and the typed ``info.json``.

DATA/
  meta/info.json          InfoJson: versions, camera, classes, config and its hash
  meta/drives.parquet     one row per drive (the manifest, written last)
  drives/<drive_id>/      imu, truth, events, segments, road (Parquet), video, drive.json
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from pipeline.io import InputError, atomic_write_text

CODEBASE_VERSION = "1.0.0"
CLASSES = ("smooth", "rough", "bump", "pothole")
#: Plot colour of each class (smooth windows are left blank).
CLASS_COLOURS = {"smooth": "white", "rough": "tab:olive", "bump": "tab:orange", "pothole": "tab:purple"}

INFO_PATH = "meta/info.json"
DRIVES_PATH = "meta/drives.parquet"
DRIVE_DIR = "drives/{drive_id}"
DRIVE_TABLES = ("imu", "truth", "events", "segments", "road")
DRIVE_META = "drive.json"
#: Parquet schema versions, stored in each file's metadata under ``roadvib_schema``.
SCHEMAS = {"imu": "imu/1", "truth": "truth/1", "events": "events/1", "segments": "segments/1",
           "road": "road/1", "drives": "drives/1"}


def drive_id(index: int) -> str:
    return f"drive_{index:05d}"


def drive_dir(root: Path, did: str) -> Path:
    return Path(root) / DRIVE_DIR.format(drive_id=did)


@dataclasses.dataclass(frozen=True)
class InfoJson:
    """What a dataset is. A reader refuses another major ``codebase_version``."""

    codebase_version: str
    fps: int
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    fovy_deg: float
    imu_hz: int
    classes: list[str]
    video: str
    seed: int
    n_drives: int
    config_hash: str
    config: dict[str, Any]

    def validate(self) -> InfoJson:
        major = self.codebase_version.split(".")[0]
        if major != CODEBASE_VERSION.split(".")[0]:
            raise InputError(
                f"dataset format {self.codebase_version} is not readable by roadvib "
                f"{CODEBASE_VERSION}; regenerate it with this version's `pipeline generate`")
        if self.fps <= 0 or self.width <= 0 or self.height <= 0:
            raise InputError(f"info.json: fps, width and height must be positive, got "
                             f"{self.fps}, {self.width}, {self.height}")
        return self

    def save(self, root: Path) -> None:
        atomic_write_text(Path(root) / INFO_PATH, json.dumps(dataclasses.asdict(self), indent=2))

    @classmethod
    def load(cls, root: Path) -> InfoJson:
        path = Path(root) / INFO_PATH
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise InputError(f"{path}: no dataset here (run `pipeline generate` first)") from None
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: corrupt JSON ({exc})") from None
        names = {f.name for f in dataclasses.fields(cls)}
        missing = names - set(data)
        if missing:
            raise InputError(f"{path}: missing fields {', '.join(sorted(missing))}")
        return cls(**{k: data[k] for k in names}).validate()
