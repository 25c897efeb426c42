"""Event decoding and detection metrics on synthetic traces whose answer is known."""

import numpy as np
import pandas as pd
import pytest

from models.events import EventRules, defect_events, relative_sd, rough_stretches, unknown_spans
from models.metrics import event_metrics, iri_metrics, match_events, severity_figures

CLASSES = ("smooth", "rough", "bump", "pothole")
DT = 0.05  # s, the 20 Hz step


def grid(duration_s):
    return np.round(np.arange(0.0, duration_s, DT), 6)


def probs_from(t, **traces):
    """(n, 4) probabilities: the given class traces, the rest of the mass on smooth."""
    p = np.zeros((t.size, len(CLASSES)))
    for name, v in traces.items():
        p[:, CLASSES.index(name)] = v
    p[:, 0] = 1.0 - p[:, 1:].sum(axis=1)
    return p


def gauss(t, t0, height, sigma=0.1):
    return height * np.exp(-0.5 * ((t - t0) / sigma) ** 2)


def events(t, speed=14.0, usable=None, severity=None, rules=None, rel_sd=None, **traces):
    return defect_events(t, probs_from(t, **traces), CLASSES, severity, np.full(t.size, speed),
                         np.ones(t.size, bool) if usable is None else usable, rules or EventRules(),
                         rel_sd=rel_sd)


# --- defect events ---

def test_one_pothole_peak_gives_one_event_with_its_time_span_and_severity():
    t = grid(10.0)
    severity = np.where(np.abs(t - 4.27) <= 0.3, 6.0, 1.0)  # 6 cm near the defect, 1 cm elsewhere
    ev = events(t, severity=severity, pothole=gauss(t, 4.27, 0.9))
    assert len(ev) == 1
    e = ev.iloc[0]
    assert e.label == "pothole"
    assert abs(e.t_s - 4.27) <= DT
    assert e.start_s < e.t_s < e.end_s and e.end_s - e.start_s <= 1.5
    # a sigma-0.1 s Gaussian is above half its peak for +-0.118 s: the outermost steps inside are 4.20, 4.35
    assert e.start_s == pytest.approx(4.20) and e.end_s == pytest.approx(4.35)
    assert e.confidence == pytest.approx(gauss(t, 4.27, 0.9).max())
    assert e.severity_cm == pytest.approx(6.0)


def test_below_threshold_no_event_and_a_wide_response_is_capped_at_max_half_span():
    t = grid(10.0)
    assert events(t, bump=gauss(t, 4.0, 0.45)).empty
    wide = events(t, bump=gauss(t, 5.0, 0.9, sigma=2.0)).iloc[0]
    assert wide.t_s == pytest.approx(5.0)
    assert wide.start_s == pytest.approx(4.25) and wide.end_s == pytest.approx(5.75)


def test_a_plateau_is_timed_at_its_weighted_middle_however_its_top_wobbles():
    # A flat top 3.90-4.15 s at 0.95 +- 0.01 around a crossing at 4.025 s: the highest step
    # lies at either end depending on the wobble; the plateau time does not move.
    t = grid(10.0)
    top = (t >= 3.9 - 1e-9) & (t <= 4.15 + 1e-9)
    base = np.where(top, 0.95, gauss(t, 4.025, 0.95, sigma=0.12))
    times = {}
    for sign in (1.0, -1.0):
        wobble = np.where(top, sign * 0.01 * (t - 4.025) / 0.125, 0.0)
        times[sign] = [events(t, bump=base + wobble, rules=EventRules(peak_level=lv)).t_s.item() for lv in (1.0, 0.9)]
    assert times[1.0][0] == pytest.approx(4.15) and times[-1.0][0] == pytest.approx(3.90)  # peak step: 0.25 s apart
    assert times[1.0][1] == pytest.approx(4.025, abs=0.01) and times[-1.0][1] == pytest.approx(4.025, abs=0.01)
    assert EventRules().peak_level == 0.9


def test_mixed_bump_pothole_response_is_one_event_of_the_larger_class():
    t = grid(10.0)
    ev = events(t, bump=gauss(t, 3.0, 0.35), pothole=gauss(t, 3.0, 0.3))  # neither alone reaches 0.5
    assert list(ev.label) == ["bump"]
    assert ev.confidence.iloc[0] == pytest.approx(0.35)


def test_rear_axle_echo_is_dropped_but_two_real_defects_are_kept():
    t = grid(10.0)
    rear = 5.0 + 2.8 / 14.0
    ev = events(t, speed=14.0, pothole=gauss(t, 5.0, 0.9) + gauss(t, rear, 0.6))
    assert len(ev) == 1 and ev.t_s.iloc[0] == pytest.approx(5.0, abs=DT)  # the echo's tail pulls the sum to 5.05
    two = events(t, speed=14.0, pothole=gauss(t, 5.0, 0.9) + gauss(t, 6.0, 0.6))
    assert two.t_s.tolist() == pytest.approx([5.0, 6.0])


