"""`pipeline demo [--out DIR]`: the whole chain on a small default, in minutes.

generate -> features (with the Fig. 3/4 report) -> train (camera and IMU reference)
-> score a held-out drive's video. Every step resumes, so a rerun is quick; train and
score are redone in place, and a folder that is not a demo's is refused.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from pipeline import layout
from pipeline.config import check_int, load_generate_config
from pipeline.executor import Executor
from pipeline.features import FeaturesConfig, features, features_dir, print_table
from pipeline.generate import generate, override
from pipeline.io import InputError, read_parquet
from pipeline.score import score_video
from pipeline.train import print_metrics, train_stage

DEMO_DRIVES = 32
DEMO_DURATION_S = 25.0
DEMO_SEED = 7
METHOD = "dis"


def demo(out: Path, drives: int = DEMO_DRIVES, duration_s: float = DEMO_DURATION_S, workers: int | None = None) -> dict:
    out = Path(out)
    workers = workers or max(1, min(4, os.cpu_count() or 1))
    data, model, scored = out / "data", out / "model", out / "score"
    if out.is_dir() and any(out.iterdir()) and not (data / "drives").is_dir():
        # A rerun redoes train and score in place; a folder of something else is not touched.
        raise InputError(f"{out} exists and is not a demo folder (no data/drives); choose another --out")
    times = {}
    t0 = time.perf_counter()
    cfg = override(load_generate_config(None), "drive", "duration_s", duration_s)
    print(f"[1/4] generate: {drives} drives of {duration_s:g} s into {data}")
    manifest = generate(cfg, data, drives, DEMO_SEED, Executor(workers=workers))
    times["generate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    print(f"[2/4] features ({METHOD}): camera acceleration, windows, fidelity")
    results = features(data, [METHOD], FeaturesConfig(), Executor(workers=workers), report=True)
    print_table(results)
    times["features"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    print("[3/4] train: camera model and IMU reference")
    metrics = train_stage(data, model, METHOD, force=True)  # the demo folder is its own: reruns redo these
    print_metrics(metrics)
    times["train"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    test = manifest[manifest.split == "test"].drive_id.iloc[0]
    info = layout.InfoJson.load(data)
    video = layout.drive_dir(data, test) / info.video
    print(f"[4/4] score a held-out drive: {video}")
    res = score_video(video, model, scored, force=True)
    truth = read_parquet(layout.drive_dir(data, test) / "events.parquet", layout.SCHEMAS["events"])
    times["score"] = time.perf_counter() - t0
    ev = res["events"]
    print(f"  found {len(ev)} events; the drive has "
          f"{int(truth.label.isin(['bump', 'pothole']).sum())} bumps/potholes")
    for e in ev.itertuples():
        print(f"  {e.start_s:6.2f}-{e.end_s:6.2f} s {e.label:8s} ({e.confidence:.2f})")
    print("\nResults (seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in times.items()) + "):")
    print(f"  a drive, inspected:  pipeline inspect {layout.drive_dir(data, test)}")
    print(f"  camera vs IMU:       {features_dir(data, METHOD)}/fig3_timeline.png, fig4_spectrum.png, fidelity.json")
    print(f"  classifier:          {model}/metrics.json, {model}/confusion.png")
    print(f"  scored video:        {scored}/report.png, events.csv, windows.parquet, acceleration.parquet")
    return {"times": times, "metrics": metrics, "fidelity": results[METHOD], "score": res}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="generate, features, train and score on a small default")
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--drives", type=int, default=DEMO_DRIVES)
    p.add_argument("--duration", type=float, default=DEMO_DURATION_S, help="s per drive")
    p.add_argument("--workers", type=int, help="processes (default: cores, at most 4)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    n = check_int("--drives", args.drives, 3, 10_000)
    workers = None if args.workers is None else check_int("--workers", args.workers, 1, 256)
    demo(args.out, n, args.duration, workers)
    return 0
