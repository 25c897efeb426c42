"""Benchmark: the estimator's fidelity on footage MuJoCo did not render, per road surface and
estimator variant.

    python bench/bench_raytraced_fidelity.py --data runs/fa/f7000 [--textures asphalt pavers]
        [--drives N] [--max-width 640] [--variants NAME ...] [--workers 2] [--out JSON]

Every drive's body motion is ray-traced again over another road (``sim.raytrace``: the copies
of bench/bench_renderer.py: a flat road of ``asphalt`` or ``pavers``, a featureless sky, no
traffic, hood, overlay, roll or lens distortion, 1 grey level of sensor noise, the drive's own
encoding). The drive's camera-mount IMU and truth are then exact for the copy. Each copy's
motion is estimated by each variant (VARIANTS: MotionConfig overrides) and judged as
bench/bench_fidelity.py judges a drive (``drive_figures``: r of a_z against the IMU's
cam_acc_z and of the pitch rate against its gyro, 0.5-8 Hz; the noise floor on smooth class A
road; the speed error; the unusable share), with the default calibration (no IMU to fit it
against, as for a user's footage). Pavers are the periodic surface of the estimator issue: a
block 0.2 m long, so at 0.4-1.5 m a frame the flow can match a neighbouring block, or read
the road as still where the step is a whole number of blocks.

Copies are kept under runs/bench_raytraced/<dataset identity>/<texture>/ (ray tracing costs
about 30 ms a frame at 640x480), written whole or not at all; they are not re-rendered when
``sim.raytrace`` or bench_renderer's copy changes: delete the folder then. Prints the per-texture and
per-variant medians, and each variant's paired difference from the first by drive; writes
bench/results/raytraced_fidelity.json and .png (each drive's a_z r, variant against variant).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim  # noqa: E402,F401,I001  (MUJOCO_GL before mujoco)
from bench_fidelity import drive_figures, json_safe  # noqa: E402
from bench_renderer import NOISE, TEXTURES, copyable_drives, raytraced_copy  # noqa: E402
from features.extract import DEFAULT_METHOD, video_motion  # noqa: E402
from features.motion import Calibration, MotionConfig  # noqa: E402
from pipeline.config import ConfigError, check_int  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.executor import Executor, run_tasks  # noqa: E402
from pipeline.io import InputError, atomic_write_text, save_png  # noqa: E402
from pipeline.outputs import check_out_dir  # noqa: E402

VARIANTS = {
    "current": {},
    "photometric step not the next first guess": {"photo_guides": False},
    "flow along an edge weighed down": {"aperture_weights": True},
    "no photometric check": {"photo_check_s": 0.0},
}
CACHE = ROOT / "runs/bench_raytraced"
#: per-drive figures summarised (drive_figures' keys)
FIGURES = ("r", "r_pitch", "unusable_share", "speed_err_pct", "nf_cam")


def copy_path(ds: Dataset, did: str, texture: str) -> Path:
    return CACHE / ds.info.identity[:16] / texture / f"{did}.mp4"


def copy_figures(data: str, did: str, texture: str, variants: list[str]) -> list[dict]:
    """Render drive ``did``'s copy over ``texture`` unless it is kept, and judge each
    variant's motion of it (runs in a worker)."""
    ds = Dataset.open(Path(data))
    video = copy_path(ds, did, texture)
    if not video.is_file():
        video.parent.mkdir(parents=True, exist_ok=True)
        part = video.with_name(f".{video.name}.{os.getpid()}.part.mp4")
        try:
            raytraced_copy(data, did, texture, str(part))
            os.replace(part, video)
        finally:
            part.unlink(missing_ok=True)
    row = next(ds.drives[ds.drives.drive_id == did].itertuples())  # drive_figures reads a drives-table row
    k = dataclasses.replace(ds.intrinsics(did), k1=0.0, k2=0.0)
    mount = dataclasses.replace(ds.mount(did), roll_deg=0.0)
    out = []
    for name in variants:
        cfg = dataclasses.replace(MotionConfig(), **VARIANTS[name])
        motion, _, _ = video_motion(video, DEFAULT_METHOD, intrinsics=k, mount=mount, cfg=cfg)
        figures = drive_figures(ds, row, motion, Calibration(), cfg)
        out.append({"drive_id": did, "texture": texture, "variant": name, "width": int(row.width),
                    "fps": float(row.fps), "speed_mps": float(row.speed_mps),
                    **{k: float(figures[k]) for k in FIGURES}})
    return out