def test_rear_axle_window_follows_the_speed_beyond_min_gap():
    t = grid(10.0)
    rear = 5.0 + 2.8 / 6.0  # 0.467 s later: outside min_gap_s (0.4 s)
    trace = gauss(t, 5.0, 0.9) + gauss(t, rear, 0.6)
    assert len(events(t, speed=6.0, bump=trace)) == 1  # window (2.2-3.3)/6 +- 0.15 = 0.22-0.70 s
    assert len(events(t, speed=30.0, bump=trace)) == 2  # window (2.2-3.3)/30 +- 0.15 = 0-0.26 s
    assert len(events(t, speed=3.0, bump=trace)) == 2  # window (2.2-3.3)/3 +- 0.15 = 0.58-1.25 s: too soon
    assert len(events(t, speed=np.nan, bump=trace)) == 1  # unknown speed: within rear_gap_s = 0.8 s
    assert len(events(t, speed=np.nan, bump=trace, rules=EventRules(rear_gap_s=0.42))) == 2


def test_a_camera_speed_near_a_standstill_is_read_as_unknown():
    """Where the road band barely changes between frames (dusk, a codec copying flat blocks)
    the camera reads 0.05 m/s while the car drives on: taken at its word, the rear axle would
    come 44-66 s later and the echo 0.47 s after the front would be a second defect. Under
    min_speed_mps (1 m/s) the speed is unknown, so the echo falls within rear_gap_s."""
    t = grid(10.0)
    trace = gauss(t, 5.0, 0.9) + gauss(t, 5.47, 0.6)
    assert len(events(t, speed=0.05, bump=trace)) == 1
    assert len(events(t, speed=0.05, bump=trace, rules=EventRules(min_speed_mps=0.0))) == 2
    assert len(events(t, speed=6.0, bump=trace)) == 1  # a real 6 m/s is kept: window 0.22-0.70 s


def test_a_stronger_later_peak_is_not_an_echo():
    t = grid(10.0)
    assert len(events(t, speed=6.0, bump=gauss(t, 5.0, 0.6) + gauss(t, 5.47, 0.9))) == 2


def test_unusable_steps_suppress_events_and_are_reported_as_unknown():
    t = grid(10.0)
    usable = ~((t >= 3.5) & (t < 5.0))
    trace = gauss(t, 4.27, 0.9) + gauss(t, 7.0, 0.8)
    ev = events(t, usable=usable, pothole=trace)
    assert ev.t_s.tolist() == pytest.approx([7.0])
    spans = unknown_spans(t, usable)
    assert len(spans) == 1
    assert spans.start_s.iloc[0] == pytest.approx(3.475) and spans.end_s.iloc[0] == pytest.approx(4.975)
    assert unknown_spans(t, usable, min_s=2.0).empty


def test_the_sd_gate_drops_a_peak_where_the_pitch_was_uncertain_and_keeps_its_echo_silent():
    """Two bumps at 14 m/s, 3.0 s and 6.0 s, each with its rear-axle echo 0.2 s later. The
    estimator's pitch sd is 5x the video's floor at 6.1 s (within sd_gate_half_s 0.3 s of the
    second), 2x elsewhere. A gate of 4 drops the second event but not the first; its echo is
    not promoted to an event. A gate of 6, no gate, or no uncertainty keep both."""
    t = grid(10.0)
    trace = sum(gauss(t, t0, 0.9) + gauss(t, t0 + 2.8 / 14.0, 0.6) for t0 in (3.0, 6.0))
    floor = 0.01  # rad/s
    pitch_sd = np.where(np.abs(t - 6.1) < 0.01, 5 * floor, 2 * floor)
    rel = relative_sd(pitch_sd, floor)
    assert rel.max() == pytest.approx(5.0) and np.median(rel) == pytest.approx(2.0)
    both = events(t, bump=trace, rel_sd=rel, rules=EventRules(sd_gate=0.0))
    assert both.t_s.tolist() == pytest.approx([3.0, 6.0], abs=DT)
    gated = events(t, bump=trace, rel_sd=rel, rules=EventRules(sd_gate=4.0))
    assert gated.t_s.tolist() == pytest.approx([3.0], abs=DT)
    assert len(events(t, bump=trace, rel_sd=rel, rules=EventRules(sd_gate=6.0))) == 2
    assert len(events(t, bump=trace, rules=EventRules(sd_gate=4.0))) == 2  # no rel_sd (the IMU's): no gate
    # the spike 0.4 s from the peak is outside a 0.3 s gate window, inside a 0.45 s one
    far = relative_sd(np.where(np.abs(t - 6.4) < 0.01, 5 * floor, 2 * floor), floor)
    assert len(events(t, bump=trace, rel_sd=far, rules=EventRules(sd_gate=4.0))) == 2
    assert len(events(t, bump=trace, rel_sd=far, rules=EventRules(sd_gate=4.0, sd_gate_half_s=0.45))) == 1
    # an unusable step's sd is not read: its flow is unknown, the event's own steps decide
    unusable = np.abs(t - 6.1) < 0.01
    kept = events(t, bump=trace, rel_sd=rel, usable=~unusable, rules=EventRules(sd_gate=4.0))
    assert kept.t_s.tolist() == pytest.approx([3.0, 6.0], abs=DT)


