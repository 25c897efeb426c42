"""`pipeline features`: camera acceleration, per-window features and fidelity.

Every drive's IMU, events and odometry are read and checked first, once. Then, for each
method and drive: the video's camera motion (the expensive, resumable part) goes to
``features/<method>/motion/<drive_id>.parquet``. Then, cheaply and every time: a
calibration fitted on the train drives against the camera-mount IMU, the acceleration
traces, ``windows.parquet`` (which also carries the calibration in its metadata, so the
two cannot disagree) and, on the test drives, ``fidelity.json`` with the paper's Fig. 3
and Fig. 4 remade as PNGs (``--report``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from features.extract import DEFAULT_METHOD, METHODS, Method, get_method, video_motion, working_intrinsics
from features.fidelity import fidelity
from features.motion import (
    MOTION_FIELDS_ADDED,
    MOTION_FIELDS_NEEDS,
    MOTION_FIELDS_UNHASHED,
    MOTION_MODEL_VERSION,
    Calibration,
    Intrinsics,
    MotionConfig,
    Mount,
    acceleration,
    band_components,
    fit_calibration,
)
from features.quality import QualityConfig, mask_unusable, window_usable
from features.signal import dynamic_acc, fill_gaps, nyquist_cap
from features.windows import WindowConfig, drive_windows
from pipeline import executor, layout
from pipeline.config import ConfigError, from_dict, read_toml, to_dict
from pipeline.dataset import Dataset
from pipeline.executor import IN_PROCESS, Executor, run_tasks
from pipeline.io import InputError, atomic_write_text, parquet_metadata, remove_dead_temps
from pipeline.outputs import folder_lock

FIDELITY_BAND = (0.5, 8.0)
MAX_LAG_S = 0.2
MAX_IMU_GAP_S = 0.05  # s between good IMU samples that is interpolated (9 lost at 200 Hz); longer is refused


@dataclasses.dataclass(frozen=True)
class FeaturesConfig:
    motion: MotionConfig = dataclasses.field(default_factory=MotionConfig)
    windows: WindowConfig = dataclasses.field(default_factory=WindowConfig)
    quality: QualityConfig = dataclasses.field(default_factory=QualityConfig)
    calibrate: bool = True
    # m: the wheelbase of the calibration's pitch-implied heave term (features.wheelbase; 0 =
    # no such term, the default; features.wheelbase.NOMINAL_WHEELBASE_M is a mid-size car's).
    # Scoring reads it from the model card's calibration. Measured on 102 held-out drives
    # (bench_fidelity's variant "wheelbase term 2.75 m"): r 0.774 against 0.761, but the noise
    # floor on smooth road 0.34 against 0.29 m/s^2, and worse on slabs and pavers.
    wheelbase_m: float = dataclasses.field(default=0.0, metadata={"range": (0.0, 6.0)})


def motion_identity(method: Method, cfg: MotionConfig, video_sha256: str) -> str:
    """What a cached motion file was computed from: method, settings, model version and video.
    A setting added since the model version last changed (MOTION_FIELDS_UNHASHED) is left
    out while it holds its old value, and one read only under a switch (MOTION_FIELDS_NEEDS)
    while that switch is off."""
    motion = {k: v for k, v in dataclasses.asdict(cfg).items()
              if not (k in MOTION_FIELDS_UNHASHED and v == MOTION_FIELDS_ADDED[k])
              and not (k in MOTION_FIELDS_NEEDS and not getattr(cfg, MOTION_FIELDS_NEEDS[k]))}
    text = json.dumps({"method": dataclasses.asdict(method), "motion": motion,
                       "model": MOTION_MODEL_VERSION, "schema": layout.MOTION.schema, "video": video_sha256},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def motion_task(root: str, did: str, video: str, method_name: str, cfg: MotionConfig, k: Intrinsics,
                mount: Mount, identity: str) -> str:
    """Compute and atomically write one drive's motion (runs in a worker)."""
    motion, info, _ = video_motion(Path(video), METHODS[method_name], intrinsics=k, mount=mount, cfg=cfg)
    layout.MOTION.write(motion, Path(root), {"identity": identity, "fps": repr(info.fps)},
                        method=method_name, drive_id=did)
    return did


