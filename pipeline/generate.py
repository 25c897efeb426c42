"""`pipeline generate`: simulated drives over labeled defects, resumable and atomic.

Each drive is rendered into a temporary folder ``drives/.<id>~<host>.<tag>~<pid>~*.tmp``
and renamed into place only when every file is written, so a drive folder either is
complete or does not exist; a task that fails removes its folder.
The manifest (``meta/drives.parquet``, then ``meta/info.json``) is written last. A rerun
with the same arguments skips complete drives; other arguments on the same folder are
refused instead of mixing two datasets.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from features.motion import Intrinsics
from pipeline import executor, layout
from pipeline.config import (
    ConfigError,
    GenerateConfig,
    check_int,
    config_hash,
    load_generate_config,
    to_dict,
)
from pipeline.dataset import InfoJson, read_drive_meta, video_fingerprint
from pipeline.executor import IN_PROCESS, Executor, run_tasks
from pipeline.io import InputError, atomic_write_text, remove_dead_temps, temp_path
from pipeline.outputs import check_out_dir, folder_lock
from sim.gps import GpsConfig
from sim.imaging import IMAGING_OFF, ImagingDraw, sample_imaging
from sim.variety import DriveDraw


@dataclasses.dataclass(frozen=True)
class DrivePlan:
    """Everything that decides one drive; derived from (seed, index) alone, so adding
    drives later does not change the earlier ones."""

    index: int
    drive_id: str
    seed: int
    vehicle: str  # a preset's name, or "sampled" for a car drawn by [variety]
    speed_mps: float
    duration_s: float
    split: str
    draw: DriveDraw | None = None  # the car, camera and speed drawn by [variety] (None: presets)
    imaging: ImagingDraw = IMAGING_OFF  # the post-render effects and codec quality drawn by [imaging]


def split_pattern(val: float, test: float, n: int = 20) -> list[str]:
    """Split of drive i is pattern[i % n]: train, val, test first (so even a 3-drive set
    has every split), then spread to match the fractions."""
    target = {"train": 1 - val - test, "val": val, "test": test}
    out = [s for s in ("train", "val", "test") if s == "train" or target[s] > 0]
    while len(out) < n:
        counts = {s: out.count(s) for s in target}
        out.append(max(target, key=lambda s: target[s] * (len(out) + 1) - counts[s]))
    return out


def plan_drives(cfg: GenerateConfig, n: int, seed: int) -> list[DrivePlan]:
    """Drive i's plan from (seed, i) alone. Its streams: 0 preset choice, 1 drive seed (road,
    scene, render), 2 [variety], 3 [imaging]; new streams keep the earlier ones' draws."""
    pattern = split_pattern(cfg.split.val_fraction, cfg.split.test_fraction)
    plans = []
    for i in range(n):
        def stream(k: int, i: int = i) -> np.random.Generator:
            return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i, k)))

        rng = stream(0)
        drive_seed = int(np.random.SeedSequence(seed, spawn_key=(i, 1)).generate_state(1)[0])
        split = pattern[i % len(pattern)]
        vehicle = str(rng.choice(cfg.drive.vehicles))
        speed = round(float(rng.uniform(*cfg.drive.speed_mps)), 3)
        draw = None
        if cfg.variety.enabled:
            draw = cfg.variety.sample(stream(2), cfg.variety.inside_holdout(split))
            vehicle, speed = "sampled", draw.speed_mps
        imaging = sample_imaging(cfg.imaging, stream(3))
        if draw is not None and draw.camera.wide:  # the wide lens is the camera's: it replaces [imaging]'s
            imaging = dataclasses.replace(imaging, barrel=draw.camera.barrel, k2_share=draw.camera.k2_share)
        plans.append(DrivePlan(index=i, drive_id=layout.drive_id(i), seed=drive_seed, vehicle=vehicle,
                               speed_mps=speed, duration_s=cfg.drive.duration_s, split=split, draw=draw,
                               imaging=imaging))
    return plans


def dataset_identity(cfg: GenerateConfig, seed: int) -> str:
    return layout.dataset_identity(config_hash(cfg), seed)


def drive_is_complete(root: Path, plan: DrivePlan, identity: str) -> bool:
    """True if the drive folder holds every file, each readable, from this dataset, and its
    video still matches the fingerprint recorded when it was written."""
    meta = read_drive_meta(root, plan.drive_id)
    if meta is None or meta.get("identity") != identity:
        return False
    video = layout.VIDEO.at(root, drive_id=plan.drive_id, video=meta.get("video", "-"))
    try:
        for t in layout.DRIVE_TABLES:
            t.read(root, columns=[], drive_id=plan.drive_id)
        if "gps" in meta:
            layout.GPS.read(root, columns=[], drive_id=plan.drive_id)
            if not layout.TRACK_GPX.at(root, drive_id=plan.drive_id).is_file():
                return False
        return video.is_file() and video_fingerprint(video)["video_sha256"] == meta.get("video_sha256")
    except (InputError, ValueError, OSError):
        return False


