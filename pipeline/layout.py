"""The artifact registry: every file a stage writes or reads, defined once.

Each ``Artifact`` holds its path template (relative to the folder it lives in: a dataset
``DATA``, a model folder or a score ``OUT``), its schema version and, for tables, the
columns it must have with their kinds (``f`` float, ``i`` integer, ``s`` string). Readers,
writers and ``pipeline validate`` go through it; no schema string stands anywhere else.

DATA/
  meta/info.json                       INFO     what the dataset is (``pipeline.dataset.InfoJson``)
  meta/drives.parquet                  DRIVES   one row per drive (the manifest, written last)
  drives/<drive_id>/{imu,truth,events,segments,road}.parquet, drive.json, video
                    (with [gps]) gps.parquet, track.gpx
  features/<method>/motion/<drive_id>.parquet, accel/<drive_id>.parquet,
                    calibration.json, windows.parquet, fidelity.json
MODEL/  model.pt (with its model card), imu_model.pt, metrics.json, config.json, confusion.png
OUT/    acceleration.parquet, steps.parquet, events.csv, report.png
BUNDLED_MODEL_DIR (inside the package): the default model, built by `pipeline bundle`
"""

from __future__ import annotations

import dataclasses
import re
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from features.motion import MOTION_COLUMNS
from features.windows import DEFECT_LABELS, FEATURE_SCHEMA_VERSION, scalar_feature_names
from pipeline.io import InputError, read_parquet, write_parquet

#: The dataset layout's version: a reader refuses another major version.
DATASET_FORMAT = "2.0"
CLASSES = ("smooth", "rough", "bump", "pothole")
SMOOTH, ROUGH = CLASSES[:2]  # the road classes: what lies under a defect (pipeline.judge.found_by_road)
#: Event labels in ``events.parquet``; every one but smooth (smooth is the absence of events).
EVENT_LABELS = CLASSES[1:]
DEFECTS = DEFECT_LABELS
#: The label of a window whose optical flow is unusable (score and evaluate).
UNKNOWN = "unknown"
SPLITS = ("train", "val", "test")
#: Plot colour of each class (smooth windows are left blank).
CLASS_COLOURS = {"smooth": "white", "rough": "tab:olive", "bump": "tab:orange", "pothole": "tab:purple",
                 "unknown": "lightgrey"}


def package_version() -> str:
    """The installed roadvib version (the one version the CLI, info.json and cards report)."""
    try:
        return metadata.version("roadvib")
    except metadata.PackageNotFoundError:
        return "0+unknown"


_KIND_OK = {"f": "fiu", "i": "iu", "s": "OSU", "b": "b"}


@dataclasses.dataclass(frozen=True)
class Artifact:
    """One file kind: path template, schema version and required columns (name -> kind)."""

    name: str
    path: str
    schema: str = ""
    columns: tuple[tuple[str, str], ...] = ()

    def at(self, root: Path, **fields: str) -> Path:
        return Path(root) / self.path.format(**fields)

    def check(self, df: pd.DataFrame, where: Path | str) -> pd.DataFrame:
        """``df`` unchanged, or an InputError naming ``where`` and the first bad column."""
        for col, kind in self.columns:
            if col not in df.columns:
                raise InputError(f"{where}: no column {col!r} (a {self.schema} table needs "
                                 f"{', '.join(c for c, _ in self.columns)})")
            if df[col].dtype.kind not in _KIND_OK[kind] and not (kind == "s" and _all_str(df[col])):
                raise InputError(f"{where}: column {col!r} is {df[col].dtype}, a {self.schema} table "
                                 f"needs {'numbers' if kind in 'fi' else 'text'}")
        return df

    def read(self, root: Path, columns: list[str] | None = None, **fields: str) -> pd.DataFrame:
        return self.read_from(self.at(root, **fields), columns)

    def write(self, df: pd.DataFrame, root: Path, extra: dict[str, str] | None = None, **fields: str) -> Path:
        return self.write_to(df, self.at(root, **fields), extra)

    def write_to(self, df: pd.DataFrame, path: Path, extra: dict[str, str] | None = None) -> Path:
        """Write ``df`` at an explicit ``path`` (e.g. inside a temporary folder), atomically."""
        missing = [c for c, _ in self.columns if c not in df.columns]
        if missing:
            raise ValueError(f"{self.name}: writing without required columns {missing}")
        write_parquet(df, path, self.schema, extra)
        return Path(path)

    def read_from(self, path: Path, columns: list[str] | None = None) -> pd.DataFrame:
        """Read and check the table at an explicit ``path``."""
        df = read_parquet(path, self.schema, columns)
        return df if columns is not None else self.check(df, path)


