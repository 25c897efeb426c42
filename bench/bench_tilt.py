"""Bench: camera tilt and roll estimated from the video (features.horizon) against the simulator's truth.

Runs ``estimate_tilt`` on the first N drives of a split (``all``: every split) of each dataset
given, prints a table and a summary per dataset, and writes bench/results/tilt.json. The
large-roll set comes from ``pipeline generate --config bench/roll_scenario.toml`` (roll +-8 deg).

    python bench/bench_tilt.py [--data runs/bundle/data] [--n 30] [--split test]
    python bench/bench_tilt.py --data runs/bundle/data runs/roll/data --split test all --az 1

With ``--az I``, the I-th dataset's drives are also run through the bundled model's motion
estimator twice, with the true mount and with the same mount unrolled, and the a_z
correlation with the camera-mount IMU (features.fidelity) is reported for both.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from features.extract import video_motion, working_frames, working_intrinsics
from features.fidelity import fidelity
from features.horizon import TiltConfig, estimate_tilt
from features.motion import Intrinsics, MotionConfig, acceleration
from pipeline.dataset import mount_of
from pipeline.features import FIDELITY_BAND, read_imu

OUT = Path(__file__).parent / "results" / "tilt.json"


def run_drive(data: Path, r, cfg: TiltConfig) -> dict:
    k = Intrinsics(r.fx, r.fy, r.cx, r.cy, int(r.width), int(r.height), float(r.k1), float(r.k2))
    pk = working_intrinsics(k, MotionConfig())
    t0 = time.perf_counter()
    est = estimate_tilt(working_frames(data / "drives" / r.drive_id / r.video, k, pk), pk, float(r.fps), cfg)
    roll = float(getattr(r, "cam_roll_deg", 0.0))
    return {"drive": r.drive_id, "true_deg": float(r.cam_tilt_deg), "est_deg": est.tilt_deg,
            "err_deg": est.tilt_deg - float(r.cam_tilt_deg), "spread_deg": est.spread_deg, "n_pairs": est.n_pairs,
            "reliable": est.reliable, "why": est.why, "true_roll_deg": roll, "est_roll_deg": est.roll_deg,
            "roll_err_deg": est.roll_deg - roll, "roll_spread_deg": est.roll_spread_deg,
            "roll_n_pairs": est.roll_n_pairs, "roll_reliable": est.roll_reliable, "roll_why": est.roll_why,
            "roll_used_deg": est.roll_used_deg, "yaw_deg": float(r.cam_yaw_deg),
            "lens": r.lens, "overlay": r.overlay, "surface": r.surface,
            "fps": float(r.fps), "size": f"{int(r.width)}x{int(r.height)}", "seconds": time.perf_counter() - t0}


def az_with_and_without_roll(data: Path, r, card) -> dict:
    """a_z r against the camera-mount IMU with the drive's true mount, and with it unrolled."""
    k = Intrinsics(r.fx, r.fy, r.cx, r.cy, int(r.width), int(r.height), float(r.k1), float(r.k2))
    imu = read_imu(data, r.drive_id)
    out = {"drive": r.drive_id, "true_roll_deg": float(r.cam_roll_deg)}
    for name, roll in (("true_roll", float(r.cam_roll_deg)), ("no_roll", 0.0)):
        mount = dataclasses.replace(mount_of(r), roll_deg=roll)
        motion, info, _ = video_motion(data / "drives" / r.drive_id / r.video, card.method, intrinsics=k,
                                       mount=mount, cfg=card.motion)
        acc = acceleration(motion, info.fps, mount, card.calibration_obj())
        f = fidelity(acc.t.to_numpy(), acc.a_z.to_numpy(), info.fps, imu.t.to_numpy(), imu.cam_acc_z.to_numpy(),
                     FIDELITY_BAND)
        out[f"r_{name}"] = float(f["r"])
        out[f"resid_px_{name}"] = float(np.nanmedian(motion.resid_px))
    return out