def check_buildable(plans: list[DrivePlan]) -> None:
    """A ValueError naming the first drive whose drawn car cannot be built (about 5 ms a car)."""
    from sim.vehicle import derive_vehicle

    for p in plans:
        if p.draw is not None:
            try:
                derive_vehicle(p.draw.vehicle, p.draw.camera)
            except ValueError as exc:
                raise ValueError(f"{p.drive_id}: {exc}; narrow [variety.vehicle]") from None


def drive_setup(plan: DrivePlan, cfg: GenerateConfig):
    """(vehicle, output camera, frame effects) of a plan: the presets and ``[camera]``, or
    the [variety] draw; the effects say at what size and field of view to render."""
    from sim.imaging import FrameEffects
    from sim.vehicle import derive_vehicle, get_vehicle

    if plan.draw is None:
        vehicle, camera = get_vehicle(plan.vehicle), cfg.camera
    else:
        vehicle, camera = derive_vehicle(plan.draw.vehicle, plan.draw.camera), plan.draw.camera.camera()
    rng = np.random.default_rng(np.random.SeedSequence(plan.seed, spawn_key=(7,)))
    effects = FrameEffects(plan.imaging, camera.width, camera.height, camera.fps, rng, fovy_deg=camera.fovy_deg,
                           max_pixels=cfg.video.max_render_pixels)
    return vehicle, camera, effects


def run_drive_task(plan: DrivePlan, root: str, cfg: GenerateConfig, identity: str) -> dict:
    """Simulate, render and write one drive (runs in a worker process)."""
    import sim  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
    from sim.drive import DriveSpec, run_drive
    from sim.vehicle import Camera
    from sim.video import VideoWriter, video_name

    root = Path(root)
    final = layout.drive_dir(root, plan.drive_id)
    tmp = temp_path(final)
    tmp.mkdir()
    try:
        vehicle, cam, effects = drive_setup(plan, cfg)
        spec = DriveSpec(vehicle=vehicle, speed_mps=plan.speed_mps, duration_s=plan.duration_s, seed=plan.seed)
        (rw, rh), render_fovy = effects.render_wh, effects.render_fovy_deg
        render_cam = Camera(width=rw, height=rh, fps=cam.fps, fovy_deg=render_fovy)
        lossy = plan.imaging.crf > 0
        codec = "h264lossy" if lossy else cfg.video.codec
        video = video_name(codec)
        t0 = time.perf_counter()
        with VideoWriter(tmp / video, cam.fps, cam.width, cam.height, codec,
                         **({"crf": plan.imaging.crf, "preset": plan.imaging.preset} if lossy else {})) as writer:
            counter = iter(range(1 << 62))
            result = run_drive(spec, render_cam, cfg.sim, cfg.road, cfg.scene,
                               frame_sink=lambda rgb: writer.write(effects.apply(rgb, next(counter))))
        road = pd.DataFrame({"x": result.road.x, "z_left": result.road.z[0], "z_right": result.road.z[1]})
        tables = {"imu": result.imu, "truth": result.truth, "events": result.events,
                  "segments": result.segments, "road": road.astype("float32")}
        for t in layout.DRIVE_TABLES:  # the temp folder stands in for drives/<id> until the rename
            t.write_to(tables[t.name], tmp / Path(t.path).name)
        gps = {"gps": write_gps(tmp, plan, cfg.gps, result.truth)} if cfg.gps.enabled else {}
        row = {**drive_record(plan, vehicle, cam, effects, codec, result), "n_frames": result.n_frames,
               "n_events": int(len(result.events)), "video": video, **video_fingerprint(tmp / video)}
        meta = {"schema": layout.DRIVE_META.schema, **row, **gps, "identity": identity,
                "timings_s": result.timings, "wall_s": time.perf_counter() - t0}
        atomic_write_text(tmp / Path(layout.DRIVE_META.path).name, json.dumps(meta, indent=2))
        if final.exists():  # a damaged leftover: keep it aside rather than delete it
            final.rename(final.parent / f".stale-{plan.drive_id}-{int(time.time())}")
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return row