def _all_str(s: pd.Series) -> bool:
    return s.dtype == object and all(isinstance(v, str) for v in s)


def _cols(spec: str) -> tuple[tuple[str, str], ...]:
    """``"t:f frame:i label:s"`` -> (("t", "f"), ("frame", "i"), ("label", "s"))."""
    return tuple(tuple(item.split(":")) for item in spec.split())


# --- a dataset (DATA) ---
INFO = Artifact("info", "meta/info.json", DATASET_FORMAT)
#: Every drive's sampled values (plan, camera, mount, car, image effects, codec, scene) and
#: its video's fingerprint; see pipeline.generate.drive_record.
DRIVES = Artifact("drives", "meta/drives.parquet", "drives/2", _cols(
    "drive_id:s split:s seed:i vehicle:s speed_mps:f duration_s:f n_frames:i n_events:i "
    "fps:f width:i height:i fovy_deg:f fx:f fy:f cx:f cy:f k1:f k2:f lens:s "
    "cam_height_m:f cam_tilt_deg:f cam_roll_deg:f cam_yaw_deg:f cam_lever_m:f "
    "mass_kg:f bounce_hz:f damping_ratio:f wheelbase_m:f track_m:f tyre_stiffness:f held_out:b "
    "noise_sigma:f exposure_s:f gain:f contrast:f gamma:f ae_drift:f vignetting:f overlay:s "
    "codec:s crf:i preset:s surface:s "
    "video:s video_frames:i video_bytes:i video_sha256:s"))
DRIVE_DIR = "drives/{drive_id}"
DRIVE_META = Artifact("drive_meta", "drives/{drive_id}/drive.json", "drive/1")
VIDEO = Artifact("video", "drives/{drive_id}/{video}")
IMU = Artifact("imu", "drives/{drive_id}/imu.parquet", "imu/1", _cols(
    "t:f acc_x:f acc_y:f acc_z:f gyro_x:f gyro_y:f gyro_z:f cam_acc_z:f"))
TRUTH = Artifact("truth", "drives/{drive_id}/truth.parquet", "truth/1", _cols(
    "t:f frame:i x:f y:f heave:f roll:f pitch:f yaw:f speed:f travel_fl:f travel_fr:f travel_rl:f travel_rr:f"))
EVENTS = Artifact("events", "drives/{drive_id}/events.parquet", "events/1", _cols(
    "label:s kind:s x_start:f x_end:f severity:f amplitude_m:f tracks:s iso_class:s iri:f "
    "t_front:f t_rear:f t_front_end:f t_rear_end:f"))
SEGMENTS = Artifact("segments", "drives/{drive_id}/segments.parquet", "segments/1", _cols(
    "segment:i label:s iso_class:s x_start:f x_end:f iri_left:f iri_right:f iri:f iri_profile:f"))
ROAD = Artifact("road", "drives/{drive_id}/road.parquet", "road/1", _cols("x:f z_left:f z_right:f"))
#: The Parquet tables of one drive folder.
DRIVE_TABLES = (IMU, TRUTH, EVENTS, SEGMENTS, ROAD)
#: The simulated receiver's fixes (t: s on the video clock; lat, lon: deg WGS84 with the
#: receiver's error; speed: m/s; true_lat, true_lon: where the car was) and the same fixes
#: as a GPX track. Written only with ``[gps] enabled`` (drive.json then has a "gps" entry),
#: so they stay out of DRIVE_TABLES, which every drive folder must hold.
GPS = Artifact("gps", "drives/{drive_id}/gps.parquet", "gps/1", _cols("t:f lat:f lon:f speed:f true_lat:f true_lon:f"))
TRACK_GPX = Artifact("track_gpx", "drives/{drive_id}/track.gpx")

# --- features/<method>/ inside a dataset ---
FEATURES_DIR = "features/{method}"
MOTION = Artifact("motion", "features/{method}/motion/{drive_id}.parquet", "motion/3",
                  tuple((c, "i" if c == "n_used" else "f") for c in MOTION_COLUMNS))
