"""Benchmark: the detector on the same drives rendered without MuJoCo (a renderer shift).

    python bench/bench_renderer.py --data runs/fa/f7000 [--model MODEL] [--split all] [--drives N]
        [--max-width 640] [--textures asphalt pavers] [--workers 2]

Every drive's camera follows its body's exact motion from the simulator (truth.parquet at
the frame times: the chassis's pitch, and its heave less lever x sin(pitch) at the camera),
but the picture is ray-traced by ``sim.raytrace`` instead of MuJoCo's renderer: a flat road of
another texture (``asphalt`` or ``pavers``), a featureless sky, no traffic, hood, overlay or
lens distortion, the camera's roll and yaw left out, sensor noise of 1 grey level, encoded as
the drive was (its H.264 CRF, or lossless). The bumps and potholes are felt only through the
body's motion, as on real footage, whose texture statistics are not MuJoCo's. Each copy, and
the drive's own MuJoCo video, is scored as `pipeline evaluate` scores it (``score``'s core,
the drive's recorded camera, made a pinhole without roll for the copies) and judged against
the drive's exact labels (``pipeline.judge``). Drives wider than ``--max-width`` are skipped
(ray tracing costs about 30 ms a frame at 640x480).

Also, on two cameras (320x240 and 640x480, 50 deg vertical field of view, 1.4 m high, tilted
8 deg; the 640x480 one at the 480x360 the estimator works at), the flow-quality gate's
statistic (``features.quality.match_corr``, usable at QualityConfig.min_match_corr and
above) between two ray-traced frames under the *true* flow of a forward step, per texture
and step length, and on white noise: what the gate makes of a perfect match as the car
covers more road per frame; and beside it the same correlation at matched scale, the second
frame warped back by the step's true road homography before both are blurred
(``features.road_tracker.matched_scale_corr``): the statistic the estimator takes since
``MotionConfig.matched_corr``.

Prints per rendering: class-blind event F1 (± its bootstrap SE over drives), precision,
recall, bump and pothole F1, step macro-F1, false events on smooth road (count, hours, rate
and its 95 % interval) and the unknown share, and the F1 difference from the MuJoCo videos
paired by drive; writes bench/results/renderer.json and .png.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim  # noqa: E402,F401,I001  (MUJOCO_GL before mujoco)
from features import quality  # noqa: E402
from features.extract import working_intrinsics  # noqa: E402
from features.motion import Intrinsics, MotionConfig, Mount, RoadPlane  # noqa: E402
from features.quality import QualityConfig  # noqa: E402
from features.road_tracker import RoadBand, matched_scale_corr  # noqa: E402
from models.metrics import paired_f1_difference  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.config import ConfigError, check_int  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.evaluate import evaluate_task, scored_tables  # noqa: E402
from pipeline.executor import Executor, run_tasks  # noqa: E402
from pipeline.io import InputError, atomic_write_text, file_sha256, save_png  # noqa: E402
from pipeline.outputs import check_out_dir  # noqa: E402
from pipeline.judge import event_counts, headline, judge  # noqa: E402
from pipeline.scoring import CameraSpec, load_model  # noqa: E402
from pipeline.sequences import true_defects  # noqa: E402
from sim.raytrace import asphalt_ground, paver_ground, prefilter_ladder, render  # noqa: E402
from sim.video import VideoWriter  # noqa: E402

MUJOCO = "MuJoCo (the drive's own video)"
TEXTURES = {"asphalt": asphalt_ground, "pavers": paver_ground}
#: grey levels: the copies' sensor noise per pixel and frame.
NOISE = 1.0


def copyable_drives(ds: Dataset, ids: list[str], max_width: int, first: int | None, least: int) -> list[str]:
    """The first ``first`` (all if None) of ``ids`` at most ``max_width`` px wide; InputError
    (a --drives out of range, or fewer than ``least`` such drives) otherwise."""
    ids = [d for d in ids if ds.intrinsics(d).width <= max_width]
    if first is not None:
        ids = ids[:check_int("--drives", first, least, 100000)]
    if len(ids) < least:
        raise InputError(f"--data {ds.root}: {len(ids)} drives at most {max_width} px wide; need {least}")
    return ids


def raytraced_copy(data: str, did: str, texture: str, dst: str) -> None:
    """Render drive ``did`` of ``data`` again by ``sim.raytrace`` over ``texture`` (see the
    module docstring) into ``dst``."""
    ds = Dataset.open(Path(data))
    row, k, mount = ds.row(did), ds.intrinsics(did), ds.mount(did)
    truth = layout.TRUTH.read(ds.root, columns=["t", "frame", "x", "heave", "pitch"], drive_id=did)
    seed = int(row.seed) % (2**31)
    ladder = prefilter_ladder(TEXTURES[texture](np.random.default_rng(seed)), k, mount)
    rng = np.random.default_rng(seed + 1)
    lossy = row.codec == "h264lossy"
    with VideoWriter(Path(dst), int(round(row.fps)), k.width, k.height, "h264lossy" if lossy else "h264",
                     crf=int(row.crf) if lossy else None, preset=str(row.preset) if lossy else None) as w:
        for x, heave, pitch in zip(truth.x, truth.heave, truth.pitch, strict=True):
            grey = render(ladder, k, mount, float(x), float(pitch),
                          float(heave - mount.lever_m * np.sin(pitch)), rng, NOISE)
            w.write(np.repeat(grey[:, :, None], 3, axis=2))


def copy_score(data: str, did: str, texture: str, video: str, model_dir: str, out: str,
               camera: CameraSpec) -> str:
    """One drive's ray-traced copy rendered and scored into ``out`` (runs in a worker);
    ``texture`` None scores the drive's own video."""
    if texture is None:
        return evaluate_task(video, model_dir, out, camera, True)
    raytraced_copy(data, did, texture, video)
    try:
        return evaluate_task(video, model_dir, out, camera, True)
    finally:
        Path(video).unlink()