def test_relative_sd_is_nan_without_a_positive_floor():
    rel = relative_sd(np.array([0.02, 0.02, np.nan, 0.02]), np.array([0.01, 0.0, 0.01, np.nan]))
    assert rel[0] == pytest.approx(2.0) and np.isnan(rel[1:]).all()


def test_bad_shapes_raise():
    t = grid(2.0)
    with pytest.raises(ValueError, match="probs"):
        defect_events(t, np.zeros((t.size, 3)), CLASSES, None, np.full(t.size, 10.0), np.ones(t.size, bool))
    with pytest.raises(ValueError, match="increasing"):
        unknown_spans(t[::-1], np.ones(t.size, bool))


# --- rough stretches ---

def rough_case(speed, iri=None, usable=None):
    t = grid(80.0)
    inside = (t >= 20.0) & (t <= 55.0)
    p = probs_from(t, rough=np.where(inside, 0.9, 0.05))
    iri = np.where(t < 40.0, 4.0, 8.0) if iri is None else iri
    return t, rough_stretches(t, p, CLASSES, iri, np.full(t.size, speed),
                              np.ones(t.size, bool) if usable is None else usable)


def test_rough_run_at_known_speed_is_cut_into_100_m_pieces_with_mean_iri():
    t, r = rough_case(10.0)
    assert (r.label == "rough").all()
    assert r.start_s.iloc[0] == pytest.approx(20.0, abs=0.1) and r.end_s.iloc[-1] == pytest.approx(55.0, abs=0.1)
    assert len(r) == 4
    assert r.length_m.iloc[:3].tolist() == pytest.approx([100.0] * 3)
    assert (r.end_s - r.start_s).iloc[:3].tolist() == pytest.approx([10.0] * 3)
    # IRI 4 m/km before 40 s, 8 after: the piece ~[20, 30] s is 4, the piece ~[40, 50] s is 8
    assert r.iri_m_km.iloc[0] == pytest.approx(4.0)
    assert r.iri_m_km.iloc[2] == pytest.approx(8.0)
    assert r.confidence.iloc[0] == pytest.approx(0.9)
    # pieces tile the run: each starts where the previous ends
    assert r.start_s.iloc[1:].tolist() == pytest.approx(r.end_s.iloc[:-1].tolist())


def test_rough_iri_is_the_mean_of_a_ramp():
    t = grid(80.0)
    _, r = rough_case(10.0, iri=t / 10.0)  # IRI = t/10: a piece's mean is its middle time / 10
    mids = ((r.start_s + r.end_s) / 2).to_numpy()
    assert r.iri_m_km.to_numpy() == pytest.approx(mids / 10.0, abs=1e-6)


def test_rough_with_unknown_speed_is_cut_every_10_s():
    _, r = rough_case(np.nan)
    assert len(r) == 4
    assert (r.end_s - r.start_s).iloc[:3].tolist() == pytest.approx([10.0] * 3)
    assert r.length_m.isna().all()


def test_faster_speed_gives_shorter_pieces():
    _, r = rough_case(20.0)  # 100 m every 5 s
    assert (r.end_s - r.start_s).iloc[0] == pytest.approx(5.0)
    assert len(r) == 7


def test_rough_at_a_standstill_reading_is_cut_every_10_s():
    """A camera reading 0.05 m/s would make one 35 s piece of 1.75 m; read as unknown, the
    run is cut every segment_s like any run of unknown speed."""
    _, r = rough_case(0.05)
    assert len(r) == 4
    assert (r.end_s - r.start_s).iloc[:3].tolist() == pytest.approx([10.0] * 3)
    assert r.length_m.isna().all()