ACCEL = Artifact("accel", "features/{method}/accel/{drive_id}.parquet", "accel/1", _cols(
    "t:f pitch_rate:f roll_rate:f speed:f a_z:f a_z_px:f"))
CALIBRATION = Artifact("calibration", "features/{method}/calibration.json", "calibration/1")
WINDOWS = Artifact("windows", "features/{method}/windows.parquet", FEATURE_SCHEMA_VERSION, _cols(
    "drive_id:s split:s t_start:f t_end:f label:s")
    + tuple((c, "f") for c in scalar_feature_names()) + tuple((c, "f") for c in scalar_feature_names("imu_")))
FIDELITY = Artifact("fidelity", "features/{method}/fidelity.json", "fidelity/1")

# --- a model folder (MODEL) ---
MODEL = Artifact("model", "model.pt", "card/2")
IMU_MODEL = Artifact("imu_model", "imu_model.pt", "card/2")
METRICS = Artifact("metrics", "metrics.json", "metrics/1")
TRAIN_CONFIG = Artifact("train_config", "config.json")
CONFUSION = Artifact("confusion", "confusion.png")
MODEL_FILES = (MODEL, IMU_MODEL, METRICS, TRAIN_CONFIG, CONFUSION)
#: The camera net exported by `pipeline export` (score --runtime onnx) and its card beside it:
#: the checkpoint's card, normaliser and classes, the net's radius, the checkpoint's and the
#: ONNX file's sha256, the opset. An export named X.onnx has its card in X.card.json.
ONNX_MODEL = Artifact("onnx_model", "model.onnx")
ONNX_CARD = Artifact("onnx_card", "model.card.json")  # its schema: models.onnx_runtime.CARD_SCHEMA


def onnx_card_path(onnx: Path) -> Path:
    """The card JSON beside an exported ONNX file: ``<stem>.card.json``."""
    onnx = Path(onnx)
    return onnx.with_name(f"{onnx.stem}.card.json")


#: The default model `score` and `evaluate` use without --model: a model folder shipped in
#: the package (its card beside it as CARD.md), built by `pipeline bundle`.
BUNDLED_MODEL_DIR = Path(__file__).resolve().parent / "bundled"
BUNDLED_CARD = Artifact("bundled_card", "CARD.md")

# --- a score folder (OUT) ---
SCORE_ACCEL = Artifact("score_accel", "acceleration.parquet", "score_accel/2", _cols(
    "t:f a_z:f a_z_px:f pitch_rate:f usable:b"))
#: Per step (features.steps.STEP_HZ): the class probabilities, the label (a class, or unknown
#: where the flow is unusable), the severity (cm) and IRI (m/km) heads, the camera's speed,
#: the estimator's pitch-rate sd and the video's noise floor (its median sd; both rad/s, which
#: the event rules' sd_gate compares), and codec_limited: the video's H.264 quantizer there
#: is at or above features.codec's limit, so a smooth label there is the model's reading of a
#: video that hides small motion, not a measured smooth road (False where no quantizers were
#: read: cameras and devices read live through OpenCV, codecs other than H.264).
SCORE_STEPS = Artifact("score_steps", "steps.parquet", "score_steps/3", _cols(
    "t:f label:s confidence:f usable:b severity_cm:f iri_m_km:f speed:f pitch_sd:f noise_floor:f codec_limited:b")
    + tuple((f"p_{c}", "f") for c in CLASSES))
#: Bumps and potholes (t_s: front-axle crossing; severity_cm: height or depth) and rough
#: stretches (iri_m_km, length_m), one row each, by start time.
#: The columns a GPS track adds to the detector's events (pipeline.mapping.event_positions):
#: lat, lon (deg, WGS84) where the track puts t_s (a rough stretch: its start); NaN without a
#: track or outside it.
EVENT_POSITION_COLUMNS = ("lat", "lon")
SCORE_EVENTS = Artifact("score_events", "events.csv", "", _cols(
    "t_s:f start_s:f end_s:f label:s confidence:f severity_cm:f iri_m_km:f length_m:f")
    + tuple((c, "f") for c in EVENT_POSITION_COLUMNS))
