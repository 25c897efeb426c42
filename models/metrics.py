"""Window-level and event-level detection metrics.

Events: consecutive windows predicted as the same defect class (bump or pothole) merge
into one event spanning their union. A predicted event matches a true event of the same
class whose front-axle time lies within ``tolerance_s`` of the event's span; each true
event matches at most once.
"""

from __future__ import annotations

import numpy as np
import pandas as pd


def window_metrics(y_true: list[str], y_pred: list[str], classes: tuple[str, ...]) -> dict:
    """Per-class precision, recall, F1 and support, macro-F1, accuracy and the confusion
    matrix (rows: true class, columns: predicted, in ``classes`` order)."""
    idx = {c: i for i, c in enumerate(classes)}
    cm = np.zeros((len(classes), len(classes)), dtype=int)
    for t, p in zip(y_true, y_pred, strict=True):
        cm[idx[t], idx[p]] += 1
    per = {}
    for c, i in idx.items():
        tp, fp, fn = cm[i, i], cm[:, i].sum() - cm[i, i], cm[i, :].sum() - cm[i, i]
        per[c] = _prf(tp, fp, fn) | {"support": int(cm[i, :].sum())}
    present = [c for c in classes if per[c]["support"] > 0]
    return {"per_class": per, "macro_f1": float(np.mean([per[c]["f1"] for c in present])) if present else 0.0,
            "accuracy": float(np.trace(cm) / max(cm.sum(), 1)), "confusion": cm.tolist(),
            "classes": list(classes)}


def _prf(tp: int, fp: int, fn: int) -> dict:
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return {"precision": float(p), "recall": float(r), "f1": float(2 * p * r / (p + r)) if p + r else 0.0,
            "tp": int(tp), "fp": int(fp), "fn": int(fn)}


def merge_events(windows: pd.DataFrame, defects: tuple[str, ...], label_col: str = "pred",
                 conf_col: str | None = None, min_windows: int = 1) -> pd.DataFrame:
    """Runs of consecutive (overlapping or touching) windows of one drive with the same
    defect label -> events with start_s, end_s, label and confidence (mean of conf_col).
    Runs of fewer than ``min_windows`` windows are dropped: a defect under the car shows
    in every window that holds its crossing (four at a 2 s window and 0.5 s hop)."""
    rows = []
    for did, g in windows.sort_values(["drive_id", "t_start"]).groupby("drive_id", sort=False):
        cur = None
        for w in g.itertuples():
            lab = getattr(w, label_col)
            conf = getattr(w, conf_col) if conf_col else 1.0
            if cur and lab == cur["label"] and w.t_start <= cur["end_s"] + 1e-9:
                cur["end_s"] = max(cur["end_s"], w.t_end)
                cur["conf"].append(conf)
                continue
            if cur:
                rows.append(cur)
            cur = {"drive_id": did, "start_s": w.t_start, "end_s": w.t_end, "label": lab, "conf": [conf]} \
                if lab in defects else None
        if cur:
            rows.append(cur)
    rows = [r for r in rows if len(r["conf"]) >= min_windows]
    out = pd.DataFrame(rows, columns=["drive_id", "start_s", "end_s", "label", "conf"])
    out["confidence"] = [float(np.mean(c)) for c in out.pop("conf")] if len(out) else []
    return out


def match_events(pred: pd.DataFrame, truth: pd.DataFrame, tolerance_s: float = 0.5) -> list[tuple[int, int]]:
    """(pred index, truth index) pairs: each predicted event (drive_id, start_s, end_s, label)
    takes the first free true event (drive_id, label, t_front) of its drive and class whose
    front-axle time lies within ``tolerance_s`` of its span; each true event matches once."""
    pairs, used = [], set()
    for e in pred.itertuples():
        cand = truth[(truth.drive_id == e.drive_id) & (truth.label == e.label)
                     & (truth.t_front >= e.start_s - tolerance_s) & (truth.t_front <= e.end_s + tolerance_s)]
        free = [i for i in cand.index if i not in used]
        if free:
            used.add(free[0])
            pairs.append((e.Index, free[0]))
    return pairs


def event_metrics(pred: pd.DataFrame, truth: pd.DataFrame, defects: tuple[str, ...],
                  tolerance_s: float = 0.5) -> dict:
    """Precision, recall, F1 per defect class. truth: drive_id, label, t_front."""
    out = {}
    for c in defects:
        p = pred[pred.label == c]
        t = truth[truth.label == c]
        tp = len(match_events(p, t, tolerance_s))
        out[c] = _prf(tp, len(p) - tp, len(t) - tp) | {"n_pred": int(len(p)), "n_true": int(len(t))}
    return out
