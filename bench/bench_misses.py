"""Benchmark: where the camera model's missed defects and false events lie, and why.

    python bench/bench_misses.py DATA:EVAL [DATA:EVAL ...] [--out bench/results/misses.json]

Each EVAL is a folder `pipeline evaluate DATA --out EVAL` wrote. Its reported bumps and
potholes are matched to the true ones class-blind, as evaluate matches them
(``pipeline.judge``). Then:

- every missed true defect gets the network's highest defect probability (p_bump +
  p_pothole) over the usable steps within EVENT_TOLERANCE_S of its front-axle crossing:
  under the card's threshold the network never fired there, and no event rule can find it;
  at or above it an event rule dropped the peak (min_gap_s, the rear-axle rule, the sd
  gate), or the event was reported more than the tolerance away, or the window caught the
  flank of a neighbouring defect's peak.
  ``unknown`` where no step there was usable. Split by class, the road under the crossing
  (smooth, or a rough stretch) and the crossing speed;
- every unmatched event gets the signed time (s) from the nearest true front-axle crossing
  of its drive, whether it lies within rear_slack_s + 0.1 s of a true rear-axle crossing
  (an echo the rear-axle rule let through), and the true label of its step.

Prints the tables, writes bench/results/misses.json and .png.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models.metrics import match_events  # noqa: E402
from pipeline import layout  # noqa: E402
from pipeline.evaluate import Evaluation, evaluation_label, evaluation_pairs, read_evaluation  # noqa: E402
from pipeline.io import InputError, atomic_write_text, save_png  # noqa: E402
from pipeline.judge import EVENT_TOLERANCE_S, event_step, step_index  # noqa: E402

#: Bands of the network's peak defect probability at a missed crossing, as shares of the
#: card's threshold: far under it, near under it, at or above it (see the module docstring).
PEAK_BANDS = ((0.0, 0.5), (0.5, 1.0), (1.0, np.inf))
#: s: bands of |time from the nearest true front-axle crossing| of a false event.
NEAR_BANDS_S = (EVENT_TOLERANCE_S, 1.0, 2.0, 3.0, np.inf)
#: m/s: crossing speed bands of the miss table.
SPEED_SPLIT_MPS = 15.0


def diagnose(ev: Evaluation) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(misses, false events) of one evaluation, a row each (columns in the module docstring)."""
    defects = ev.events[ev.events.label.isin(layout.DEFECTS)].reset_index(drop=True)
    truth = ev.truth.reset_index(drop=True)
    pairs = match_events(defects, truth, EVENT_TOLERANCE_S, class_blind=True)
    found_events, found_truth = {i for i, _ in pairs}, {j for _, j in pairs}
    misses = []
    for j, d in truth.iterrows():
        if j in found_truth:
            continue
        s = ev.scored[d.drive_id]
        near = s.usable.to_numpy(bool) & (np.abs(s.t.to_numpy() - d.t_front) <= EVENT_TOLERANCE_S + 1e-9)
        peak = float((s.p_bump + s.p_pothole).to_numpy()[near].max()) if near.any() else np.nan
        misses.append({"drive_id": d.drive_id, "label": d.label, "t_front": d.t_front, "speed_mps": d.speed_mps,
                       "road": d.road, "severity_cm": d.severity_cm, "peak_p": peak})
    judged = ev.steps.set_index(["drive_id", step_index(ev.steps.t)]).true
    false = []
    for i, e in defects.iterrows():
        if i in found_events:
            continue
        mine = truth[truth.drive_id == e.drive_id]
        dt = e.t_s - mine.t_front.to_numpy(float)
        rear = np.abs(e.t_s - mine.t_rear.to_numpy(float))
        false.append({"drive_id": e.drive_id, "t_s": e.t_s, "label": e.label, "confidence": e.confidence,
                      "dt_front_s": float(dt[np.argmin(np.abs(dt))]) if dt.size else np.nan,
                      "at_rear_axle": bool(rear.size and rear.min() <= ev.rules.rear_slack_s + 0.1),
                      "true_step": judged.get((e.drive_id, event_step(e.t_s)))})
    return pd.DataFrame(misses), pd.DataFrame(false)


def miss_table(misses: pd.DataFrame, threshold: float) -> list[dict]:
    """Per class, road and speed side: missed defects by the band of their peak probability."""
    rows = []
    if misses.empty:
        return rows
    fast = misses.speed_mps >= SPEED_SPLIT_MPS
    for (label, road, is_fast), g in misses.groupby([misses.label, misses.road, fast]):
        p = g.peak_p.to_numpy(float)
        row = {"label": label, "road": road, "speed": f">= {SPEED_SPLIT_MPS:g}" if is_fast else
               f"< {SPEED_SPLIT_MPS:g}", "n": int(len(g)), "unknown": int(np.isnan(p).sum())}
        for lo, hi in PEAK_BANDS:
            row[band_name(lo, hi)] = int(((p >= lo * threshold) & (p < hi * threshold)).sum())
        rows.append(row)
    return rows