EVENT_COLUMNS = tuple(c for c, _ in SCORE_EVENTS.columns)
SCORE_REPORT = Artifact("score_report", "report.png")
#: The camera and GPS values a score used, each with where it came from (given, estimated,
#: model card, default), and a warning for each guess (pipeline.camera_setup).
SCORE_CALIBRATION = Artifact("score_calibration", "calibration.json", "calibration_used/1")
SCORE_FILES = (SCORE_ACCEL, SCORE_STEPS, SCORE_EVENTS, SCORE_REPORT, SCORE_CALIBRATION)
# With a GPS track (score --gps): the events as GeoJSON Points, the track as LineString
# pieces carrying the road's condition, and a map drawn without tiles (pipeline.mapping).
SCORE_EVENTS_GEOJSON = Artifact("score_events_geojson", "events.geojson")
SCORE_TRACK_GEOJSON = Artifact("score_track_geojson", "track.geojson")
SCORE_MAP = Artifact("score_map", "map.png")
SCORE_GPS_FILES = (SCORE_EVENTS_GEOJSON, SCORE_TRACK_GEOJSON, SCORE_MAP)
# `score --live` (pipeline.live), written when the run stops: the score's files over what was
# seen (events.csv holds the events as they were decided live), every JSON line printed, and
# the run's record (source, frames read and dropped, latency, why it ended).
LIVE_EVENTS_JSONL = Artifact("live_events", "events.jsonl")
LIVE_RECORD = Artifact("live_record", "live.json", "live_run/1")
LIVE_FILES = (*SCORE_FILES, LIVE_EVENTS_JSONL, LIVE_RECORD)

# --- a batch score folder (pipeline score A B DIR --out OUT): OUT/<name>/ per video ---
BATCH_SUMMARY = Artifact("batch_summary", "summary.csv", "", _cols(
    "video:s out:s status:s error:s warnings:s duration_s:f rtf:f bumps:i potholes:i rough_stretches:i "
    "unknown_share:f codec_limited_share:f gps:s"))
BATCH_EVENTS = Artifact("batch_events", "events.geojson")

# --- an evaluation folder (EVAL): each drive scored as `pipeline score` would, then judged ---
EVAL_DRIVE = "drives/{drive_id}"  # one score result set per drive
EVAL_METRICS = Artifact("eval_metrics", "metrics.json", "evaluate/3")
EVAL_SLICES = Artifact("eval_slices", "slices.csv", "", _cols(
    "factor:s value:s n_drives:i n_steps:i macro_f1:f rough_step_f1:f event_f1:f bump_f1:f pothole_f1:f "
    "time_error_median_s:f time_error_p90_s:f severity_error_cm:f severity_mae_cm:f severity_r:f "
    "severity_constant_mae_cm:f iri_error_m_km:f false_per_smooth_hour:f n_false_events:i smooth_hours:f "
    "false_per_hour_low95:f false_per_hour_high95:f event_f1_se:f unknown_share:f codec_limited_share:f"))

_DRIVE_ID = re.compile(r"^drive_\d{5,}$")


def drive_id(index: int) -> str:
    return f"drive_{index:05d}"


def is_drive_id(text: str) -> bool:
    return bool(_DRIVE_ID.match(text))


def drive_dir(root: Path, did: str) -> Path:
    return Path(root) / DRIVE_DIR.format(drive_id=did)


def features_dir(root: Path, method: str) -> Path:
    return Path(root) / FEATURES_DIR.format(method=method)


def dataset_identity(config_hash: str, seed: int) -> str:
    """What ties a drive folder to its dataset: the config hash and the master seed."""
    return f"{config_hash}-{seed}"


def check_labels(events: pd.DataFrame, where: Path | str) -> pd.DataFrame:
    """Refuse event labels outside EVENT_LABELS (an unknown one would read as smooth road)."""
    unknown = sorted(set(events.label) - set(EVENT_LABELS))
    if unknown:
        raise InputError(f"{where}: unknown event label(s) {', '.join(map(str, unknown))}; "
                         f"allowed: {', '.join(EVENT_LABELS)}")
    check_finite(events, ["x_start", "x_end"], where)
    return events


def check_finite(df: pd.DataFrame, cols: list[str], where: Path | str, positive: bool = False) -> None:
    """Every value of ``cols`` finite (and > 0 with ``positive``), or an InputError naming one."""
    for c in cols:
        v = df[c].to_numpy(dtype=float)
        bad = ~np.isfinite(v) | ((v <= 0) if positive else False)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise InputError(f"{where}: column {c!r} row {row} is {v[row]:g}; it must be finite"
                             + (" and positive" if positive else ""))
