"""Benchmark: counting a video's frames by decoding them against counting its packets.

    python bench/bench_validate.py                      # 4 drives x 20 s at 320x240, made here
    python bench/bench_validate.py --data runs/demo/data --reps 5

`pipeline validate` checks each video's frame count against the manifest. It counts
packets with PyAV (``features.video.container_info``) instead of decoding every frame.
This bench times both on the same files in the same run. Decoding is a ``cap.grab()``
loop in OpenCV: grab decodes each frame but skips the BGR conversion that ``read`` adds.
Each repetition times the whole file set with both counters, and the order flips every
repetition (decode first, then packets first), so a drift in machine load cancels. One
untimed warm-up pass fills the page cache and imports PyAV. The figure is the ratio of
the median times, decode / packets. A whole ``pipeline.validate.validate(root)`` call
(schemas, fingerprints with SHA-256, manifest against folders) is timed too. With no
``--data``, a dataset is generated in a temporary folder and removed at the end.
Results go to bench/results/validate.json (``--out``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from features.video import container_info  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.io import atomic_write_text  # noqa: E402
from pipeline.validate import validate  # noqa: E402


def decoded_frames(path: Path) -> int:
    """Frames of ``path`` counted by decoding every one (OpenCV ``grab``)."""
    cap = cv2.VideoCapture(str(path))
    n = 0
    try:
        while cap.grab():
            n += 1
    finally:
        cap.release()
    return n


def packet_frames(path: Path) -> int:
    """Frames of ``path`` counted from its video packets (PyAV, no decoding)."""
    return container_info(path).n_frames


COUNTERS = {"decode (cv2 grab)": decoded_frames, "packets (PyAV)": packet_frames}


def time_counter(count, videos: list[Path]) -> tuple[float, list[int]]:
    """Wall seconds to count the frames of every video, and the counts."""
    t0 = time.perf_counter()
    counts = [count(v) for v in videos]
    return time.perf_counter() - t0, counts


def generate(out: Path, drives: int, duration: float, size: tuple[int, int]) -> None:
    cfg = out.parent / "scenario.toml"
    cfg.write_text(f"[camera]\nwidth = {size[0]}\nheight = {size[1]}\n[variety]\nenabled = false\n")
    cmd = [sys.executable, "-m", "pipeline", "--quiet", "generate", "--out", str(out), "--drives", str(drives),
           "--seed", "3", "--duration", str(duration), "--config", str(cfg)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")


def measure(root: Path, reps: int) -> dict:
    ds = Dataset.open(root)
    videos = [ds.video_path(did) for did in ds.ids()]
    expected = [int(n) for n in ds.drives.n_frames]
    names = list(COUNTERS)
    for name in names:  # warm-up: page cache, PyAV import
        time_counter(COUNTERS[name], videos)
    times: dict[str, list[float]] = {name: [] for name in names}
    for rep in range(reps):
        for name in names if rep % 2 == 0 else names[::-1]:
            sec, counts = time_counter(COUNTERS[name], videos)
            if counts != expected:
                raise SystemExit(f"{name}: counted {counts} frames, the manifest says {expected}")
            times[name].append(sec)
    validate_s = []
    for _ in range(reps):
        t0 = time.perf_counter()
        problems = validate(root)
        validate_s.append(time.perf_counter() - t0)
        if problems:
            raise SystemExit(f"{root}: validate found problems:\n" + "\n".join(problems))
    return {"videos": len(videos), "frames": sum(expected), "sizes": sorted(set(ds.drives.width.astype(str) + "x"
                                                                           + ds.drives.height.astype(str))),
            "fps": sorted(set(ds.drives.fps.astype(float))),
            "video_bytes": int(ds.drives.video_bytes.sum()), "times_s": times, "validate_s": validate_s}


def print_table(res: dict) -> None:
    n, frames = res["videos"], res["frames"]
    print(f"{n} videos, {frames} frames, {', '.join(res['sizes'])} at {res['fps']} Hz, "
          f"{res['video_bytes'] / 1e6:.1f} MB; {len(res['validate_s'])} repetitions")
    print(f"{'counter':>20} {'median s':>9} {'min s':>7} {'ms/video':>9} {'frames/s':>10}")
    rows = {**res["times_s"], "validate(root)": res["validate_s"]}
    for name, secs in rows.items():
        med = statistics.median(secs)
        print(f"{name:>20} {med:9.3f} {min(secs):7.3f} {1e3 * med / n:9.1f} {frames / med:10.0f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, help="dataset folder (default: generate one in a temporary folder)")
    p.add_argument("--drives", type=int, default=4, help="drives to generate without --data")
    p.add_argument("--duration", type=float, default=20.0, help="s per generated drive")
    p.add_argument("--size", default="320x240", help="WxH px of generated drives")
    p.add_argument("--reps", type=int, default=5, help="repetitions of each timing")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "validate.json")
    args = p.parse_args()
    if args.reps < 1:
        raise SystemExit("--reps must be at least 1")
    with tempfile.TemporaryDirectory() as tmp:
        root = args.data
        if root is None:
            root = Path(tmp) / "data"
            size = tuple(int(v) for v in args.size.lower().split("x"))
            t0 = time.perf_counter()
            generate(root, args.drives, args.duration, size)
            print(f"generated {args.drives} drives x {args.duration:g} s at {args.size} in "
                  f"{time.perf_counter() - t0:.0f} s")
        res = measure(root, args.reps)
    print_table(res)
    med = {name: statistics.median(secs) for name, secs in res["times_s"].items()}
    decode, packets = med["decode (cv2 grab)"], med["packets (PyAV)"]
    ratio = decode / packets
    validate_med = statistics.median(res["validate_s"])
    print(f"decode / packets: {ratio:.1f}x; validate(root) takes {validate_med:.3f} s "
          f"({validate_med / packets:.1f}x the packet count alone)")
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "cpu_count": os.cpu_count(),
            "data": str(args.data) if args.data else f"generated: {args.drives} drives x {args.duration:g} s, seed 3",
            "reps": args.reps, "opencv": cv2.__version__}
    result = {"meta": meta, **res, "median_s": med, "validate_median_s": validate_med,
              "ratio_decode_over_packets": ratio}
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
