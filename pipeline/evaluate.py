"""`pipeline evaluate DATA --model MODEL [--split S] --out DIR`: a model judged on a dataset.

Every drive's video of the split is scored through exactly the code of `pipeline score`
(never through cached features), with the drive's recorded camera (intrinsics, lens, mount)
as a user would describe it, into ``DIR/drives/<drive_id>/`` and judged against the
drive's ``events.parquet`` (``pipeline.judge``). ``DIR/metrics.json`` holds the overall
figures and the same figures sliced by every factor the manifest records (speed bin,
vehicle, camera, fps, size, codec, surface, overlay, traffic ...); ``DIR/slices.csv`` is that
table flat. ``metrics.json``'s ``thresholds`` is the trade-off ``score --threshold`` makes:
the scored steps decoded again at each of CURVE_THRESHOLDS (``threshold_curve``); its
``sd_gates`` the one ``score --sd-gate`` makes, at each of models.events.SD_GATES
(at the model's threshold). Scoring
resumes per drive and runs on the local pool or Dask like the other stages.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from models.events import SD_GATES, EventRules
from models.prediction import StepPrediction
from pipeline import executor, layout
from pipeline.card import with_added_rules
from pipeline.config import ConfigError, from_dict
from pipeline.dataset import Dataset
from pipeline.executor import IN_PROCESS, Executor, run_tasks
from pipeline.io import InputError, atomic_write_text, file_sha256
from pipeline.judge import judge, step_truth
from pipeline.outputs import check_out_dir, folder_lock
from pipeline.scoring import CameraSpec, as_reported, decode, load_model, score_video, steps_rel_sd
from pipeline.sequences import drive_labels, true_defects

#: Slice name -> (manifest column, bin edges or None). Columns absent from a manifest are skipped.
FACTORS = {
    "speed_mps": ("speed_mps", (0, 8, 12, 16, 20, 25, 30, 40)),
    "vehicle": ("vehicle", None), "held_out": ("held_out", None), "bounce_hz": ("bounce_hz", (0, 1.1, 1.4, 1.8, 5)),
    "mass_kg": ("mass_kg", (0, 1500, 2000, 2500, 5000)), "lens": ("lens", None), "fps": ("fps", None),
    "size": ("size", None),
    "cam_height_m": ("cam_height_m", (0, 1.1, 1.4, 1.7, 2.0, 3.0)), "codec": ("codec", None),
    "crf": ("crf", (0, 20, 26, 32, 60)), "surface": ("surface", None), "overlay": ("overlay", None),
    "traffic": ("traffic", None), "noise": ("noise_sigma", (0, 1, 3, 6, 100)), "dusk": ("dusk", None),
}
#: Event thresholds (least peak p_bump + p_pothole) the scored steps are decoded again at,
#: with the model's own.
CURVE_THRESHOLDS = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)


def evaluate_task(video: str, model_dir: str, out: str, camera: CameraSpec, force: bool) -> str:
    """Score one drive's video, with its known camera, into its own result set (runs in a worker)."""
    score_video(Path(video), Path(model_dir), Path(out), progress=False, force=force, camera=camera)
    return out


def scored_steps(out: Path, did: str) -> pd.DataFrame:
    """One scored drive's steps.parquet under ``out``."""
    return layout.SCORE_STEPS.read(Path(out) / layout.EVAL_DRIVE.format(drive_id=did))


