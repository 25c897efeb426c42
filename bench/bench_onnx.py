"""Benchmark: `pipeline score --runtime torch` against `--runtime onnx`, peak memory and time.

    python bench/bench_onnx.py                      # a 60 s simulated drive at 320x240, 3 repetitions
    python bench/bench_onnx.py --duration 20 --reps 2

Needs the [onnx] extra and pipeline/bundled/model.onnx (`pipeline export --model
pipeline/bundled --out pipeline/bundled/model.onnx`). Every figure comes from its own child
process: a small runner starts the command, waits for it and reports
``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``, the peak resident memory of that one
command, and its wall time. The repetitions alternate the runtimes so a busy machine slows
both alike; the table gives medians and the onnx / torch ratios of the same run. Measured:

- ``score``: the whole command on one simulated drive (bundled model, --force each time);
- ``import``: ``import torch`` against ``import onnxruntime`` (and a bare interpreter);
- ``predict``: the net alone on an hour of random steps (72,000 at 20 Hz), after loading it.

Writes bench/results/onnx.json.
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
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import layout  # noqa: E402
from pipeline.io import atomic_write_text  # noqa: E402

RUNTIMES = ("torch", "onnx")
#: Runs ``sys.argv[1:]`` as a child and prints its peak RSS (kB, Linux) and wall time (s) as JSON.
RUNNER = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
rc = subprocess.run(sys.argv[1:]).returncode
wall = time.perf_counter() - t0
print(json.dumps({"rc": rc, "wall_s": wall, "peak_kb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""
PREDICT = """
import sys, time
import numpy as np, pandas as pd
from pipeline.scoring import load_model
model = load_model(None, sys.argv[1])
rng = np.random.default_rng(0)
n = 72000
df = pd.DataFrame({c: rng.standard_normal(n) for c in model.normaliser.channels})
df.insert(0, "t", np.arange(n) / 20.0)
t0 = time.perf_counter()
model.predict(df)
print(f"predict_s {time.perf_counter() - t0:.4f}", file=sys.stderr)
"""
DRIVE = """
[camera]
width = 320
height = 240
[variety]
enabled = false
[imaging]
enabled = false
"""


def measure(cmd: list[str]) -> dict:
    """Peak RSS (MB) and wall time (s) of ``cmd`` in a child of a fresh runner process."""
    proc = subprocess.run([sys.executable, "-c", RUNNER, *cmd], capture_output=True, text=True,
                          env={**os.environ, "MUJOCO_GL": "egl", "TQDM_DISABLE": "1"})
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    if res["rc"] != 0:
        raise SystemExit(f"error: {' '.join(cmd)} failed:\n{proc.stderr}")
    out = {"peak_mb": res["peak_kb"] / 1024, "wall_s": res["wall_s"]}
    for line in proc.stderr.splitlines():
        if line.startswith("predict_s "):
            out["predict_s"] = float(line.split()[1])
    return out


def drive_video(work: Path, duration_s: float) -> Path:
    """One simulated drive of ``duration_s`` at 320x240 (the bundled model's camera), made once."""
    data = work / f"drive-{duration_s:g}s"
    video = data / "drives" / "drive_00000" / "video.mp4"
    if not video.is_file():
        work.mkdir(parents=True, exist_ok=True)
        (work / "drive.toml").write_text(DRIVE)
        subprocess.run([sys.executable, "-m", "pipeline", "-q", "generate", "--out", str(data), "--drives", "1",
                        "--seed", "5", "--config", str(work / "drive.toml"), "--duration", str(duration_s)],
                       check=True, env={**os.environ, "MUJOCO_GL": "egl"})
    return video


def summary(runs: dict[str, list[dict]]) -> dict:
    med = {k: {m: statistics.median(r[m] for r in v) for m in v[0]} for k, v in runs.items()}
    return {"median": med, "runs": runs}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=60.0, help="s of simulated drive to score")
    p.add_argument("--reps", type=int, default=3, help="repetitions of each measurement")
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "bench-onnx", help="where the drive is kept")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "onnx.json")
    args = p.parse_args()
    if not layout.ONNX_MODEL.at(layout.BUNDLED_MODEL_DIR).is_file():
        raise SystemExit("error: no pipeline/bundled/model.onnx; run `pipeline export --model pipeline/bundled "
                         "--out pipeline/bundled/model.onnx`")
    video = drive_video(args.work, args.duration)
    py = [sys.executable]
    score, imports, predict = {r: [] for r in RUNTIMES}, {k: [] for k in ("python", "torch", "onnxruntime")}, \
        {r: [] for r in RUNTIMES}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.reps):
            for r in RUNTIMES if i % 2 == 0 else RUNTIMES[::-1]:
                score[r].append(measure([*py, "-m", "pipeline", "-q", "score", str(video), "--out",
                                         str(Path(tmp) / r), "--force", "--runtime", r]))
                predict[r].append(measure([*py, "-c", PREDICT, r]))
            for k in imports:
                imports[k].append(measure([*py, "-c", "pass" if k == "python" else f"import {k}"]))
    result = {"meta": {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                       "cpu_count": os.cpu_count(), "video": str(video), "duration_s": args.duration,
                       "size": "320x240", "reps": args.reps, "model": "bundled (model.pt / model.onnx)"},
              "score": summary(score), "import": summary(imports), "predict_1h": summary(predict)}
    s, im, pr = result["score"]["median"], result["import"]["median"], result["predict_1h"]["median"]
    result["ratios_onnx_to_torch"] = {
        "score_peak_mb": s["onnx"]["peak_mb"] / s["torch"]["peak_mb"],
        "score_wall_s": s["onnx"]["wall_s"] / s["torch"]["wall_s"],
        "import_peak_mb": im["onnxruntime"]["peak_mb"] / im["torch"]["peak_mb"],
        "import_wall_s": im["onnxruntime"]["wall_s"] / im["torch"]["wall_s"],
        "predict_1h_s": pr["onnx"]["predict_s"] / pr["torch"]["predict_s"],
        "predict_1h_peak_mb": pr["onnx"]["peak_mb"] / pr["torch"]["peak_mb"]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=2))
    ratio = result["ratios_onnx_to_torch"]
    print(f"{args.duration:g} s drive at 320x240, {args.reps} repetitions, medians ({os.cpu_count()} cores)")
    print(f"{'measurement':34s} {'torch':>16s} {'onnx':>16s} {'onnx/torch':>11s}")
    rows = [("score: peak RSS (MB)", s["torch"]["peak_mb"], s["onnx"]["peak_mb"], ratio["score_peak_mb"]),
            ("score: wall (s)", s["torch"]["wall_s"], s["onnx"]["wall_s"], ratio["score_wall_s"]),
            ("import only: peak RSS (MB)", im["torch"]["peak_mb"], im["onnxruntime"]["peak_mb"],
             ratio["import_peak_mb"]),
            ("import only: wall (s)", im["torch"]["wall_s"], im["onnxruntime"]["wall_s"], ratio["import_wall_s"]),
            ("net on 1 h of steps: predict (s)", pr["torch"]["predict_s"], pr["onnx"]["predict_s"],
             ratio["predict_1h_s"]),
            ("net on 1 h of steps: peak RSS (MB)", pr["torch"]["peak_mb"], pr["onnx"]["peak_mb"],
             ratio["predict_1h_peak_mb"])]
    for name, a, b, q in rows:
        print(f"{name:34s} {a:16.2f} {b:16.2f} {q:11.2f}")
    print(f"bare python: {im['python']['peak_mb']:.1f} MB, {im['python']['wall_s']:.2f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
