"""A model judged under distribution shift: a fixed suite of held-out datasets, each moving
one factor beyond the default scenario's ranges (the ones `pipeline demo` trains on).

    python bench/bench_shift.py [MODEL] [--drives 20] [--duration 20] [--seed 1000] [--workers 2]

MODEL defaults to the bundled model; its CARD.md then gains the per-shift table.

Each dataset is made with `pipeline generate` (resumable, under --root) and judged with
`pipeline evaluate --split all` (every drive scored as `pipeline score` would, with the
drive's recorded camera). Every dataset is drawn from the one --seed, so the suite is
paired: drive i of each dataset has the plan of drive i of ``in_distribution`` (vehicle,
camera, imaging, speed: separate streams of the drive's seed, ``pipeline.generate.plan_drives``)
except for what its scenario moves. Where the factor changes the road's length (the speed,
the car's axle position, the road's roughness: ``sim.drive.road_for``) the road's defects are
drawn anew; the imaging shifts and the traffic keep them too. A row's difference from
``in_distribution`` is then the factor's and, on the shifts that keep the defects, free of
the luck of other roads.
``flat_road`` holds no defect at all (a flat road, ``[road] smooth_scale = 0``): every event
there is false, so it gives the false events per smooth hour on a road with nothing to find
and stays out of the worst shift, the pooled F1 and --against (NO_DEFECTS).
Prints a table, worst shift last, and writes bench/results/shift.json. A model counts by its
worst shift, not its best.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models.metrics import f1_standard_error, paired_f1_difference, pooled_f1  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.bundle import matching_result, write_card  # noqa: E402
from pipeline.cli import main as pipeline  # noqa: E402
from pipeline.evaluate import cell, scored_tables  # noqa: E402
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
    "flat_road": ("a flat road: no roughness, no rough stretches, no defects", "class A to E, defects",
                  "[road]\nrough_fraction = 0.0\ndefect_mix = { bump = 0.0, hump = 0.0, pothole = 0.0 }\n"
                  "smooth_scale = 0.0\n"),
}
#: Suite datasets without a single defect: every event there is false. They give the false
#: events per smooth hour and the step figures; their event F1 is undefined, so they stay out
#: of the worst shift and the pooled F1.
NO_DEFECTS = {"flat_road"}


def scored_by_other(eval_dir: Path, model_sha256: str) -> bool:
    """True if a drive under ``eval_dir`` holds the scores of a model file other than the one
    of ``model_sha256``, or of another roadvib version or steps.parquet schema (its result
    record's identity names them): evaluate's --force then rescores every drive."""
    from pipeline.outputs import RECORD, recorded_identity

    want = {"model": model_sha256, "version": layout.package_version(), "steps": layout.SCORE_STEPS.schema}
    for record in (eval_dir / "drives").glob(f"*/{RECORD}"):
        identity = recorded_identity(record.parent)  # None (unreadable): let evaluate replace it
        if identity is None or any(identity.get(k) != v for k, v in want.items()):
            return True
    return False


def run_suite(model: Path, root: Path, drives: int, duration: float, seed: int, workers: int,
              names: list[str]) -> dict:
    rows = {}
    sha = file_sha256(load_model(model).path)
    for name in names:
        moved, default, toml = SUITE[name]
        folder = root / name
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "scenario.toml").write_text(toml + ALL_TO_TEST)
        t0 = time.perf_counter()
        w = ["--workers", str(workers)]
        if pipeline(["-q", "generate", "--out", str(folder / "data"), "--drives", str(drives), "--seed",
                     str(seed), "--duration", str(duration), "--config", str(folder / "scenario.toml"), *w]):
            raise SystemExit(f"generate failed for {name}")
        t1 = time.perf_counter()
        done = layout.EVAL_METRICS.at(folder / "eval")
        # Each drive's score folder knows its model (its identity holds the model's hash): a rerun
        # with the same model reuses them all; where another model scored any, --force rescores.
        force = ["--force"] if scored_by_other(folder / "eval", sha) else []
        if pipeline(["-q", "evaluate", str(folder / "data"), "--model", str(model), "--split", "all",
                     "--out", str(folder / "eval"), *force, *w]):
            raise SystemExit(f"evaluate failed for {name}")
        m = json.loads(done.read_text())["overall"]
        e = m["event"]
        rows[name] = {"moved": moved, "training_range": default, "drives": drives, "duration_s": duration, "seed": seed,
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
        if name in NO_DEFECTS:  # nothing to find: an F1 of 0 would read as a detector that missed everything
            rows[name] |= dict.fromkeys(["event_f1", "bump_f1", "pothole_f1", "defect_precision", "defect_recall"])
        if layout.IMU_MODEL.at(model).is_file():
            ref = imu_reference(model, folder / "data")
            rows[name] |= {"imu_macro_f1": ref["step"]["macro_f1"], "imu_event_f1": ref["event"]["defect"]["f1"],
                           "imu_severity_error_cm": ref["event"]["severity"]["median_abs_error_cm"],
                           "imu_severity_mae_cm": ref["event"]["severity"]["mean_abs_error_cm"],
                           "imu_severity_r": ref["event"]["severity"]["r"],
                           "imu_false_per_smooth_hour": ref["false_events_per_smooth_hour"]}
            if name in NO_DEFECTS:
                rows[name]["imu_event_f1"] = None
        print(f"{name}: event F1 {cell(rows[name]['event_f1'], '1.2f')}, "
              f"false events per smooth hour {cell(rows[name]['false_per_smooth_hour'], '1.1f')}", flush=True)
    return rows


def drive_counts(folder: Path) -> tuple[np.ndarray, int, list[str]]:
    """A suite dataset's evaluation: (drives, 3) each drive's class-blind tp, fp and fn, in
    drive-id order, with the dataset's seed and drive ids (drive i of every dataset drawn from
    one seed is drive i with one factor moved)."""
    from pipeline.dataset import Dataset
    from pipeline.judge import event_counts

    ds = Dataset.open(folder / "data")
    ids = ds.ids()
    _, events, truth = scored_tables(ds, ids, folder / "eval")
    return event_counts(events, truth, ids), ds.info.seed, ids


def paired(counts: dict[str, tuple[np.ndarray, int, list[str]]], names: list[str]) -> bool:
    """The datasets ``names`` hold the same drives, one factor apart: one seed, one id list."""
    first = counts[names[0]]
    return all(counts[n][1] == first[1] and counts[n][2] == first[2] for n in names)


def pooled_units(counts: dict[str, tuple[np.ndarray, int, list[str]]], names: list[str]) -> np.ndarray:
    """The bootstrap units of the datasets ``names`` pooled: drive i of every paired dataset is
    one unit (its rows share the road, car and speed, so they are drawn together: the counts
    summed over the datasets); unpaired datasets' drives are units of their own."""
    if paired(counts, names):
        return np.sum([counts[n][0] for n in names], axis=0)
    return np.vstack([counts[n][0] for n in names])


