"""A model judged under distribution shift: a fixed suite of held-out datasets, each moving
one factor beyond the default scenario's ranges (the ones `pipeline demo` trains on).

    python bench/bench_shift.py [MODEL] [--drives 6] [--duration 20] [--workers 2]

MODEL defaults to the bundled model; its CARD.md then gains the per-shift table.

Each dataset is made with `pipeline generate` (its own seed, resumable, under --root) and
judged with `pipeline evaluate --split all` (every drive scored as `pipeline score` would,
with the drive's recorded camera). Prints a table, worst shift last, and writes
bench/results/shift.json. A model counts by its worst shift, not its best.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import layout  # noqa: E402
from pipeline.bundle import matching_result, write_card  # noqa: E402
from pipeline.cli import main as pipeline  # noqa: E402
from pipeline.evaluate import cell  # noqa: E402
from pipeline.io import InputError, atomic_write_text, file_sha256  # noqa: E402
from pipeline.scoring import load_model  # noqa: E402


def imu_reference(model_dir: Path, data: Path) -> dict:
    """The IMU reference model (imu_model.pt beside the camera's) judged on every drive of
    ``data`` from its IMU and odometry: what the camera model would score with a perfect
    estimator, its a_z filtered to the band its card names."""
    from models import checkpoint
    from models.train import predict_steps
    from pipeline.card import ModelCard
    from pipeline.dataset import Dataset
    from pipeline.judge import judge
    from pipeline.sequences import drive_sequence, true_defects
    from pipeline.train import predict_events

    net, norm, payload = checkpoint.load(layout.IMU_MODEL.at(model_dir))
    card = ModelCard.from_dict(payload["card"], layout.IMU_MODEL.at(model_dir))
    ds = Dataset.open(data)
    seqs = [drive_sequence(ds, did, card.method, "imu", card.quality, card.imu_band_hz) for did in ds.ids()]
    return judge(*predict_events(lambda df: predict_steps(net, norm, df), seqs, card.rules),
                 true_defects(ds, ds.ids()))

ALL_TO_TEST = "[split]\nval_fraction = 0.0\ntest_fraction = 0.5\n"
#: name -> (what moves, beyond which default, TOML). Defaults: pipeline/configs/scenario.toml.
SUITE = {
    "in_distribution": ("nothing", "-", ""),
    "faster": ("speed 31-35 m/s", "5-30", "[variety]\nspeed_mps = [31.0, 35.0]\n"),
    "slower": ("speed 3-4.5 m/s", "5-30", "[variety]\nspeed_mps = [3.0, 4.5]\n"),
    "unseen_vehicle": ("mass 2900-3600 kg, bounce 1.85-2.3 Hz", "1000-2800 kg, 0.9-1.8 Hz",
                       "[variety.vehicle]\nmass_kg = [2900.0, 3600.0]\nbounce_hz = [1.85, 2.3]\n"
                       "tyre_stiffness = [400000.0, 500000.0]\n"),
    "unseen_camera": ("12/20/50 Hz, fovy 76-90 deg, wide lenses 140-160 deg", "10-60 Hz set, 35-75 deg, 100-140 deg",
                      '[variety.camera]\nfps_weights = { "12" = 1.0, "20" = 1.0, "50" = 1.0 }\n'
                      "fovy_deg = [76.0, 90.0]\nwide_share = 0.5\nwide_hfov_deg = [140.0, 160.0]\n"),
    "low_bitrate": ("H.264 CRF 40-48", "CRF 18-35", "[imaging]\nlossy_prob = 1.0\ncrf = [40.0, 48.0]\n"),
    "mostly_rough": ("90% rough road, ISO classes D-E", "40%, B-E",
                     '[road]\nrough_fraction = 0.9\nrough_classes = ["D", "E"]\n'),
    "heavy_noise": ("sensor noise 10-16 grey levels", "0.5-6", "[imaging]\nnoise_sigma = [10.0, 16.0]\n"),
    "hood_overlay": ("hood 20-30% of the frame and a timestamp on every drive", "hood 5-18% on half",
                     "[imaging]\nhood_prob = 1.0\nhood_share = [0.2, 0.3]\nstamp_prob = 1.0\nstamp_box_prob = 1.0\n"),
    "dense_traffic": ("traffic 30-40 ahead, 40-55 oncoming per km", "0-12, 0-15",
                      "[scene]\ntraffic_ahead_per_km = [30.0, 40.0]\ntraffic_oncoming_per_km = [40.0, 55.0]\n"
                      "parked_per_km = [40.0, 60.0]\n"),
}


def run_suite(model: Path, root: Path, drives: int, duration: float, workers: int, names: list[str]) -> dict:
    rows = {}
    for name in names:
        k = list(SUITE).index(name)  # the dataset's seed does not depend on which others run
        moved, default, toml = SUITE[name]
        folder = root / name
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "scenario.toml").write_text(toml + ALL_TO_TEST)
        t0 = time.perf_counter()
        w = ["--workers", str(workers)]
        if pipeline(["-q", "generate", "--out", str(folder / "data"), "--drives", str(drives), "--seed",
                     str(1000 + k), "--duration", str(duration), "--config", str(folder / "scenario.toml"), *w]):
            raise SystemExit(f"generate failed for {name}")
        t1 = time.perf_counter()
        done = layout.EVAL_METRICS.at(folder / "eval")
        # Each drive's score folder knows its model (its identity holds the model's hash), so a
        # rerun rescores only drives another model scored (--force) and reuses the rest.
        if pipeline(["-q", "evaluate", str(folder / "data"), "--model", str(model), "--split", "all",
                     "--out", str(folder / "eval"), "--force", *w]):
            raise SystemExit(f"evaluate failed for {name}")
        m = json.loads(done.read_text())["overall"]
        e = m["event"]
        rows[name] = {"moved": moved, "training_range": default, "drives": drives, "duration_s": duration,
                      "macro_f1": m["step"]["macro_f1"], "event_f1": e["defect"]["f1"],
                      "bump_f1": e["bump"]["f1"], "pothole_f1": e["pothole"]["f1"],
                      "defect_precision": e["defect"]["precision"], "defect_recall": e["defect"]["recall"],
                      "time_error_median_s": e["time_error_s"]["median"], "time_error_p90_s": e["time_error_s"]["p90"],
                      "severity_error_cm": e["severity"]["median_abs_error_cm"],
                      "severity_n": e["severity"]["n"],
                      "severity_mae_cm": e["severity"]["mean_abs_error_cm"], "severity_r": e["severity"]["r"],
                      "severity_constant_mae_cm": e["severity"]["constant_mae_cm"],
                      "pothole_severity_r": e["severity"]["per_class"].get("pothole", {}).get("r"),
                      "iri_error_m_km": m["iri"]["median_abs_error_m_km"],
                      "false_per_smooth_hour": m["false_events_per_smooth_hour"], "unknown_share": m["unknown_share"],
                      "n_true_events": m["n_true_events"], "n_pred_events": m["n_pred_events"],
                      "generate_s": t1 - t0, "evaluate_s": time.perf_counter() - t1}
        if layout.IMU_MODEL.at(model).is_file():
            ref = imu_reference(model, folder / "data")
            rows[name] |= {"imu_macro_f1": ref["step"]["macro_f1"], "imu_event_f1": ref["event"]["defect"]["f1"],
                           "imu_severity_error_cm": ref["event"]["severity"]["median_abs_error_cm"],
                           "imu_severity_mae_cm": ref["event"]["severity"]["mean_abs_error_cm"],
                           "imu_severity_r": ref["event"]["severity"]["r"]}
        print(f"{name}: event F1 {rows[name]['event_f1']:.2f}", flush=True)
    return rows


def print_table(rows: dict) -> None:
    print(f"\n{'dataset':>16} {'macro-F1':>8} {'event F1':>8} {'bump':>5} {'pothole':>7} {'t err p50':>9} "
          f"{'sev MAE':>7} {'sev r':>5} {'false/h':>7} {'unknown':>7} {'IMU ev F1':>9}  moved")
    for name, r in rows.items():
        print(f"{name:>16} {r['macro_f1']:8.3f} {r['event_f1']:8.3f} {r['bump_f1']:5.2f} {r['pothole_f1']:7.2f} "
              f"{cell(r['time_error_median_s'], '9.2f')} {cell(r['severity_mae_cm'], '7.1f')} "
              f"{cell(r['severity_r'], '5.2f')} "
              f"{cell(r['false_per_smooth_hour'], '7.0f')} {r['unknown_share']:7.0%} "
              f"{cell(r.get('imu_event_f1'), '9.3f')}  {r['moved']}")
    worst = min(rows, key=lambda n: rows[n]["event_f1"])
    print(f"worst shift: {worst} (event F1 {rows[worst]['event_f1']:.3f})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", type=Path, nargs="?", default=layout.BUNDLED_MODEL_DIR,
                   help="model folder from `pipeline train` (default: the bundled model)")
    p.add_argument("--drives", type=int, default=6, help="drives per dataset")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per drive")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--root", type=Path, default=ROOT / "runs" / "shift", help="where the datasets are made")
    p.add_argument("--only", nargs="*", choices=tuple(SUITE), help="a subset of the suite")
    p.add_argument("--out", type=Path, help="JSON to write (default bench/results/shift.json; "
                   "shift_only.json with --only, so a subset never replaces the whole suite's)")
    args = p.parse_args()
    names = args.only or list(SUITE)
    args.out = args.out or ROOT / "bench/results" / ("shift_only.json" if args.only else "shift.json")
    # A missing or stale model (camera or IMU reference) is refused before any dataset is made.
    from models import checkpoint
    from pipeline.card import ModelCard

    try:
        load_model(args.model)
        if layout.IMU_MODEL.at(args.model).is_file():
            _, _, payload = checkpoint.load(layout.IMU_MODEL.at(args.model))
            ModelCard.from_dict(payload.get("card"), layout.IMU_MODEL.at(args.model))
    except (checkpoint.CheckpointError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    rows = run_suite(args.model, args.root, args.drives, args.duration, args.workers, names)
    print_table(rows)
    model = load_model(args.model)
    trained_on = dataclasses.asdict(model.card.training_data)
    result = {"model": str(args.model.resolve()), "model_sha256": file_sha256(model.path), "trained_on": trained_on,
              "rows": rows}
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    if args.model.resolve() == layout.BUNDLED_MODEL_DIR.resolve() and set(names) == set(SUITE):
        found = matching_result(ROOT / "bench/results/detectability.json", result["model_sha256"])
        print(f"updated {write_card(layout.BUNDLED_MODEL_DIR, result, found)}")


if __name__ == "__main__":
    main()
