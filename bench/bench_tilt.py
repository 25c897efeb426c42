"""Bench: camera tilt estimated from the video (features.horizon) against the simulator's truth.

Runs ``estimate_tilt`` on the first N test-split drives of a dataset (held out from tuning),
prints a table and a summary, and writes bench/results/tilt.json.

    python bench/bench_tilt.py [--data runs/bundle/data] [--n 30] [--split test]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from features.extract import working_frames, working_intrinsics
from features.horizon import TiltConfig, estimate_tilt
from features.motion import Intrinsics, MotionConfig

OUT = Path(__file__).parent / "results" / "tilt.json"


def run_drive(data: Path, r, cfg: TiltConfig) -> dict:
    k = Intrinsics(r.fx, r.fy, r.cx, r.cy, int(r.width), int(r.height), float(r.k1), float(r.k2))
    pk = working_intrinsics(k, MotionConfig())
    t0 = time.perf_counter()
    est = estimate_tilt(working_frames(data / "drives" / r.drive_id / r.video, k, pk), pk, float(r.fps), cfg)
    return {"drive": r.drive_id, "true_deg": float(r.cam_tilt_deg), "est_deg": est.tilt_deg,
            "err_deg": est.tilt_deg - float(r.cam_tilt_deg), "spread_deg": est.spread_deg, "n_pairs": est.n_pairs,
            "reliable": est.reliable, "why": est.why, "lens": r.lens, "overlay": r.overlay, "surface": r.surface,
            "fps": float(r.fps), "size": f"{int(r.width)}x{int(r.height)}", "seconds": time.perf_counter() - t0}


def summary(rows: list[dict]) -> dict:
    err = np.array([abs(x["err_deg"]) for x in rows], dtype=float)
    rel = np.array([x["reliable"] for x in rows], dtype=bool)
    er = err[rel]
    return {"n": len(rows), "share_reliable": float(rel.mean()),
            "median_abs_err_reliable_deg": float(np.median(er)) if len(er) else math.nan,
            "share_within_1deg_reliable": float(np.mean(er <= 1.0)) if len(er) else math.nan,
            "median_abs_err_all_deg": float(np.nanmedian(err)),
            "share_within_1deg_all": float(np.mean(np.nan_to_num(err, nan=np.inf) <= 1.0)),
            "seconds_per_drive": float(np.mean([x["seconds"] for x in rows]))}


def write_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2, default=float)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("runs/bundle/data"))
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--split", default="test")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    table = a.data / "meta" / "drives.parquet"
    if not table.exists():
        print(f"error: {table}: no drives table", file=sys.stderr)
        return 2
    d = pd.read_parquet(table)
    d = d[d["split"] == a.split].sort_values("drive_id").head(a.n)
    if d.empty:
        print(f"error: {table}: no drives in split {a.split!r}", file=sys.stderr)
        return 2
    cfg = TiltConfig()
    rows = []
    print(f"{'drive':12s} {'true':>6s} {'est':>6s} {'err':>6s} {'spread':>6s} {'rel':>3s} {'lens':8s} "
          f"{'overlay':10s} {'surface':16s}")
    for r in d.itertuples():
        x = run_drive(a.data, r, cfg)
        rows.append(x)
        print(f"{x['drive']:12s} {x['true_deg']:6.2f} {x['est_deg']:6.2f} {x['err_deg']:+6.2f} {x['spread_deg']:6.2f} "
              f"{'yes' if x['reliable'] else 'no':>3s} {x['lens']:8s} {x['overlay']:10s} {x['surface']:16s} {x['why']}",
              flush=True)
    s = summary(rows)
    print("summary:", ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in s.items()))
    write_atomic(a.out, {"config": cfg.__dict__, "data": str(a.data), "split": a.split, "summary": s, "drives": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
