"""Bench: live scoring (`score --live`) against the same videos scored as files.

Two parts, both on held-out test drives of a dataset (default: the bundled model's):

1. **Decisions.** Each of the first N test drives is scored as a file (``score_video``) and
   live (``score_live``, read as fast as it is consumed, so the machine's speed plays no
   part) at each ``--lags`` value. Reported: defect F1 against the simulator's truth for
   both, the live events' agreement with the file's (precision and recall of live against
   file, same class within 0.2 s), and the decision delay in stream time (s from a
   defect's front-axle crossing to the frame at which it was decided).
2. **Real time.** ``--realtime`` drives are read at their own frame rate (the tilt given, as
   a calibrated camera would be): frames dropped, the real-time factor of the work, and the
   latency from the arrival of a crossing's frame to its printed line.

    python bench/bench_live.py [--data runs/bundle/data] [--n 10] [--lags 0.6 1.0 1.5]
                               [--realtime drive_00037 drive_00051]

Prints a table and writes bench/results/live.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.metrics import event_metrics, match_events  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.camera_setup import CameraOptions  # noqa: E402
from pipeline.dataset import Dataset  # noqa: E402
from pipeline.io import atomic_write_text, file_sha256  # noqa: E402
from pipeline.live import LiveConfig  # noqa: E402
from pipeline.live_score import score_live  # noqa: E402
from pipeline.scoring import score_video  # noqa: E402
from pipeline.sequences import true_defects  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "live.json"
AGREE_S = 0.2


def defects(events: pd.DataFrame, did: str) -> pd.DataFrame:
    d = events[events.label.isin(layout.DEFECTS)].copy()
    d["drive_id"] = did
    return d


def agreement(live: pd.DataFrame, file: pd.DataFrame) -> dict:
    """Live events against the file's, taken as the reference."""
    ref = file.rename(columns={"t_s": "t_front"})[["drive_id", "label", "t_front"]]
    pairs = match_events(live[["drive_id", "label", "t_s"]], ref, AGREE_S)
    return {"precision": len(pairs) / len(live) if len(live) else None,
            "recall": len(pairs) / len(ref) if len(ref) else None, "n_live": int(len(live)), "n_file": int(len(ref))}


def decisions(ds: Dataset, ids: list[str], lags: list[float], work: Path) -> dict:
    truth = true_defects(ds, ids)
    file_events, live_events = [], {lag: [] for lag in lags}
    for i, did in enumerate(ids):
        video = layout.drive_dir(ds.root, did) / "video.mp4"
        res = score_video(video, None, work / did / "file", progress=False)
        file_events.append(defects(res["events"], did))
        for lag in lags:
            lines = []
            score_live(str(video), None, work / did / f"live_{lag:g}", cfg=LiveConfig(lag_s=lag), emit=lines.append)
            got = pd.DataFrame([json.loads(line) for line in lines], columns=[*layout.EVENT_COLUMNS, "decided_at_s"])
            live_events[lag].append(defects(got, did))
        print(f"  {i + 1}/{len(ids)} {did}", file=sys.stderr)
    file_all = pd.concat(file_events, ignore_index=True)
    out = {"file": {"defect_f1_vs_truth": event_metrics(file_all, truth, layout.DEFECTS)["defect"]["f1"],
                    "n_events": int(len(file_all))}, "lags": {}}
    for lag in lags:
        live = pd.concat(live_events[lag], ignore_index=True)
        delay = (live.decided_at_s - live.t_s).to_numpy(float)
        out["lags"][f"{lag:g}"] = {
            "defect_f1_vs_truth": event_metrics(live, truth, layout.DEFECTS)["defect"]["f1"],
            "agreement_with_file": agreement(live, file_all),
            "decision_delay_s": {"median": float(np.median(delay)) if delay.size else None,
                                 "p90": float(np.percentile(delay, 90)) if delay.size else None,
                                 "max": float(delay.max()) if delay.size else None}}
    out["drives"], out["n_true"] = ids, int(len(truth))
    return out


