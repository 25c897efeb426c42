"""`pipeline demo [--out DIR]`: the whole chain on a small default, in minutes.

generate -> features (with the Fig. 3/4 report) -> train (camera and IMU reference)
-> score a held-out drive's video with the demo's own model and, beside it, with the
bundled default model (trained on a far larger varied dataset), each step run as its own
verb through the CLI, so the demo uses exactly the files and checks a user's commands do.
Every step resumes, so a rerun is quick; a folder that is not a demo's is refused.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import pandas as pd

from pipeline import layout
from pipeline.config import check_int
from pipeline.dataset import Dataset
from pipeline.io import InputError, atomic_write_text

DEMO_DRIVES = 24
DEMO_DURATION_S = 20.0
DEMO_SEED = 7
METHOD = "dis"
#: 16 training drives: each drawn 10 times an epoch for enough optimiser steps; one member.
DEMO_TRAIN = "[train]\nensemble = 1\ndraws_per_epoch = 10\n"


def demo(out: Path, drives: int = DEMO_DRIVES, duration_s: float = DEMO_DURATION_S, workers: int | None = None,
         quiet: bool = False) -> dict:
    from pipeline.cli import run_verb

    out = Path(out)
    workers = workers or max(1, min(4, os.cpu_count() or 1))
    data, model, scored, scored_bundled = out / "data", out / "model", out / "score", out / "score_bundled"
    if out.is_dir() and any(out.iterdir()) and not (data / "drives").is_dir():
        # A rerun redoes train and score in place; a folder of something else is not touched.
        raise InputError(f"{out} exists and is not a demo folder (no data/drives); choose another --out")
    times = {}

    def step(name: str, title: str, argv: list[str]) -> None:
        if not quiet:
            print(title)
        t0 = time.perf_counter()
        run_verb(argv, quiet)
        times[name] = time.perf_counter() - t0

    w = ["--workers", str(workers)]
    step("generate", f"[1/4] generate: {drives} drives of {duration_s:g} s into {data}",
         ["generate", "--out", str(data), "--drives", str(drives), "--seed", str(DEMO_SEED),
          "--duration", str(duration_s), *w])
    step("features", f"[2/4] features ({METHOD}): camera acceleration, windows, fidelity",
         ["features", "--data", str(data), "--method", METHOD, "--report", *w])
    # The demo folder is its own: train and score replace their earlier results when the inputs changed.
    # One ensemble member keeps the demo within its 10 minutes; the bundled model has three.
    recipe = out / "train.toml"
    atomic_write_text(recipe, DEMO_TRAIN)
    step("train", "[3/4] train: camera model and IMU reference",
         ["train", "--data", str(data), "--out", str(model), "--method", METHOD, "--config", str(recipe), "--force"])
    ds = Dataset.open(data)
    test = demo_drive(ds)
    video = ds.video_path(test)
    step("score", f"[4/4] score a held-out drive: {video}",
         ["score", str(video), "--model", str(model), "--out", str(scored), "--force"])
    bundled = _bundled_ok(quiet)
    track = layout.TRACK_GPX.at(data, drive_id=test)
    gps = ["--gps", str(track)] if track.is_file() else []  # the drive's simulated receiver: a map too
    if bundled:
        what = "      ... and with the bundled default model" + (" and the drive's GPS track" if gps else "")
        step("score_bundled", what, ["score", str(video), "--out", str(scored_bundled), "--force", *gps])

    truth = ds.events(test)
    defects = truth[truth.label.isin(layout.DEFECTS)]
    found = pd.read_csv(layout.SCORE_EVENTS.at(scored))
    if not quiet:
        print(f"  the drive has {len(defects)} bumps/potholes: "
              + ", ".join(f"{e.label} {100 * e.amplitude_m:.1f} cm at {e.t_front:.2f} s" for e in defects.itertuples()))
        for name, folder in [("demo model", scored)] + ([("bundled model", scored_bundled)] if bundled else []):
            ev = pd.read_csv(layout.SCORE_EVENTS.at(folder))
            d = ev[ev.label.isin(layout.DEFECTS)]
            print(f"  {name:>13} found: " + (", ".join(f"{e.label} {e.severity_cm:.1f} cm at {e.t_s:.2f} s"
                                                       for e in d.itertuples()) or "no bumps or potholes")
                  + f"; {int((ev.label == 'rough').sum())} rough stretches")
        print("\nResults (seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in times.items()) + "):")
        print(f"  a drive, inspected:  pipeline inspect {ds.drive_dir(test)}")
        print(f"  camera vs IMU:       {ds.features_dir(METHOD)}/fig3_timeline.png, fig4_spectrum.png, fidelity.json")
        print(f"  detector:            {model}/metrics.json, {model}/confusion.png")
        print(f"  scored video:        {scored}/report.png, events.csv, steps.parquet, acceleration.parquet"
              + (f"; bundled model's in {scored_bundled}" if bundled else ""))
        if bundled and gps:
            print(f"  on the map:          {scored_bundled}/map.png, events.geojson, track.geojson")
    metrics = json.loads(layout.METRICS.at(model).read_text())
    fidelity = json.loads(layout.FIDELITY.at(data, method=METHOD).read_text())
    return {"times": times, "metrics": metrics, "fidelity": fidelity, "events": found, "video": str(video)}


def demo_drive(ds: Dataset) -> str:
    """The held-out drive the demo scores: one in daylight (a dusk drive's flow is mostly
    unusable, so it would show little) with the most labeled events."""
    test = ds.drives[ds.drives.split == "test"]
    ascending = {"dusk": True, "n_events": False}
    keys = [k for k in ascending if k in test]
    test = test.sort_values(keys, ascending=[ascending[k] for k in keys], kind="stable")
    return str(test.drive_id.iloc[0])


def _bundled_ok(quiet: bool) -> bool:
    """Whether the bundled model loads; if it does not (missing, or from another roadvib),
    the demo says so and goes on with its own model alone."""
    from pipeline.scoring import load_model

    try:
        load_model(None)
    except InputError as exc:
        if not quiet:
            print(f"      (no side-by-side with the bundled model: {exc})")
        return False
    return True


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="generate, features, train and score on a small default")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="demo folder")
    p.add_argument("--drives", type=int, default=DEMO_DRIVES, help="simulated drives")
    p.add_argument("--duration", type=float, default=DEMO_DURATION_S, help="seconds per drive")
    p.add_argument("--workers", type=int, help="processes (default: cores, at most 4)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    n = check_int("--drives", args.drives, 3, 10_000)
    workers = None if args.workers is None else check_int("--workers", args.workers, 1, 256)
    demo(args.out, n, args.duration, workers, quiet=getattr(args, "quiet", False))
    return 0
