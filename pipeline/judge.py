"""Judging detections against a dataset's exact labels (`pipeline evaluate`; `pipeline
train` judges its held-out drives the same way).

- Step metrics: per-class precision, recall and F1 and macro-F1 over every step at
  features.steps.STEP_HZ (steps scored ``unknown`` are counted apart, as
  ``unknown_share``, not as a class; steps the labels ignore are left out). Scored steps
  the codec left too coarse to measure (``codec_limited``) are judged as the model read
  them, and counted as ``codec_limited_share``.
- Event metrics (models.metrics.event_metrics): a reported bump or pothole matches a true
  one of its drive and class whose front-axle time lies within EVENT_TOLERANCE_S of the
  reported time ``t_s`` (or inside its span); per class, and class-blind (``defect``),
  with the time error of matches and the severity error (cm) of matched defects.
- IRI: |reported - true| IRI (m/km) over the steps truly on rough road, and per reported
  rough piece against the true IRI over its span (``pieces``: errors and R²).
- False events per hour of smooth road: reported defects that match nothing and whose
  time falls on a step truly labeled smooth, per hour of such steps; with their count, the
  hours, and the rate's exact 95 % Poisson interval (``false_events``): a few minutes of
  smooth road hold one or two false events, and the rate alone hides how few.
- The class-blind event F1's bootstrap standard error over drives (``event_f1_se``; None
  for fewer than two): what a figure on a few dozen drives is worth.
- Found by crossing speed (``found_by_speed``, where the truth has the car's speed at each
  defect): per class and band of SPEED_BANDS_MPS, the true defects and the share reported
  as any defect (a body-motion sensor feels a short pothole crossed fast as a brief jolt);
  and by the road it lies on (``found_by_road``: smooth or on a rough stretch).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from features.steps import STEP_HZ
from models.metrics import event_metrics, f1_standard_error, iri_metrics, match_events, rate_interval, window_metrics
from pipeline import layout

EVENT_TOLERANCE_S = 0.5
BLIND = "defect"  # every defect class as one, for class-blind event metrics
#: Bands of the car's speed (m/s) at the front-axle crossing that ``found_by_speed`` splits by;
#: the last reaches 70 m/s, beyond any road vehicle's speed.
SPEED_BANDS_MPS = (0.0, 8.0, 15.0, 22.0, 70.0)


def headline(m: dict) -> dict:
    """The figures of a ``judge`` result that a bench's table and JSON keep: class-blind event
    F1 (its bootstrap SE over drives), precision, recall, bump and pothole F1, step macro-F1,
    false events on smooth road (count, smooth hours, rate per hour and its 95 % interval),
    the unknown share and the events reported."""
    ev, f = m["event"], m["false_events"]
    return {"event_f1": ev["defect"]["f1"], "event_f1_se": m["event_f1_se"], "precision": ev["defect"]["precision"],
            "recall": ev["defect"]["recall"], "bump_f1": ev["bump"]["f1"], "pothole_f1": ev["pothole"]["f1"],
            "macro_f1": m["step"]["macro_f1"], "n_false": f["n"], "smooth_hours": f["smooth_hours"],
            "false_per_smooth_hour": m["false_events_per_smooth_hour"], "false_per_hour_95": f["per_hour_95"],
            "unknown_share": m["unknown_share"], "n_pred_events": m["n_pred_events"]}


def judge(steps: pd.DataFrame, events: pd.DataFrame, truth: pd.DataFrame) -> dict:
    """Every figure of the module docstring.

    steps: drive_id, t, true (a class, or None where the labels ignore the step), pred (a
    class or ``unknown``), iri_true and iri_m_km (m/km), optionally codec_limited (bool;
    without it codec_limited_share is None); events: drive_id and
    layout.EVENT_COLUMNS; truth: drive_id, label, t_front, severity_cm, and optionally
    speed_mps and road (sequences.true_defects) for found_by_speed and found_by_road."""
    events = events.reset_index(drop=True)
    defects = events[events.label.isin(layout.DEFECTS)].reset_index(drop=True)
    truth = truth.reset_index(drop=True)
    labeled = steps[steps.true.notna()]
    known = labeled[labeled.pred != layout.UNKNOWN]
    out = {"n_steps": int(len(labeled)),
           "unknown_share": float(np.mean(labeled.pred == layout.UNKNOWN)) if len(labeled) else 0.0,
           "codec_limited_share": (float(np.mean(labeled.codec_limited.to_numpy(bool))) if len(labeled) else 0.0)
           if "codec_limited" in labeled else None,
           "step": window_metrics(list(known.true), list(known.pred), layout.CLASSES),
           "event": event_metrics(defects, truth, layout.DEFECTS, EVENT_TOLERANCE_S),
           "n_true_events": int(len(truth)), "n_pred_events": int(len(defects)),
           "n_rough_stretches": int((events.label == "rough").sum())}
    rough = known[(known.true == "rough") & np.isfinite(known.iri_m_km) & np.isfinite(known.iri_true)]
    err = (rough.iri_m_km - rough.iri_true).to_numpy()
    out["iri"] = {"n_steps": int(len(rough)), "median_abs_error_m_km": float(np.median(np.abs(err))) if err.size
                  else None, "median_rel_error": float(np.median(np.abs(err) / rough.iri_true)) if err.size else None}
    # Each reported rough piece against the true IRI over its span (every step a segment).
    half = 0.5 / STEP_HZ
    segments = pd.DataFrame({"drive_id": labeled.drive_id, "start_s": labeled.t - half, "end_s": labeled.t + half,
                             "iri_m_km": labeled.iri_true})
    out["iri"]["pieces"] = iri_metrics(events[events.label == "rough"], segments)
    pairs = match_events(defects, truth, EVENT_TOLERANCE_S, class_blind=True)
    n_false, hours = false_events(labeled, defects, {i for i, _ in pairs})
    out["false_events_per_smooth_hour"] = n_false / hours if hours > 0 else None
    out["false_events"] = {"n": n_false, "smooth_hours": hours, "per_hour_95": rate_interval(n_false, hours)}
    drives = sorted({*labeled.drive_id, *defects.drive_id, *truth.drive_id})
    out["event_f1_se"] = (f1_standard_error(drive_counts(defects, truth, pairs, drives)) if len(drives) >= 2
                          else None)
    if "speed_mps" in truth:
        out["found_by_speed"] = found_by_speed(truth, {j for _, j in pairs})
    if "road" in truth:
        out["found_by_road"] = found_by_road(truth, {j for _, j in pairs})
    return out


def found_by_speed(truth: pd.DataFrame, found: set[int], bands: tuple[float, ...] = SPEED_BANDS_MPS) -> list[dict]:
    """Per defect class and band [lo, hi) of crossing speed: label, lo_mps, hi_mps, n (true
    defects) and found (their share whose index is in ``found``; None without any). truth:
    label and speed_mps (m/s at t_front), indexed as ``found`` counts."""
    speed = truth.speed_mps.to_numpy(dtype=float)
    return [{"label": label, "lo_mps": lo, "hi_mps": hi,
             **_share_found(truth, found, (truth.label.to_numpy() == label) & (speed >= lo) & (speed < hi))}
            for label in layout.DEFECTS for lo, hi in zip(bands[:-1], bands[1:], strict=True)]


def found_by_road(truth: pd.DataFrame, found: set[int]) -> list[dict]:
    """Per defect class and the road it lies on (truth.road: smooth or rough): label, road, n
    and found (the share of those true defects whose index is in ``found``; None without any)."""
    return [{"label": label, "road": road,
             **_share_found(truth, found, (truth.label.to_numpy() == label) & (truth.road.to_numpy() == road))}
            for label in layout.DEFECTS for road in (layout.SMOOTH, layout.ROUGH)]


def _share_found(truth: pd.DataFrame, found: set[int], mask: np.ndarray) -> dict:
    """n, the true defects ``mask`` selects, and found, the share of them whose index is in
    ``found`` (None without any)."""
    idx = truth.index[mask]
    return {"n": int(len(idx)), "found": float(np.mean([i in found for i in idx])) if len(idx) else None}


def event_counts(events: pd.DataFrame, truth: pd.DataFrame, drive_ids: list[str]) -> np.ndarray:
    """(len(drive_ids), 3): each drive's class-blind tp, fp and fn of its reported defects
    (events: drive_id and layout.EVENT_COLUMNS) against ``truth`` (drive_id, label, t_front),
    from the one class-blind match ``judge`` makes (pairs never cross drives)."""
    defects = events[events.label.isin(layout.DEFECTS)].reset_index(drop=True)
    truth = truth.reset_index(drop=True)
    return drive_counts(defects, truth, match_events(defects, truth, EVENT_TOLERANCE_S, class_blind=True), drive_ids)


def drive_counts(defects: pd.DataFrame, truth: pd.DataFrame, pairs: list[tuple], drive_ids: list[str]) -> np.ndarray:
    """(len(drive_ids), 3): each drive's tp, fp and fn of the reported ``defects`` against
    ``truth`` (both indexed from 0) under the class-blind match ``pairs`` (match_events)."""
    def per_drive(ids: pd.Series) -> np.ndarray:
        return ids.value_counts().reindex(drive_ids, fill_value=0).to_numpy()

    tp = per_drive(defects.drive_id.iloc[[i for i, _ in pairs]])
    return np.column_stack([tp, per_drive(defects.drive_id) - tp, per_drive(truth.drive_id) - tp])


def false_events(steps: pd.DataFrame, defects: pd.DataFrame, matched: set[int]) -> tuple[int, float]:
    """(count, hours): the unmatched defect events whose time falls on a step truly labeled
    smooth, and the hours of smooth steps the camera could read (an unknown step can raise
    no event)."""
    smooth = steps[(steps.true == "smooth") & (steps.pred != layout.UNKNOWN)]
    hours = len(smooth) / STEP_HZ / 3600.0
    keys = set(zip(smooth.drive_id, step_index(smooth.t), strict=True))
    false = sum((e.drive_id, event_step(e.t_s)) in keys for i, e in enumerate(defects.itertuples()) if i not in matched)
    return int(false), float(hours)


def step_index(t) -> np.ndarray:
    """The index of each step of times ``t`` (s; a step's centre, (k + 0.5) / STEP_HZ)."""
    return np.round(np.asarray(t, dtype=float) * STEP_HZ - 0.5).astype(int)


def event_step(t_s: float) -> int:
    """The index of the step an event at ``t_s`` (s) falls on (step k spans [k, k + 1) / STEP_HZ)."""
    return int(np.floor(t_s * STEP_HZ))


def step_truth(seq: pd.DataFrame) -> pd.DataFrame:
    """A labeled step sequence's truth as judge reads it: t, true (class name, from
    ``y_all`` when the sequence has it: every step, unusable ones too; or None where
    ignored) and iri_true (m/km, from ``iri_all`` likewise)."""
    y = (seq.y_all if "y_all" in seq else seq.y).to_numpy()
    iri = (seq.iri_all if "iri_all" in seq else seq.iri_m_km).to_numpy()
    return pd.DataFrame({"t": seq.t.to_numpy(), "true": [layout.CLASSES[i] if i >= 0 else None for i in y],
                         "iri_true": iri})