#: m: forward steps per frame of the gate table (25 m/s at 30, 25 and 15 fps is 0.83, 1.0 and 1.67 m).
GATE_STEPS_M = (0.0, 0.3, 0.6, 0.94, 1.5)
#: px: the gate table's cameras (before the estimator's own downscaling to MotionConfig.max_height_px).
GATE_SIZES = ((320, 240), (640, 480))


def gate_table(textures: list[str], sizes: tuple[tuple[int, int], ...] = GATE_SIZES) -> list[dict]:
    """match_corr under the true flow of each of GATE_STEPS_M, per camera size and texture,
    and on white noise (two independent frames: nothing to match), on the module docstring's
    cameras at the resolution the estimator works at."""
    cfg, mount = MotionConfig(), Mount(height_m=1.4, tilt_deg=8.0)
    rows = []
    for width, height in sizes:
        k = working_intrinsics(Intrinsics.from_fov(width, height, 50), cfg)
        band = RoadBand.of(k, mount, cfg)
        plane = RoadPlane(band.crop_points + [0, band.top], k, mount)
        rng = np.random.default_rng(0)
        size = f"{width}x{height}"
        for texture in textures:
            ladder = prefilter_ladder(TEXTURES[texture](np.random.default_rng(1)), k, mount)
            for step in GATE_STEPS_M:
                first, second = (render(ladder, k, mount, 5.0 + x, 0.0, 0.0, rng, NOISE) for x in (0.0, step))
                a, b = (quality.smooth(f[band.top:band.bottom]) for f in (first, second))
                p = np.array([0, 0, 0, 0, step, 0.0])
                true = plane.flow(p).reshape(2, -1).T
                rows.append({"size": size, "texture": texture, "step_m": step,
                             "match_corr": quality.match_corr(a, b, band.crop_points, true),
                             "matched_scale": matched_scale_corr(plane, band, a, second, p, true)})
        first, second = (rng.normal(128, 30, (k.height, k.width)).astype(np.float32) for _ in range(2))
        step_094 = np.array([0, 0, 0, 0, 0.94, 0.0])
        as_step = plane.flow(step_094).reshape(2, -1).T
        a, b = (quality.smooth(f[band.top:band.bottom]) for f in (first, second))
        still = np.zeros((len(band.crop_points), 2))
        rows.append({"size": size, "texture": "white noise", "step_m": None,
                     "match_corr": quality.match_corr(a, b, band.crop_points, still),
                     "matched_scale": matched_scale_corr(plane, band, a, second, step_094, as_step)})
    return rows


