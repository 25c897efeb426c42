"""A dataset on disk, opened and checked: ``info.json``, the manifest and each drive's files.

``Dataset.open(root)`` reads the typed ``info.json`` and the manifest and refuses bad
content with one InputError naming the file: wrong types, unknown splits, duplicate or
malformed drive ids, non-finite mounts or intrinsics, frame rates or sizes out of range.
Per drive, ``check_video`` compares the video with the fingerprint recorded at generate
(frames, size, frame rate, bytes, SHA-256), so a swapped, cut or re-encoded video is found,
and ``events`` refuses unknown labels.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from features.motion import Intrinsics, Mount
from features.video import VideoError, container_info
from pipeline import layout
from pipeline.config import ConfigError, from_dict, to_dict
from pipeline.io import InputError, atomic_write_text, file_sha256


@dataclasses.dataclass(frozen=True)
class InfoJson:
    """What a dataset is. ``format_version`` is the layout's (a reader refuses another
    major); ``codebase_version`` is the roadvib version that wrote it. Cameras vary per
    drive: their size, rate and intrinsics are in the manifest."""

    format_version: str
    codebase_version: str
    imu_hz: int = dataclasses.field(metadata={"range": (1, 100000)})
    classes: tuple[str, ...]
    video: str
    seed: int
    n_drives: int = dataclasses.field(metadata={"range": (1, 10**9)})
    config_hash: str
    config: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def identity(self) -> str:
        return layout.dataset_identity(self.config_hash, self.seed)

    def save(self, root: Path) -> None:
        atomic_write_text(layout.INFO.at(root), json.dumps(to_dict(self), indent=2))

    @classmethod
    def load(cls, root: Path) -> InfoJson:
        path = layout.INFO.at(root)
        try:
            data = json.loads(path.read_bytes().decode("utf-8"))
        except FileNotFoundError:
            raise InputError(f"{Path(root)}: no dataset here (no {layout.INFO.path}; run `pipeline generate` first)") \
                from None
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: not JSON text ({type(exc).__name__}); the dataset's info.json is damaged, "
                             "rebuild it with `pipeline generate`") from None
        except OSError as exc:
            raise InputError(f"{path}: cannot read ({exc.strerror})") from None
        return cls.from_dict(data, path)

    @classmethod
    def from_dict(cls, data: Any, where: Path) -> InfoJson:
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a JSON object")
        version = str(data.get("format_version", data.get("codebase_version", "?")))
        if version.split(".")[0] != layout.DATASET_FORMAT.split(".")[0]:
            raise InputError(f"{where}: dataset format {version} is not readable by roadvib {layout.package_version()} "
                             f"(format {layout.DATASET_FORMAT}); regenerate it with this version's `pipeline generate`")
        config = data.get("config", {})
        if not isinstance(config, dict):
            raise InputError(f"{where}: config: expected a table")
        try:
            info = from_dict(cls, {k: v for k, v in data.items() if k != "config"})
        except ConfigError as exc:
            raise InputError(f"{where}: {exc}") from None
        if tuple(info.classes) != layout.CLASSES:
            raise InputError(f"{where}: classes {list(info.classes)}, this roadvib uses {list(layout.CLASSES)}")
        return dataclasses.replace(info, config=config)


def check_manifest(drives: pd.DataFrame, info: InfoJson, where: Path) -> pd.DataFrame:
    """The manifest, or an InputError naming ``where`` and the first bad value."""
    layout.DRIVES.check(drives, where)
    if len(drives) != info.n_drives:
        raise InputError(f"{where}: lists {len(drives)} drives, {layout.INFO.path} says {info.n_drives}")
    dup = drives.drive_id[drives.drive_id.duplicated()]
    if len(dup):
        raise InputError(f"{where}: drive {dup.iloc[0]} is listed twice")
    bad = [d for d in drives.drive_id if not layout.is_drive_id(d)]
    if bad:
        raise InputError(f"{where}: {bad[0]!r} is not a drive id (drive_NNNNN)")
    splits = sorted(set(drives.split) - set(layout.SPLITS))
    if splits:
        raise InputError(f"{where}: unknown split(s) {', '.join(map(str, splits))}; "
                         f"allowed: {', '.join(layout.SPLITS)}")
    layout.check_finite(drives, ["cam_height_m", "duration_s", "speed_mps", "fps", "n_frames", "fx", "fy",
                                 "width", "height"], where, positive=True)
    layout.check_finite(drives, ["cam_tilt_deg", "cam_lever_m", "cx", "cy", "k1", "k2"], where)
    bad = drives[(drives.fps < 1) | (drives.fps > 1000) | (drives.width < 64) | (drives.height < 48)]
    if len(bad):
        d = bad.iloc[0]
        raise InputError(f"{where}: {d.drive_id}: {d.width}x{d.height} px at {d.fps:g} Hz is not a camera roadvib "
                         "reads (at least 64x48 px, 1-1000 Hz)")
    return drives.reset_index(drop=True)


@dataclasses.dataclass(frozen=True)
class Dataset:
    """A checked dataset: its root, typed info and manifest, and its paths."""

    root: Path
    info: InfoJson
    drives: pd.DataFrame

    @classmethod
    def open(cls, root: Path) -> Dataset:
        root = Path(root)
        info = InfoJson.load(root)
        path = layout.DRIVES.at(root)
        drives = check_manifest(layout.DRIVES.read(root), info, path)
        return cls(root, info, drives)

    def ids(self, split: str | None = None) -> list[str]:
        d = self.drives if split is None else self.drives[self.drives.split == split]
        return d.drive_id.tolist()

    @functools.cached_property
    def _by_id(self) -> pd.DataFrame:
        return self.drives.set_index("drive_id")

    def row(self, did: str) -> pd.Series:
        return self._by_id.loc[did]

    def drive_dir(self, did: str) -> Path:
        return layout.drive_dir(self.root, did)

    def video_path(self, did: str) -> Path:
        return layout.VIDEO.at(self.root, drive_id=did, video=str(self.row(did).video))

    def features_dir(self, method: str) -> Path:
        return layout.features_dir(self.root, method)

    def mount(self, did: str) -> Mount:
        return mount_of(self.row(did))

    def intrinsics(self, did: str) -> Intrinsics:
        """The drive's camera: pinhole intrinsics at the image centre (px) and its radial k1, k2."""
        return intrinsics_of(self.row(did))

    def fps(self, did: str) -> float:
        return float(self.row(did).fps)

    def typical_camera(self) -> Intrinsics:
        """A camera of the dataset's commonest frame size: its pinhole drive of the median focal
        length (a lens-free one if there is any), for videos of that size whose camera is unknown."""
        size = self.drives.groupby(["width", "height"]).size().idxmax()
        same = self.drives[(self.drives.width == size[0]) & (self.drives.height == size[1])]
        pinhole = same[(same.k1 == 0) & (same.k2 == 0)]
        pick = (pinhole if len(pinhole) else same).sort_values("fy")
        return intrinsics_of(pick.iloc[len(pick) // 2])

    def median_mount(self) -> Mount:
        m = self.drives[["cam_height_m", "cam_tilt_deg", "cam_lever_m"]].median()
        return mount_of(m)

    def events(self, did: str) -> pd.DataFrame:
        """The drive's events, labels checked."""
        path = layout.EVENTS.at(self.root, drive_id=did)
        return layout.check_labels(layout.EVENTS.read(self.root, drive_id=did), path)

    def check_video(self, did: str) -> None:
        """An InputError if the drive's video differs from its recorded fingerprint."""
        check_video(self.video_path(did), self.row(did))


def read_drive_meta(root: Path, did: str) -> dict | None:
    """A drive folder's ``drive.json``, or None if it is missing or unreadable."""
    try:
        meta = json.loads(layout.DRIVE_META.at(root, drive_id=did).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return meta if isinstance(meta, dict) and meta.get("schema") == layout.DRIVE_META.schema else None


def intrinsics_of(row) -> Intrinsics:
    """Intrinsics from a manifest row (fx, fy, cx, cy, width, height, k1, k2)."""
    return Intrinsics(float(row.fx), float(row.fy), float(row.cx), float(row.cy), int(row.width), int(row.height),
                      k1=float(row.k1), k2=float(row.k2))


def mount_of(row) -> Mount:
    """A camera mount from a manifest row (or any object with the cam_* fields); a row
    without cam_roll_deg (older manifests) or with it missing is a level camera."""
    roll = float(getattr(row, "cam_roll_deg", 0.0))
    return Mount(height_m=float(row.cam_height_m), tilt_deg=float(row.cam_tilt_deg), lever_m=float(row.cam_lever_m),
                 roll_deg=roll if math.isfinite(roll) else 0.0)


def video_fingerprint(path: Path) -> dict:
    """The manifest's video columns for the file at ``path``."""
    c = container_info(path)
    return {"video_frames": c.n_frames, "video_bytes": Path(path).stat().st_size, "video_sha256": file_sha256(path),
            "width": c.width, "height": c.height, "fps": c.fps}


def check_video(path: Path, row: pd.Series) -> None:
    """Compare the video at ``path`` with its manifest row: frames, size, rate, bytes, hash."""
    if not path.is_file():
        raise InputError(f"{path}: missing (the manifest lists this drive)")
    try:
        c = container_info(path)
    except VideoError as exc:
        raise InputError(str(exc)) from None
    if c.n_frames != row.video_frames or c.n_frames != row.n_frames:
        raise InputError(f"{path}: {c.n_frames} frames, the manifest says {row.n_frames} (cut or replaced?)")
    if (c.width, c.height) != (row.width, row.height):
        raise InputError(f"{path}: {c.width}x{c.height} px, the manifest says {row.width}x{row.height}")
    if not np.isclose(c.fps, row.fps, rtol=1e-3):
        raise InputError(f"{path}: {c.fps:g} Hz, the manifest says {row.fps:g} Hz")
    size = path.stat().st_size
    if size != row.video_bytes or file_sha256(path) != row.video_sha256:
        raise InputError(f"{path}: its content differs from the one recorded at generate (swapped or re-encoded?); "
                         "regenerate the drive or restore its video")
