"""Benchmark: scoring an HD video at the working resolution (issue 12).

    python bench/bench_hd.py                 # 3 drives of 15 s, made here at 320x240 and 1920x1080
    python bench/bench_hd.py --reps 3 --seconds 15 --drives 3

The videos are simulated drives (``pipeline generate``, sedan at 12 m/s, variety and
imaging off, each seed at both sizes, so the same road, physics and IMU) written twice as 30 fps
H.264 yuv420p at crf 23 (``video.codec = "h264lossy"``, what dashcams record): at 320x240
(the bundled model's frame size) and at 1920x1080. The generator renders at most
``video.max_render_pixels`` (640x360) and resizes larger outputs up, so the 1080p video is
a 640x360 render upscaled 3x and then encoded at 1080p: the decoder does all the 1080p work,
the scene holds no detail finer than 640x360.

Each variant times ``pipeline.scoring.score_video`` (bundled model, the drive's own camera)
on one video; the variants differ only in how ``features.extract.working_frames`` makes the
frames the flow sees (swapped in here): ``opencv`` is today's path for small videos and the
old path for large ones (VideoCapture BGR, cvtColor, INTER_AREA), ``pyav`` is PyAV with frame
threads and one swscale pass to a small gray frame; ``serial`` decodes between flows,
``prefetch`` decodes on a background thread. Reps run interleaved; the table gives the
median wall (score_video's own ``wall_s``: motion, acceleration and steps, not the output
files) and its best. ``decode share`` is the decode-only time of that decoder (no flow) over
the median wall. ``r vs IMU`` is ``features.fidelity`` r of a_z against the drive's
``cam_acc_z`` (0.5-8 Hz, best lag); ``r vs 320`` is Pearson r of a_z against the 320x240
default's a_z on the frames both call usable; both are means over ``--drives`` drives (the
first one is the timed one). Results go to bench/results/hd.json.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import features.extract as extract  # noqa: E402
from features.fidelity import fidelity  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.features import read_imu  # noqa: E402
from pipeline.io import atomic_write_text  # noqa: E402
from pipeline.scoring import CameraSpec, load_model, score_video  # noqa: E402

TARGET_RTF = 2.0  # 1080p 30 fps H.264 scored at >= 2x real time
MAX_R_DROP = 0.02  # r vs IMU of 1080p within this of 320x240's
SIZES = ((320, 240), (1920, 1080))
#: name -> (size, decoder, prefetch)
VARIANTS = {
    "320x240 opencv serial (before)": ((320, 240), "opencv", False),
    "320x240 opencv prefetch (default)": ((320, 240), "auto", True),
    "1920x1080 opencv serial (before)": ((1920, 1080), "opencv", False),
    "1920x1080 opencv prefetch": ((1920, 1080), "opencv", True),
    "1920x1080 pyav serial": ((1920, 1080), "auto", False),
    "1920x1080 pyav prefetch (default)": ((1920, 1080), "auto", True),
}
REFERENCE = "320x240 opencv prefetch (default)"
_WORKING_FRAMES = extract.working_frames


def make_drive(work: Path, size: tuple[int, int], seconds: float, seed: int) -> Dataset:
    """One drive at ``size`` as lossy H.264 (see the module docstring)."""
    data = work / f"d{size[0]}x{size[1]}"
    cfg = work / f"{size[0]}x{size[1]}.toml"
    work.mkdir(parents=True, exist_ok=True)
    cfg.write_text(f'[drive]\nspeed_mps = [12.0, 12.0]\nvehicles = ["sedan"]\n[camera]\nwidth = {size[0]}\n'
                   f'height = {size[1]}\n[variety]\nenabled = false\n[imaging]\nenabled = false\n'
                   '[video]\ncodec = "h264lossy"\n')
    cmd = [sys.executable, "-m", "pipeline", "--quiet", "generate", "--out", str(data), "--drives", "1",
           "--seed", str(seed), "--duration", str(seconds), "--config", str(cfg)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return Dataset.open(data)


def decode_only(video: Path, k, cfg, decoder: str) -> float:
    """Wall s to make every working frame with ``decoder`` and nothing else."""
    pinhole = extract.working_intrinsics(k, cfg)
    t0 = time.perf_counter()
    for _ in _WORKING_FRAMES(video, k, pinhole, decoder=decoder, prefetch=False):
        pass
    return time.perf_counter() - t0


def score_once(ds: Dataset, decoder: str, prefetch: bool, work: Path) -> tuple[dict, object]:
    """score_video with the frames made by (decoder, prefetch); its result and acceleration table."""
    did = ds.ids()[0]
    extract.working_frames = functools.partial(_WORKING_FRAMES, decoder=decoder, prefetch=prefetch)
    try:
        with tempfile.TemporaryDirectory(dir=work) as out:
            res = score_video(ds.video_path(did), None, Path(out), progress=False, force=True,
                              camera=CameraSpec(ds.intrinsics(did), ds.mount(did)))
            acc = layout.SCORE_ACCEL.read_from(Path(out) / Path(layout.SCORE_ACCEL.path).name)
    finally:
        extract.working_frames = _WORKING_FRAMES
    return res, acc


def r_between(a, b) -> float:
    both = a.usable.to_numpy() & b.usable.to_numpy() & np.isfinite(a.a_z.to_numpy()) & np.isfinite(b.a_z.to_numpy())
    return float(np.corrcoef(a.a_z.to_numpy()[both], b.a_z.to_numpy()[both])[0, 1])


def fidelity_row(acc, res, imu, ref) -> tuple[float, float]:
    """(r vs IMU, r vs the reference trace) of one scored video."""
    fid = fidelity(acc.t.to_numpy(), acc.a_z.to_numpy(), res["fps"], imu.t.to_numpy(), imu.cam_acc_z.to_numpy())
    return float(fid["r"]), r_between(acc, ref)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=15.0, help="drive length (s)")
    p.add_argument("--reps", type=int, default=3, help="timed repetitions per variant (interleaved)")
    p.add_argument("--drives", type=int, default=3, help="drives (seeds) for the r columns; the first is timed")
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/hd.json")
    args = p.parse_args()
    card = load_model(None).card
    seeds = list(range(args.seed, args.seed + args.drives))
    with tempfile.TemporaryDirectory(prefix="bench_hd_") as tmp:
        work = Path(tmp)
        drives = {s: {size: make_drive(work / f"seed{s}", size, args.seconds, s) for size in SIZES} for s in seeds}
        imus = {}
        for s, by_size in drives.items():  # the same drive at both sizes
            imus[s] = read_imu(by_size[SIZES[0]].root, by_size[SIZES[0]].ids()[0])
            assert read_imu(by_size[SIZES[1]].root, by_size[SIZES[1]].ids()[0]).cam_acc_z.equals(imus[s].cam_acc_z)
        timed = drives[seeds[0]]
        walls = {name: [] for name in VARIANTS}
        accs = {s: {} for s in seeds}
        results = {}
        for size, decoder, prefetch in VARIANTS.values():  # untimed warm-up: page cache, imports
            score_once(timed[size], decoder, prefetch, work)
        for rep in range(args.reps):
            order = list(VARIANTS) if rep % 2 == 0 else list(VARIANTS)[::-1]  # load drift cancels
            for name in order:
                size, decoder, prefetch = VARIANTS[name]
                res, acc = score_once(timed[size], decoder, prefetch, work)
                walls[name].append(res["wall_s"])
                accs[seeds[0]][name], results[name] = acc, res
        for s in seeds[1:]:
            for name, (size, decoder, prefetch) in VARIANTS.items():
                accs[s][name] = score_once(drives[s][size], decoder, prefetch, work)[1]
        decode_s = {}
        for size, ds in timed.items():
            did = ds.ids()[0]
            k = ds.intrinsics(did)
            for decoder in ("opencv", "auto"):
                decode_s[(size, decoder)] = statistics.median(
                    decode_only(ds.video_path(did), k, card.motion, decoder) for _ in range(args.reps))
        meta_videos = {f"{w}x{h}": {"bytes": ds.video_path(ds.ids()[0]).stat().st_size,
                                    "fps": ds.fps(ds.ids()[0])} for (w, h), ds in timed.items()}

    rows = []
    print(f"timed: one {args.seconds:g} s drive (seed {seeds[0]}), median of {args.reps}; r: mean over "
          f"{len(seeds)} drives (seeds {seeds[0]}-{seeds[-1]})")
    print(f"{'variant':36s} {'frames':>6s} {'wall s':>7s} {'best':>6s} {'x real':>7s} {'decode':>7s} "
          f"{'r vs IMU':>8s} {'r vs 320':>8s}")
    for name, (size, decoder, prefetch) in VARIANTS.items():
        acc, res = accs[seeds[0]][name], results[name]
        wall = statistics.median(walls[name])
        per_drive = [fidelity_row(accs[s][name], res, imus[s], accs[s][REFERENCE]) for s in seeds]
        r_imu = [a for a, _ in per_drive]
        r_ref = [b for _, b in per_drive]
        row = {"variant": name, "size": f"{size[0]}x{size[1]}", "decoder": "pyav" if decoder == "auto" and
               size[1] > card.motion.max_height_px else "opencv", "prefetch": prefetch,
               "frames": int(len(acc) + 1), "duration_s": res["duration_s"], "wall_s": wall,
               "wall_s_best": min(walls[name]), "walls_s": walls[name], "rtf": res["duration_s"] / wall,
               "rtf_best": res["duration_s"] / min(walls[name]),
               "decode_only_s": decode_s[(size, decoder)], "decode_share": decode_s[(size, decoder)] / wall,
               "r_vs_imu": float(np.mean(r_imu)), "r_vs_imu_per_drive": r_imu,
               "r_vs_320": float(np.mean(r_ref)), "r_vs_320_per_drive": r_ref,
               "a_z_identical_to_320_before": bool(size == (320, 240) and all(np.array_equal(
                   accs[s][name].a_z.to_numpy(), accs[s]["320x240 opencv serial (before)"].a_z.to_numpy(),
                   equal_nan=True) for s in seeds))}
        rows.append(row)
        print(f"{name:36s} {row['frames']:6d} {wall:7.2f} {row['wall_s_best']:6.2f} {row['rtf']:6.2f}x "
              f"{row['decode_share']:6.0%} {row['r_vs_imu']:8.3f} {row['r_vs_320']:8.3f}")
    by = {r["variant"]: r for r in rows}
    hd, small = by["1920x1080 pyav prefetch (default)"], by[REFERENCE]
    r_drop = small["r_vs_imu"] - hd["r_vs_imu"]
    checks = {"hd_rtf": hd["rtf"], "hd_rtf_ok": hd["rtf"] >= TARGET_RTF, "r_drop": r_drop,
              "r_drop_ok": r_drop <= MAX_R_DROP,
              "r_drop_vs_old_hd_path": by["1920x1080 opencv serial (before)"]["r_vs_imu"] - hd["r_vs_imu"],
              "small_bit_identical": by["320x240 opencv prefetch (default)"]["a_z_identical_to_320_before"]}
    print(f"\n1080p default: {hd['rtf']:.2f}x real time (target >= {TARGET_RTF:g}x); r vs IMU "
          f"{hd['r_vs_imu']:.3f} against 320x240's {small['r_vs_imu']:.3f} (drop {checks['r_drop']:+.3f}, "
          f"allowed {MAX_R_DROP}); 320x240 a_z bit-identical to before: {checks['small_bit_identical']}")
    load = os.getloadavg()
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "cpu_count": os.cpu_count(), "loadavg_after": load, "seconds": args.seconds, "reps": args.reps,
            "seeds": seeds, "videos": meta_videos, "codec": "H.264 yuv420p crf 23 superfast (h264lossy), 30 fps",
            "hd_source": "640x360 render upscaled to 1920x1080 by the generator, then encoded",
            "model": "bundled", "targets": {"rtf_1080p": TARGET_RTF, "max_r_drop": MAX_R_DROP}}
    atomic_write_text(args.out, json.dumps({"meta": meta, "rows": rows, "checks": checks}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