def compute_motion(ds: Dataset, method: Method, cfg: MotionConfig, executor: Executor, progress: bool) -> None:
    fdir = ds.features_dir(method.name)
    for folder in (fdir, fdir / "motion", fdir / "accel"):
        remove_dead_temps(folder)  # what a killed run left
    args = []
    for d in ds.drives.itertuples():
        identity = motion_identity(method, cfg, d.video_sha256)
        path = layout.MOTION.at(ds.root, method=method.name, drive_id=d.drive_id)
        if parquet_metadata(path).get("identity") != identity:
            args.append((os.path.abspath(ds.root), d.drive_id, str(ds.video_path(d.drive_id)), method.name, cfg,
                         ds.intrinsics(d.drive_id), ds.mount(d.drive_id), identity))
    bar = tqdm(total=len(ds.drives), initial=len(ds.drives) - len(args), unit="drive",
               desc=f"features {method.name}", disable=not progress)
    run_tasks(motion_task, args, executor, ds.root, on_done=lambda _: bar.update())
    bar.close()


def read_imu(root: Path, did: str) -> pd.DataFrame:
    """The IMU table, checked: ``t`` finite and increasing; NaN or inf samples in a channel
    whose gap between good samples is at most MAX_IMU_GAP_S are linearly interpolated (see
    ``fill_gaps``); a longer gap is an InputError naming the column and time, since it
    would corrupt the calibration."""
    path = layout.IMU.at(root, drive_id=did)
    imu = layout.IMU.read(root, drive_id=did)
    t = imu.t.to_numpy(dtype=float)
    if len(t) < 2 or not np.isfinite(t).all() or (np.diff(t) <= 0).any():
        raise InputError(f"{path}: column t must be finite and strictly increasing")
    for col in imu.columns.drop("t"):
        filled, gap, start = fill_gaps(t, imu[col].to_numpy(), MAX_IMU_GAP_S)
        if gap > MAX_IMU_GAP_S:
            raise InputError(f"{path}: column {col} has no finite value for {gap:.3f} s from t = {start:.2f} s "
                             f"(gaps up to {MAX_IMU_GAP_S:g} s are interpolated)")
        imu[col] = filled.astype(imu[col].dtype)
    return imu


def imu_target(imu: pd.DataFrame, t: np.ndarray, fps: float, band: tuple[float, float]) -> np.ndarray:
    """Camera-mount IMU acc_z (dynamic part, m/s^2) band-passed and sampled at times t."""
    return dynamic_acc(imu.t.to_numpy(), imu.cam_acc_z.to_numpy(), band, t, fps)


def calibrate(drives: dict[str, tuple[pd.DataFrame, pd.DataFrame, float, Mount]],
              wheelbase_m: float = FeaturesConfig.wheelbase_m) -> Calibration:
    """Band gains fitted on drives (id -> motion, IMU, fps (Hz), mount) against each one's
    camera-mount IMU, band-passed to the calibration bands below its Nyquist frequency; with
    the pitch-implied heave of a ``wheelbase_m`` car (0: without)."""
    bands = Calibration().bands
    comps, targets = [], []
    for motion, imu, fps, mount in drives.values():
        comps.append(band_components(motion, fps, mount, bands, wheelbase_m))
        targets.append(imu_target(imu, motion.t.to_numpy(), fps, (bands[0][0], nyquist_cap(bands[-1][1], fps))))
    return fit_calibration(comps, targets, list(drives), bands, wheelbase_m=wheelbase_m)


@dataclasses.dataclass(frozen=True)
class DriveInputs:
    """What every method reads besides its motion, per drive id: the checked IMU, the
    events and the odometry (truth t, speed)."""

    imus: dict[str, pd.DataFrame]
    events: dict[str, pd.DataFrame]
    truths: dict[str, pd.DataFrame]


def read_inputs(ds: Dataset, progress: bool = True) -> DriveInputs:
    """Check every drive's video against its fingerprint, and read and check its IMU, events
    and odometry (an InputError names the file): all before hours of video work."""
    imus, events, truths = {}, {}, {}
    for did in tqdm(ds.ids(), unit="drive", desc="check inputs", disable=not progress, leave=False):
        ds.check_video(did)
        imus[did] = read_imu(ds.root, did)
        events[did] = ds.events(did)
        truths[did] = layout.TRUTH.read(ds.root, columns=["t", "speed"], drive_id=did)
    return DriveInputs(imus, events, truths)


