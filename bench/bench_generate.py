"""Benchmark: real-time factor (RTF) of one simulated drive, split by stage.

RTF = simulated seconds / seconds spent. For each image size x codec one sedan drive
(12 m/s, 30 fps) is run with its video written into a temporary directory, plus one
physics-only run (no frame sink, nothing rendered) at the first size. Per row:

- per-stage seconds and RTF (physics, render, encode) from ``DriveResult.timings``;
  encode is the time inside the frame sink (VideoWriter.write);
- ``rtf_wall``: duration / wall time of the whole run, model build included;
- ``rtf_per_core``: duration / process CPU time (``time.process_time``, which counts
  every thread of the process, llvmpipe's render threads too). Physics is
  single-threaded while rendering may use LP_NUM_THREADS threads, so wall time times a
  thread count would over-count; CPU time is what a run costs per core;
- video size (MB) and render fps (frames / render s).

``--threads`` sets LP_NUM_THREADS (Mesa llvmpipe render threads) before MuJoCo is
imported; the default 1 makes the result per core. The target is rtf_per_core >= 3.0
at 320x240 with the default codec (sim.video.DEFAULT_CODEC). Run from the repository root:

    python bench/bench_generate.py --duration 10
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_RTF = 3.0
STAGES = ("physics", "render", "encode")


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--codecs", default="h264,h264rgb,ffv1,mp4v")
    p.add_argument("--sizes", default="320x240,640x480")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/generate.json")
    p.add_argument("--threads", default="1", help="LP_NUM_THREADS for llvmpipe")
    p.add_argument("--variety-sizes", default="320x240,640x360,1280x720",
                   help="sizes of the varied-drive rows (the generate task with [variety], [imaging] and scene on)")
    return p.parse_args()


def run_task(args, width: int | None, height: int | None, varied: bool, duration: float) -> dict:
    """One drive through ``pipeline generate``'s own task, default scenario (variety on) with
    its camera forced to ``width`` x ``height`` at 30 fps, or the plain presets (sedan
    12 m/s, no effects, lossless h264, plain scene) when not ``varied``."""
    import dataclasses

    from pipeline.config import GenerateConfig, from_dict, to_dict
    from pipeline.generate import plan_drives, run_drive_task
    from sim.scene import plain

    cfg = GenerateConfig()
    if not varied:
        data = to_dict(cfg)
        data["variety"]["enabled"] = data["imaging"]["enabled"] = False
        data["camera"].update(width=width, height=height, fps=30)
        data["drive"].update(vehicles=["sedan"], speed_mps=[12.0, 12.0])
        cfg = dataclasses.replace(from_dict(GenerateConfig, data), scene=plain(cfg.scene))
    cfg = dataclasses.replace(cfg, drive=dataclasses.replace(cfg.drive, duration_s=duration)).check()
    plan = plan_drives(cfg, 1, args.seed)[0]
    if varied:
        cam = dataclasses.replace(plan.draw.camera, width=width, height=height, fps=30)
        plan = dataclasses.replace(plan, draw=dataclasses.replace(plan.draw, camera=cam))
    with tempfile.TemporaryDirectory() as tmp:
        wall0, cpu0 = time.perf_counter(), time.process_time()
        row = run_drive_task(plan, tmp, cfg, "bench")
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        meta = json.loads((Path(tmp) / "drives" / plan.drive_id / "drive.json").read_text())
    t = meta["timings_s"]
    return {"size": f"{width}x{height}", "kind": "varied" if varied else "plain preset", "duration_s": duration,
            "n_frames": row["n_frames"], "codec": row["codec"], "surface": row.get("surface", "-"),
            "wall_s": wall, "cpu_s": cpu, "rtf_wall": duration / wall, "rtf_per_core": duration / cpu,
            "render_ms_per_frame": 1e3 * t["render"] / row["n_frames"],
            "sink_ms_per_frame": 1e3 * t["encode"] / row["n_frames"], "video_mb": row["video_bytes"] / 1e6}


def run_one(args, width: int, height: int, codec: str | None) -> dict:
    from sim.drive import DriveSpec, SimConfig, run_drive
    from sim.road import RoadConfig
    from sim.scene import SceneConfig
    from sim.vehicle import VEHICLES, Camera
    from sim.video import VideoWriter, video_name

    camera = Camera(width=width, height=height, fps=30)
    spec = DriveSpec(vehicle=VEHICLES["sedan"], speed_mps=12.0,
                     duration_s=args.duration, seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / video_name(codec) if codec else None
        wall0, cpu0 = time.perf_counter(), time.process_time()
        writer = VideoWriter(path, camera.fps, width, height, codec) if codec else None
        try:
            res = run_drive(spec, camera, SimConfig(), RoadConfig(), SceneConfig(),
                            frame_sink=writer.write if writer else None)
        finally:
            if writer:
                writer.close()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        size_mb = path.stat().st_size / 1e6 if codec else 0.0
    d = args.duration
    row = {"size": f"{width}x{height}", "codec": codec or "none (physics only)",
           "n_frames": res.n_frames if codec else 0, "wall_s": wall, "cpu_s": cpu,
           "rtf_wall": d / wall, "rtf_per_core": d / cpu, "video_mb": size_mb}
    for s in STAGES:
        sec = res.timings[s]
        row[f"{s}_s"] = sec
        row[f"rtf_{s}"] = d / sec if sec > 0 else None
    row["render_fps"] = res.n_frames / row["render_s"] if codec and row["render_s"] else None
    return row


def fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def print_table(rows: list[dict]) -> None:
    head = (f"{'size':>8} {'codec':>7} {'phys s':>7} {'rend s':>7} {'enc s':>6} "
            f"{'RTF phys':>8} {'RTF rend':>8} {'RTF enc':>8} {'wall s':>7} {'RTF wall':>8} "
            f"{'RTF/core':>8} {'MB':>6} {'rend fps':>8}")
    print(head)
    print("-" * len(head))
    for r in rows:
        codec = r["codec"] if r["n_frames"] else "none"
        print(f"{r['size']:>8} {codec:>7} {r['physics_s']:7.2f} {r['render_s']:7.2f} "
              f"{r['encode_s']:6.2f} {fmt(r['rtf_physics'], '8.1f')} "
              f"{fmt(r['rtf_render'], '8.1f'):>8} {fmt(r['rtf_encode'], '8.1f'):>8} "
              f"{r['wall_s']:7.2f} {r['rtf_wall']:8.2f} {r['rtf_per_core']:8.2f} "
              f"{r['video_mb']:6.2f} {fmt(r['render_fps'], '8.1f'):>8}")


def print_task_table(rows: list[dict]) -> None:
    print("\nthe generate task, 30 fps (varied: [variety], [imaging] and scene variety on; codec per drive)")
    head = (f"{'size':>9} {'kind':>13} {'sim s':>6} {'codec':>9} {'surface':>15} {'RTF/core':>8} "
            f"{'render ms/f':>11} {'sink ms/f':>9} {'MB':>6}")
    print(head)
    for r in rows:
        print(f"{r['size']:>9} {r['kind']:>13} {r['duration_s']:6.0f} {r['codec']:>9} {r['surface']:>15} "
              f"{r['rtf_per_core']:8.2f} {r['render_ms_per_frame']:11.2f} {r['sink_ms_per_frame']:9.2f} "
              f"{r['video_mb']:6.2f}")


def main() -> None:
    args = parse_args()
    os.environ["LP_NUM_THREADS"] = args.threads  # before sim/mujoco create a GL context
    sys.path.insert(0, str(ROOT))
    import sim  # noqa: I001 -- first: it sets MUJOCO_GL=egl before mujoco is imported
    import mujoco

    sizes = [tuple(int(n) for n in s.split("x")) for s in args.sizes.split(",")]
    codecs = [c.strip() for c in args.codecs.split(",") if c.strip()]
    rows = [run_one(args, *sizes[0], None)]
    rows += [run_one(args, w, h, c) for w, h in sizes for c in codecs]
    print(f"drive: sedan 12 m/s, {args.duration:g} s simulated, seed {args.seed}, 30 fps, "
          f"LP_NUM_THREADS={args.threads}, nproc={os.cpu_count()}, MUJOCO_GL={sim.MUJOCO_GL}")
    print_table(rows)

    vsizes = [tuple(int(n) for n in s.split("x")) for s in args.variety_sizes.split(",") if s]
    task_rows = [run_task(args, 320, 240, False, args.duration)]
    task_rows += [run_task(args, w, h, True, args.duration) for w, h in vsizes]
    task_rows.append(run_task(args, 320, 240, True, 3 * args.duration))  # does render cost grow with length?
    print_task_table(task_rows)
    base = task_rows[0]["rtf_per_core"]
    for r in task_rows[1:]:
        r["rtf_vs_plain"] = r["rtf_per_core"] / base

    from sim.video import DEFAULT_CODEC

    ref = next((r for r in rows if r["size"] == "320x240" and r["codec"] == DEFAULT_CODEC), None)
    if ref is None:
        print(f"target: no 320x240 {DEFAULT_CODEC} row measured")
    else:
        ok = ref["rtf_per_core"] >= TARGET_RTF
        print(f"target: rtf_per_core at 320x240 {DEFAULT_CODEC} = {ref['rtf_per_core']:.2f}x "
              f"{'>=' if ok else '<'} {TARGET_RTF:.1f}x -> {'MET' if ok else 'NOT MET'}")

    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "python": platform.python_version(), "mujoco": mujoco.__version__,
            "cpu_count": os.cpu_count(), "lp_num_threads": args.threads,
            "mujoco_gl": sim.MUJOCO_GL, "duration_s": args.duration, "seed": args.seed,
            "fps": 30, "target_rtf_per_core": TARGET_RTF}
    from pipeline.io import atomic_write_text

    atomic_write_text(args.out, json.dumps({"meta": meta, "rows": rows, "generate_task_rows": task_rows}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
