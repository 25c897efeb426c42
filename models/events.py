"""Decoding per-step network outputs into road-defect events, rough stretches and unknown spans.

Inputs are one drive on a uniform time grid ``t`` (s, increasing, ~20 Hz): class probabilities
``probs`` (n, k) in ``classes`` order, per-step estimates (severity in cm, IRI in m/km), the
estimated speed (m/s, NaN = unknown; under ``min_speed_mps`` it is read as unknown too) and
``usable`` (the flow is usable at that step). Unusable steps are unknown: they never produce
events and never count as rough.

A defect event where the estimator itself is unsure of the car's pitch is dropped (``sd_gate``):
``rel_sd`` per step is the smoother's posterior sd of the pitch rate over the video's own noise
floor (its median), and a peak whose steps within sd_gate_half_s reach sd_gate times that floor
is a glitch of the flow (a texture the matcher loses for a moment, a codec burst), not a jolt.

Defects (bump, pothole) are found class-blind: peaks of p_bump + p_pothole, so a mixed bump/
pothole response is one event, labelled with the larger class at the peak. The network fires at
the front-axle crossing and may fire again at the rear axle wheelbase/speed later; that weaker
echo is dropped, so each defect is reported once, at its front crossing.

The network's defect probability near a crossing is often a plateau a few steps wide, whose
highest step moves by a few hundredths of probability (another lag, window or codec). An event's
time is therefore the probability-weighted mean time of the plateau, the steps around the peak
within ``peak_level`` of it, not its highest step.

Times: ``start_s`` and ``end_s`` are values of ``t``; ``t_s`` lies between them. Rough stretches
and unknown spans treat step i as covering [t_i - dt/2, t_i + dt/2], so a run of m steps lasts m*dt.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

EVENT_COLUMNS = ["t_s", "start_s", "end_s", "label", "confidence", "severity_cm"]
ROUGH_COLUMNS = ["start_s", "end_s", "label", "confidence", "iri_m_km", "length_m"]


def _f(default: float, lo: float, hi: float):
    return field(default=default, metadata={"range": (lo, hi)})


@dataclass(frozen=True)
class EventRules:
    """How per-step outputs become events and rough stretches (units in the comments)."""

    threshold: float = _f(0.5, 0.01, 1.0)  # least peak p_bump + p_pothole for an event
    span_level: float = _f(0.5, 0.05, 1.0)  # start/end: where the defect prob falls below span_level * peak
    max_half_span_s: float = _f(0.75, 0.0, 0.75)  # s: start/end at most this far from the peak (span <= 1.5 s)
    # t_s: the p-weighted mean time of the peak's contiguous usable steps with p >= peak_level * peak
    # (1.0: the peak step itself, as models trained before it read)
    peak_level: float = _f(0.9, 0.5, 1.0)
    min_gap_s: float = _f(0.4, 0.0, 5.0)  # s: defect peaks closer than this are one event (the stronger)
    wheelbase_min_m: float = _f(2.2, 1.0, 6.0)  # m: a weaker peak wheelbase/speed later, for any wheelbase
    wheelbase_max_m: float = _f(3.3, 1.0, 6.0)  # m: in [min, max] (+-rear_slack_s), is the rear axle
    rear_slack_s: float = _f(0.15, 0.0, 1.0)  # s: how far from wheelbase/speed the rear axle's peak may lie
    rear_gap_s: float = _f(0.8, 0.0, 3.0)  # s: with the speed unknown, a weaker peak this soon after is the rear axle
    severity_half_s: float = _f(0.1, 0.0, 1.0)  # s: severity is the defect-probability-weighted mean within this
    rough_threshold: float = _f(0.5, 0.01, 1.0)  # smoothed p_rough above this is rough
    rough_smooth_s: float = _f(1.0, 0.0, 30.0)  # s: centred moving-average width for p_rough
    rough_min_s: float = _f(2.0, 0.0, 600.0)  # s: shorter rough runs are dropped
    rough_merge_gap_s: float = _f(1.0, 0.0, 60.0)  # s: rough runs this close (no unknown between) merge
    segment_m: float = _f(100.0, 1.0, 10000.0)  # m: rough pieces per this much road where speed is known
    segment_s: float = _f(10.0, 0.5, 3600.0)  # s: ... and per this much time where it is not
    # m/s: a speed under this is unknown. The camera reads a standstill wherever the road band
    # barely changes between frames (dusk; a codec copying flat blocks) while the car drives on,
    # and a rear axle wheelbase / 0.05 m/s later, or 100 m pieces, would never come.
    min_speed_mps: float = _f(1.0, 0.0, 10.0)
    # a defect event is dropped where rel_sd (the pitch rate's posterior sd over the video's
    # median) reaches sd_gate within sd_gate_half_s (s) of its peak; 0: no gate
    sd_gate: float = _f(0.0, 0.0, 100.0)
    sd_gate_half_s: float = _f(0.3, 0.0, 2.0)


DEFAULT_RULES = EventRules()
#: The sd_gate values training chooses among on val, and evaluate decodes again at (0: none).
SD_GATES = (0.0, 3.0, 4.0, 5.0, 6.0, 8.0)
#: Rules added after models were trained, at the value those models' cards imply.
RULES_FIELDS_ADDED = {"peak_level": 1.0, "sd_gate": 0.0, "sd_gate_half_s": 0.3}


def relative_sd(pitch_sd, noise_floor) -> np.ndarray:
    """rel_sd per step: the pitch rate's posterior sd (rad/s) over the video's noise floor
    (rad/s, its median sd; per step or one value); NaN where either is missing or the floor
    is not positive."""
    sd = np.asarray(pitch_sd, dtype=float)
    floor = np.broadcast_to(np.asarray(noise_floor, dtype=float), sd.shape)
    ok = np.isfinite(sd) & np.isfinite(floor) & (floor > 0)
    return np.divide(sd, floor, out=np.full(sd.shape, np.nan), where=ok)


def _grid(t, usable, *columns) -> tuple[np.ndarray, np.ndarray, float, list[np.ndarray]]:
    """Checked float time grid, bool usable mask, step dt (s) and float per-step columns."""
    t = np.asarray(t, dtype=float)
    usable = np.asarray(usable, dtype=bool)
    if t.ndim != 1:
        raise ValueError(f"t: expected a 1-D array of times, got shape {t.shape}")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("t: times must be strictly increasing")
    if usable.shape != t.shape:
        raise ValueError(f"usable: shape {usable.shape} does not match t {t.shape}")
    out = []
    for name, c in columns:
        c = np.full(t.shape, np.nan) if c is None else np.asarray(c, dtype=float)
        if c.shape != t.shape:
            raise ValueError(f"{name}: shape {c.shape} does not match t {t.shape}")
        out.append(c)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return t, usable, dt, out


def _class_probs(probs, classes, names, n: int) -> list[np.ndarray]:
    probs = np.asarray(probs, dtype=float)
    if probs.shape != (n, len(classes)):
        raise ValueError(f"probs: expected shape ({n}, {len(classes)}) for classes {tuple(classes)}, got {probs.shape}")
    missing = [c for c in names if c not in classes]
    if missing:
        raise ValueError(f"classes: {', '.join(missing)} not among {tuple(classes)}")
    return [probs[:, list(classes).index(c)] for c in names]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) step index of each run of True."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1, strict=True))


def _peaks(p: np.ndarray) -> np.ndarray:
    """Indices of local maxima of p (the middle step of a flat top)."""
    if p.size == 0:
        return np.array([], dtype=int)
    new = np.r_[True, p[1:] != p[:-1]]
    starts = np.flatnonzero(new)
    ends = np.r_[starts[1:] - 1, p.size - 1]
    v = p[starts]
    up = np.r_[True, v[1:] > v[:-1]]
    down = np.r_[v[:-1] > v[1:], True]
    keep = up & down
    return (starts[keep] + ends[keep]) // 2


def defect_events(t, probs, classes, severity_cm, speed_mps, usable, rules: EventRules = DEFAULT_RULES,
                  defects: tuple[str, ...] = ("bump", "pothole"), rel_sd=None) -> pd.DataFrame:
    """Defect events of one drive: t_s (s, the front-axle crossing estimate: the peak's plateau
    time, see peak_level), start_s, end_s (s, where the defect probability falls below
    span_level * peak, within max_half_span_s), label, confidence (the label's probability at
    the peak) and severity_cm (the defect-probability-weighted mean of ``severity_cm`` over
    usable steps within severity_half_s of t_s; NaN if none). With ``rel_sd`` (relative_sd per
    step; None: no gate) and rules.sd_gate > 0, an event is dropped where the pitch was too
    uncertain (uncertain); it still takes its rear-axle echo with it."""
    t, usable, _, (sev, speed, rel_sd) = _grid(t, usable, ("severity_cm", severity_cm), ("speed_mps", speed_mps),
                                               ("rel_sd", rel_sd))
    speed = known_speed(speed, rules)
    per = np.stack(_class_probs(probs, classes, defects, t.size), axis=1) if t.size else np.zeros((0, len(defects)))
    p = np.where(usable, np.nan_to_num(per.sum(axis=1), nan=0.0), 0.0)

    cand = [i for i in _peaks(p) if usable[i] and p[i] >= rules.threshold]
    kept: list[int] = []
    for i in sorted(cand, key=lambda i: (-p[i], t[i])):  # strongest first; min_gap_s suppression
        if all(abs(t[i] - t[j]) >= rules.min_gap_s for j in kept):
            kept.append(i)

    fronts: list[int] = []
    for i in sorted(kept):  # time order: drop a weaker rear-axle echo of an earlier event
        if not any(p[i] < p[j] and _is_rear(t[i] - t[j], speed[j], rules) for j in fronts):
            fronts.append(i)

    rows = []
    for i in fronts:
        if uncertain(t, rel_sd, usable, i, rules):
            continue
        k = int(np.argmax(per[i]))
        lo, hi = _span(t, p, usable, i, rules)
        at = _plateau_time(t, p, usable, i, rules)
        near = usable & (np.abs(t - at) <= rules.severity_half_s + 1e-9) & np.isfinite(sev) & (p > 0)
        s = float(np.average(sev[near], weights=p[near])) if near.any() else float("nan")
        rows.append((at, float(t[lo]), float(t[hi]), defects[k], float(per[i, k]), s))
    return pd.DataFrame(rows, columns=EVENT_COLUMNS)


def uncertain(t, rel_sd, usable, i: int, rules: EventRules) -> bool:
    """Whether the usable steps within sd_gate_half_s of step ``i`` reach rules.sd_gate in
    ``rel_sd`` (never with the gate off, or where rel_sd is NaN throughout)."""
    if rules.sd_gate <= 0:
        return False
    near = usable & (np.abs(t - t[i]) <= rules.sd_gate_half_s + 1e-9) & np.isfinite(rel_sd)
    return bool(near.any() and rel_sd[near].max() >= rules.sd_gate)


def known_speed(speed: np.ndarray, rules: EventRules) -> np.ndarray:
    """The speed (m/s) with what ``rules`` calls unknown (under min_speed_mps) set to NaN."""
    return np.where(speed >= rules.min_speed_mps, speed, np.nan)


def _is_rear(dt: float, v: float, rules: EventRules) -> bool:
    """A peak ``dt`` s after a front crossing at speed ``v`` (m/s) lies where its rear axle hits:
    within rear_slack_s of [wheelbase_min_m, wheelbase_max_m] / v, or (speed unknown) within
    rear_gap_s."""
    if np.isfinite(v) and v > 0:
        return rules.wheelbase_min_m / v - rules.rear_slack_s - 1e-9 <= dt <= rules.wheelbase_max_m / v + \
            rules.rear_slack_s + 1e-9
    return 0 < dt <= rules.rear_gap_s + 1e-9


def _plateau_time(t, p, usable, i: int, rules: EventRules) -> float:
    """The p-weighted mean time (s) of the usable steps around peak ``i`` with p within
    peak_level (or span_level, the higher) of p[i], within max_half_span_s of it; t[i]
    itself at peak_level 1."""
    if rules.peak_level >= 1.0:
        return float(t[i])
    # never wider than the span (span_level may be the higher), so start_s <= t_s <= end_s
    lo, hi = _run(t, p, usable, i, max(rules.peak_level, rules.span_level) * p[i], rules.max_half_span_s)
    return float(np.average(t[lo:hi + 1], weights=p[lo:hi + 1]))


def _span(t, p, usable, i: int, rules: EventRules) -> tuple[int, int]:
    return _run(t, p, usable, i, rules.span_level * p[i], rules.max_half_span_s)


def _run(t, p, usable, i: int, level: float, half_s: float) -> tuple[int, int]:
    """First and last index of the contiguous usable steps around ``i`` with p >= level, at
    most ``half_s`` (s) from t[i]."""
    ok = usable & (p >= level) & (np.abs(t - t[i]) <= half_s + 1e-9)
    lo = hi = i
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < t.size - 1 and ok[hi + 1]:
        hi += 1
    return lo, hi


def rough_stretches(t, probs, classes, iri_m_km, speed_mps, usable,
                    rules: EventRules = DEFAULT_RULES) -> pd.DataFrame:
    """Rough road of one drive, in pieces: start_s, end_s (s), label "rough", confidence (mean
    p_rough over the piece's usable steps), iri_m_km (mean estimated IRI over them, m/km) and
    length_m (road length from the speed; NaN if the speed is unknown anywhere in the piece).

    p_rough is smoothed (centred mean over rough_smooth_s, usable steps only); usable steps above
    rough_threshold form runs, runs separated by at most rough_merge_gap_s of usable steps merge,
    runs shorter than rough_min_s are dropped, and each run is cut every segment_m of road (each
    step adds speed*dt / segment_m) or, where the speed is unknown, every segment_s (dt / segment_s).
    """
    t, usable, dt, (iri, speed) = _grid(t, usable, ("iri_m_km", iri_m_km), ("speed_mps", speed_mps))
    speed = known_speed(speed, rules)
    if t.size == 0:
        return pd.DataFrame(columns=ROUGH_COLUMNS)
    (pr,) = _class_probs(probs, classes, ("rough",), t.size)
    pr = np.where(usable, pr, np.nan)
    width = max(1, int(round(rules.rough_smooth_s / dt))) if dt > 0 else 1
    rough = usable & (_smooth(pr, width) > rules.rough_threshold)

    runs: list[list[int]] = []
    for a, b in _runs(rough):
        if runs and (a - runs[-1][1] - 1) * dt <= rules.rough_merge_gap_s + 1e-9 and usable[runs[-1][1]:a].all():
            runs[-1][1] = b
        else:
            runs.append([a, b])

    known = np.isfinite(speed)
    step_m = np.where(known, speed * dt, np.nan)
    progress = np.where(known, step_m / rules.segment_m, dt / rules.segment_s)
    rows = []
    for a, b in runs:
        if (b - a + 1) * dt < rules.rough_min_s - 1e-9:
            continue
        before = np.r_[0.0, np.cumsum(progress[a:b])]  # progress at each step's start
        piece = np.floor(before + 1e-9).astype(int)
        for k in np.unique(piece):
            idx = a + np.flatnonzero(piece == k)
            u = idx[usable[idx]]
            rows.append((t[idx[0]] - dt / 2, t[idx[-1]] + dt / 2, "rough", _mean(pr[u]), _mean(iri[u]),
                         float(step_m[idx].sum()) if known[idx].all() else float("nan")))
    return pd.DataFrame(rows, columns=ROUGH_COLUMNS)


def _smooth(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving mean over an odd number of steps near w, ignoring NaN."""
    half = w // 2
    k = np.ones(2 * half + 1)
    ok = np.isfinite(x)
    num = np.convolve(np.where(ok, x, 0.0), k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def _mean(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def unknown_spans(t, usable, min_s: float = 0.0) -> pd.DataFrame:
    """start_s, end_s (s) of each run of unusable steps lasting at least ``min_s`` (s)."""
    t, usable, dt, _ = _grid(t, usable)
    rows = [(t[a] - dt / 2, t[b] + dt / 2) for a, b in _runs(~usable) if (b - a + 1) * dt >= min_s - 1e-9]
    return pd.DataFrame(rows, columns=["start_s", "end_s"], dtype=float)