def write_gps(folder: Path, plan: DrivePlan, cfg: GpsConfig, truth: pd.DataFrame) -> dict:
    """Write a drive's ``gps.parquet`` and ``track.gpx`` into ``folder`` (sim.gps on the car's
    truth trace, east/north turned into WGS84 about the drawn origin); returns the draw's record
    for drive.json. Stream 8 of the drive seed: every other draw stays as it was. The fixes'
    clock is the dashcam's: the burned-in timestamp's start when [imaging] drew one."""
    from pipeline.geodesy import to_latlon
    from pipeline.gps import write_gpx
    from sim.gps import draw_gps, receiver_track

    rng = np.random.default_rng(np.random.SeedSequence(plan.seed, spawn_key=(8,)))
    t, x, v = (truth[c].to_numpy(dtype=float) for c in ("t", "x", "speed"))
    draw = draw_gps(cfg, rng, length_m=float(x.max()) + 100.0)
    if plan.imaging.stamp_start_s > 0:
        draw = dataclasses.replace(draw, start_utc=plan.imaging.stamp_start_s)
    track = receiver_track(t, x, v, draw, rng)
    lat, lon = to_latlon(track.east, track.north, draw.lat0_deg, draw.lon0_deg)
    true_lat, true_lon = to_latlon(track.true_east, track.true_north, draw.lat0_deg, draw.lon0_deg)
    df = pd.DataFrame({"t": track.t, "lat": lat, "lon": lon, "speed": track.speed,
                       "true_lat": true_lat, "true_lon": true_lon})
    layout.GPS.write_to(df, folder / Path(layout.GPS.path).name)
    write_gpx(folder / Path(layout.TRACK_GPX.path).name, df.t.to_numpy(), lat, lon,
              datetime.fromtimestamp(draw.start_utc, UTC), speed_mps=df.speed.to_numpy(), name=plan.drive_id)
    return draw.to_record()


def drive_record(plan: DrivePlan, vehicle, cam, effects, codec: str, result) -> dict:
    """A drive's sampled values, flat, for drives.parquet and drive.json: the plan, the car,
    the camera (intrinsics at the image centre in px, the lens applied: OpenCV radial k1, k2),
    its mount (m, deg), the main image effects (every one is in ``plan.imaging``), the codec
    and the scene."""
    k = Intrinsics.from_fov(cam.width, cam.height, cam.fovy_deg)
    im = plan.imaging
    overlay = "+".join(name for name, on in (("hood", im.hood), ("stamp", im.stamp)) if on) or "none"
    draw = plan.draw.to_record() if plan.draw is not None else {}
    return {
        **draw,  # every value [variety] drew; the columns below are measured on the built car and camera
        "drive_id": plan.drive_id, "split": plan.split, "seed": plan.seed, "vehicle": plan.vehicle,
        "speed_mps": plan.speed_mps, "duration_s": plan.duration_s,
        "fps": float(cam.fps), "width": cam.width, "height": cam.height, "fovy_deg": float(cam.fovy_deg),
        "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "k1": float(effects.k1), "k2": float(effects.k2),
        "barrel": float(im.barrel), "k2_share": float(im.k2_share),  # the lens applied, whoever drew it
        "lens": "wide" if plan.draw is not None and plan.draw.camera.wide else ("mild" if im.barrel else "pinhole"),
        # The camera mount, for turning image motion into metres.
        "cam_height_m": vehicle.origin_height_m + vehicle.camera_pos[2], "cam_tilt_deg": vehicle.camera_pitch_deg,
        "cam_roll_deg": vehicle.camera_roll_deg, "cam_yaw_deg": vehicle.camera_yaw_deg,
        "cam_lever_m": vehicle.camera_pos[0] - vehicle.sprung_com()[0],
        "mass_kg": float(vehicle.mass_kg), "bounce_hz": float(draw.get("bounce_hz", np.mean(vehicle.ride_hz))),
        "damping_ratio": float(draw.get("damping_ratio", vehicle.damping_ratio)),
        "wheelbase_m": float(vehicle.wheelbase), "track_m": float(vehicle.track_m),
        "tyre_stiffness": float(vehicle.tyre_stiffness), "held_out": bool(draw.get("held_out", False)),
        "noise_sigma": float(im.noise_sigma), "exposure_s": float(im.exposure_s), "gain": float(im.gain),
        "contrast": float(im.contrast), "gamma": float(im.gamma), "ae_drift": float(im.ae_drift),
        "vignetting": float(im.vignetting), "overlay": overlay,
        "codec": codec, "crf": int(im.crf), "preset": im.preset or "-",
        **result.scene,
    }