def drive_table(ds: Dataset, did: str, out: Path,
                steps: pd.DataFrame | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(steps with true and predicted labels, reported events) of one scored drive, from its
    ``steps`` (default: read from ``out``). The true label of every step comes from the
    drive's exact events (features.steps), so a step the camera could not read counts as
    ``unknown``, not as ignored."""
    where = Path(out) / layout.EVAL_DRIVE.format(drive_id=did)
    steps = scored_steps(out, did) if steps is None else steps
    truth = drive_labels(ds, did, steps.t.to_numpy())
    judged = step_truth(pd.concat([steps[["t"]], truth], axis=1)).assign(
        drive_id=did, pred=steps.label.to_numpy(), iri_m_km=steps.iri_m_km.to_numpy(),
        codec_limited=steps.codec_limited.to_numpy(bool))
    reported = pd.read_csv(layout.SCORE_EVENTS.at(where)).assign(drive_id=did)
    return judged, reported


def slice_values(drives: pd.DataFrame) -> dict[str, pd.Series]:
    """Each factor's value per drive (binned where it is numeric), for the factors present."""
    d = drives.assign(size=drives.width.astype(str) + "x" + drives.height.astype(str))
    out = {}
    for name, (col, bins) in FACTORS.items():
        if col not in d:
            continue
        v = d[col]
        if bins is not None:
            v = pd.cut(v.astype(float), bins, right=False).astype(str)
        out[name] = pd.Series(v.astype(str).to_numpy(), index=d.drive_id)
    return out


def _f1_if_any(r: dict, n_true: int, n_pred: int) -> float | None:
    """r's F1, or None for a class the slice neither holds nor reports (its F1 is undefined)."""
    return r["f1"] if n_true or n_pred else None


def flat_row(factor: str, value: str, n_drives: int, m: dict) -> dict:
    w, e = m["step"], m["event"]
    te, sev = e["time_error_s"], e["severity"]
    ev = {c: _f1_if_any(e[c], e[c]["n_true"], e[c]["n_pred"]) for c in ("defect", "bump", "pothole")}
    rough = w["per_class"]["rough"]
    return {"factor": factor, "value": value, "n_drives": n_drives, "n_steps": m["n_steps"],
            "macro_f1": w["macro_f1"], "rough_step_f1": _f1_if_any(rough, rough["support"], rough["tp"] + rough["fp"]),
            "event_f1": ev["defect"], "bump_f1": ev["bump"],
            "pothole_f1": ev["pothole"], "time_error_median_s": te["median"], "time_error_p90_s": te["p90"],
            "severity_error_cm": sev["median_abs_error_cm"], "severity_mae_cm": sev.get("mean_abs_error_cm"),
            "severity_r": sev.get("r"), "severity_constant_mae_cm": sev.get("constant_mae_cm"),
            "iri_error_m_km": m["iri"]["median_abs_error_m_km"],
            "false_per_smooth_hour": m["false_events_per_smooth_hour"], **false_cells(m),
            "event_f1_se": m.get("event_f1_se"), "unknown_share": m["unknown_share"],
            "codec_limited_share": m.get("codec_limited_share")}


def false_cells(m: dict) -> dict:
    """A judge result's false events as slices.csv's columns: their count, the hours of
    smooth road, and the rate's 95 % interval (None where no smooth road was judged)."""
    f = m.get("false_events") or {}
    low, high = f.get("per_hour_95") or (None, None)
    return {"n_false_events": f.get("n"), "smooth_hours": f.get("smooth_hours"), "false_per_hour_low95": low,
            "false_per_hour_high95": high}


def evaluate(root: Path, model_dir: Path | None, out: Path, split: str = "test", ex: Executor = IN_PROCESS,
             progress: bool = True, force: bool = False) -> dict:
    """Score the split's drives with the model of ``model_dir`` (None: the bundled one),
    resuming (``force`` rescores every drive, those that hold another model's results too),
    and judge them; returns what metrics.json holds."""
    ds = Dataset.open(root)
    model = load_model(model_dir)  # refuses a bad model before any video work
    model_dir = model.path.parent
    ids = ds.ids(split) if split != "all" else ds.ids()
    if not ids:
        held = ", ".join(f"{s} {len(ds.ids(s))}" for s in layout.SPLITS if ds.ids(s)) or "no drives"
        raise InputError(f"{root}: no drives in split {split!r} (it holds {held}); choose another --split, "
                         "or all")
    for did in ids:
        ds.check_video(did)
    check_out_dir(out)
    # The drives' shared parent is made here, not by the workers at once.
    check_out_dir((Path(out) / layout.EVAL_DRIVE.format(drive_id=ids[0])).parent)
    args = [(str(ds.video_path(did)), os.path.abspath(model_dir),
             os.path.abspath(Path(out) / layout.EVAL_DRIVE.format(drive_id=did)),
             CameraSpec(ds.intrinsics(did), ds.mount(did)), force) for did in ids]
    with folder_lock(out):
        with tqdm(total=len(ids), unit="drive", desc="evaluate", disable=not progress) as bar:
            run_tasks(evaluate_task, args, ex, root, on_done=lambda _: bar.update())
        result, rows = judge_all(ds, ids, out, model, split, model_dir)
        atomic_write_text(layout.EVAL_METRICS.at(out), json.dumps(result, indent=2, default=_plain))
        atomic_write_text(layout.EVAL_SLICES.at(out), pd.DataFrame(rows).to_csv(index=False, float_format="%.6g"))
    return result


def scored_tables(ds: Dataset, ids: list[str], out: Path,
                  scored: dict[str, pd.DataFrame] | None = None) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(steps, events, true defects) of the drives ``ids`` scored under ``out``, as ``judge``
    takes them; ``scored`` (drive id -> steps.parquet) if the caller has read them."""
    tables = [drive_table(ds, did, out, None if scored is None else scored[did]) for did in ids]
    return (pd.concat([t[0] for t in tables], ignore_index=True),
            pd.concat([t[1] for t in tables], ignore_index=True), true_defects(ds, ids))


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """A finished ``pipeline evaluate`` folder read back for a bench: its metrics.json
    (``recorded``), the card's event rules it recorded, the dataset, the scored drive ids,
    their steps.parquet (``scored``) and the tables ``scored_tables`` gives."""

    recorded: dict
    rules: EventRules
    ds: Dataset
    ids: list[str]
    scored: dict[str, pd.DataFrame]
    steps: pd.DataFrame
    events: pd.DataFrame
    truth: pd.DataFrame


def evaluation_pairs(runs: list[str]) -> list[tuple[Path, Path]]:
    """A bench's DATA:EVAL arguments as (dataset, evaluate folder) paths (InputError if one
    is not such a pair)."""
    pairs = []
    for run in runs:
        data, sep, evaluated = run.partition(":")
        if not sep or not data or not evaluated:
            raise InputError(f"{run}: expected DATA:EVAL, a dataset and a `pipeline evaluate` folder of it")
        pairs.append((Path(data), Path(evaluated)))
    return pairs


def evaluation_label(evaluated: Path | str) -> str:
    """An evaluate folder's last two parts, for a bench's tables (runs/shift4/slower/eval -> slower/eval)."""
    return "/".join(Path(evaluated).parts[-2:])


def read_evaluation(data: Path, evaluated: Path) -> Evaluation:
    """The evaluate folder ``evaluated`` of the dataset ``data`` (InputError if it is none)."""
    metrics = layout.EVAL_METRICS.at(evaluated)
    if not metrics.is_file():
        raise InputError(f"{evaluated}: no {layout.EVAL_METRICS.path}; run `pipeline evaluate` into it first")
    recorded = json.loads(metrics.read_text())
    if not isinstance(recorded.get("rules"), dict) or not (Path(evaluated) / "drives").is_dir():
        raise InputError(f"{evaluated}: not a `pipeline evaluate` folder (no rules in its metrics.json, or no drives/)")
    try:
        rules = from_dict(EventRules, with_added_rules(recorded["rules"]))
    except ConfigError as exc:
        raise InputError(f"{metrics}: {exc}") from None
    ds = Dataset.open(data)
    if recorded.get("dataset") != ds.info.identity:
        raise InputError(f"{evaluated}: evaluated on dataset {recorded.get('dataset')}, not on {data} "
                         f"({ds.info.identity}); give the dataset it was scored from")
    ids = sorted(p.name for p in (Path(evaluated) / "drives").iterdir() if p.is_dir())
    scored = {did: scored_steps(evaluated, did) for did in ids}
    return Evaluation(recorded, rules, ds, ids, scored, *scored_tables(ds, ids, evaluated, scored))


def threshold_curve(steps: pd.DataFrame, events: pd.DataFrame, truth: pd.DataFrame,
                    scored: dict[str, pd.DataFrame], rules: EventRules, classes: tuple[str, ...],
                    defects: tuple[str, ...], thresholds: tuple[float, ...] = CURVE_THRESHOLDS,
                    rule: str = "threshold") -> list[dict]:
    """The defect events at each of ``thresholds``, values of the event rule ``rule`` (the
    threshold, or sd_gate): every drive's scored steps decoded again by ``rules`` with that
    value (``redecoded``) and judged (``judge``; ``steps``, ``events`` and ``truth`` as
    ``scored_tables`` gives them). Per value (keyed by ``rule``): class-blind event F1,
    precision and recall, bump and pothole F1, predicted events and false events per smooth
    hour."""
    rows = []
    for th in thresholds:
        m = judge(steps, redecoded(scored, events, dataclasses.replace(rules, **{rule: float(th)}), classes, defects),
                  truth)
        ev = m["event"]
        rows.append({rule: float(th), "event_f1": ev["defect"]["f1"], "precision": ev["defect"]["precision"],
                     "recall": ev["defect"]["recall"], "bump_f1": ev["bump"]["f1"], "pothole_f1": ev["pothole"]["f1"],
                     "n_pred_events": m["n_pred_events"],
                     "false_per_smooth_hour": m["false_events_per_smooth_hour"]})
    return rows


def redecoded(scored: dict[str, pd.DataFrame], events: pd.DataFrame, rules: EventRules, classes: tuple[str, ...],
              defects: tuple[str, ...]) -> pd.DataFrame:
    """The events of the scored drives (``scored``: drive id -> its steps.parquet) with their
    defects decoded again by ``rules`` through score's own ``decode`` from the steps' class
    probabilities, severity, camera speed, usable flags and pitch uncertainty, rounded as
    events.csv holds them (as_reported); the reported rough stretches of ``events`` kept."""
    found = []
    for did, s in scored.items():
        pred = StepPrediction(s[[f"p_{c}" for c in classes]].to_numpy(), s.severity_cm.to_numpy(),
                              s.iri_m_km.to_numpy())
        decoded, _ = decode(s.t.to_numpy(), pred, s.usable.to_numpy(), s.speed.to_numpy(), classes, defects, rules,
                            steps_rel_sd(s))
        found.append(as_reported(decoded[decoded.label.isin(defects)]).assign(drive_id=did))
    return pd.concat([*found, events[events.label == "rough"]], ignore_index=True)


def judge_all(ds: Dataset, ids: list[str], out: Path, model, split: str, model_dir: Path) -> tuple[dict, list[dict]]:
    """metrics.json's content and slices.csv's rows from the scored drives."""
    scored = {did: scored_steps(out, did) for did in ids}
    steps, events, truth = scored_tables(ds, ids, out, scored)
    card = model.card
    curve_at = tuple(sorted({*CURVE_THRESHOLDS, card.rules.threshold}))
    result = {"schema": layout.EVAL_METRICS.schema, "dataset": ds.info.identity, "split": split,
              "model": str(Path(model_dir).resolve()), "model_sha256": file_sha256(model.path),
              "rules": card.to_dict()["rules"], "n_drives": len(ids),
              "overall": judge(steps, events, truth),
              "thresholds": threshold_curve(steps, events, truth, scored, card.rules, tuple(card.classes),
                                            tuple(card.defects), curve_at),
              "sd_gates": threshold_curve(steps, events, truth, scored, card.rules, tuple(card.classes),
                                          tuple(card.defects), tuple(sorted({*SD_GATES, card.rules.sd_gate})),
                                          "sd_gate"),
              "slices": {}}
    rows = [flat_row("all", "all", len(ids), result["overall"])]
    for factor, values in slice_values(ds.drives[ds.drives.drive_id.isin(ids)]).items():
        result["slices"][factor] = {}
        for value, group in values.groupby(values):
            sel = set(group.index)
            m = judge(steps[steps.drive_id.isin(sel)], events[events.drive_id.isin(sel)],
                      truth[truth.drive_id.isin(sel)])
            result["slices"][factor][value] = m
            rows.append(flat_row(factor, value, len(sel), m))
    return result, rows


def _plain(v):
    return v.item() if isinstance(v, np.generic) else str(v)


def cell(v, spec: str) -> str:
    """``v`` formatted by ``spec`` (e.g. "7.1f"), or "-" as wide where it is None or NaN."""
    return "-".rjust(int(spec.split(".")[0])) if v is None or pd.isna(v) else format(v, spec)


def print_slices(out: Path) -> None:
    t = pd.read_csv(layout.EVAL_SLICES.at(out))
    print(f"{'factor':>13} {'value':>14} {'drives':>6} {'macro-F1':>8} {'rough':>5} {'event F1 ± SE':>14} {'bump':>5} "
          f"{'pothole':>7} {'t err p50 s':>11} {'sev MAE cm':>10} {'sev r':>5} {'false/h':>7} {'unknown':>7} "
          f"{'codec-limited':>13}")
    for r in t.itertuples():
        print(f"{r.factor:>13} {str(r.value)[:14]:>14} {r.n_drives:6d} {cell(r.macro_f1, '8.3f')} "
              f"{cell(r.rough_step_f1, '5.2f')} {cell(r.event_f1, '7.3f')} ±{cell(r.event_f1_se, '5.3f')} "
              f"{cell(r.bump_f1, '5.2f')} {cell(r.pothole_f1, '7.2f')} {cell(r.time_error_median_s, '11.2f')} "
              f"{cell(r.severity_mae_cm, '10.1f')} {cell(r.severity_r, '5.2f')} "
              f"{cell(r.false_per_smooth_hour, '7.1f')} {cell(r.unknown_share, '7.0%')} "
              f"{cell(r.codec_limited_share, '13.0%')}")


def print_overall(out: Path) -> None:
    """What the overall false-event rate is worth: the false events counted, the hours of
    smooth road they fell in, and the rate's 95 % interval (the table gives F1 ± its SE)."""
    m = json.loads(layout.EVAL_METRICS.at(out).read_text())
    f, rate = m["overall"]["false_events"], m["overall"]["false_events_per_smooth_hour"]
    if f["per_hour_95"] is None:
        print("\nfalse events: no smooth road judged")
        return
    low, high = f["per_hour_95"]
    print(f"\nfalse events over all {m['n_drives']} drives: {f['n']} in {f['smooth_hours']:.2f} h of smooth road, "
          f"{rate:.1f}/h (95 % interval {low:.1f}-{high:.1f}/h)")


