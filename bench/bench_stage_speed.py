"""Benchmark: the motion stage's real-time factor, far field off, by DIS and by Lucas-Kanade,
with the match correlation point for point or at matched scale, and with the held
photometric step guiding the flow (``MotionConfig.photo_guides``, the default) or not, and with
the aperture refit (``MotionConfig.aperture_weights``, off by default).

The features stage's per-drive work is ``features.extract.video_motion``: decode, flow and
the rigid-motion fit of every frame pair. This bench times it on the same drives for each
estimator variant, in one process on an otherwise idle machine, interleaved: every
repetition runs each variant once per drive, in an order that rotates, so a slow spell of
a shared machine falls on all of them. It reports, per frame size, each variant's median
real-time factor (simulated s per wall s) and its time relative to BASELINE's (the estimator
of the bundled model f9049861) in the same repetitions (a ratio: what holds from one machine to another). A yardstick of
the machine's speed on the day runs in the same rotation: the road band's flow alone (the
default method, no first guess, no warp trials) on frames decoded beforehand (``FLOW_ONLY``):
a measure of the machine, not of the flow's share of the estimator's time.
One untimed run of BASELINE comes first, so no variant pays the start-up.

    pipeline generate --out runs/speed/data --drives 6 --duration 20 --seed 11 \
        --config bench/speed_scenario.toml
    python bench/bench_stage_speed.py --data runs/speed/data --reps 3

Results go to bench/results/stage_speed.json.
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
from features.extract import (  # noqa: E402
    DEFAULT_METHOD, get_method, intrinsics_for, video_motion, working_frames, working_intrinsics)
from features.motion import MotionConfig  # noqa: E402
from features.road_tracker import RoadBand  # noqa: E402
from features.video import VideoError, probe  # noqa: E402
from pipeline.config import ConfigError, check_int  # noqa: E402
from pipeline.dataset import Dataset, mount_of  # noqa: E402
from pipeline.io import InputError, atomic_write_text  # noqa: E402

#: The issue's target: the features stage at 320x240 at least 4.7x real time.
TARGET_RTF_320 = 4.7
VARIANTS = {
    "no far field (motion model 15)": MotionConfig(far_field=False, matched_corr=False, photo_guides=False),
    "far field by DIS, point for point (f9049861)": MotionConfig(far_flow="road", matched_corr=False,
                                                                photo_guides=False),
    "far field by Lucas-Kanade, point for point": MotionConfig(matched_corr=False, photo_guides=False),
    "Lucas-Kanade, matched scale (b8d45926)": MotionConfig(photo_guides=False),
    "current (and the held step guides the flow)": MotionConfig(),
    "current, and the flow along an edge weighed down": MotionConfig(aperture_weights=True),
}
BASELINE = "far field by DIS, point for point (f9049861)"
#: The yardstick: the default flow (DIS medium) on the road band's crop alone, frames decoded first.
FLOW_ONLY = "DIS flow alone, road band (yardstick)"
#: Every timed setting, in the order the tables and bars list them.
NAMES = (*VARIANTS, FLOW_ONLY)


def time_drive(ds: Dataset, drive, cfg: MotionConfig) -> float:
    """Wall seconds of the motion stage (decode, flow, fits) on one drive."""
    t0 = time.perf_counter()
    video_motion(ds.video_path(drive.drive_id), DEFAULT_METHOD, intrinsics=ds.intrinsics(drive.drive_id),
                 mount=mount_of(drive), cfg=cfg)
    return time.perf_counter() - t0


def time_flow_only(ds: Dataset, drive) -> float:
    """Wall seconds of the default flow alone over the road band's crop of every frame pair
    (the frames decoded beforehand, untimed)."""
    k = intrinsics_for(probe(ds.video_path(drive.drive_id)), ds.intrinsics(drive.drive_id))
    cfg = MotionConfig()
    pinhole = working_intrinsics(k, cfg)
    band = RoadBand.of(pinhole, mount_of(drive), cfg)
    frames = [f[band.top:band.bottom] for f in working_frames(ds.video_path(drive.drive_id), k, pinhole)]
    flow, _ = get_method(DEFAULT_METHOD).make()
    t0 = time.perf_counter()
    for a, b in zip(frames[:-1], frames[1:], strict=True):
        flow(a, b, band.crop_points)
    return time.perf_counter() - t0


def run(ds: Dataset, reps: int) -> list[dict]:
    """One row per (repetition, drive, variant): wall s and the drive's simulated s."""
    names = list(NAMES)
    first = next(ds.drives.itertuples())
    time_drive(ds, first, VARIANTS[BASELINE])  # warm-up, untimed
    rows = []
    for rep in range(reps):
        for n, d in enumerate(ds.drives.itertuples()):
            shift = (rep + n) % len(names)
            for name in names[shift:] + names[:shift]:
                wall = time_flow_only(ds, d) if name == FLOW_ONLY else time_drive(ds, d, VARIANTS[name])
                rows.append({"rep": rep, "drive_id": d.drive_id, "size": f"{d.width}x{d.height}", "fps": d.fps,
                             "variant": name, "wall_s": wall, "sim_s": float(d.duration_s)})
                print(f"rep {rep} {d.drive_id} {d.width}x{d.height} {name:32s} {d.duration_s / wall:5.2f}x",
                      flush=True)
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """Per size and variant: the median real-time factor over repetitions (each the drives'
    simulated s over their wall s) and the median (and range), over repetitions, of the
    variant's wall time over the baseline's on the same drives."""
    out = []
    for size in sorted({r["size"] for r in rows}):
        reps = sorted({r["rep"] for r in rows})

        def total(name, rep, key, size=size):
            return sum(r[key] for r in rows if r["size"] == size and r["variant"] == name and r["rep"] == rep)

        for name in NAMES:
            rtf = [total(name, k, "sim_s") / total(name, k, "wall_s") for k in reps]
            ratio = [total(name, k, "wall_s") / total(BASELINE, k, "wall_s") for k in reps]
            out.append({"size": size, "variant": name, "rtf_median": float(np.median(rtf)),
                        "rtf_min": float(np.min(rtf)), "rtf_max": float(np.max(rtf)),
                        "time_vs_baseline": float(np.median(ratio)), "time_vs_baseline_min": float(np.min(ratio)),
                        "time_vs_baseline_max": float(np.max(ratio)), "reps": len(reps),
                        "drives": len({r["drive_id"] for r in rows if r["size"] == size and r["variant"] == name})})
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a dataset of bench/speed_scenario.toml")
    p.add_argument("--reps", type=int, default=3, help="repetitions of every variant on every drive")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/stage_speed.json")
    args = p.parse_args()
    try:
        reps = check_int("--reps", args.reps, 1, 100)
        ds = Dataset.open(args.data)
        if set(ds.drives.fps) != {30.0}:
            raise InputError(f"{args.data}: drives at {sorted(set(ds.drives.fps))} fps: "
                             "generate them with bench/speed_scenario.toml (30 fps)")
        rows = run(ds, reps)
    except (InputError, ConfigError, VideoError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    table = summarise(rows)
    print(f"\nmotion stage, {len(ds.drives)} drives of {args.data} at 30 fps, {args.reps} repetitions, one process")
    print(f"{'size':8s} {'variant':38s} {'RTF median':>10s} {'(min-max)':>13s} {'time vs baseline (min-max)':>26s}")
    for t in table:
        print(f"{t['size']:8s} {t['variant']:38s} {t['rtf_median']:9.2f}x {t['rtf_min']:5.2f}-{t['rtf_max']:5.2f}x "
              f"{t['time_vs_baseline']:15.2f} ({t['time_vs_baseline_min']:.2f}-{t['time_vs_baseline_max']:.2f})")
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "cpu_count": os.cpu_count(), "data": str(args.data), "reps": args.reps,
            "target_rtf_320x240": TARGET_RTF_320, "baseline": BASELINE,
            "variants": {k: dataclasses.asdict(v) for k, v in VARIANTS.items()}}
    atomic_write_text(args.out, json.dumps({"meta": meta, "summary": table, "runs": rows}, indent=1))
    plot(table, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


def plot(table: list[dict], path: Path) -> None:
    """Bars of the median real-time factor per variant and frame size, the range over
    repetitions as error bars, and the issue's 320x240 target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted({t["size"] for t in table})
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    names = [n for n in NAMES if any(t["variant"] == n for t in table)]
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        rows = [next(t for t in table if t["size"] == size and t["variant"] == name) for size in sizes]
        x = np.arange(len(sizes)) + (i - (len(names) - 1) / 2) * width
        med = np.array([r["rtf_median"] for r in rows])
        err = [med - [r["rtf_min"] for r in rows], np.array([r["rtf_max"] for r in rows]) - med]
        ax.bar(x, med, width, yerr=err, capsize=3, label=name)
    if "320x240" in sizes:
        at = sizes.index("320x240")
        ax.hlines(TARGET_RTF_320, at - 0.45, at + 0.45, color="k", ls="--", lw=1,
                  label=f"target at 320x240 ({TARGET_RTF_320}x)")
    ax.set_xticks(np.arange(len(sizes)), [f"{s}, 30 fps" for s in sizes])
    ax.set_ylim(0, 1.35 * max(TARGET_RTF_320, max(t["rtf_max"] for t in table)))
    ax.set_ylabel("real-time factor (video s per wall s)")
    ax.set_title("Motion stage speed by far-field setting\n"
                 "(one process; bars: median over repetitions, whiskers: min-max)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