def realtime(ds: Dataset, ids: list[str], work: Path) -> list[dict]:
    rows = []
    for did in ids:
        row = ds.row(did)
        video = layout.drive_dir(ds.root, did) / "video.mp4"
        opts = CameraOptions(fov_deg=float(row.hfov_deg), k1=float(row.k1), k2=float(row.k2),
                             height_m=float(row.cam_height_m), tilt_deg=float(row.cam_tilt_deg),
                             roll_deg=float(row.cam_roll_deg))  # a calibrated camera: no first-seconds hold
        cpu0, t0 = os.times(), time.monotonic()
        rec = score_live(str(video), None, work / did / "realtime", realtime=True, camera_options=opts,
                         emit=lambda line: None)
        cpu1 = os.times()
        busy = (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / (time.monotonic() - t0)
        rows.append({"drive": did, "size": f"{rec['width']}x{rec['height']}", "fps": rec["fps"],
                     "duration_s": rec["duration_s"], "frames_read": rec["frames_read"],
                     "dropped_frames": rec["dropped_frames"], "cpu_cores_busy": busy,
                     "latency": rec["latency"], "events": rec["events"]})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("runs/bundle/data"))
    ap.add_argument("--n", type=int, default=10, help="test drives for the decision part")
    ap.add_argument("--lags", type=float, nargs="+", default=[0.6, 1.0, 1.5])
    ap.add_argument("--realtime", nargs="*", default=["drive_00037", "drive_00051"],
                    help="drives read in real time (default: a 640x480 30 fps and a 1280x720 25 fps one)")
    args = ap.parse_args(argv)
    ds = Dataset.open(args.data)
    ids = ds.ids("test")[:args.n]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        dec = decisions(ds, ids, args.lags, work) if args.n else None
        rt = realtime(ds, args.realtime, work)
    if dec:
        print(f"\ndecisions, {len(dec['drives'])} held-out drives, {dec['n_true']} true defects "
              f"(file: defect F1 {dec['file']['defect_f1_vs_truth']:.2f}, {dec['file']['n_events']} events)")
        print(f"{'lag s':>6} {'F1 vs truth':>12} {'P vs file':>10} {'R vs file':>10} {'delay med':>10} {'p90':>6}")
        for lag, r in dec["lags"].items():
            a, d = r["agreement_with_file"], r["decision_delay_s"]
            print(f"{lag:>6} {r['defect_f1_vs_truth']:>12.2f} {a['precision'] or 0:>10.2f} {a['recall'] or 0:>10.2f} "
                  f"{d['median'] or 0:>10.2f} {d['p90'] or 0:>6.2f}")
    print(f"\nreal time: {'drive':12} {'size':>10} {'fps':>4} {'dropped':>8} {'cores':>6} {'latency med':>12} "
          f"{'p90':>6} {'max':>6}")
    for r in rt:
        med, p90, top = (r["latency"][k] or float("nan") for k in ("median_s", "p90_s", "max_s"))
        print(f"{'':11}{r['drive']:12} {r['size']:>10} {r['fps']:>4g} {r['dropped_frames']:>4}/{r['frames_read']:<4}"
              f"{r['cpu_cores_busy']:>6.2f} {med:>12.2f} {p90:>6.2f} {top:>6.2f}")
    sha = file_sha256(layout.MODEL.at(layout.BUNDLED_MODEL_DIR))  # the model both parts scored with
    for part in ([dec] if dec else []) + rt:
        part["model_sha256"] = sha
    RESULTS.parent.mkdir(exist_ok=True)
    old = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {}
    # A part not run this time (--n 0, or --realtime with no drives) keeps its last figures.
    atomic_write_text(RESULTS, json.dumps({"decisions": dec or old.get("decisions"),
                                           "realtime": rt or old.get("realtime"), "cores": os.cpu_count()}, indent=2))
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