def with_uncertainty(rows: dict, counts: dict[str, tuple[np.ndarray, int, list[str]]]) -> dict:
    """Each row with its any-defect F1's bootstrap standard error over drives and, where it
    holds the drives of ``in_distribution`` (``paired``), its F1 less in_distribution's with
    the paired standard error (``paired_f1_difference``); and the pooled figures over the
    shifted datasets (every one but in_distribution): found, false, missed, F1 and its
    standard error (``pooled_units``)."""
    for name, r in rows.items():
        if name in NO_DEFECTS:
            continue
        r["event_f1_se"] = f1_standard_error(counts[name][0])
        if name != "in_distribution" and "in_distribution" in counts and paired(counts, ["in_distribution", name]):
            r["paired_delta"], r["paired_delta_se"] = paired_f1_difference(counts[name][0],
                                                                           counts["in_distribution"][0])
    shifted = [n for n in rows if n != "in_distribution" and n not in NO_DEFECTS]
    if not shifted:
        return {}
    units = pooled_units(counts, shifted)
    tp, fp, fn = (int(v) for v in units.sum(axis=0))
    return {"datasets": shifted, "paired": paired(counts, shifted), "found": tp, "false": fp, "missed": fn,
            "event_f1": float(pooled_f1(units.sum(axis=0))), "event_f1_se": f1_standard_error(units),
            "precision": tp / max(tp + fp, 1), "recall": tp / max(tp + fn, 1)}


def check_against(root: Path, other: Path, names: list[str]) -> None:
    """Refuse (InputError) an --against run that does not hold an evaluation of these very
    datasets: each name's data there must be the same dataset (identity and drives)."""
    from pipeline.dataset import Dataset

    if not [n for n in names if n != "in_distribution" and n not in NO_DEFECTS]:
        raise InputError("--against: the pooled difference is over shifted datasets with defects; --only holds none")
    for n in names:
        if n in NO_DEFECTS:
            continue
        if not layout.EVAL_METRICS.at(other / n / "eval").is_file():
            raise InputError(f"--against {other}: no evaluation of {n} there; run this bench with that model "
                             "and --root first")
        mine, theirs = root / n / "data", other / n / "data"
        if mine.is_dir():  # before its first run this suite's dataset does not exist yet
            a, b = Dataset.open(mine), Dataset.open(theirs)
            if a.info.identity != b.info.identity or a.ids() != b.ids():
                raise InputError(f"--against {other}: its {n} is another dataset than {mine}; link it to this one")


def against_other_model(counts: dict, theirs: dict, names: list[str]) -> dict:
    """This run's pooled any-defect F1 over the shifted datasets of ``names`` less that of
    another model's run on the same datasets (``theirs``: its ``drive_counts``), with the
    standard error of the difference over the pooled units (``pooled_units``) drawn in pairs."""
    shifted = [n for n in names if n != "in_distribution" and n not in NO_DEFECTS]
    diff, se = paired_f1_difference(pooled_units(counts, shifted), pooled_units(theirs, shifted))
    return {"datasets": shifted, "delta_event_f1": diff, "delta_se": se}