def summarise(rows: list[dict], variants: list[str], textures: list[str]) -> list[dict]:
    """Per texture and variant: medians over drives, the share with r >= 0.9, and the paired
    mean difference of r and r_pitch from the first variant (same drives) with its SE."""
    table = []
    for texture in textures:
        base = {r["drive_id"]: r for r in rows if r["texture"] == texture and r["variant"] == variants[0]}
        for name in variants:
            mine = [r for r in rows if r["texture"] == texture and r["variant"] == name]
            entry = {"texture": texture, "variant": name, "drives": len(mine)}
            for key in FIGURES:
                entry[f"{key}_median"] = float(np.nanmedian([r[key] for r in mine]))
            entry["unusable_share_mean"] = float(np.nanmean([r["unusable_share"] for r in mine]))
            entry["share_r_ge_0.9"] = float(np.mean([r["r"] >= 0.9 for r in mine]))
            for key in ("r", "r_pitch"):
                diff = [r[key] - base[r["drive_id"]][key] for r in mine]
                entry[f"{key}_paired_mean_diff"] = float(np.nanmean(diff))
                entry[f"{key}_paired_se"] = float(np.nanstd(diff, ddof=1) / np.sqrt(max(1, np.isfinite(diff).sum())))
            table.append(entry)
    return table


def print_table(table: list[dict], variants: list[str]) -> None:
    print(f"\n{'texture':8s} {'variant':44s} {'n':>3s} {'r a_z':>6s} {'r>=0.9':>6s} {'r pitch':>7s} "
          f"{'unusable':>8s} {'speed err %':>11s} {'floor':>6s} {'r - first (paired)':>20s}")
    for e in table:
        paired = "" if e["variant"] == variants[0] else f"{e['r_paired_mean_diff']:+.3f} +- {e['r_paired_se']:.3f}"
        print(f"{e['texture']:8s} {e['variant']:44s} {e['drives']:3d} {e['r_median']:6.3f} {e['share_r_ge_0.9']:6.2f} "
              f"{e['r_pitch_median']:7.3f} {e['unusable_share_mean']:8.1%} {e['speed_err_pct_median']:11.1f} "
              f"{e['nf_cam_median']:6.3f} {paired:>20s}")


def plot(rows: list[dict], variants: list[str], textures: list[str], path: Path) -> None:
    """Per texture, each drive's a_z r under every other variant against under the first (a
    dot above the diagonal: that variant reads the drive better)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(textures), figsize=(4.6 * len(textures), 4.4), squeeze=False)
    for ax, texture in zip(axes[0], textures, strict=True):
        first = {r["drive_id"]: r["r"] for r in rows if r["texture"] == texture and r["variant"] == variants[0]}
        for name in variants[1:]:
            mine = [r for r in rows if r["texture"] == texture and r["variant"] == name]
            ax.scatter([first[r["drive_id"]] for r in mine], [r["r"] for r in mine], s=18, label=name)
        ax.plot([-1, 1], [-1, 1], color="0.5", lw=0.8, label="equal")
        ax.axhline(0.9, color="tab:red", lw=0.6, ls=":", label="issue target r 0.9")
        ax.set_xlim(-0.6, 1.0)
        ax.set_ylim(-0.6, 1.0)
        ax.set_xlabel(f"a_z r against the IMU, {variants[0]}")
        ax.set_ylabel("a_z r against the IMU, other variant")
        ax.set_title(f"ray-traced {texture}: {len(first)} drives (0.5-8 Hz)", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("The estimator on footage MuJoCo did not render: each drive's a_z r, variant against variant",
                 fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a dataset of drives (their body motion is reused)")
    p.add_argument("--drives", type=int, help="the first N (at least 2) drives that fit --max-width (default: all)")
    p.add_argument("--max-width", type=int, default=640, help="skip drives wider than this (px)")
    p.add_argument("--textures", nargs="+", default=list(TEXTURES), choices=list(TEXTURES))
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS),
                   help="estimator variants; the first is the one the others are paired with")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/raytraced_fidelity.json")
    args = p.parse_args()
    args.textures, args.variants = list(dict.fromkeys(args.textures)), list(dict.fromkeys(args.variants))
    try:  # bad input: one line, before any rendering
        check_int("--workers", args.workers, 1, 64)
        check_int("--max-width", args.max_width, 16, 8192)
        ds = Dataset.open(args.data)
        ids = copyable_drives(ds, ds.ids(), args.max_width, args.drives, 2)  # 2: a paired SE
        if args.out.suffix != ".json":
            raise InputError(f"--out {args.out}: give a .json path")
        check_out_dir(args.out.parent)
    except (ConfigError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    tasks = [(str(ds.root), did, texture, args.variants) for texture in args.textures for did in ids]
    with tqdm(total=len(tasks), unit="copy", desc="render and estimate") as bar:
        done = run_tasks(copy_figures, tasks, Executor(workers=args.workers), ds.root, on_done=lambda _: bar.update())
    rows = [r for batch in done for r in batch]
    table = summarise(rows, args.variants, args.textures)
    print_table(table, args.variants)
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "data": str(args.data),
            "drives": ids, "max_width": args.max_width, "noise_grey_levels": NOISE, "calibration": "default",
            "variants": {n: VARIANTS[n] for n in args.variants}}
    atomic_write_text(args.out, json.dumps(json_safe({"meta": meta, "summary": table, "rows": rows}), indent=1,
                                           allow_nan=False))
    plot(rows, args.variants, args.textures, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