def print_curve(out: Path) -> None:
    m = json.loads(layout.EVAL_METRICS.at(out).read_text())
    for rule, key, title, flag in (("threshold", "thresholds", "event threshold", "--threshold"),
                                   ("sd_gate", "sd_gates", "sd gate (0 none)", "--sd-gate")):
        chosen = m["rules"][rule]
        print(f"\n{title:>16} {'event F1':>8} {'precision':>9} {'recall':>6} {'bump':>5} {'pothole':>7} "
              f"{'events':>6} {'false/h':>7}   (score {flag}; the model's own is marked *)")
        for r in m[key]:
            mark = "*" if abs(r[rule] - chosen) < 1e-9 else " "
            print(f"{r[rule]:>15.2f}{mark} {cell(r['event_f1'], '8.3f')} {cell(r['precision'], '9.2f')} "
                  f"{cell(r['recall'], '6.2f')} {cell(r['bump_f1'], '5.2f')} {cell(r['pothole_f1'], '7.2f')} "
                  f"{r['n_pred_events']:>6d} {cell(r['false_per_smooth_hour'], '7.1f')}")


def print_found(out: Path) -> None:
    """The share of true bumps and potholes found, per band of crossing speed and by the road
    they lie on (judge's found_by_speed and found_by_road)."""
    overall = json.loads(layout.EVAL_METRICS.at(out).read_text())["overall"]
    by_road = overall.get("found_by_road", [])
    if by_road:
        print("\n   found on smooth road / on a rough stretch (n in brackets)")
        for label in dict.fromkeys(r["label"] for r in by_road):
            print(f"{label:>8} " + "   ".join(f"{r['road']:>6} {cell(r['found'], '4.0%')} ({r['n']:>3d})"
                                           for r in by_road if r["label"] == label))
    rows = overall.get("found_by_speed", [])
    if not rows:
        return
    bands = sorted({(r["lo_mps"], r["hi_mps"]) for r in rows})
    print(f"\n{'found':>8} " + " ".join(f"{f'{lo:g}-{hi:g} m/s':>13}" for lo, hi in bands)
          + "   (share of the true defects crossed at that speed; n in brackets)")
    for label in dict.fromkeys(r["label"] for r in rows):
        cells = {(r["lo_mps"], r["hi_mps"]): r for r in rows if r["label"] == label}
        print(f"{label:>8} " + " ".join(f"{cell(cells[b]['found'], '6.0%')} ({cells[b]['n']:>3d})".rjust(13)
                                        for b in bands))


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a dataset's videos as `score` does and judge them, sliced by factor")
    p.add_argument("data", type=Path, help="dataset folder from `pipeline generate`")
    p.add_argument("--model", type=Path, help="model folder from `pipeline train` (default: the bundled model)")
    p.add_argument("--split", default="test", choices=(*layout.SPLITS, "all"), help="which drives to judge")
    p.add_argument("--out", required=True, type=Path, help="folder for per-drive scores, metrics.json, slices.csv")
    executor.add_arguments(p)
    p.add_argument("--force", action="store_true", help="rescore drives whose results in --out came from other inputs")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    ex = executor.from_args(args)
    evaluate(args.data, args.model, args.out, args.split, ex, progress=not args.quiet, force=args.force)
    if not args.quiet:
        print_slices(args.out)
        print_overall(args.out)
        print_curve(args.out)
        print_found(args.out)
        print(f"metrics.json and slices.csv in {args.out}")
    return 0
