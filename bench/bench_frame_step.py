"""Benchmark: does lossy video hide the motion between consecutive frames, and does reading
every k-th frame bring it back?

    python bench/bench_frame_step.py --data runs/fresh/data [--fps 30 60] [--steps 1 2 4]
        [--drives N] [--workers 2]

The hypothesis: a lossy encoder spends few bits on the small change between two frames of a
fast camera, copies blocks, and the road moves less in the decoded video than it did, so a
step over several frames would show more of it. For the drives of a
dataset at each frame rate of ``--fps``, the estimator (the default method and MotionConfig)
reads every k-th frame of the video, for each k of ``--steps``, in the same run: the video at
fps / k. Per drive and k: the camera's speed error (median over pairs of camera speed /
true speed - 1, the forward step of the road-plane fit; pairs under 1 m/s true left out), the
r of its a_z against the camera-mount IMU (0.5-8 Hz, features.fidelity; a_z through the
dataset's fitted calibration when it has one, fitted on every frame, the default otherwise)
and the median share of inliers. The fit keeps its settings in px (``huber_px``), so as the
motion between the frames read grows with k, fewer points count as inliers. Prints a table
per frame rate, H.264 CRF band and k; writes bench/results/frame_step.json and .png. It
tests one explanation of the speed the camera loses on lossy video; the pipeline itself
reads consecutive frames.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from features.extract import DEFAULT_METHOD, METHODS, video_camera, working_frames  # noqa: E402
from features.fidelity import fidelity  # noqa: E402
from features.motion import Calibration, MotionConfig, acceleration  # noqa: E402
from features.road_tracker import estimate_motion  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.evaluate import FACTORS, cell  # noqa: E402
from pipeline.io import InputError, save_png, write_records_json  # noqa: E402

CRF_BANDS = FACTORS["crf"][1]  # H.264 CRF bands [lo, hi) of the table: evaluate's slices
MIN_TRUE_SPEED_MPS = 1.0


def every_kth(frames, k: int):
    """Frames 0, k, 2k, ... of an iterable of frames."""
    return itertools.islice(frames, 0, None, k)


def speed_error(t: np.ndarray, speed: np.ndarray, truth: pd.DataFrame) -> float:
    """Median over pairs of camera speed / true speed - 1 (truth: t, speed; pairs slower than
    MIN_TRUE_SPEED_MPS left out); NaN without any."""
    true = np.interp(t, truth.t.to_numpy(float), truth.speed.to_numpy(float))
    ok = (true > MIN_TRUE_SPEED_MPS) & np.isfinite(speed)
    return float(np.median(speed[ok] / true[ok] - 1.0)) if ok.any() else float("nan")


def measure_drive(data: str, did: str, k: int) -> dict:
    """One drive read at every k-th frame (runs in a worker)."""
    ds = Dataset.open(Path(data))
    path = ds.video_path(did)
    cfg = MotionConfig()
    info, cam, pinhole = video_camera(path, ds.intrinsics(did), cfg)
    flow, _ = METHODS[DEFAULT_METHOD].make()
    fps = info.fps / k
    mount = ds.mount(did)
    motion = estimate_motion(every_kth(working_frames(path, cam, pinhole), k), fps, pinhole, mount, cfg, flow=flow)
    cal_path = layout.CALIBRATION.at(ds.root, method=DEFAULT_METHOD)
    cal = Calibration.from_dict(json.loads(cal_path.read_text())) if cal_path.is_file() else Calibration()
    acc = acceleration(motion, fps, mount, cal)
    imu = layout.IMU.read(ds.root, columns=["t", "cam_acc_z"], drive_id=did)
    truth = layout.TRUTH.read(ds.root, columns=["t", "speed"], drive_id=did)
    try:
        r = fidelity(acc.t.to_numpy(), acc.a_z.to_numpy(), fps, imu.t.to_numpy(), imu.cam_acc_z.to_numpy())["r"]
    except ValueError:  # under 4 s of finite camera samples
        r = float("nan")
    row = ds.row(did)
    return {"drive_id": did, "fps": float(row.fps), "crf": float(row.get("crf", np.nan)), "k": k,
            "speed_error": speed_error(acc.t.to_numpy(), acc.speed.to_numpy(float), truth), "r": float(r),
            "inlier_frac": float(np.nanmedian(motion.inlier_frac.to_numpy(float)))}


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per frame rate, CRF band and k: drives, median speed error, median r, median inliers."""
    rows = rows.assign(crf_band=pd.cut(rows.crf, CRF_BANDS, right=False).astype(str))
    figures = {"n": ("drive_id", "size"), **{c: (c, "median") for c in ("speed_error", "r", "inlier_frac")}}
    out = rows.groupby(["fps", "crf_band", "k"], observed=True).agg(**figures).reset_index()
    every = rows.groupby(["fps", "k"]).agg(**figures).reset_index().assign(crf_band="all")
    return pd.concat([out, every], ignore_index=True).sort_values(["fps", "crf_band", "k"])