def test_short_rough_blip_is_dropped_and_short_gaps_merge():
    t = grid(40.0)
    blip = (t >= 10.0) & (t < 11.0)
    rough = lambda mask: rough_stretches(t, probs_from(t, rough=np.where(mask, 0.95, 0.0)), CLASSES,  # noqa: E731
                                         np.ones(t.size), np.full(t.size, 10.0), np.ones(t.size, bool))
    assert rough(blip).empty
    gapped = ((t >= 5.0) & (t < 9.0)) | ((t >= 9.6) & (t < 14.0))  # 0.6 s gap < rough_merge_gap_s
    r = rough(gapped)
    assert len(r) == 1
    assert r.start_s.iloc[0] == pytest.approx(5.0, abs=0.1) and r.end_s.iloc[0] == pytest.approx(14.0, abs=0.1)


def test_rough_does_not_cover_unusable_steps():
    t = grid(80.0)
    usable = ~((t >= 30.0) & (t < 31.0))
    _, r = rough_case(np.nan, usable=usable)
    assert not ((r.start_s < 30.5) & (r.end_s > 30.5)).any()
    assert r.start_s.iloc[0] == pytest.approx(20.0, abs=0.1)


# --- metrics ---

def table(rows, cols):
    return pd.DataFrame(rows, columns=cols)


PRED_COLS = ["drive_id", "label", "t_s", "start_s", "end_s", "severity_cm"]
TRUE_COLS = ["drive_id", "label", "t_front", "severity_cm"]


def test_event_metrics_by_hand():
    pred = table([
        ("a", "bump", 5.1, 5.0, 5.2, 4.0),      # tp bump (error 0.1)
        ("a", "bump", 5.3, 5.2, 5.4, 4.0),      # rear-axle duplicate of the same bump: fp
        ("a", "pothole", 12.0, 11.5, 12.2, 9.0),  # true pothole at 12.4: error 0.4 -> tp
        ("a", "bump", 20.0, 19.9, 20.1, 2.0),   # true pothole at 20.0: class-blind tp, bump fp
        ("b", "pothole", 5.0, 4.9, 5.1, 5.0),   # drive b has nothing at 5.0: fp
        ("b", "pothole", 30.0, 29.0, 31.0, 3.0),  # truth at 30.9: outside 0.5 s, inside span -> tp
    ], PRED_COLS)
    truth = table([
        ("a", "bump", 5.0, 5.0),
        ("a", "pothole", 12.4, 10.0),
        ("a", "pothole", 20.0, 4.0),
        ("b", "pothole", 30.9, 6.0),
        ("b", "bump", 40.0, 3.0),  # missed
    ], TRUE_COLS)
    m = event_metrics(pred, truth, ("bump", "pothole"))
    assert (m["bump"]["tp"], m["bump"]["fp"], m["bump"]["fn"]) == (1, 2, 1)
    assert (m["pothole"]["tp"], m["pothole"]["fp"], m["pothole"]["fn"]) == (2, 1, 1)
    assert m["pothole"]["precision"] == pytest.approx(2 / 3) and m["pothole"]["recall"] == pytest.approx(2 / 3)
    assert (m["defect"]["tp"], m["defect"]["fp"], m["defect"]["fn"]) == (4, 2, 1)
    assert m["defect"]["f1"] == pytest.approx(2 * (4 / 6) * (4 / 5) / (4 / 6 + 4 / 5))
    assert (m["defect"]["n_pred"], m["defect"]["n_true"]) == (6, 5)
    # class-blind errors: 0.1, 0.4, 0.0, 0.9
    assert m["time_error_s"]["n"] == 4
    assert m["time_error_s"]["median"] == pytest.approx(0.25)
    assert m["time_error_s"]["p90"] == pytest.approx(np.percentile([0.1, 0.4, 0.0, 0.9], 90))
    # severity (pred, true): (4, 5), (9, 10), (2, 4), (3, 6) -> abs 1, 1, 2, 3; rel 0.2, 0.1, 0.5, 0.5
    sev = m["severity"]
    assert (sev["n"], sev["median_abs_error_cm"]) == (4, pytest.approx(1.5))
    assert sev["median_rel_error"] == pytest.approx(0.35)
    assert sev["mean_abs_error_cm"] == pytest.approx(1.75)
    assert sev["r"] == pytest.approx(np.corrcoef([4, 9, 2, 3], [5, 10, 4, 6])[0, 1])
    # answering the true median (5.5 cm) for every defect: |0.5| + |4.5| + |1.5| + |0.5| over 4
    assert sev["constant_mae_cm"] == pytest.approx(1.75)
    # per true class: the bump alone has no correlation; the potholes' (9, 10), (2, 4), (3, 6)
    bump, pothole = sev["per_class"]["bump"], sev["per_class"]["pothole"]
    assert (bump["n"], bump["mean_abs_error_cm"], bump["r"], bump["constant_mae_cm"]) == (1, 1.0, None, 0.0)
    assert (pothole["n"], pothole["mean_abs_error_cm"], pothole["constant_mae_cm"]) == (3, 2.0, 2.0)
    assert pothole["r"] == pytest.approx(np.corrcoef([9, 2, 3], [10, 4, 6])[0, 1])