def _errors(rows: list[dict], err_key: str, rel_key: str, prefix: str) -> dict:
    err = np.array([abs(x[err_key]) for x in rows], dtype=float)
    rel = np.array([x[rel_key] for x in rows], dtype=bool)
    er = err[rel]
    return {f"{prefix}share_reliable": float(rel.mean()),
            f"{prefix}median_abs_err_reliable_deg": float(np.median(er)) if len(er) else math.nan,
            f"{prefix}max_abs_err_reliable_deg": float(np.max(er)) if len(er) else math.nan,
            f"{prefix}share_within_1deg_reliable": float(np.mean(er <= 1.0)) if len(er) else math.nan,
            f"{prefix}median_abs_err_all_deg": float(np.nanmedian(err)),
            f"{prefix}share_within_1deg_all": float(np.mean(np.nan_to_num(err, nan=np.inf) <= 1.0))}


def summary(rows: list[dict]) -> dict:
    return {"n": len(rows), **_errors(rows, "err_deg", "reliable", ""),
            **_errors(rows, "roll_err_deg", "roll_reliable", "roll_"),
            "seconds_per_drive": float(np.mean([x["seconds"] for x in rows]))}


def write_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2, default=float)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, nargs="+", default=[Path("runs/bundle/data")])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--split", nargs="+", default=["test"], help="one per --data (or one for all); all: every split")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--az", type=int, action="append", default=[],
                    help="index of a --data whose a_z r is compared with and without the true roll")
    a = ap.parse_args(argv)
    splits = a.split * len(a.data) if len(a.split) == 1 else a.split
    if len(splits) != len(a.data):
        print(f"error: --split: give one split or one per --data ({len(a.data)})", file=sys.stderr)
        return 2
    cfg = TiltConfig()
    sets = []
    for data, split in zip(a.data, splits, strict=True):
        table = data / "meta" / "drives.parquet"
        if not table.exists():
            print(f"error: {table}: no drives table", file=sys.stderr)
            return 2
        d = pd.read_parquet(table)
        d = (d if split == "all" else d[d["split"] == split]).sort_values("drive_id").head(a.n)
        if d.empty:
            print(f"error: {table}: no drives in split {split!r}", file=sys.stderr)
            return 2
        print(f"{data} ({split}):")
        print(f"{'drive':12s} {'true':>6s} {'est':>6s} {'err':>6s} {'spread':>6s} {'rel':>3s} "
              f"{'roll':>6s} {'est':>6s} {'err':>6s} {'spread':>6s} {'rel':>3s} {'lens':8s} "
              f"{'overlay':10s} {'surface':16s}")
        rows = []
        for r in d.itertuples():
            x = run_drive(data, r, cfg)
            rows.append(x)
            print(f"{x['drive']:12s} {x['true_deg']:6.2f} {x['est_deg']:6.2f} {x['err_deg']:+6.2f} "
                  f"{x['spread_deg']:6.2f} {'yes' if x['reliable'] else 'no':>3s} "
                  f"{x['true_roll_deg']:6.2f} {x['est_roll_deg']:6.2f} {x['roll_err_deg']:+6.2f} "
                  f"{x['roll_spread_deg']:6.2f} {'yes' if x['roll_reliable'] else 'no':>3s} "
                  f"{x['lens']:8s} {x['overlay']:10s} {x['surface']:16s} {x['why']} {x['roll_why']}", flush=True)
        s = summary(rows)
        print("summary:", ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in s.items()))
        sets.append({"data": str(data), "split": split, "summary": s, "drives": rows})
        if len(sets) - 1 in a.az:
            from pipeline.scoring import load_model

            card = load_model(None).card
            az = []
            for r in d.itertuples():
                az.append(az_with_and_without_roll(data, r, card))
                x = az[-1]
                print(f"a_z r {x['drive']:12s} roll {x['true_roll_deg']:+6.2f}: true roll {x['r_true_roll']:.3f} "
                      f"(resid {x['resid_px_true_roll']:.3f} px), unrolled {x['r_no_roll']:.3f} "
                      f"(resid {x['resid_px_no_roll']:.3f} px)", flush=True)
            sets[-1]["a_z_r"] = {"drives": az, "mean_r_true_roll": float(np.nanmean([x["r_true_roll"] for x in az])),
                                 "mean_r_no_roll": float(np.nanmean([x["r_no_roll"] for x in az]))}
            print(f"a_z r mean: true roll {sets[-1]['a_z_r']['mean_r_true_roll']:.3f}, "
                  f"unrolled {sets[-1]['a_z_r']['mean_r_no_roll']:.3f}")
    write_atomic(a.out, {"config": cfg.__dict__, "sets": sets})
    return 0


if __name__ == "__main__":
    sys.exit(main())
