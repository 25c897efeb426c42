"""Benchmark: how much step macro-F1 the camera model loses on degraded videos.

    python bench/bench_robustness.py --data runs/demo/data --model runs/demo/model

Each test drive's video is re-written with one perturbation (sensor noise, a brightness
change, lossy MPEG-4 re-encoding), scored with ``pipeline score``'s core, and the steps
compared with the drive's true labels. Target: at most 0.03 macro-F1 lost.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim  # noqa: E402,F401,I001  (MUJOCO_GL before mujoco)
from models.metrics import window_metrics  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.io import atomic_write_text  # noqa: E402
from pipeline.scoring import score_video  # noqa: E402
from pipeline.sequences import drive_labels  # noqa: E402

PERTURBATIONS = {  # uint8 BGR frame in, uint8 out
    "none": lambda f, rng: f,
    "noise sigma 6": lambda f, rng: np.clip(f + rng.normal(0, 6, f.shape), 0, 255).astype(np.uint8),
    "brightness x0.6": lambda f, rng: cv2.convertScaleAbs(f, alpha=0.6),
    "brightness x1.4": lambda f, rng: cv2.convertScaleAbs(f, alpha=1.4),
    "mp4v re-encode": lambda f, rng: f,  # the writer below is lossy for this one
}


def rewrite(src: Path, dst: Path, name: str, seed: int = 0) -> None:
    cap = cv2.VideoCapture(str(src))
    fps = cap.get(cv2.CAP_PROP_FPS)
    rng = np.random.default_rng(seed)
    writer = None
    lossless = name != "mp4v re-encode"
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if writer is None:
            h, w = frame.shape[:2]
            fourcc = cv2.VideoWriter_fourcc(*("FFV1" if lossless else "mp4v"))
            writer = cv2.VideoWriter(str(dst), fourcc, fps, (w, h))
        writer.write(PERTURBATIONS[name](frame, rng))
    cap.release()
    writer.release()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--model", type=Path, help="model folder (default: the bundled model)")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/robustness.json")
    args = p.parse_args()
    ds = Dataset.open(args.data)
    test = ds.drives[ds.drives.split == "test"]
    if test.empty:
        raise SystemExit(f"{args.data}: no test drives")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        for name in PERTURBATIONS:
            true, pred = [], []
            for d in test.itertuples():
                video = Path(tmp) / f"{d.drive_id}.{'mp4' if name == 'mp4v re-encode' else 'mkv'}"
                rewrite(ds.video_path(d.drive_id), video, name)
                score_video(video, args.model, out, progress=False, force=True)
                w = layout.SCORE_STEPS.read(out)
                y = drive_labels(ds, d.drive_id, w.t.to_numpy()).y.to_numpy()
                keep = (w.label != "unknown").to_numpy()
                true += [layout.CLASSES[i] for i in y[keep]]
                pred += list(w.label[keep])
            results[name] = window_metrics(true, pred, layout.CLASSES)["macro_f1"]
            print(f"{name:18s} macro-F1 {results[name]:.3f}  lost {results['none'] - results[name]:+.3f}", flush=True)
    worst = max(results["none"] - v for v in results.values())
    print(f"largest loss {worst:.3f} (target <= 0.03): {'MET' if worst <= 0.03 else 'NOT MET'}")
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "data": str(args.data),
            "model": str(args.model), "test_drives": list(test.drive_id)}
    atomic_write_text(args.out, json.dumps({"meta": meta, "macro_f1": results, "largest_loss": worst}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
