"""Benchmark: how much a camera model loses on degraded copies of the same videos.

    python bench/bench_robustness.py --data runs/bundle/data [--model MODEL] [--drives 12] [--workers 2]

Each test drive's original video is scored as `pipeline evaluate` scores it (``score``'s
core, with the drive's recorded camera), then re-written through OpenCV with one
perturbation (none: the re-write alone, through BGR and back; sensor noise; a brightness
change; lossy MPEG-4 re-encoding) and scored again; all are judged against the drive's exact
labels (``pipeline.judge``). MODEL defaults to the bundled model; ``runs/bundle/data`` is
where `pipeline bundle` makes its dataset. Prints a table of step macro-F1, class-blind
defect event F1, false events per smooth hour and the unknown share per copy, each with its
loss against the original scored in the same run, and writes bench/results/robustness.json.
Target: at most 0.03 macro-F1 lost.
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
from pipeline import layout  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.config import ConfigError, check_int  # noqa: E402
from pipeline.evaluate import evaluate_task, flat_row, scored_tables  # noqa: E402
from pipeline.executor import Executor, run_tasks  # noqa: E402
from pipeline.io import InputError, atomic_write_text, file_sha256  # noqa: E402
from pipeline.judge import judge  # noqa: E402
from pipeline.scoring import CameraSpec, load_model  # noqa: E402
from pipeline.sequences import true_defects  # noqa: E402

ORIGINAL = "original"  # the dataset's own video, not re-written: what every loss is against
PERTURBATIONS = {  # uint8 BGR frame in, uint8 out
    "re-write only": lambda f, rng: f,
    "noise sigma 6": lambda f, rng: np.clip(f + rng.normal(0, 6, f.shape), 0, 255).astype(np.uint8),
    "brightness x0.6": lambda f, rng: cv2.convertScaleAbs(f, alpha=0.6),
    "brightness x1.4": lambda f, rng: cv2.convertScaleAbs(f, alpha=1.4),
    "mp4v re-encode": lambda f, rng: f,  # the writer below is lossy for this one
}
TARGET_LOSS = 0.03  # macro-F1


def rewrite(src: Path, dst: Path, name: str, seed: int = 0) -> None:
    """``src`` decoded by OpenCV (to BGR), each frame through PERTURBATIONS[name], written into
    ``dst`` as FFV1 (lossless from BGR on, though the colour round trip moves grey levels by
    about 0.8 on average) or, for the mp4v re-encode, MPEG-4; at the source's frame rate."""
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


def perturbed_score(src: str, name: str, video: str, model_dir: str, out: str, camera: CameraSpec) -> str:
    """One drive's video perturbed (``name`` ORIGINAL: as it is), then scored into ``out``
    as `pipeline evaluate` scores a drive (runs in a worker)."""
    if name == ORIGINAL:
        return evaluate_task(src, model_dir, out, camera, True)
    rewrite(Path(src), Path(video), name)
    try:
        return evaluate_task(video, model_dir, out, camera, True)
    finally:
        Path(video).unlink()


FIGURES = ("macro_f1", "event_f1", "false_per_smooth_hour", "unknown_share")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a dataset with test drives the model never saw")
    p.add_argument("--model", type=Path, help="model folder (default: the bundled model)")
    p.add_argument("--drives", type=int, help="the first N test drives (default: all)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/robustness.json")
    args = p.parse_args()
    try:  # bad input: one line, before any video work
        check_int("--workers", args.workers, 1, 64)
        if args.drives is not None:
            check_int("--drives", args.drives, 1, 100000)
        ds = Dataset.open(args.data)
        model = load_model(args.model)
        ids = ds.ids("test")[:args.drives]
        if not ids:
            raise InputError(f"--data {args.data}: no test drives")
        n_true = len(true_defects(ds, ids))
        if not n_true:  # event F1 is undefined without a bump or pothole to find
            raise InputError(f"--drives: the first {len(ids)} test drives hold no bump or pothole; take more")
    except (ConfigError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in (ORIGINAL, *PERTURBATIONS):
            slug = name.replace(" ", "_")
            folder = Path(tmp) / slug
            ext = "mp4" if name == "mp4v re-encode" else "mkv"
            tasks = [(str(ds.video_path(did)), name, str(Path(tmp) / f"{did}.{slug}.{ext}"),
                      str(model.path.parent), str(folder / layout.EVAL_DRIVE.format(drive_id=did)),
                      CameraSpec(ds.intrinsics(did), ds.mount(did))) for did in ids]
            run_tasks(perturbed_score, tasks, Executor(workers=args.workers), ds.root)
            row = flat_row("copy", name, len(ids), judge(*scored_tables(ds, ids, folder)))
            results[name] = {k: row[k] for k in FIGURES}
            print(f"{name:>16}: macro-F1 {row['macro_f1']:.3f}, event F1 {row['event_f1']:.3f}", flush=True)
    base = results[ORIGINAL]
    losses = {n: {k: base[k] - r[k] for k in ("macro_f1", "event_f1")} for n, r in results.items()}
    print(f"\n{'copy':>16} {'macro-F1':>8} {'lost':>6} {'event F1':>8} {'lost':>6} {'false/h':>7} "
          f"{'unknown':>7}")
    for n, r in results.items():
        print(f"{n:>16} {r['macro_f1']:8.3f} {losses[n]['macro_f1']:+6.3f} {r['event_f1']:8.3f} "
              f"{losses[n]['event_f1']:+6.3f} {r['false_per_smooth_hour']:7.0f} {r['unknown_share']:7.0%}")
    worst = max(v["macro_f1"] for v in losses.values())
    verdict = "MET" if worst <= TARGET_LOSS else "NOT MET"
    print(f"largest macro-F1 loss {worst:.3f} (target <= {TARGET_LOSS}): {verdict}")
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"), "data": str(args.data),
            "model_sha256": file_sha256(model.path), "test_drives": ids, "true_defects": n_true}
    atomic_write_text(args.out, json.dumps({"meta": meta, "results": results, "losses": losses,
                                            "largest_loss": worst}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