def run_method(ds: Dataset, method: Method, cfg: FeaturesConfig, inputs: DriveInputs, report: bool) -> dict:
    """Calibration, acceleration, windows and fidelity for one method (motion computed).
    Each drive has its own camera: its frame rate and focal length come from the manifest."""
    root, info, drives = ds.root, ds.info, ds.drives
    fdir = ds.features_dir(method.name)
    fps = {d: ds.fps(d) for d in drives.drive_id}
    imus, events, truths = inputs.imus, inputs.events, inputs.truths
    # Every input is read (and checked) before anything is written.
    motions = {d: layout.MOTION.read(root, method=method.name, drive_id=d) for d in drives.drive_id}
    mounts = {d: ds.mount(d) for d in drives.drive_id}

    calibration = Calibration()
    train = ds.ids("train")
    if method.flow is not None and cfg.calibrate and train:
        calibration = calibrate({d: (motions[d], imus[d], fps[d], mounts[d]) for d in train}, cfg.wheelbase_m)
    atomic_write_text(layout.CALIBRATION.at(root, method=method.name),
                      json.dumps({"schema": layout.CALIBRATION.schema, **calibration.to_dict()}, indent=2))

    windows, accels = [], {}
    for d in drives.itertuples():
        acc = acceleration(motions[d.drive_id], fps[d.drive_id], mounts[d.drive_id], calibration,
                           fy=working_intrinsics(ds.intrinsics(d.drive_id), cfg.motion).fy)
        accels[d.drive_id] = acc
        layout.ACCEL.write(acc, root, {"units": method.units}, method=method.name, drive_id=d.drive_id)
        windows.append(usable_windows(acc, motions[d.drive_id], fps[d.drive_id], imus[d.drive_id],
                                      events[d.drive_id], d, cfg, truths[d.drive_id]))
    table = pd.concat(windows, ignore_index=True)
    # Everything the windows were made with travels with them: train copies it into the model card.
    layout.WINDOWS.write(table, root, {
        "method": method.name, "units": method.units, "window": json.dumps(to_dict(cfg.windows)),
        "motion": json.dumps(to_dict(cfg.motion)), "calibration": json.dumps(calibration.to_dict()),
        "quality": json.dumps(to_dict(cfg.quality)),
        "dataset": info.identity}, method=method.name)

    test = ds.ids("test")
    per_drive = {}
    for did in test:
        acc, imu = accels[did], imus[did]
        t, a = acc.t.to_numpy(), acc.a_z.to_numpy()
        cam = fidelity(t, a, fps[did], imu.t.to_numpy(), imu.cam_acc_z.to_numpy(), FIDELITY_BAND, MAX_LAG_S)
        cg = fidelity(t, a, fps[did], imu.t.to_numpy(), imu.acc_z.to_numpy(), FIDELITY_BAND, MAX_LAG_S)
        per_drive[did] = {"camera_mount": cam, "cg": cg}
    summary = summarize(per_drive, method)
    result = {"schema": layout.FIDELITY.schema, "method": method.name, "units": method.units,
              "band_hz": list(FIDELITY_BAND),
              "max_lag_s": MAX_LAG_S, "test_drives": test, "summary": summary, "per_drive": per_drive,
              "calibration": calibration.to_dict(), "n_windows": int(len(table)),
              "labels": table.label.value_counts().to_dict()}
    atomic_write_text(layout.FIDELITY.at(root, method=method.name), json.dumps(result, indent=2))
    if report and test:
        from pipeline.report import fidelity_figures

        fidelity_figures(fdir, method, accels[test[0]], imus[test[0]], events[test[0]], test[0], fps[test[0]],
                         per_drive[test[0]], FIDELITY_BAND)
    return result


def usable_windows(acc: pd.DataFrame, motion: pd.DataFrame, fps: float, imu: pd.DataFrame, events: pd.DataFrame,
                   drive, cfg: FeaturesConfig, odometry: pd.DataFrame) -> pd.DataFrame:
    """A drive's windows from its acceleration blanked where the flow is unusable, keeping
    only the windows `pipeline score` would classify (the rest it calls unknown)."""
    masked = mask_unusable(acc, motion, cfg.quality)
    w = drive_windows(masked, fps, imu, events, drive.drive_id, drive.split, float(drive.duration_s), cfg.windows,
                      odometry=odometry)
    keep = window_usable(masked.t.to_numpy(), masked.usable.to_numpy(), w.t_start.to_numpy(), cfg.windows.length_s,
                         cfg.quality.min_share)
    return w[keep].reset_index(drop=True)


