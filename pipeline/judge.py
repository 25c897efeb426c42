"""Judging detections against a dataset's exact labels (`pipeline evaluate`; `pipeline
train` uses the same event rules and true events).

- Window metrics: per-class precision, recall and F1, macro-F1 (windows scored ``unknown``
  are counted apart, as ``unknown_share``, not as a class).
- Event metrics: a reported event matches a true event of the same class whose front-axle
  time lies within EVENT_TOLERANCE_S of its span (per class, and class-blind with every
  defect one class).
- Event time error: |reported time - front-axle time| of matched events, median and p90;
  the reported time is the middle of the event's span.
- False events per hour of smooth road: reported events that match nothing and lie on
  windows whose true label is smooth, per hour of such windows (counted at the hop).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from models.metrics import event_metrics, match_events, window_metrics
from pipeline import layout
from pipeline.dataset import Dataset

EVENT_TOLERANCE_S = 0.5
BLIND = "defect"  # every defect class as one, for class-blind event metrics


def true_events(ds: Dataset, windows: pd.DataFrame) -> pd.DataFrame:
    """Bump and pothole events of the windowed drives whose front axle crosses inside the
    span the windows cover."""
    rows = []
    for did, g in windows.groupby("drive_id"):
        ev = ds.events(did)
        ev = ev[ev.label.isin(layout.DEFECTS) & (ev.t_front >= g.t_start.min()) & (ev.t_front < g.t_end.max())]
        rows.append(ev.assign(drive_id=did)[["drive_id", "label", "t_front", "x_start", "kind", "amplitude_m"]])
    empty = pd.DataFrame(columns=["drive_id", "label", "t_front", "x_start", "kind", "amplitude_m"])
    return pd.concat(rows, ignore_index=True) if rows else empty


def judge(windows: pd.DataFrame, events: pd.DataFrame, truth: pd.DataFrame, hop_s: float) -> dict:
    """Every figure of the module docstring. windows: drive_id, t_start, t_end, label (true),
    pred (a class or ``unknown``); events: drive_id, start_s, end_s, label; truth: drive_id,
    label, t_front."""
    events = events.reset_index(drop=True)
    truth = truth.reset_index(drop=True)
    known = windows[windows.pred != layout.UNKNOWN]
    out = {"n_windows": int(len(windows)), "unknown_share": float(np.mean(windows.pred == layout.UNKNOWN))
           if len(windows) else 0.0,
           "window": window_metrics(list(known.label), list(known.pred), layout.CLASSES),
           "event": event_metrics(events, truth, layout.DEFECTS, EVENT_TOLERANCE_S),
           "n_true_events": int(len(truth)), "n_pred_events": int(len(events))}
    blind_pred, blind_truth = events.assign(label=BLIND), truth.assign(label=BLIND)
    out["event"]["any"] = event_metrics(blind_pred, blind_truth, (BLIND,), EVENT_TOLERANCE_S)[BLIND]
    pairs = match_events(blind_pred, blind_truth, EVENT_TOLERANCE_S)
    errors = np.array([abs((events.start_s[i] + events.end_s[i]) / 2 - truth.t_front[j]) for i, j in pairs])
    out["time_error_s"] = {"median": float(np.median(errors)) if errors.size else None,
                           "p90": float(np.percentile(errors, 90)) if errors.size else None, "n": int(errors.size)}
    out["false_events_per_smooth_hour"] = false_rate(windows, events, {i for i, _ in pairs}, hop_s)
    return out


def false_rate(windows: pd.DataFrame, events: pd.DataFrame, matched: set[int], hop_s: float) -> float | None:
    """Unmatched events whose middle falls in a window truly labeled smooth, per hour of
    smooth windows (each window stands for one hop of road)."""
    smooth = windows[windows.label == "smooth"]
    hours = len(smooth) * hop_s / 3600.0
    if hours <= 0:
        return None
    false = 0
    for i, e in events.iterrows():
        if i in matched:
            continue
        mid = (e.start_s + e.end_s) / 2
        here = smooth[(smooth.drive_id == e.drive_id) & (smooth.t_start <= mid) & (smooth.t_end > mid)]
        false += int(len(here) > 0)
    return false / hours
