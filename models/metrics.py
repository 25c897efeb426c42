"""Per-step (or per-window) classification metrics and event-level detection metrics.

A reported event (drive_id, label, t_s, optionally start_s, end_s) matches a free true event
(drive_id, label, t_front) of its drive, and of its class unless class-blind, when
|t_s - t_front| <= tolerance_s or t_front lies in [start_s, end_s]. Matching is greedy by the
smallest time error first; each reported and each true event matches at most once, so a second
report of one defect (e.g. its rear-axle echo) is a false positive.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import chi2


def pooled_f1(counts: np.ndarray) -> np.ndarray:
    """Pooled F1 = 2 tp / (2 tp + fp + fn) of each row of (..., 3) summed counts; 0 where empty."""
    denom = 2 * counts[..., 0] + counts[..., 1] + counts[..., 2]
    return np.divide(2 * counts[..., 0], denom, out=np.zeros(denom.shape), where=denom > 0)


def _unit_draws(n: int, resamples: int, seed: int) -> np.ndarray:
    """(resamples, n): how often each of n units is drawn in each bootstrap resample."""
    rng = np.random.default_rng(seed)
    return rng.multinomial(n, np.full(n, 1.0 / n), size=resamples)


def f1_standard_error(counts: np.ndarray, resamples: int = 1000, seed: int = 0) -> float:
    """The bootstrap standard error of a pooled event F1 over independent units (drives):
    ``counts`` (n, 3) holds each unit's tp, fp and fn; units are drawn with replacement
    ``resamples`` times and F1 = 2 tp / (2 tp + fp + fn) pooled over each draw. 0 for fewer
    than 2 units."""
    counts = np.asarray(counts, dtype=float).reshape(-1, 3)
    if len(counts) < 2:
        return 0.0
    return float(np.std(pooled_f1(_unit_draws(len(counts), resamples, seed) @ counts), ddof=1))


def rate_interval(count: int, exposure: float, level: float = 0.95) -> tuple[float, float] | None:
    """The exact (Garwood) ``level`` interval of a Poisson rate: ``count`` events seen in
    ``exposure`` (e.g. hours), as (low, high) events per unit of exposure; None without any
    exposure. Zero events still bound the rate: (0, -ln((1 - level) / 2) / exposure)."""
    if exposure <= 0:
        return None
    tail = (1.0 - level) / 2.0
    low = chi2.ppf(tail, 2 * count) / 2.0 if count > 0 else 0.0
    return float(low / exposure), float(chi2.ppf(1.0 - tail, 2 * count + 2) / 2.0 / exposure)


def paired_f1_difference(a: np.ndarray, b: np.ndarray, resamples: int = 1000, seed: int = 0) -> tuple[float, float]:
    """Pooled event F1 of ``a`` less that of ``b``, and the bootstrap standard error of the
    difference, where row i of each ((n, 3): tp, fp, fn) is the same unit under two
    conditions (drive i generated twice, one factor moved): a resample draws unit i for both,
    so what the two share (road, speed, vehicle) cancels out of the spread. SE 0 for fewer
    than 2 units."""
    a = np.asarray(a, dtype=float).reshape(-1, 3)
    b = np.asarray(b, dtype=float).reshape(-1, 3)
    if a.shape != b.shape:
        raise ValueError(f"paired counts differ in shape: {a.shape} and {b.shape}")
    diff = float(pooled_f1(a.sum(axis=0)) - pooled_f1(b.sum(axis=0)))
    if len(a) < 2:
        return diff, 0.0
    w = _unit_draws(len(a), resamples, seed)
    return diff, float(np.std(pooled_f1(w @ a) - pooled_f1(w @ b), ddof=1))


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


def match_events(pred: pd.DataFrame, truth: pd.DataFrame, tolerance_s: float = 0.5,
                 class_blind: bool = False) -> list[tuple]:
    """(pred index, truth index) pairs, sorted by pred index. pred: drive_id, label, t_s (s) and
    optionally start_s, end_s (s); truth: drive_id, label, t_front (s). drive_id may be absent
    from both (one drive)."""
    for name, df, cols in (("pred", pred, ("label", "t_s")), ("truth", truth, ("label", "t_front"))):
        missing = [c for c in cols if c not in df.columns]
        if missing:
            raise ValueError(f"{name}: missing column(s) {', '.join(missing)}")
    if not len(pred) or not len(truth):
        return []
    has_span = {"start_s", "end_s"} <= set(pred.columns)
    p = pd.DataFrame({"i": pred.index, "pos": np.arange(len(pred)), "d": _drive(pred), "lab_p": pred.label.to_numpy(),
                      "t": pred.t_s.to_numpy(float),
                      "a": pred.start_s.to_numpy(float) if has_span else np.nan,
                      "b": pred.end_s.to_numpy(float) if has_span else np.nan})
    q = pd.DataFrame({"j": truth.index, "d": _drive(truth), "lab_t": truth.label.to_numpy(),
                      "tf": truth.t_front.to_numpy(float)})
    c = p.merge(q, on="d")
    if not class_blind:
        c = c[c["lab_p"] == c["lab_t"]]
    err = (c["t"] - c["tf"]).abs()
    c = c.assign(err=err)[(err <= tolerance_s + 1e-9) | ((c["tf"] >= c["a"]) & (c["tf"] <= c["b"]))]
    pairs, used_p, used_t = [], set(), set()
    for r in c.sort_values(["err", "t", "tf"], kind="stable").itertuples():
        if r.i not in used_p and r.j not in used_t:
            used_p.add(r.i)
            used_t.add(r.j)
            pairs.append((r.pos, r.i, r.j))
    return [(i, j) for _, i, j in sorted(pairs)]


def _drive(df: pd.DataFrame) -> np.ndarray:
    return df.drive_id.to_numpy() if "drive_id" in df.columns else np.zeros(len(df), dtype=int)


def event_metrics(pred: pd.DataFrame, truth: pd.DataFrame, defects: tuple[str, ...],
                  tolerance_s: float = 0.5) -> dict:
    """Event detection figures (columns as for ``match_events``):
    - per class in ``defects`` and "defect" (class-blind over all of them): precision, recall,
      f1, tp, fp, fn, n_pred, n_true;
    - "time_error_s": median, p90 (s) and n of |t_s - t_front| over the class-blind matches;
    - "severity": over the class-blind matches with a finite pred ``severity_cm`` and a finite
      true ``severity_cm`` (or ``amplitude_cm``), ``severity_figures``, and the same per true
      class under "per_class"; n = 0 and None values when either is absent."""
    pred = pred[pred.label.isin(defects)]
    truth = truth[truth.label.isin(defects)]
    out = {}
    for c in defects:
        p, t = pred[pred.label == c], truth[truth.label == c]
        tp = len(match_events(p, t, tolerance_s))
        out[c] = _prf(tp, len(p) - tp, len(t) - tp) | {"n_pred": int(len(p)), "n_true": int(len(t))}
    pairs = match_events(pred, truth, tolerance_s, class_blind=True)
    out["defect"] = _prf(len(pairs), len(pred) - len(pairs), len(truth) - len(pairs)) | {
        "n_pred": int(len(pred)), "n_true": int(len(truth))}
    err = np.array([abs(pred.t_s.loc[i] - truth.t_front.loc[j]) for i, j in pairs], dtype=float)
    out["time_error_s"] = {"median": float(np.median(err)) if err.size else None,
                           "p90": float(np.percentile(err, 90)) if err.size else None, "n": int(err.size)}
    out["severity"] = _severity(pred, truth, pairs)
    return out


def _severity(pred: pd.DataFrame, truth: pd.DataFrame, pairs: list[tuple]) -> dict:
    col = next((c for c in ("severity_cm", "amplitude_cm") if c in truth.columns), None)
    est, true, label = np.array([]), np.array([]), np.array([], dtype=object)
    if col and "severity_cm" in pred.columns and pairs:
        est = np.array([pred.severity_cm.loc[i] for i, _ in pairs], dtype=float)
        true = np.array([truth[col].loc[j] for _, j in pairs], dtype=float)
        label = np.array([truth.label.loc[j] for _, j in pairs], dtype=object)
        ok = np.isfinite(est) & np.isfinite(true)
        est, true, label = est[ok], true[ok], label[ok]
    out = severity_figures(est, true)
    out["per_class"] = {str(c): severity_figures(est[label == c], true[label == c]) for c in sorted(set(label))}
    return out


def severity_figures(est: np.ndarray, true: np.ndarray) -> dict:
    """How well estimated severities (cm) follow the true ones: n; median_abs_error_cm,
    mean_abs_error_cm and median_rel_error (|error| / true, true > 0); r, the Pearson
    correlation (None below 3 pairs or without spread); and constant_mae_cm, the mean
    absolute error of answering every defect with the true values' median, the no-skill
    reference a useful estimate must beat. Pairs with a non-finite value are left out;
    None values when none is left."""
    est, true = np.asarray(est, float), np.asarray(true, float)
    ok = np.isfinite(est) & np.isfinite(true)
    est, true = est[ok], true[ok]
    if not len(est):
        return {"n": 0, "median_abs_error_cm": None, "mean_abs_error_cm": None, "median_rel_error": None,
                "r": None, "constant_mae_cm": None}
    abs_err = np.abs(est - true)
    rel = abs_err[true > 0] / true[true > 0]
    spread = len(est) >= 3 and np.std(est) > 0 and np.std(true) > 0
    return {"n": int(len(est)), "median_abs_error_cm": float(np.median(abs_err)),
            "mean_abs_error_cm": float(np.mean(abs_err)),
            "median_rel_error": float(np.median(rel)) if rel.size else None,
            "r": float(np.corrcoef(est, true)[0, 1]) if spread else None,
            "constant_mae_cm": float(np.mean(np.abs(true - np.median(true))))}


def iri_metrics(pred_rough: pd.DataFrame, truth_segments: pd.DataFrame) -> dict:
    """Estimated against true IRI (m/km). pred_rough: drive_id, start_s, end_s, iri_m_km (one
    row per reported rough piece); truth_segments: drive_id, start_s, end_s, iri_m_km. Each piece's
    true IRI is the overlap-weighted mean of the true segments over its span; pieces with no
    overlap or no estimate are skipped. Returns n, median_abs_error_m_km, median_rel_error and
    r2 (1 - SSE / SST over the pieces; None with fewer than 3 pieces or no spread)."""
    est, true = [], []
    for r in pred_rough.itertuples():
        s = truth_segments
        if "drive_id" in s.columns and hasattr(r, "drive_id"):
            s = s[s.drive_id == r.drive_id]
        w = (np.minimum(s.end_s, r.end_s) - np.maximum(s.start_s, r.start_s)).clip(lower=0).to_numpy(float)
        v = s.iri_m_km.to_numpy(float)
        ok = (w > 0) & np.isfinite(v)
        if ok.any() and np.isfinite(r.iri_m_km):
            est.append(float(r.iri_m_km))
            true.append(float(np.average(v[ok], weights=w[ok])))
    est, true = np.array(est), np.array(true)
    if not est.size:
        return {"n": 0, "median_abs_error_m_km": None, "median_rel_error": None, "r2": None}
    err = np.abs(est - true)
    sst = float(np.sum((true - true.mean()) ** 2))
    return {"n": int(est.size), "median_abs_error_m_km": float(np.median(err)),
            "median_rel_error": float(np.median(err[true > 0] / true[true > 0])) if (true > 0).any() else None,
            "r2": 1.0 - float(np.sum(err**2)) / sst if est.size >= 3 and sst > 0 else None}
