"""Benchmark: training wall time on a dataset and the scoring real-time factor.

    python bench/bench_train.py --data runs/demo/data

Trains the camera model (the default ensemble, or the [train] table of ``--config``) on
the dataset's windows and scores each test drive's video; prints a table and writes
bench/results/train.json (``--out``).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim  # noqa: E402,F401,I001  (MUJOCO_GL before mujoco)
from features.extract import DEFAULT_METHOD  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.io import atomic_write_text  # noqa: E402
from pipeline.scoring import score_video  # noqa: E402
from pipeline.train import load_train_config, train_stage  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--method", default=DEFAULT_METHOD)
    p.add_argument("--config", type=Path, help="recipe TOML; its [train] table (default: TrainConfig())")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/train.json")
    args = p.parse_args()
    ds = Dataset.open(args.data)
    cfg = load_train_config(args.config)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        metrics = train_stage(args.data, Path(tmp) / "model", args.method, cfg, with_imu=False, progress=False)
        train_s = time.perf_counter() - t0
        rows = []
        for did in ds.ids("test"):
            res = score_video(ds.video_path(did), Path(tmp) / "model", Path(tmp) / "score" / did, progress=False)
            rows.append({"drive_id": did, "duration_s": res["duration_s"], "wall_s": res["wall_s"],
                         "rtf": res["rtf"]})
    n_train = metrics["drives"]["train"]
    print(f"training: {train_s:.1f} s wall for {n_train} train drives "
          f"(camera, ensemble of {cfg.ensemble}, {metrics['camera']['epochs_run']} epochs over its members)")
    for r in rows:
        print(f"score {r['drive_id']}: {r['duration_s']:.1f} s of video in {r['wall_s']:.1f} s "
              f"= {r['rtf']:.1f}x real time")
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "cpu_count": os.cpu_count(),
            "data": str(args.data), "method": args.method, "train": dataclasses.asdict(cfg)}
    result = {"meta": meta, "train_wall_s": train_s, "train_drives": n_train, "score": rows}
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