def test_match_prefers_the_smaller_time_error():
    # the first prediction lies within tolerance of both true events; greedy by error gives each its nearest
    pred = table([("a", "bump", 10.3, 10.3, 10.3), ("a", "bump", 10.75, 10.75, 10.75)], PRED_COLS[:5])
    truth = table([("a", "bump", 10.0), ("a", "bump", 10.7)], TRUE_COLS[:3])
    assert match_events(pred, truth) == [(0, 0), (1, 1)]
    assert match_events(pred, truth, tolerance_s=0.1) == [(1, 1)]
    assert match_events(pred.assign(label="pothole"), truth) == []
    assert match_events(pred.assign(label="pothole"), truth, class_blind=True) == [(0, 0), (1, 1)]


def test_severity_skipped_without_true_amplitude():
    pred = table([("a", "bump", 5.0, 4.9, 5.1, 3.0)], PRED_COLS)
    truth = table([("a", "bump", 5.0)], TRUE_COLS[:3])
    m = event_metrics(pred, truth, ("bump", "pothole"))
    assert m["bump"]["tp"] == 1 and m["pothole"]["n_true"] == 0
    assert m["severity"]["n"] == 0 and m["severity"]["median_abs_error_cm"] is None
    assert m["severity"]["r"] is None and m["severity"]["per_class"] == {}


def test_severity_per_class_and_small_samples():
    # the only pothole match has no estimate: potholes drop out of per_class; two bumps give no r
    pred = table([("a", "bump", 5.0, 4.9, 5.1, 6.0), ("a", "bump", 9.0, 8.9, 9.1, 8.0),
                  ("a", "pothole", 14.0, 13.9, 14.1, np.nan)], PRED_COLS)
    truth = table([("a", "bump", 5.0, 5.0), ("a", "bump", 9.0, 9.0), ("a", "pothole", 14.0, 4.0)], TRUE_COLS)
    sev = event_metrics(pred, truth, ("bump", "pothole"))["severity"]
    assert sev["n"] == 2 and sev["r"] is None and list(sev["per_class"]) == ["bump"]
    assert sev["mean_abs_error_cm"] == pytest.approx(1.0)
    # non-finite pairs are left out by severity_figures itself
    direct = severity_figures(np.array([6.0, np.nan, 8.0]), np.array([5.0, 3.0, np.inf]))
    assert direct["n"] == 1 and direct["mean_abs_error_cm"] == pytest.approx(1.0)


def test_severity_figures_tell_skill_from_a_constant():
    true = np.array([3.0, 5.0, 7.0, 9.0, 4.0, 8.0])
    perfect = severity_figures(true + 0.5, true)
    assert perfect["r"] == pytest.approx(1.0) and perfect["mean_abs_error_cm"] == pytest.approx(0.5)
    # a constant answer has no correlation and, at the median, exactly the no-skill error
    flat = severity_figures(np.full(6, np.median(true)), true)
    assert flat["r"] is None and flat["mean_abs_error_cm"] == pytest.approx(flat["constant_mae_cm"])
    # an estimate that runs against the truth correlates negatively and loses to the constant
    wrong = severity_figures(12.0 - true, true)
    assert wrong["r"] == pytest.approx(-1.0) and wrong["mean_abs_error_cm"] > wrong["constant_mae_cm"]


def test_iri_metrics_against_overlapping_truth():
    pred = table([("a", 0.0, 10.0, 5.0), ("a", 10.0, 20.0, 3.0), ("b", 0.0, 10.0, 9.0)],
                 ["drive_id", "start_s", "end_s", "iri_m_km"])
    truth = table([("a", 0.0, 5.0, 4.0), ("a", 5.0, 20.0, 6.0)], ["drive_id", "start_s", "end_s", "iri_m_km"])
    m = iri_metrics(pred, truth)
    # piece 1: true 0.5*4 + 0.5*6 = 5 (error 0); piece 2: true 6 (error 3, rel 0.5); drive b: no truth
    assert m["n"] == 2
    assert m["median_abs_error_m_km"] == pytest.approx(1.5)
    assert m["median_rel_error"] == pytest.approx(0.25)


# --- the threshold chosen on val ---