def print_gate(rows: list[dict]) -> None:
    print(f"\nthe flow-quality gate under the true flow (usable at match_corr >= {QualityConfig().min_match_corr:g})")
    print(f"{'camera':>8} {'texture':>12} " + " ".join(f"{f'{s:g} m':>7}" for s in GATE_STEPS_M))
    print(" " * 22 + "(at matched scale, the second frame warped back by the true homography)")
    for size, texture in dict.fromkeys((r["size"], r["texture"]) for r in rows):
        mine = [r for r in rows if r["size"] == size and r["texture"] == texture]
        cells = [f"{r['match_corr']:7.3f}" for r in mine]
        note = "   (two independent frames: nothing to match)" if len(cells) == 1 else ""
        print(f"{size:>8} {texture:>12} " + " ".join(cells) + note)
        print(" " * 22 + " ".join(f"{r['matched_scale']:7.3f}" for r in mine)
              + ("   (warped as for a 0.94 m step)" if note else ""))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a dataset of drives the model never saw")
    p.add_argument("--model", type=Path, help="model folder (default: the bundled model)")
    p.add_argument("--split", default="all", choices=(*layout.SPLITS, "all"), help="which drives")
    p.add_argument("--drives", type=int, help="the first N of them that fit --max-width (default: all)")
    p.add_argument("--max-width", type=int, default=640, help="skip drives wider than this (px)")
    p.add_argument("--textures", nargs="+", default=list(TEXTURES), choices=list(TEXTURES))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/renderer.json")
    args = p.parse_args()
    try:  # bad input: one line, before any rendering
        check_int("--workers", args.workers, 1, 64)
        check_int("--max-width", args.max_width, 16, 8192)
        ds = Dataset.open(args.data)
        model = load_model(args.model)
        ids = copyable_drives(ds, ds.ids() if args.split == "all" else ds.ids(args.split), args.max_width,
                              args.drives, 1)
        if args.out.suffix != ".json":
            raise InputError(f"--out {args.out}: give a .json path (the plot goes beside it as .png)")
        check_out_dir(args.out.parent)
        n_true = len(true_defects(ds, ids))
        if not n_true:
            raise InputError(f"--data {args.data}: its {len(ids)} drives hold no bump or pothole to find")
    except (ConfigError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    results, counts = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for texture in (None, *args.textures):
            name = MUJOCO if texture is None else f"ray-traced {texture}"
            folder = Path(tmp) / (texture or "mujoco")
            tasks = []
            for did in ids:
                k, mount = ds.intrinsics(did), ds.mount(did)
                camera = (CameraSpec(k, mount) if texture is None else
                          CameraSpec(dataclasses.replace(k, k1=0.0, k2=0.0), dataclasses.replace(mount, roll_deg=0.0)))
                video = str(ds.video_path(did)) if texture is None else str(Path(tmp) / f"{did}.{texture}.mp4")
                tasks.append((str(ds.root), did, texture, video, str(model.path.parent),
                              str(folder / layout.EVAL_DRIVE.format(drive_id=did)), camera))
            run_tasks(copy_score, tasks, Executor(workers=args.workers), ds.root)
            steps, events, truth = scored_tables(ds, ids, folder)
            results[name] = headline(judge(steps, events, truth))
            counts[name] = event_counts(events, truth, ids)
            print(f"{name}: event F1 {results[name]['event_f1']:.3f}", flush=True)
    for name in results:
        if name != MUJOCO:
            results[name]["paired_delta"], results[name]["paired_delta_se"] = paired_f1_difference(
                counts[name], counts[MUJOCO])
    print_table(results, len(ids), n_true)
    gate = gate_table(args.textures)
    print_gate(gate)
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "data": str(args.data),
            "split": args.split, "max_width": args.max_width, "drives": ids, "true_defects": n_true,
            "model_sha256": file_sha256(model.path), "noise_grey_levels": NOISE}
    atomic_write_text(args.out, json.dumps({"meta": meta, "results": results, "gate": gate}, indent=1, allow_nan=False))
    plot(results, f"{len(ids)} drives of {args.data}", args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


def print_table(results: dict, n_drives: int, n_true: int) -> None:
    print(f"\n{n_drives} drives, {n_true} true bumps and potholes")
    print(f"{'rendering':>32} {'event F1 ± SE':>14} {'vs MuJoCo ± SE':>15} {'P':>5} {'R':>5} {'bump':>5} "
          f"{'pothole':>7} {'macro-F1':>8} {'false (h smooth)':>16} {'false/h (95 %)':>18} {'unknown':>7}")
    for name, r in results.items():
        delta = f"{r['paired_delta']:+.3f} ± {r['paired_delta_se']:.3f}" if "paired_delta" in r else "-"
        se = f"{r['event_f1_se']:.3f}" if r["event_f1_se"] is not None else "-"
        ci = r["false_per_hour_95"]
        rate = (f"{r['false_per_smooth_hour']:.0f} ({ci[0]:.0f}-{ci[1]:.0f})" if ci is not None else "-")
        print(f"{name:>32} {r['event_f1']:7.3f} ±{se:>5} {delta:>15} {r['precision']:5.2f} {r['recall']:5.2f} "
              f"{r['bump_f1']:5.2f} {r['pothole_f1']:7.2f} {r['macro_f1']:8.3f} "
              f"{r['n_false']:>6d} ({r['smooth_hours']:.2f} h) {rate:>18} {r['unknown_share']:7.0%}")


def plot(results: dict, what: str, path: Path) -> None:
    """Bars of event F1 (with its SE), precision, recall and step macro-F1 per rendering of
    ``what`` (the drives)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    keys = (("event_f1", "event F1 (class-blind)"), ("precision", "precision"), ("recall", "recall"),
            ("macro_f1", "step macro-F1"))
    fig, ax = plt.subplots(figsize=(8, 4.2))
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        r = results[name]
        x = np.arange(len(keys)) + (i - (len(names) - 1) / 2) * width
        ax.bar(x, [r[k] for k, _ in keys], width, label=name)
        if r["event_f1_se"] is not None:
            ax.errorbar(x[0], r["event_f1"], yerr=r["event_f1_se"], fmt="none", capsize=3, color="k")
    ax.set_xticks(np.arange(len(keys)), [label for _, label in keys])
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("score")
    ax.set_title(f"The detector on {what}, rendered by MuJoCo and ray-traced\n"
                 "(the body's exact motion from the simulator; whisker: bootstrap SE of event F1)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
