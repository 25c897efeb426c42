"""Benchmark: optical-flow speed, features-stage real-time factor, fidelity against speed.

Two tables, both from one run on this machine:

1. flow fps: frames per second of each flow method on rendered frames at 320x240 and
   640x480, on the road band the estimator uses ("band") and on the whole frame
   ("full", what the paper's Farneback does);
2. fidelity vs speed: for each method and for variants of the estimator (pyramid
   levels, window size, DIS preset, region of interest): Pearson r against the
   camera-mount IMU on the dataset's val+test drives after calibrating on its train
   drives, and the stage real-time factor (simulated s per wall s of the per-drive
   features work: decode, flow, motion fit) at the dataset's 320x240.

    python bench/bench_flow.py --data data/fid --drives 8

``--data`` is a dataset from ``pipeline generate`` (320x240); frames for 640x480 are
rendered here. Results go to bench/results/flow.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim  # noqa: E402,F401,I001  (MUJOCO_GL before mujoco)
from features.extract import METHODS, Method, video_motion  # noqa: E402
from features.fidelity import fidelity  # noqa: E402
from features.flow import make_flow  # noqa: E402
from features.motion import (  # noqa: E402
    Calibration, Intrinsics, MotionConfig, Mount, acceleration, road_rows)
from pipeline.dataset import Dataset, mount_of  # noqa: E402
from pipeline.features import calibrate, read_imu  # noqa: E402  (the features stage's own calibration)
from pipeline.io import atomic_write_text  # noqa: E402

TARGET_RTF = {"320x240": 4.0, "640x480": 1.0}


def render_frames(width: int, height: int, seconds: float) -> list[np.ndarray]:
    """Grey frames of a sedan drive rendered at the given size (kept in memory: a bench)."""
    import cv2

    from sim.drive import DriveSpec, SimConfig, run_drive
    from sim.road import RoadConfig
    from sim.scene import SceneConfig
    from sim.vehicle import VEHICLES, Camera

    frames: list[np.ndarray] = []
    run_drive(DriveSpec(VEHICLES["sedan"], 12.0, seconds, 3), Camera(width=width, height=height), SimConfig(),
              RoadConfig(), SceneConfig(), frame_sink=lambda f: frames.append(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY)))
    return frames


def flow_fps(frames: list[np.ndarray], method: str, params: dict, region: str) -> float:
    k = Intrinsics.from_fov(frames[0].shape[1], frames[0].shape[0], 60.0)
    mount, cfg = Mount(1.6, 8.0, 2.4), MotionConfig()
    y0, y1 = road_rows(k, mount, cfg)
    top, bottom = (int(y0) - cfg.margin_px, int(y1) + cfg.margin_px) if region == "band" else (0, k.height)
    sub = [f[max(0, top):bottom] for f in frames]
    step = cfg.grid_step_px
    pts = np.array([[x, y] for y in range(step // 2, sub[0].shape[0], step)
                    for x in range(step // 2, k.width, step)], np.float32)
    flow = make_flow(method, **params)
    flow(sub[0], sub[1], pts)
    t0 = time.perf_counter()
    for a, b in zip(sub[:-1], sub[1:], strict=True):
        flow(a, b, pts)
    return (len(sub) - 1) / (time.perf_counter() - t0)


def evaluate(ds: Dataset, drives, method: Method, cfg: MotionConfig) -> dict:
    """Calibrate on train drives, r against the camera-mount IMU on the others (each drive
    with its own camera and frame rate)."""
    rows, wall, sim_s = {}, 0.0, 0.0
    for d in drives.itertuples():
        t0 = time.perf_counter()
        motion, _, _ = video_motion(ds.video_path(d.drive_id), method, intrinsics=ds.intrinsics(d.drive_id),
                                    mount=mount_of(d), cfg=cfg)
        wall += time.perf_counter() - t0
        sim_s += d.duration_s
        rows[d.drive_id] = (d, motion, read_imu(ds.root, d.drive_id))
    train = [v for v in rows.values() if v[0].split == "train"]
    cal = Calibration()
    if method.flow is not None:
        cal = calibrate({d.drive_id: (m, imu, d.fps, mount_of(d)) for d, m, imu in train})
    rs, ferr = [], []
    for d, m, imu in rows.values():
        if d.split == "train":
            continue
        acc = acceleration(m, d.fps, mount_of(d), cal, fy=ds.intrinsics(d.drive_id).fy)
        a = acc.a_z if method.flow is not None else acc.a_z_px
        f = fidelity(acc.t.to_numpy(), a.to_numpy(), d.fps, imu.t.to_numpy(), imu.cam_acc_z.to_numpy())
        rs.append(f["r"])
        ferr.append(f["f_err_hz"])
    return {"r": float(np.mean(rs)), "r_min": float(np.min(rs)), "f_err_hz": float(np.mean(ferr)),
            "rtf": sim_s / wall, "n_eval": len(rs)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--drives", type=int, default=8, help="first N drives of the dataset for table 3")
    p.add_argument("--seconds", type=float, default=6.0, help="rendered seconds for the fps table")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/flow.json")
    args = p.parse_args()
    ds = Dataset.open(args.data)
    drives = ds.drives.head(args.drives)
    if not {"train"} <= set(drives.split) or set(drives.split) == {"train"}:
        raise SystemExit("--drives must include train and held-out drives")

    fps_rows = []
    for w, h in ((320, 240), (640, 480)):
        frames = render_frames(w, h, args.seconds)
        for name, params in (("farneback", {}), ("farneback", {"levels": 4, "winsize": 21}),
                             ("dis", {"preset": "fast"}), ("dis", {"preset": "medium"}), ("lk", {}), ("hs", {})):
            for region in ("band", "full"):
                fps = flow_fps(frames, name, params, region)
                fps_rows.append({"size": f"{w}x{h}", "method": name, "params": params, "region": region,
                                 "fps": fps, "rtf_flow_only": fps / 30.0})
                print(f"{w}x{h} {name:9s} {json.dumps(params):34s} {region:4s} {fps:7.1f} fps "
                      f"({fps / 30:5.2f}x real time at 30 fps)")

    variants = [("paper", METHODS["paper"], MotionConfig())]
    variants += [(f"{n}", METHODS[n], MotionConfig()) for n in ("dis", "farneback", "lk", "hs")]
    variants += [
        ("dis fast", Method("dis", "dis", {"preset": "fast"}), MotionConfig()),
        ("farneback L3 w15 (paper params)", Method("fb", "farneback", {}), MotionConfig()),
        ("farneback L5 w21", Method("fb", "farneback", {"levels": 5, "winsize": 21}), MotionConfig()),
        ("dis, ROI s<=0.25", METHODS["dis"], MotionConfig(s_max=0.25)),
        ("dis, ROI s<=0.5", METHODS["dis"], MotionConfig(s_max=0.5)),
        ("dis, grid 4 px", METHODS["dis"], MotionConfig(grid_step_px=4)),
        ("dis, motion model 4 (no prediction, masks or smoother)", METHODS["dis"],
         MotionConfig(predict=False, mask_persistent=False, smoother=False)),
        ("dis, prediction only", METHODS["dis"], MotionConfig(mask_persistent=False, smoother=False)),
        ("dis, no smoother", METHODS["dis"], MotionConfig(smoother=False)),
    ]
    fid_rows = []
    print(f"\nfidelity vs speed: {len(drives)} drives of {args.data}, r against cam_acc_z, 0.5-8 Hz")
    for label, method, cfg in variants:
        res = evaluate(ds, drives, method, cfg)
        fid_rows.append({"variant": label, "method": dataclasses.asdict(method), "motion": dataclasses.asdict(cfg),
                         **res})
        print(f"{label:34s} r {res['r']:.3f} (min {res['r_min']:.3f})  f err {res['f_err_hz']:.2f} Hz  "
              f"stage RTF {res['rtf']:5.2f}x")

    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "cpu_count": os.cpu_count(), "data": str(args.data), "drives": int(len(drives)),
            "targets_rtf": TARGET_RTF}
    result = {"meta": meta, "flow_fps": fps_rows, "fidelity_vs_speed": fid_rows}
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