@pytest.mark.parametrize(("f1", "se", "chosen"), [
    ((0.54, 0.60, 0.620, 0.600, 0.57, 0.50, 0.40), 0.03, 0.6),  # 0.60 is within one SE of 0.62
    ((0.54, 0.60, 0.620, 0.600, 0.57, 0.50, 0.40), 0.01, 0.5),  # with a smaller SE it is not
    ((0.54, 0.60, 0.620, 0.600, 0.57, 0.50, 0.40), 0.00, 0.5),
    ((0.50, 0.50, 0.50, 0.50, 0.50, 0.50, 0.50), 0.00, 0.9),  # a tie goes up
])
def test_the_val_threshold_is_the_highest_within_one_standard_error_of_the_best_f1(f1, se, chosen):
    from pipeline import train as train_stage

    tried = [{"threshold": th, "event_f1": f} for th, f in zip(train_stage.THRESHOLDS, f1, strict=True)]
    assert train_stage.pick_threshold(tried, se) == chosen


def test_choose_threshold_takes_the_standard_error_at_the_best_threshold(monkeypatch):
    """choose_threshold judges every threshold, takes the standard error from the per-drive
    counts of the best one's events, and applies the rule with it; each threshold's F1 and
    false-alarm rate are on record."""
    from pipeline import train as train_stage

    f1 = dict(zip(train_stage.THRESHOLDS, (0.54, 0.60, 0.65, 0.62, 0.56, 0.55, 0.48), strict=True))
    seen = {}
    monkeypatch.setattr(train_stage, "predict_events", lambda predict, seqs, rules, preds: (rules.threshold,
                                                                                            rules.threshold))
    monkeypatch.setattr(train_stage, "judge", lambda th, events, truth: {
        "event": {"defect": {"f1": f1[th]}}, "false_events_per_smooth_hour": 100 * (1 - th)})
    monkeypatch.setattr(train_stage, "event_counts", lambda events, truth, ids: seen.setdefault("at", (events, ids)))
    monkeypatch.setattr(train_stage, "f1_standard_error", lambda counts: 0.037)
    seqs = [pd.DataFrame({"drive_id": ["d1"]}), pd.DataFrame({"drive_id": ["d2"]})]
    rules, tried, se = train_stage.choose_threshold(lambda seq: None, seqs, pd.DataFrame())
    assert seen["at"] == (0.5, ["d1", "d2"])  # the best threshold's events, every val drive
    assert se == 0.037 and rules.threshold == 0.6  # 0.62 is within 0.037 of 0.65, 0.56 is not
    assert [t["threshold"] for t in tried] == list(train_stage.THRESHOLDS)
    assert tried[0]["false_per_smooth_hour"] == pytest.approx(70.0)

@pytest.mark.parametrize(("f1", "false", "se", "chosen"), [
    # gates 0 (none), 3, 4, 5, 6, 8: the tightest within one SE of the best F1 reports fewest
    ((0.70, 0.62, 0.68, 0.69, 0.70, 0.70), (40, 10, 15, 20, 30, 35), 0.03, 4.0),
    ((0.70, 0.62, 0.68, 0.69, 0.70, 0.70), (40, 10, 15, 20, 30, 35), 0.10, 3.0),
    ((0.70, 0.62, 0.68, 0.69, 0.70, 0.70), (40, 10, 15, 20, 30, 35), 0.00, 6.0),
    ((0.70, 0.70, 0.70, 0.70, 0.70, 0.70), (20, 20, 20, 20, 20, 20), 0.00, 0.0),  # no gain: no gate
    ((0.70, 0.70, 0.70, 0.70, 0.70, 0.70), (20, 10, 10, 10, 20, 20), 0.00, 5.0),  # of equals the loosest
])
def test_the_val_gate_reports_fewest_false_events_within_one_standard_error(f1, false, se, chosen):
    from models.events import SD_GATES
    from pipeline import train as train_stage

    tried = [{"sd_gate": g, "event_f1": f, "false_per_smooth_hour": n} for g, f, n in zip(SD_GATES, f1, false,
                                                                                          strict=True)]
    assert train_stage.pick_gate(tried, se) == chosen


def test_choose_gate_leaves_a_model_without_pitch_uncertainty_ungated():
    """The IMU's sequences carry no pitch sd: nothing is tried, the rules stay as they were."""
    from pipeline import train as train_stage

    rules = EventRules(threshold=0.7)
    seqs = [pd.DataFrame({"drive_id": ["d1"], "t": [0.025], "speed": [10.0]})]
    assert train_stage.choose_gate([None], seqs, pd.DataFrame(), rules, 0.05) == (rules, [])


def test_the_poisson_rate_interval_has_the_exact_garwood_bounds():
    """Tabulated exact 95 % bounds of a Poisson mean: 0 events (0, 3.689), 1 (0.0253, 5.572),
    10 (4.795, 18.39); a rate divides them by the exposure."""
    from models.metrics import rate_interval

    assert rate_interval(0, 1.0) == pytest.approx((0.0, 3.689), abs=1e-3)
    assert rate_interval(1, 1.0) == pytest.approx((0.0253, 5.572), abs=1e-3)
    assert rate_interval(10, 0.5) == pytest.approx((4.795 / 0.5, 18.39 / 0.5), rel=1e-3)
    assert rate_interval(3, 0.0) is None


