"""Where the map puts the defects, and how well the camera height is found from GPS speed.

    python bench/bench_gps.py [--drives 12] [--duration 20] [--root runs/bench_gps] [--workers 2]

Generates held-out varied drives (default scenario, its own seed; each with a simulated
receiver of 1-10 Hz and 2-5 m error, see sim.gps) and scores each video with its
``track.gpx`` and the bundled model, twice:

- ``described``: the field of view, lens and tilt given (--fov, --k1, --k2, --tilt), the
  height left to GPS;
- ``nothing given``: the camera entirely unknown, as a user's first run would be.

Position error: a detected bump or pothole matched (class-blind, 0.5 s) to a true one,
against the car's true position at the true front-axle crossing. Its floor, the GPS error
alone (the track read at the true crossing), is printed beside it. Height: on how many
drives it was estimated (score declines when the camera's speed does not follow the GPS
speed steadily) and, on those, its error against the drive's true mount. Writes
bench/results/gps.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models.metrics import match_events  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.cli import main as pipeline  # noqa: E402
from pipeline.geodesy import to_local  # noqa: E402
from pipeline.gps import align, positions_at, read_track  # noqa: E402
from pipeline.io import atomic_write_text  # noqa: E402

SEED = 4242  # not the bundle's 2027 nor the demo's


def drive_rows(data: Path) -> pd.DataFrame:
    return pd.read_parquet(layout.DRIVES.at(data)).set_index("drive_id")


def true_positions(folder: Path, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The car's true (lat, lon) at times t (s), from gps.parquet's truth columns."""
    g = pd.read_parquet(folder / "gps.parquet")
    return np.interp(t, g.t, g.true_lat), np.interp(t, g.t, g.true_lon)


def distance_m(lat_a, lon_a, lat_b, lon_b) -> np.ndarray:
    """Distance (m) between paired positions; NaN where either is unknown."""
    lat_b, lon_b = np.asarray(lat_b, float), np.asarray(lon_b, float)
    ok = np.flatnonzero(np.isfinite(lat_b) & np.isfinite(lon_b))
    if not len(ok):
        return np.full(len(lat_b), np.nan)
    lat0, lon0 = float(lat_b[ok[0]]), float(lon_b[ok[0]])
    e, n = to_local(np.asarray(lat_a, float), np.asarray(lon_a, float), lat0, lon0)
    e0, n0 = to_local(lat_b, lon_b, lat0, lon0)
    return np.hypot(e - e0, n - n0)


def judge_drive(data: Path, did: str, out: Path) -> dict:
    folder = layout.drive_dir(data, did)
    truth = pd.read_parquet(folder / "events.parquet")
    truth = truth[truth.label.isin(layout.DEFECTS)].reset_index(drop=True)
    pred = pd.read_csv(out / "events.csv")
    pred = pred[pred.label.isin(layout.DEFECTS)].reset_index(drop=True)
    pairs = match_events(pred, truth, class_blind=True)
    errors, floor = [], []
    if pairs:  # the floor: the track read at the true crossings of the matched events
        p, t = (np.array(x) for x in zip(*pairs, strict=True))
        when = truth.t_front.to_numpy()[t]
        lat, lon = true_positions(folder, when)
        errors = distance_m(pred.lat.to_numpy()[p], pred.lon.to_numpy()[p], lat, lon).tolist()
        track = read_track(folder / "track.gpx")
        tl, tn, _ = positions_at(track, align(track, None), when)
        floor = distance_m(tl, tn, lat, lon).tolist()
    cal = json.loads((out / "calibration.json").read_text())
    return {"drive": did, "errors_m": errors, "floor_m": floor, "n_true": len(truth), "n_pred": len(pred),
            "height_m": cal["camera"]["camera_height_m"]["value"],
            "height_source": cal["camera"]["camera_height_m"]["source"]}


def summarise(rows: list[dict], heights: pd.Series) -> dict:
    def pooled(key):
        values = np.concatenate([np.asarray(r[key], float) for r in rows]) if rows else np.array([])
        return values[np.isfinite(values)]

    err, floor = pooled("errors_m"), pooled("floor_m")
    est = pd.Series({r["drive"]: r["height_m"] for r in rows if r["height_source"] == "estimated"})
    rel = (est / heights.loc[est.index] - 1).abs() if len(est) else pd.Series(dtype=float)
    return {"matched_events": int(len(err)), "true_events": int(sum(r["n_true"] for r in rows)),
            "position_error_median_m": float(np.median(err)) if len(err) else math.nan,
            "position_error_p90_m": float(np.percentile(err, 90)) if len(err) else math.nan,
            "gps_floor_median_m": float(np.median(floor)) if len(floor) else math.nan,
            "height_estimated": int(len(est)), "height_error_median": float(rel.median()) if len(rel) else math.nan,
            "height_error_p90": float(rel.quantile(0.9)) if len(rel) else math.nan,
            "height_within_10pct": float((rel <= 0.10).mean()) if len(rel) else math.nan}


def nan_to_null(x):
    """JSON has no NaN: None in its place, recursively."""
    if isinstance(x, dict):
        return {k: nan_to_null(v) for k, v in x.items()}
    if isinstance(x, list):
        return [nan_to_null(v) for v in x]
    return None if isinstance(x, float) and math.isnan(x) else x


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=12)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--root", type=Path, default=ROOT / "runs" / "bench_gps")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    data = args.root / "data"
    cfg = args.root / "config.toml"
    args.root.mkdir(parents=True, exist_ok=True)
    cfg.write_text(f"[drive]\nduration_s = {args.duration}\n")
    if pipeline(["-q", "generate", "--out", str(data), "--drives", str(args.drives), "--seed", str(SEED),
                 "--config", str(cfg), "--workers", str(args.workers)]) != 0:
        return 2
    rows = drive_rows(data)
    results = {}
    for variant in ("described", "nothing given"):
        judged = []
        for did, r in rows.iterrows():
            out = args.root / "scored" / variant.replace(" ", "_") / did
            extra = []
            if variant == "described":
                hfov = math.degrees(2 * math.atan(r.width / 2 / r.fx))
                extra = ["--fov", f"{hfov:.4f}", "--tilt", f"{r.cam_tilt_deg:.4f}"]
                if r.k1 or r.k2:
                    extra += ["--k1", f"{r.k1:.6f}", "--k2", f"{r.k2:.6f}"]
            video = layout.drive_dir(data, did) / r.video
            code = pipeline(["-q", "score", str(video), "--out", str(out), "--force", "--gps",
                             str(layout.drive_dir(data, did) / "track.gpx"), *extra])  # bench-owned folders
            if code == 0:
                judged.append(judge_drive(data, did, out))
        results[variant] = {**summarise(judged, rows.cam_height_m), "drives": judged}
    head = ("camera", "events matched/true", "position error p50 (m)", "p90 (m)", "GPS floor p50 (m)",
            "height estimated", "height error p50", "height within 10%")
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for variant, s in results.items():
        print(f"| {variant} | {s['matched_events']}/{s['true_events']} | {s['position_error_median_m']:.1f} | "
              f"{s['position_error_p90_m']:.1f} | {s['gps_floor_median_m']:.1f} | "
              f"{s['height_estimated']}/{len(s['drives'])} | {s['height_error_median']:.1%} | "
              f"{s['height_within_10pct']:.0%} |")
    out = ROOT / "bench" / "results" / "gps.json"
    atomic_write_text(out, json.dumps(nan_to_null({"drives": args.drives, "duration_s": args.duration, "seed": SEED,
                                                   "results": results}), indent=2, allow_nan=False))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
