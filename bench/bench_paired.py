"""Benchmark: two models (or two estimators) on the same drives, paired by drive.

    python bench/bench_paired.py DATA EVAL_A EVAL_B [--out bench/results/paired.json]

EVAL_A and EVAL_B are folders `pipeline evaluate DATA --out EVAL` wrote for the same dataset,
each with its own model (``--model``) or estimator. Both are judged as evaluate judges them
(``pipeline.judge``), over the drives both scored, and the class-blind event F1 of B less A's
is given with its bootstrap standard error over drives (``models.metrics.paired_f1_difference``:
a resample draws drive i for both, so the luck of the road cancels out of the spread, which
two unpaired SEs would not show). Prints per evaluation: event F1 ± its SE, precision, recall,
bump and pothole F1, step macro-F1, false events on smooth road (count, hours, 95 % interval)
and the unknown share; then the paired difference. Writes JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models.metrics import paired_f1_difference  # noqa: E402
from pipeline.evaluate import read_evaluation  # noqa: E402
from pipeline.io import InputError, atomic_write_text  # noqa: E402
from pipeline.judge import event_counts, headline, judge  # noqa: E402
from pipeline.outputs import RECORD, check_out_dir, recorded_identity  # noqa: E402


def scoring_model(evaluated: Path) -> str:
    """The first 8 hex digits of the model file that scored the drives under ``evaluated``,
    read from each drive's result record (its identity names the model); "mixed" if they
    differ, "unknown" if none says."""
    found = set()
    for record in (Path(evaluated) / "drives").glob(f"*/{RECORD}"):
        identity = recorded_identity(record.parent)
        found.add(str(identity["model"])[:8] if identity and "model" in identity else "unknown")
    return found.pop() if len(found) == 1 else ("mixed" if found else "unknown")


def compare(data: Path, first: Path, second: Path) -> dict:
    """Both evaluations' figures over the drives both scored, and B - A's paired F1 difference."""
    if Path(first).resolve() == Path(second).resolve():
        raise InputError(f"{first}: given as both EVAL_A and EVAL_B; compare two evaluations")
    a, b = read_evaluation(data, first), read_evaluation(data, second)
    ids = sorted(set(a.ids) & set(b.ids))
    if len(ids) < 2:
        raise InputError(f"{first} and {second}: {len(ids)} drives scored by both; pairing needs at least 2")
    rows, counts = {}, {}
    for name, ev, folder in (("A", a, first), ("B", b, second)):
        steps, events, truth = (t[t.drive_id.isin(ids)] for t in (ev.steps, ev.events, ev.truth))
        rows[name] = {"folder": str(folder), "model": scoring_model(folder), **headline(judge(steps, events, truth))}
        counts[name] = event_counts(events, truth, ids)
    diff, se = paired_f1_difference(counts["B"], counts["A"])
    return {"data": str(data), "drives": len(ids), "n_true": int(counts["A"][:, [0, 2]].sum()), **rows,
            "f1_b_minus_a": diff, "f1_b_minus_a_se": se}


def print_table(r: dict) -> None:
    print(f"{r['data']}: {r['drives']} drives scored by both, {r['n_true']} true bumps and potholes")
    print(f"{'':2} {'event F1 ± SE':>15} {'P / R':>11} {'bump':>5} {'pothole':>7} {'macro':>6} "
          f"{'false events (95 % per h)':>28} {'unknown':>7}  folder (model)")
    for name in ("A", "B"):
        x = r[name]
        se = f"{x['event_f1_se']:.3f}" if x["event_f1_se"] is not None else "-"
        band = x["false_per_hour_95"]
        false = f"{x['n_false']} in {x['smooth_hours']:.2f} h" + (f" ({band[0]:.0f}-{band[1]:.0f})" if band else "")
        print(f"{name:2} {x['event_f1']:7.3f} ± {se:5} {x['precision']:5.2f}/{x['recall']:4.2f} {x['bump_f1']:5.2f} "
              f"{x['pothole_f1']:7.2f} {x['macro_f1']:6.3f} {false:>28} {x['unknown_share']:7.1%}  "
              f"{x['folder']} ({x['model']})")
    print(f"B - A, paired by drive: event F1 {r['f1_b_minus_a']:+.3f} ± {r['f1_b_minus_a_se']:.3f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("data", type=Path, help="the dataset both evaluations scored")
    p.add_argument("first", type=Path, help="EVAL_A: a `pipeline evaluate` folder of DATA")
    p.add_argument("second", type=Path, help="EVAL_B: another one, of the same drives")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/paired.json")
    args = p.parse_args()
    try:
        if args.out.suffix != ".json":
            raise InputError(f"--out {args.out}: give a .json path")
        check_out_dir(args.out.parent)
        result = compare(args.data, args.first, args.second)
    except (InputError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    print_table(result)
    atomic_write_text(args.out, json.dumps(result, indent=1, allow_nan=False))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