def test_the_f1_standard_error_over_drives_is_the_delta_method_figure():
    """40 drives with one true defect each, half found and none false: F1 = 2R / (1 + R) at
    recall R = 0.5, so its standard error is 2 / (1 + R)^2 * sqrt(R (1 - R) / 40) = 0.070.
    Drives that all score alike give 0; fewer than two drives give 0."""
    from models.metrics import f1_standard_error

    counts = np.array([[1, 0, 0]] * 20 + [[0, 0, 1]] * 20)
    assert f1_standard_error(counts, resamples=4000) == pytest.approx(2 / 1.5**2 * np.sqrt(0.25 / 40), rel=0.1)
    assert f1_standard_error(np.array([[2, 1, 1]] * 10)) == pytest.approx(0.0, abs=1e-12)
    assert f1_standard_error(np.array([[2, 1, 1]])) == 0.0


def test_a_paired_f1_difference_cancels_what_the_pairs_share():
    """Drive i under two conditions: 20 drives hold 3 true defects each and 20 hold 1; both
    conditions find all but one defect on every drive. Unpaired, the two F1s each spread
    with the draw of big and small drives; paired, a resample moves both alike, so the
    difference's error is far below sqrt(2) x either one's. The moved factor's own effect
    (here one more defect found on 10 drives) comes out exactly."""
    from models.metrics import f1_standard_error, paired_f1_difference

    base = np.array([[2, 0, 1]] * 20 + [[0, 0, 1]] * 20)
    moved = base.copy()
    moved[:10] = [3, 0, 0]
    diff, se = paired_f1_difference(moved, base, resamples=4000)
    f1 = lambda c: 2 * c[:, 0].sum() / (2 * c[:, 0].sum() + c[:, 1].sum() + c[:, 2].sum())  # noqa: E731
    assert diff == pytest.approx(f1(moved) - f1(base), abs=1e-12) and diff > 0.1
    unpaired = np.hypot(f1_standard_error(moved, 4000), f1_standard_error(base, 4000))
    assert 0 < se < 0.6 * unpaired
    assert paired_f1_difference(base, base) == (0.0, 0.0)
    with pytest.raises(ValueError, match="shape"):
        paired_f1_difference(base, base[:5])


def test_event_counts_match_each_drive_as_judge_does():
    """Per drive: a defect found within the tolerance (class-blind: a pothole report of a true
    bump counts), a false report, a missed defect, and a drive with no events at all."""
    from pipeline.judge import event_counts

    events = pd.DataFrame({"drive_id": ["a", "a", "b", "b"], "label": ["pothole", "bump", "rough", "bump"],
                           "t_s": [2.1, 9.0, 4.0, 5.0], "start_s": [2.0, 8.9, 3.0, 4.9], "end_s": [2.2, 9.1, 6.0, 5.1]})
    truth = pd.DataFrame({"drive_id": ["a", "b", "b"], "label": ["bump", "bump", "pothole"],
                          "t_front": [2.0, 5.2, 12.0], "severity_cm": [5.0, 6.0, 4.0]})
    got = event_counts(events, truth, ["a", "b", "c"])
    np.testing.assert_array_equal(got, [[1, 1, 0], [1, 0, 1], [0, 0, 0]])
    # Summed over drives they are what the pooled match counts.
    from models.metrics import event_metrics
    from pipeline import layout
    from pipeline.judge import EVENT_TOLERANCE_S

    pooled = event_metrics(events[events.label.isin(layout.DEFECTS)], truth, layout.DEFECTS, EVENT_TOLERANCE_S)
    assert list(got.sum(axis=0)) == [pooled["defect"][k] for k in ("tp", "fp", "fn")]