def print_table(rows: dict, pooled: dict) -> None:
    print(f"\n{'dataset':>16} {'macro-F1':>8} {'event F1 +- se':>14} {'vs in-dist +- se':>16} {'bump':>5} "
          f"{'pothole':>7} {'t err p50':>9} {'sev MAE':>7} {'sev r':>5} {'false/h':>7} {'unknown':>7} {'IMU ev F1':>9}"
          "  moved")
    for name, r in rows.items():
        delta = (f"{r['paired_delta']:+7.3f} +- {r['paired_delta_se']:.3f}" if "paired_delta" in r else "-").rjust(16)
        f1 = f"{r['event_f1']:6.3f} +- {r['event_f1_se']:.3f}" if "event_f1_se" in r else f"{'-':>14}"
        print(f"{name:>16} {cell(r['macro_f1'], '8.3f')} {f1} {delta} "
              f"{cell(r['bump_f1'], '5.2f')} {cell(r['pothole_f1'], '7.2f')} "
              f"{cell(r['time_error_median_s'], '9.2f')} {cell(r['severity_mae_cm'], '7.1f')} "
              f"{cell(r['severity_r'], '5.2f')} "
              f"{cell(r['false_per_smooth_hour'], '7.0f')} {r['unknown_share']:7.0%} "
              f"{cell(r.get('imu_event_f1'), '9.3f')}  {r['moved']}")
    judged = [n for n in rows if n not in NO_DEFECTS]
    if judged:
        worst = min(judged, key=lambda n: rows[n]["event_f1"])
        print(f"worst shift: {worst} (event F1 {rows[worst]['event_f1']:.3f})")
    if pooled:
        print(f"pooled over the {len(pooled['datasets'])} shifted datasets: found {pooled['found']}, false "
              f"{pooled['false']}, missed {pooled['missed']}: event F1 {pooled['event_f1']:.3f} +- "
              f"{pooled['event_f1_se']:.3f} (P {pooled['precision']:.2f} / R {pooled['recall']:.2f})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", type=Path, nargs="?", default=layout.BUNDLED_MODEL_DIR,
                   help="model folder from `pipeline train` (default: the bundled model)")
    p.add_argument("--drives", type=int, default=20, help="drives per dataset")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per drive")
    p.add_argument("--seed", type=int, default=1000, help="the one seed every dataset is drawn from (paired)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--root", type=Path, default=ROOT / "runs" / "shift", help="where the datasets are made")
    p.add_argument("--only", nargs="*", choices=tuple(SUITE), help="a subset of the suite")
    p.add_argument("--against", type=Path, metavar="ROOT",
                   help="another model's run of this suite (its --root, datasets linked to these): "
                        "print the pooled F1 difference with its paired standard error")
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
        if args.against:
            check_against(args.root, args.against, names)
        for n in names:  # a root of the unpaired bench (one seed per dataset), or of another --seed
            info = layout.INFO.at(args.root / n / "data")
            if info.is_file() and json.loads(info.read_text()).get("seed") != args.seed:
                raise InputError(f"--root {args.root}: its {n} was drawn from seed "
                                 f"{json.loads(info.read_text()).get('seed')}, not --seed {args.seed}; "
                                 "give the paired suite a new --root")
    except (checkpoint.CheckpointError, InputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    rows = run_suite(args.model, args.root, args.drives, args.duration, args.seed, args.workers, names)
    counts = {name: drive_counts(args.root / name) for name in names}
    pooled = with_uncertainty(rows, counts)
    print_table(rows, pooled)
    model = load_model(args.model)
    trained_on = dataclasses.asdict(model.card.training_data)
    result = {"model": str(args.model.resolve()), "model_sha256": file_sha256(model.path), "trained_on": trained_on,
              "rows": rows, "pooled": pooled}
    atomic_write_text(args.out, json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    if args.against:  # after the suite's own figures are safe, on datasets checked now they exist
        try:
            check_against(args.root, args.against, names)
        except InputError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise SystemExit(2) from None
        theirs = {name: drive_counts(args.against / name) for name in names if name not in NO_DEFECTS}
        result["against"] = {"other_root": str(args.against.resolve()), **against_other_model(counts, theirs, names)}
        print(f"against {args.against}: pooled any-defect F1 {result['against']['delta_event_f1']:+.3f} +- "
              f"{result['against']['delta_se']:.3f} (drive i of the {len(result['against']['datasets'])} "
              "datasets drawn together, for both models)")
        atomic_write_text(args.out, json.dumps(result, indent=2))
    if args.model.resolve() == layout.BUNDLED_MODEL_DIR.resolve() and set(names) == set(SUITE):
        found = matching_result(ROOT / "bench/results/detectability.json", result["model_sha256"])
        print(f"updated {write_card(layout.BUNDLED_MODEL_DIR, result, found)}")


if __name__ == "__main__":
    main()