def print_table(summary: pd.DataFrame) -> None:
    print(f"{'fps':>5} {'CRF':>10} {'k':>2} {'drives':>6} {'speed error':>11} {'a_z r':>6} {'inliers':>7}")
    for r in summary.itertuples():
        print(f"{r.fps:5g} {r.crf_band:>10} {r.k:2d} {r.n:6d} {cell(r.speed_error, '+11.0%')} {cell(r.r, '6.3f')} "
              f"{cell(r.inlier_frac, '7.2f')}")


def plot(summary: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for (fps, band), g in summary.groupby(["fps", "crf_band"]):
        style = "-" if band == "all" else ":"
        label = f"{fps:g} fps, CRF {band}"
        axes[0].plot(g.k, 100 * g.speed_error, style, marker="o", label=label)
        axes[1].plot(g.k, g.r, style, marker="o", label=label)
    axes[0].axhline(0, color="k", lw=0.8)
    axes[0].set(title="Camera speed against the truth", xlabel="frames between the two read (k)",
                ylabel="median speed error (%)")
    axes[1].set(title="Camera a_z against the IMU (0.5-8 Hz)", xlabel="frames between the two read (k)",
                ylabel="median r")
    for ax in axes:
        ax.set_xticks(sorted(summary.k.unique()))
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, title="solid: every CRF", title_fontsize=7)  # the same lines on both panels
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a dataset from `pipeline generate`")
    p.add_argument("--fps", type=float, nargs="+", default=[30.0, 60.0], help="frame rates of the drives read")
    p.add_argument("--steps", type=int, nargs="+", default=[1, 2, 4], help="k: read every k-th frame")
    p.add_argument("--drives", type=int, help="at most this many drives per frame rate (default all)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/frame_step.json")
    args = p.parse_args()
    try:
        ds = Dataset.open(args.data)
        if any(k < 1 for k in args.steps):
            raise InputError(f"--steps: {args.steps}: each must be at least 1")
        if args.drives is not None and args.drives < 1:
            raise InputError(f"--drives: {args.drives}: must be at least 1")
        ids = []
        for fps in args.fps:
            at = ds.drives[np.isclose(ds.drives.fps.astype(float), fps)].drive_id.tolist()
            if not at:
                raise InputError(f"--fps: {args.data}: no drive at {fps:g} fps")
            ids += at[:args.drives]
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    tasks = [(str(args.data), did, k) for did in ids for k in args.steps]
    with ProcessPoolExecutor(args.workers) as ex:
        done = tqdm(ex.map(measure_drive, *zip(*tasks, strict=True)), total=len(tasks), unit="read", desc="frame step")
        rows = pd.DataFrame(list(done))
    summary = summarise(rows)
    print_table(summary)
    meta = {"data": str(args.data.resolve()), "steps": args.steps, "fps": args.fps}
    write_records_json(args.out, meta, summary=summary, drives=rows)
    plot(summary, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