def test_found_by_speed_counts_class_blind_matches_in_each_band():
    """A pothole reported as a bump is found; a band without a defect of the class has no
    share (None), not 0 %; a speed exactly at a band's edge belongs to the band above it."""
    from pipeline.judge import found_by_speed, judge

    truth = pd.DataFrame({"drive_id": ["a"] * 5, "label": ["bump", "pothole", "pothole", "pothole", "bump"],
                          "t_front": [2.0, 6.0, 10.0, 14.0, 18.0], "severity_cm": [5.0, 6.0, 4.0, 5.0, 3.0],
                          "speed_mps": [5.0, 5.5, 20.0, 21.0, 30.0]})
    events = pd.DataFrame({"drive_id": ["a"] * 3, "label": ["bump", "bump", "bump"], "t_s": [2.1, 6.2, 14.3],
                           "start_s": [2.0, 6.1, 14.2], "end_s": [2.2, 6.3, 14.4], "confidence": 0.9,
                           "severity_cm": 5.0, "iri_m_km": np.nan})
    steps = pd.DataFrame({"drive_id": "a", "t": np.arange(0.025, 20.0, 0.05), "true": "smooth", "pred": "smooth",
                          "iri_true": np.nan, "iri_m_km": np.nan})
    rows = {(r["label"], r["lo_mps"]): (r["n"], r["found"]) for r in judge(steps, events, truth)["found_by_speed"]}
    assert rows[("bump", 0.0)] == (1, 1.0)
    assert rows[("pothole", 0.0)] == (1, 1.0)  # reported as a bump: found
    assert rows[("pothole", 15.0)] == (2, 0.5)  # 14.3 s is found, 10 s is not
    assert rows[("bump", 22.0)] == (1, 0.0)
    assert rows[("bump", 8.0)] == (0, None) and rows[("pothole", 22.0)] == (0, None)
    # Bands are [lo, hi): a defect exactly at an edge belongs to the band above it.
    edge = found_by_speed(truth.assign(speed_mps=[8.0, 5.0, 5.0, 5.0, 5.0]), {0}, bands=(0.0, 8.0, 40.0))
    assert [(r["label"], r["n"], r["found"]) for r in edge] == [("bump", 1, 0.0), ("bump", 1, 1.0),
                                                                  ("pothole", 3, 0.0), ("pothole", 0, None)]
    assert "found_by_speed" not in judge(steps, events, truth.drop(columns="speed_mps"))


def test_found_by_road_splits_the_same_matches_by_the_road_under_the_crossing():
    from pipeline.judge import judge

    truth = pd.DataFrame({"drive_id": ["a"] * 4, "label": ["bump", "pothole", "pothole", "bump"],
                          "t_front": [2.0, 6.0, 10.0, 14.0], "severity_cm": [5.0, 6.0, 4.0, 5.0],
                          "road": ["smooth", "rough", "rough", "rough"]})
    events = pd.DataFrame({"drive_id": ["a"] * 2, "label": ["pothole", "bump"], "t_s": [2.1, 6.2],
                           "start_s": [2.0, 6.1], "end_s": [2.2, 6.3], "confidence": 0.9,
                           "severity_cm": 5.0, "iri_m_km": np.nan})
    steps = pd.DataFrame({"drive_id": "a", "t": np.arange(0.025, 16.0, 0.05), "true": "smooth", "pred": "smooth",
                          "iri_true": np.nan, "iri_m_km": np.nan})
    got = {(r["label"], r["road"]): (r["n"], r["found"]) for r in judge(steps, events, truth)["found_by_road"]}
    assert got == {("bump", "smooth"): (1, 1.0), ("bump", "rough"): (1, 0.0),
                   ("pothole", "smooth"): (0, None), ("pothole", "rough"): (2, 0.5)}


def test_true_defects_place_each_crossing_on_the_road_the_step_labels_give_it(tmp_path):
    """A defect inside a rough stretch's [t_front, t_rear_end) is on rough road, one at its exit
    or before it on smooth road, and a stretch the rear axle never leaves runs to the drive's
    end; speed_mps is the truth's speed at the crossing."""
    from pipeline import layout
    from pipeline.sequences import true_defects

    class Fake:
        root = tmp_path

        def events(self, did):
            return pd.DataFrame({"label": ["bump", "rough", "pothole", "pothole", "rough", "bump"],
                                 "kind": ["hump", "iso", "pothole", "pothole", "iso", "hump"],
                                 "t_front": [1.0, 3.0, 3.0, 8.0, 10.0, 11.0],
                                 "t_rear": [1.2, 3.2, 3.2, 8.2, 10.2, 11.2],
                                 "t_rear_end": [np.nan, 8.0, np.nan, np.nan, np.nan, np.nan],
                                 "amplitude_m": [0.05, 0.0, 0.04, 0.06, 0.0, 0.05]})

        def row(self, did):
            return pd.Series({"duration_s": 12.0})

    t = np.arange(0.0, 12.0, 0.01)
    truth = pd.DataFrame({c: np.zeros(t.size) for c, _ in layout.TRUTH.columns}).assign(
        t=t, frame=np.arange(t.size), x=10.0 * t, speed=5.0 + t)
    layout.TRUTH.write(truth, tmp_path, {}, drive_id="d")
    got = true_defects(Fake(), ["d"])
    assert got.label.tolist() == ["bump", "pothole", "pothole", "bump"]
    assert got.road.tolist() == ["smooth", "rough", "smooth", "rough"]
    np.testing.assert_allclose(got.speed_mps, [6.0, 8.0, 13.0, 16.0], atol=1e-6)
