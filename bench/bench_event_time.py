"""Benchmark: how an event's time is read from the network's plateau (the rule peak_level).

    python bench/bench_event_time.py DATA:EVAL [DATA:EVAL ...] [--levels 1.0 0.95 0.9 0.8]

Each EVAL is a folder `pipeline evaluate DATA --out EVAL` wrote. Its scored steps (the class
probabilities, severity, camera speed and usable flags `score` decoded) are decoded again,
through score's own decode and the card's rules as evaluate recorded them, at each
``peak_level``: 1.0 times an event at its highest step, as cards written before the rule
did; below 1 at the probability-weighted mean time of the steps around the peak within that
share of it. Per folder and level it reports the class-blind event F1, the event time error
|t_s - front-axle crossing| (median, p90, s) and the severity MAE (cm), judged as evaluate
judges. Prints a table, writes bench/results/event_time.json and .png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import layout  # noqa: E402
from pipeline.evaluate import evaluation_label, evaluation_pairs, read_evaluation, redecoded  # noqa: E402
from pipeline.io import InputError, atomic_write_text, save_png  # noqa: E402
from pipeline.judge import judge  # noqa: E402

LEVELS = (1.0, 0.95, 0.9, 0.8)


def measure(data: Path, evaluated: Path, levels: tuple[float, ...] = LEVELS) -> list[dict]:
    """One row per level: the evaluated drives' events decoded again at that peak_level."""
    ev = read_evaluation(data, evaluated)
    rows = []
    for level in levels:
        at = dataclasses.replace(ev.rules, peak_level=float(level))
        m = judge(ev.steps, redecoded(ev.scored, ev.events, at, layout.CLASSES, layout.DEFECTS), ev.truth)
        e = m["event"]
        rows.append({"eval": str(evaluated), "model": ev.recorded["model"], "n_drives": len(ev.ids),
                     "peak_level": float(level), "event_f1": e["defect"]["f1"], "n_matched": e["time_error_s"]["n"],
                     "time_error_median_s": e["time_error_s"]["median"], "time_error_p90_s": e["time_error_s"]["p90"],
                     "severity_mae_cm": e["severity"]["mean_abs_error_cm"]})
    return rows


def print_table(rows: list[dict]) -> None:
    print(f"{'evaluation':<28} {'drives':>6} {'peak_level':>10} {'event F1':>8} {'matched':>7} "
          f"{'time err p50 s':>14} {'p90 s':>6} {'severity MAE cm':>15}")
    for r in rows:
        print(f"{evaluation_label(r['eval']):<28} {r['n_drives']:6d} {r['peak_level']:10.2f} {r['event_f1']:8.3f} "
              f"{r['n_matched']:7d} {r['time_error_median_s']:14.3f} {r['time_error_p90_s']:6.3f} "
              f"{r['severity_mae_cm']:15.2f}")


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.6), sharey=True)
    for name in dict.fromkeys(r["eval"] for r in rows):
        mine = [r for r in rows if r["eval"] == name]
        x = [r["peak_level"] for r in mine]
        n = mine[0]["n_matched"]
        for ax, key in zip(axes, ("time_error_median_s", "time_error_p90_s"), strict=True):
            ax.plot(x, [r[key] for r in mine], marker="o", lw=2.5 if n >= 50 else 1, alpha=1 if n >= 50 else 0.6,
                    label=f"{evaluation_label(name)} ({n} matched events)")
    for ax, what in zip(axes, ("median", "90th percentile"), strict=True):
        ax.set(title=f"Event time error against the front-axle crossing, {what}",
               xlabel="peak_level (1.0: the highest step; below: mean over the plateau)", ylabel="|t_s - crossing| (s)",
               ylim=(0, None))
        ax.invert_xaxis()
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="DATA:EVAL pairs: a dataset and a `pipeline evaluate` folder of it")
    p.add_argument("--levels", type=float, nargs="+", default=list(LEVELS), help="peak_level values (0.5-1.0)")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/event_time.json")
    args = p.parse_args()
    try:
        pairs = evaluation_pairs(args.runs)
        if not all(0.5 <= lv <= 1.0 for lv in args.levels):
            raise InputError(f"--levels {args.levels}: each must lie in 0.5-1.0")
        rows = [r for data, evaluated in pairs for r in measure(data, evaluated, tuple(args.levels))]
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    print_table(rows)
    atomic_write_text(args.out, json.dumps({"rows": rows}, indent=1, default=float))
    plot(rows, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