def band_name(lo: float, hi: float) -> str:
    """A PEAK_BANDS band as a column name (shares of the threshold)."""
    return f">= {lo:g} x threshold" if hi == np.inf else f"{lo:g}-{hi:g} x threshold"


def false_table(false: pd.DataFrame) -> list[dict]:
    """Unmatched events by |time to the nearest true crossing| and the true label of their step."""
    rows = []
    if false.empty:
        return rows
    far = false.dt_front_s.abs().fillna(np.inf)
    edges = (0.0, *NEAR_BANDS_S)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        g = false[(far > lo) & (far <= hi)] if lo > 0 else false[far <= hi]
        rows.append({"from_true_crossing_s": f"{lo:g}-{hi:g}" if hi != np.inf else f"> {lo:g}", "n": int(len(g)),
                     "on_smooth": int((g.true_step == layout.SMOOTH).sum()),
                     "on_rough": int((g.true_step == layout.ROUGH).sum()),
                     "at_rear_axle": int(g.at_rear_axle.sum())})
    return rows


def print_tables(name: str, n_drives: int, threshold: float, misses: list[dict], false: list[dict]) -> None:
    print(f"\n{name}: {n_drives} drives, threshold {threshold:g}; missed defects by the network's peak "
          f"p_bump + p_pothole within {EVENT_TOLERANCE_S:g} s of the crossing")
    cols = ["unknown", *(band_name(lo, hi) for lo, hi in PEAK_BANDS)]
    print(f"{'class':>8} {'road':>7} {'speed m/s':>9} {'missed':>6} " + " ".join(f"{c:>20}" for c in cols))
    for r in misses:
        print(f"{r['label']:>8} {r['road']:>7} {r['speed']:>9} {r['n']:>6d} " + " ".join(f"{r[c]:>20d}" for c in cols))
    print(f"\n{'false events, s from the nearest true crossing':>46} {'n':>4} {'on smooth':>9} {'on rough':>8} "
          f"{'at a rear axle':>14}")
    for r in false:
        print(f"{r['from_true_crossing_s']:>46} {r['n']:>4d} {r['on_smooth']:>9d} {r['on_rough']:>8d} "
              f"{r['at_rear_axle']:>14d}")


def plot(results: list[dict], path: Path) -> None:
    """Left: the peak probability at each missed crossing, by class; right: the unmatched
    events' time from the nearest true crossing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.4))
    bins = np.linspace(0, 1, 21)
    for r in results:
        misses = pd.DataFrame(r["missed"])
        for label in layout.DEFECTS:
            p = misses[misses.label == label].peak_p.dropna() if len(misses) else pd.Series(dtype=float)
            left.hist(p, bins=bins, histtype="step", lw=1.8, label=f"{r['name']}: {label} ({len(p)})")
        left.axvline(r["threshold"], color="k", ls="--", lw=1)
        false = pd.DataFrame(r["false"])
        if len(false):
            right.hist(false.dt_front_s.dropna().clip(-5, 5), bins=np.linspace(-5, 5, 41), histtype="step", lw=1.8,
                       label=f"{r['name']} ({len(false)})")
    left.set(title="Missed defects: the network's peak defect probability\n"
             f"within {EVENT_TOLERANCE_S:g} s of the crossing (dashed: the card's threshold)",
             xlabel="peak p_bump + p_pothole", ylabel="missed defects")
    right.set(title="Unmatched events: time from the nearest true\nfront-axle crossing (clipped at ±5 s)",
              xlabel="event time - crossing (s)", ylabel="events")
    for ax in (left, right):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_png(fig, path, dpi=110)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="DATA:EVAL pairs: a dataset and a `pipeline evaluate` folder of it")
    p.add_argument("--out", type=Path, default=ROOT / "bench/results/misses.json")
    args = p.parse_args()
    results = []
    try:
        for data, evaluated in evaluation_pairs(args.runs):
            ev = read_evaluation(data, evaluated)
            missed, false = diagnose(ev)
            results.append({"name": evaluation_label(evaluated), "data": str(data), "eval": str(evaluated),
                            "model": ev.recorded["model"],
                            "n_drives": len(ev.ids), "n_true": int(len(ev.truth)), "threshold": ev.rules.threshold,
                            "miss_table": miss_table(missed, ev.rules.threshold), "false_table": false_table(false),
                            "missed": missed.to_dict("records"), "false": false.to_dict("records")})
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    for r in results:
        print_tables(r["name"], r["n_drives"], r["threshold"], r["miss_table"], r["false_table"])
    atomic_write_text(args.out, json.dumps(finite({"results": results}), indent=1, default=_plain, allow_nan=False))
    plot(results, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


def finite(v):
    """``v`` with every NaN float (a miss with no usable step, a drive without defects) as None."""
    if isinstance(v, dict):
        return {k: finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [finite(x) for x in v]
    if isinstance(v, float | np.floating) and not np.isfinite(v):
        return None
    return v


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    return None if v is None else str(v)


if __name__ == "__main__":
    main()