def summarize(per_drive: dict, method: Method) -> dict:
    """Means over test drives of the fidelity figures."""
    if not per_drive:
        return {}
    out = {}
    for ref in ("camera_mount", "cg"):
        rows = [v[ref] for v in per_drive.values()]
        out[ref] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    if method.flow is None:  # px/s^2 has no amplitude to compare
        for ref in out.values():
            for k in ("amplitude_err_pct", "rms_err_pct", "rms_cam"):
                ref[k] = None
    return out


def features(root: Path, methods: list[str], cfg: FeaturesConfig = FeaturesConfig(),
             executor: Executor = IN_PROCESS, report: bool = False, progress: bool = True) -> dict[str, dict]:
    """Motion (on ``executor``), then calibration, windows and fidelity for each method;
    returns each method's fidelity summary."""
    ds = Dataset.open(root)
    inputs = read_inputs(ds, progress)  # once for all methods, and before hours of video work
    results = {}
    with folder_lock(ds.root, "--data"):
        for name in methods:
            method = get_method(name)
            t0 = time.perf_counter()
            compute_motion(ds, method, cfg.motion, executor, progress)
            wall = time.perf_counter() - t0
            results[name] = run_method(ds, method, cfg, inputs, report)
            results[name]["motion_wall_s"] = wall
    return results


def print_table(results: dict[str, dict]) -> None:
    print(f"{'method':>10} {'units':>7} {'r cam':>6} {'lag s':>6} {'r CG':>6} {'f cam':>6} {'f IMU':>6} "
          f"{'f err':>6} {'amp err %':>9}")
    for name, res in results.items():
        s = res["summary"].get("camera_mount")
        if not s:
            print(f"{name:>10}  (no test drives)")
            continue
        cg = res["summary"]["cg"]
        amp = "-" if s["amplitude_err_pct"] is None else f"{s['amplitude_err_pct']:+.0f}"
        print(f"{name:>10} {res['units']:>7} {s['r']:6.3f} {s['lag_s']:+6.3f} {cg['r']:6.3f} {s['f_cam_hz']:6.2f} "
              f"{s['f_imu_hz']:6.2f} {s['f_err_hz']:6.3f} {amp:>9}")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("features", help="camera acceleration, window features and fidelity")
    p.add_argument("--data", required=True, type=Path, help="dataset folder from `pipeline generate`")
    p.add_argument("--method", default=DEFAULT_METHOD,
                   help=f"{', '.join(METHODS)} or all (default {DEFAULT_METHOD})")
    p.add_argument("--config", type=Path,
                   help="TOML with [motion], [windows], [quality], calibrate and wheelbase_m "
                        "(example: pipeline/configs/features.toml)")
    executor.add_arguments(p)
    p.add_argument("--report", action="store_true",
                   help="also draw the paper's Fig. 3 (a_z timeline) and Fig. 4 (spectrum) for a test drive")
    p.set_defaults(run=run)


def load_features_config(path: Path | None) -> FeaturesConfig:
    return FeaturesConfig() if path is None else features_config(read_toml(path))


def features_config(data: dict) -> FeaturesConfig:
    """A FeaturesConfig from TOML tables, with the checks that span two fields."""
    cfg = from_dict(FeaturesConfig, data)
    if cfg.motion.s_min >= cfg.motion.s_max:
        raise ConfigError(f"motion.s_min: {cfg.motion.s_min:g} must be below motion.s_max ({cfg.motion.s_max:g})")
    lo, hi = cfg.windows.band_hz
    if lo >= hi:
        raise ConfigError(f"windows.band_hz: [{lo:g}, {hi:g}] must have low < high")
    return cfg


def run(args: argparse.Namespace) -> int:
    ex = executor.from_args(args)
    methods = list(METHODS) if args.method == "all" else [args.method]
    for m in methods:
        if m not in METHODS:
            raise ConfigError(f"--method: unknown method {m!r}; allowed: {', '.join(METHODS)}, all")
    cfg = load_features_config(args.config)
    quiet = getattr(args, "quiet", False)
    results = features(args.data, methods, cfg, ex, args.report, progress=not quiet)
    if quiet:
        return 0
    print_table(results)
    for name in results:
        print(f"{name}: {layout.features_dir(args.data, name)}")
    return 0