def _check_existing(root: Path, identity: str) -> None:
    """Refuse a folder holding something else: another dataset (by its info.json, or, if a
    killed run left no manifest yet, by any drive's drive.json), or files that are no dataset."""
    info = layout.INFO.at(root)
    if info.exists():
        try:
            data = json.loads(info.read_bytes().decode("utf-8"))
            if not isinstance(data, dict):
                raise ValueError
        except (ValueError, UnicodeDecodeError):
            raise InputError(f"{info}: corrupt; move it away to rebuild the manifest") from None
        if layout.dataset_identity(data.get("config_hash"), data.get("seed")) != identity:
            raise InputError(
                f"{root} holds a dataset made with other settings (config {data.get('config_hash')}, "
                f"seed {data.get('seed')}); choose another --out or remove it")
    elif root.is_dir() and any(root.iterdir()) and not (root / "drives").is_dir():
        raise InputError(f"{root} exists and is not a roadvib dataset; choose another --out")
    for meta_path in sorted((root / "drives").glob("drive_*/drive.json")) if root.is_dir() else []:
        meta = read_drive_meta(root, meta_path.parent.name)
        if meta is not None and meta.get("identity") != identity:
            raise InputError(f"{meta_path.parent}: made with other settings by an earlier, unfinished run; "
                             "rerun that command to finish it, or choose another --out")


def generate(cfg: GenerateConfig, root: Path, n: int, seed: int, executor: Executor = IN_PROCESS,
             progress: bool = True) -> pd.DataFrame:
    """Make (or finish) the dataset at ``root``; returns the drives manifest. ``executor``
    is where the drives run."""
    root = Path(root)
    identity = dataset_identity(cfg, seed)
    try:  # before anything is written: a draw, or the car it describes, can fail on the ranges
        plans = plan_drives(cfg, n, seed)
        check_buildable(plans)
    except ValueError as exc:
        raise ConfigError(f"variety: {exc}") from None
    _check_existing(root, identity)
    check_out_dir(root)
    (root / "drives").mkdir(parents=True, exist_ok=True)
    with folder_lock(root, "--out"):
        for folder in (root / "drives", root / "meta"):
            remove_dead_temps(folder)
        todo = [p for p in plans if not drive_is_complete(root, p, identity)]
        bar = tqdm(total=len(plans), initial=len(plans) - len(todo), unit="drive",
                   desc="generate", disable=not progress)
        args = [(p, os.path.abspath(root), cfg, identity) for p in todo]
        run_tasks(run_drive_task, args, executor, root, on_done=lambda _: bar.update())
        bar.close()
        return write_manifest(cfg, root, plans, seed)


def write_manifest(cfg: GenerateConfig, root: Path, plans: list[DrivePlan], seed: int) -> pd.DataFrame:
    """``drives.parquet`` (every drive's sampled values and its video's fingerprint, from
    its ``drive.json``) and then ``info.json``, from the finished drive folders."""
    rows = []
    for p in plans:
        meta = read_drive_meta(root, p.drive_id)
        if meta is None:
            raise InputError(f"{layout.DRIVE_META.at(root, drive_id=p.drive_id)}: missing or unreadable after its "
                             "drive finished; rerun the same command")
        rows.append({k: v for k, v in meta.items() if k not in ("schema", "identity", "timings_s", "wall_s", "gps")})
    drives = pd.DataFrame(rows)
    layout.DRIVES.write(drives, root)
    InfoJson(
        format_version=layout.DATASET_FORMAT, codebase_version=layout.package_version(),
        imu_hz=cfg.sim.imu_hz, classes=layout.CLASSES, video=rows[0]["video"],
        seed=seed, n_drives=len(plans), config_hash=config_hash(cfg), config=to_dict(cfg),
    ).save(root)
    return drives


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="simulate labeled drives (video, IMU, ground truth)")
    p.add_argument("--out", required=True, type=Path, help="dataset folder")
    p.add_argument("--drives", type=int, default=4, help="number of drives (default 4)")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--config", type=Path, help="scenario TOML (example: pipeline/configs/scenario.toml)")
    executor.add_arguments(p)
    p.add_argument("--duration", type=float, help="override drive.duration_s (s)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    n = check_int("--drives", args.drives, 1, 100_000)
    seed = check_int("--seed", args.seed, 0, 2**63 - 1)
    ex = executor.from_args(args)
    cfg = load_generate_config(args.config)
    if args.duration is not None:
        cfg = override(cfg, "drive", "duration_s", args.duration)
    t0 = time.perf_counter()
    drives = generate(cfg, args.out, n, seed, ex, progress=not getattr(args, "quiet", False))
    wall = time.perf_counter() - t0
    sim_s = float(drives.duration_s.sum())
    if getattr(args, "quiet", False):
        return 0
    splits = drives.split.value_counts()
    print(f"{len(drives)} drives, {sim_s:.0f} s simulated, in {args.out} ({wall:.0f} s wall); splits: "
          + ", ".join(f"{s} {splits.get(s, 0)}" for s in layout.SPLITS))
    return 0


def override(cfg: GenerateConfig, section: str, name: str, value: object) -> GenerateConfig:
    from pipeline.config import from_dict

    data = to_dict(cfg)
    data[section][name] = value
    try:
        return from_dict(GenerateConfig, data).check()
    except ConfigError as exc:
        raise ConfigError(str(exc).replace(f"{section}.{name}", f"--{name.split('_')[0]}")) from None
