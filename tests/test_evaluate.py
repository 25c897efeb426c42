"""`pipeline evaluate`: the score code path on every drive, judged with known answers."""

import json
import re

import numpy as np
import pandas as pd
import pytest

from features.steps import STEP_HZ
from pipeline import layout
from pipeline.cli import main
from pipeline.evaluate import flat_row, redecoded, threshold_curve
from pipeline.judge import judge


def steps_of(true, pred, drive="d", iri_true=None, iri=None):
    t = (np.arange(len(true)) + 0.5) / STEP_HZ
    n = len(true)
    return pd.DataFrame({"drive_id": drive, "t": t, "true": true, "pred": pred,
                         "iri_true": np.full(n, np.nan) if iri_true is None else iri_true,
                         "iri_m_km": np.full(n, np.nan) if iri is None else iri})


def events_of(rows):
    """Events from rows of EVENT_COLUMNS without the trailing position (lat, lon: NaN)."""
    pad = (np.nan, np.nan)
    return pd.DataFrame([dict(zip(layout.EVENT_COLUMNS, (*r, *pad), strict=True)) | {"drive_id": "d"} for r in rows])


def test_judge_by_hand():
    # 10 s at 20 steps/s: 6 bump steps around a crossing at 5.1 s, 1 s of road rough (IRI 6)
    # whose IRI reads 7.5; 20 steps unknown.
    true = np.array(["smooth"] * 200, dtype=object)
    true[99:105] = "bump"
    true[160:180] = "rough"
    pred = true.copy()
    pred[20:40] = "unknown"
    iri_true = np.where(true == "rough", 6.0, 2.0)
    iri = np.where(true == "rough", 7.5, 2.0)
    s = steps_of(true, pred, iri_true=iri_true, iri=iri)
    truth = pd.DataFrame({"drive_id": ["d", "d"], "label": ["bump", "pothole"], "t_front": [5.1, 20.0],
                          "severity_cm": [8.0, 5.0]})
    events = events_of([(5.25, 4.8, 5.6, "bump", 0.9, 6.5, np.nan, np.nan),
                        (7.5, 7.2, 7.9, "pothole", 0.6, 4.0, np.nan, np.nan),
                        (np.nan, 8.0, 9.0, "rough", 0.8, np.nan, 7.5, 10.0)])
    m = judge(s, events, truth)
    assert m["unknown_share"] == pytest.approx(20 / 200)
    assert m["step"]["per_class"]["bump"]["f1"] == 1.0 and m["step"]["confusion"][0][0] == 200 - 6 - 20 - 20
    assert m["event"]["bump"]["f1"] == 1.0
    assert (m["event"]["pothole"]["tp"], m["event"]["pothole"]["fp"], m["event"]["pothole"]["fn"]) == (0, 1, 1)
    assert m["event"]["defect"]["precision"] == 0.5 and m["event"]["defect"]["recall"] == 0.5
    assert m["event"]["time_error_s"]["median"] == pytest.approx(0.15)  # |5.25 - 5.1|
    assert m["event"]["severity"]["median_abs_error_cm"] == pytest.approx(1.5)
    assert m["iri"]["median_abs_error_m_km"] == pytest.approx(1.5)
    # The rough piece (8-9 s, read 7.5) over steps of true IRI 6.0: error 1.5 m/km.
    assert m["iri"]["pieces"]["n"] == 1 and m["iri"]["pieces"]["median_abs_error_m_km"] == pytest.approx(1.5)
    assert m["n_pred_events"] == 2 and m["n_rough_stretches"] == 1
    # The pothole at 7.5 s lies on smooth road: one false event in the 154 smooth steps the
    # camera read (the 20 unknown ones could raise none) at 20 steps/s.
    assert m["false_events_per_smooth_hour"] == pytest.approx(1 / (154 / STEP_HZ / 3600))
    # One event in 154 / 20 / 3600 h: the exact 95 % Poisson bounds of one count are 0.0253 and 5.572.
    hours = 154 / STEP_HZ / 3600
    assert m["false_events"]["n"] == 1 and m["false_events"]["smooth_hours"] == pytest.approx(hours)
    assert m["false_events"]["per_hour_95"] == pytest.approx((0.0253 / hours, 5.572 / hours), rel=1e-3)
    assert m["event_f1_se"] is None  # one drive: no spread over drives to measure
    # Steps without quantizers (train's, from cached features) have no codec-limited share;
    # marked steps are counted, and judged as the model read them.
    assert m["codec_limited_share"] is None
    marked = judge(s.assign(codec_limited=np.arange(200) >= 150), events, truth)
    assert marked["codec_limited_share"] == pytest.approx(0.25)
    assert marked["step"] == m["step"] and marked["false_events_per_smooth_hour"] == m["false_events_per_smooth_hour"]


def test_the_threshold_curve_decodes_the_scored_steps_again_at_each_threshold():
    """10 s of road, one true bump at 2.0 s. The network peaks at 0.95 there, and at 0.65 on
    smooth road at 6.0 s: at 0.6 both are events (precision 0.5, one false event in the
    smooth hour), at 0.9 only the bump, at 0.97 none. A peak of 0.99 on unusable steps (NaN
    probabilities, as steps.parquet holds them) is never an event, and the defect events the
    score reported (a false bump at 4 s) give way to the decoded ones."""
    from models.events import EventRules

    n = 200
    t = (np.arange(n) + 0.5) / STEP_HZ
    p_bump = (0.95 * np.exp(-0.5 * ((t - 2.0) / 0.1) ** 2) + 0.65 * np.exp(-0.5 * ((t - 6.0) / 0.1) ** 2)
              + 0.99 * np.exp(-0.5 * ((t - 8.0) / 0.1) ** 2))
    usable = np.abs(t - 8.0) > 0.5
    probs = {"p_smooth": 1 - p_bump, "p_rough": np.zeros(n), "p_bump": p_bump, "p_pothole": np.zeros(n)}
    scored = {"d": pd.DataFrame({"t": t, "usable": usable, "severity_cm": np.where(usable, 6.0, np.nan),
                                 "iri_m_km": np.where(usable, 2.0, np.nan), "speed": 15.0,
                                 **{k: np.where(usable, v, np.nan) for k, v in probs.items()}})}
    finite = {"d": scored["d"].assign(**probs)}  # the same, the unusable steps' probabilities kept
    true = np.array(["smooth"] * n, dtype=object)
    true[(t > 1.85) & (t < 2.15)] = "bump"
    pred = true.copy()
    pred[~usable] = layout.UNKNOWN
    steps = steps_of(true, pred)
    truth = pd.DataFrame({"drive_id": ["d"], "label": ["bump"], "t_front": [2.0], "severity_cm": [6.0]})
    reported = events_of([(4.0, 3.8, 4.2, "bump", 0.7, 5.0, np.nan, np.nan),
                          (np.nan, 9.0, 9.8, "rough", 0.8, np.nan, 3.0, 10.0)])
    rows = threshold_curve(steps, reported, truth, scored, EventRules(), ("smooth", "rough", "bump", "pothole"),
                           ("bump", "pothole"), (0.6, 0.9, 0.97))
    assert [r["n_pred_events"] for r in rows] == [2, 1, 0]
    assert [r["precision"] for r in rows[:2]] == [0.5, 1.0] and [r["recall"] for r in rows] == [1.0, 1.0, 0.0]
    smooth_hours = ((true == "smooth") & usable).sum() / STEP_HZ / 3600  # the smooth road the camera read
    assert rows[0]["false_per_smooth_hour"] == pytest.approx(1 / smooth_hours)
    assert rows[1]["false_per_smooth_hour"] == 0.0 and rows[1]["bump_f1"] == 1.0
    # Unusable steps raise no event even where their probabilities are finite: the flags count.
    again = threshold_curve(steps, reported, truth, finite, EventRules(), ("smooth", "rough", "bump", "pothole"),
                            ("bump", "pothole"), (0.6, 0.9, 0.97))
    assert again == rows


def test_decoded_events_are_judged_as_events_csv_holds_them():
    """A bump plateau whose weighted time lies 0.3 ms before the edge of step 101 (5.05 s),
    where a rough stretch begins: events.csv holds 5.05, which falls on the rough step; the
    curves judge the same rounded time, so they count the event where the overall figures do."""
    from models.events import EventRules

    n = 200
    t = (np.arange(n) + 0.5) / STEP_HZ
    p_bump = np.zeros(n)
    share = (5.0497 - t[100]) / (t[101] - t[100])  # of the plateau's weight on step 101 (5.075 s)
    p_bump[[100, 101]] = [0.9, 0.9 * share / (1 - share)]
    scored = {"d": pd.DataFrame({"t": t, "usable": True, "severity_cm": 6.0, "iri_m_km": 2.0, "speed": 15.0,
                                 "p_smooth": 1 - p_bump, "p_rough": 0.0, "p_bump": p_bump, "p_pothole": 0.0})}
    classes, defects = ("smooth", "rough", "bump", "pothole"), ("bump", "pothole")
    rules = EventRules(peak_level=0.5)
    none = pd.DataFrame(columns=[*layout.EVENT_COLUMNS, "drive_id"])
    found = redecoded(scored, none, rules, classes, defects)
    assert found.t_s.tolist() == [5.05]  # as events.csv has it, not 5.0497
    true = np.array(["smooth"] * 101 + ["rough"] * 99, dtype=object)
    steps = steps_of(true, true.copy())
    no_defect = pd.DataFrame({"drive_id": [], "label": [], "t_front": [], "severity_cm": []})
    (row,) = threshold_curve(steps, none, no_defect, scored, rules, classes, defects, (0.5,))
    assert row["n_pred_events"] == 1 and row["false_per_smooth_hour"] == 0.0  # on the rough step


def test_bench_misses_places_a_miss_by_its_peak_and_a_false_event_by_its_distance(load_bench):
    """One drive, 10 s: a bump at 2.0 s where the network peaks at 0.4 (under half the 0.9
    threshold: never fired), a pothole at 5.0 s it reported at 5.1 s (found), and a false
    bump 2.5 s after that crossing on smooth road, near no rear axle."""
    from models.events import EventRules
    from pipeline.evaluate import Evaluation

    bench = load_bench("bench_misses")
    n = 200
    t = (np.arange(n) + 0.5) / STEP_HZ
    p = 0.4 * np.exp(-0.5 * ((t - t[40]) / 0.1) ** 2)  # its peak on the step at 2.025 s
    scored = pd.DataFrame({"t": t, "usable": True, "p_bump": p, "p_pothole": 0.0})
    truth = pd.DataFrame({"drive_id": "d", "label": ["bump", "pothole"], "t_front": [2.0, 5.0], "t_rear": [2.2, 5.2],
                          "speed_mps": [14.0, 20.0], "road": "smooth", "severity_cm": [6.0, 5.0]})
    events = events_of([(5.1, 5.0, 5.2, "pothole", 0.95, 5.0, np.nan, np.nan),
                        (7.5, 7.4, 7.6, "bump", 0.92, 4.0, np.nan, np.nan)])
    true = np.array(["smooth"] * n, dtype=object)
    steps = steps_of(true, true.copy())
    ev = Evaluation({"model": "m"}, EventRules(threshold=0.9), None, ["d"], {"d": scored}, steps, events, truth)
    missed, false = bench.diagnose(ev)
    assert missed.label.tolist() == ["bump"] and missed.peak_p.iloc[0] == pytest.approx(0.4, abs=1e-3)
    (row,) = bench.miss_table(missed, 0.9)
    assert (row["n"], row["unknown"], row["0-0.5 x threshold"], row["0.5-1 x threshold"]) == (1, 0, 1, 0)
    assert false.t_s.tolist() == [7.5] and false.dt_front_s.iloc[0] == pytest.approx(2.5)
    assert not false.at_rear_axle.iloc[0] and false.true_step.iloc[0] == "smooth"
    table = {r["from_true_crossing_s"]: (r["n"], r["on_smooth"]) for r in bench.false_table(false)}
    assert table["2-3"] == (1, 1) and sum(n for n, _ in table.values()) == 1


def test_the_gate_curve_reads_the_scored_pitch_uncertainty():
    """10 s of road, one true bump at 2.0 s and a false peak at 6.0 s on smooth road, where the
    scored pitch sd is 5 times the video's floor. Gate 0 keeps both events, 4 drops the false
    one, 6 keeps it; steps scored without the uncertainty (no pitch_sd) are gated by none."""
    from models.events import EventRules

    n = 200
    t = (np.arange(n) + 0.5) / STEP_HZ
    p_bump = 0.95 * np.exp(-0.5 * ((t - 2.0) / 0.1) ** 2) + 0.8 * np.exp(-0.5 * ((t - 6.0) / 0.1) ** 2)
    floor = 0.004  # rad/s
    base = pd.DataFrame({"t": t, "usable": True, "severity_cm": 6.0, "iri_m_km": 2.0, "speed": 15.0,
                         "p_smooth": 1 - p_bump, "p_rough": 0.0, "p_bump": p_bump, "p_pothole": 0.0})
    scored = {"d": base.assign(pitch_sd=np.where(np.abs(t - 6.05) < 0.03, 5 * floor, floor), noise_floor=floor)}
    true = np.array(["smooth"] * n, dtype=object)
    true[(t > 1.85) & (t < 2.15)] = "bump"
    steps = steps_of(true, true.copy())
    truth = pd.DataFrame({"drive_id": ["d"], "label": ["bump"], "t_front": [2.0], "severity_cm": [6.0]})
    reported = events_of([(np.nan, 9.0, 9.8, "rough", 0.8, np.nan, 3.0, 10.0)])  # kept as reported
    classes, defects = ("smooth", "rough", "bump", "pothole"), ("bump", "pothole")
    rows = threshold_curve(steps, reported, truth, scored, EventRules(), classes, defects, (0.0, 4.0, 6.0), "sd_gate")
    assert [r["sd_gate"] for r in rows] == [0.0, 4.0, 6.0]
    assert [r["n_pred_events"] for r in rows] == [2, 1, 2] and [r["precision"] for r in rows] == [0.5, 1.0, 0.5]
    assert rows[1]["false_per_smooth_hour"] == 0.0 and rows[0]["false_per_smooth_hour"] > 0
    bare = threshold_curve(steps, reported, truth, {"d": base}, EventRules(), classes, defects, (0.0, 4.0), "sd_gate")
    assert [r["n_pred_events"] for r in bare] == [2, 2]


def test_class_blind_events_forgive_the_wrong_class():
    s = steps_of(["smooth"] * 40 + ["bump"] * 7, ["smooth"] * 40 + ["pothole"] * 7)
    truth = pd.DataFrame({"drive_id": ["d"], "label": ["bump"], "t_front": [2.2], "severity_cm": [6.0]})
    events = events_of([(2.3, 2.0, 2.6, "pothole", 0.7, 5.0, np.nan, np.nan)])
    m = judge(s, events, truth)
    assert m["event"]["bump"]["f1"] == 0.0 and m["event"]["defect"]["f1"] == 1.0


@pytest.fixture(scope="module")
def model(featured_tiny, tmp_path_factory):
    root = tmp_path_factory.mktemp("evalmodel")
    (root / "t.toml").write_text("[train]\nepochs = 2\nensemble = 1\n")
    assert main(["-q", "train", "--data", str(featured_tiny), "--out", str(root / "m"),
                 "--config", str(root / "t.toml")]) == 0
    return root / "m"


def test_evaluate_scores_exactly_as_score_does_and_resumes(featured_tiny, model, tmp_path, capsys, load_bench):
    out = tmp_path / "eval"
    assert main(["evaluate", str(featured_tiny), "--model", str(model), "--split", "all", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "metrics.json" in printed
    m = json.loads(layout.EVAL_METRICS.at(out).read_text())
    thresholds, gates = printed.split("event threshold", 1)[1].split("sd gate (0 none)", 1)
    for table, key in ((thresholds, "thresholds"), (gates, "sd_gates")):
        rows = [line for line in table.splitlines()[1:] if re.match(r"^ +\d\.\d\d[* ] ", line)]
        assert len(rows) == len(m[key])
        assert sum(line.split()[0].endswith("*") for line in rows) == 1  # the model's own value
    assert m["schema"] == layout.EVAL_METRICS.schema and m["n_drives"] == 3
    # What the overall false-event rate is worth, printed from metrics.json: its count, hours and interval.
    o = m["overall"]
    f = o["false_events"]
    assert f"false events over all 3 drives: {f['n']} in {f['smooth_hours']:.2f} h of smooth road" in printed
    assert o["event_f1_se"] > 0  # three drives: a spread to measure
    assert f["per_hour_95"][0] <= o["false_events_per_smooth_hour"] < f["per_hour_95"][1]
    assert {"speed_mps", "vehicle", "fps", "size"} <= set(m["slices"])
    slices = pd.read_csv(layout.EVAL_SLICES.at(out))
    layout.EVAL_SLICES.check(slices, "slices.csv")
    assert slices.query("factor == 'all'").n_drives.item() == 3
    # The slices of one factor split the drives between them.
    assert slices.query("factor == 'vehicle'").n_drives.sum() == 3
    # The threshold curve at the model's own threshold is the overall figure; a higher
    # threshold never reports more events.
    own = [r for r in m["thresholds"] if r["threshold"] == m["rules"]["threshold"]]
    assert len(own) == 1 and own[0]["n_pred_events"] == m["overall"]["n_pred_events"]
    assert own[0]["event_f1"] == m["overall"]["event"]["defect"]["f1"]
    assert own[0]["false_per_smooth_hour"] == m["overall"]["false_events_per_smooth_hour"]
    counts = [r["n_pred_events"] for r in m["thresholds"]]
    assert counts == sorted(counts, reverse=True) and len(counts) >= 7
    # So is the gate curve at the model's own gate; a tighter gate never reports more events.
    own = [r for r in m["sd_gates"] if r["sd_gate"] == m["rules"]["sd_gate"]]
    assert len(own) == 1 and own[0]["n_pred_events"] == m["overall"]["n_pred_events"]
    assert own[0]["event_f1"] == m["overall"]["event"]["defect"]["f1"]
    gated = [r["n_pred_events"] for r in m["sd_gates"] if r["sd_gate"] > 0]
    assert gated == sorted(gated) and gated[-1] <= m["sd_gates"][0]["n_pred_events"]
    # bench_event_time decodes the scored steps again: at the card's own rules, evaluate's figures.
    again = load_bench("bench_event_time").measure(featured_tiny, out, (m["rules"]["peak_level"],))[0]
    assert m["overall"]["n_pred_events"] > 0 and again["event_f1"] == m["overall"]["event"]["defect"]["f1"]
    # (events.csv, which evaluate judges, keeps t_s to the ms)
    assert again["time_error_median_s"] == pytest.approx(m["overall"]["event"]["time_error_s"]["median"], abs=5e-4)
    # bench_misses lists exactly the defects evaluate counts as missed and the events it counts as false.
    from pipeline.evaluate import read_evaluation

    missed, false = load_bench("bench_misses").diagnose(read_evaluation(featured_tiny, out))
    blind = m["overall"]["event"]["defect"]
    assert (len(missed), len(false)) == (blind["fn"], blind["fp"])
    # An evaluate folder read against another dataset than it scored is refused, not judged against it.
    other = tmp_path / "other_eval"
    (other / "drives").mkdir(parents=True)
    layout.EVAL_METRICS.at(other).write_text(json.dumps({**m, "dataset": "another-0"}))
    from pipeline.io import InputError

    with pytest.raises(InputError, match="evaluated on dataset another-0, not on"):
        read_evaluation(featured_tiny, other)

    # One drive through `pipeline score` gives the same steps, to the bit.
    did = "drive_00002"
    direct = tmp_path / "direct"
    row = pd.read_parquet(layout.DRIVES.at(featured_tiny)).set_index("drive_id").loc[did]
    assert main(["-q", "score", str(layout.drive_dir(featured_tiny, did) / "video.mp4"), "--model", str(model),
                 "--out", str(direct), "--tilt", repr(float(row.cam_tilt_deg)),
                 "--roll", repr(float(row.cam_roll_deg))]) == 0  # evaluate knows the drive's tilt and roll
    pd.testing.assert_frame_equal(layout.SCORE_STEPS.read(direct),
                                  layout.SCORE_STEPS.read(out / layout.EVAL_DRIVE.format(drive_id=did)))

    # A rerun scores nothing again.
    stamps = {p: p.stat().st_mtime_ns for p in (out / "drives").rglob("*.parquet")}
    assert main(["-q", "evaluate", str(featured_tiny), "--model", str(model), "--split", "all",
                 "--out", str(out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in (out / "drives").rglob("*.parquet")} == stamps


def test_evaluate_refuses_a_bad_model_before_scoring(featured_tiny, tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "model.pt").write_bytes(b"\0" * 100)
    assert main(["evaluate", str(featured_tiny), "--model", str(bad), "--out", str(tmp_path / "e")]) == 2
    assert "not a roadvib checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


def test_a_class_the_slice_neither_holds_nor_reports_has_no_f1():
    prf = {"precision": 0.0, "recall": 0.0, "f1": 0.0, "tp": 0, "fp": 0, "fn": 0}
    step = {"macro_f1": 0.8, "per_class": {"rough": prf | {"support": 0}}}
    event = {"defect": prf | {"f1": 0.5, "tp": 1, "n_true": 2, "n_pred": 2}, "bump": prf | {"n_true": 0, "n_pred": 0},
             "pothole": prf | {"fp": 1, "n_true": 0, "n_pred": 1},
             "time_error_s": {"median": 0.1, "p90": 0.2}, "severity": {"median_abs_error_cm": 1.0}}
    m = {"n_steps": 10, "step": step, "event": event, "iri": {"median_abs_error_m_km": None},
         "false_events_per_smooth_hour": 3.0, "unknown_share": 0.0}
    row = flat_row("all", "all", 1, m)
    # no bump and no rough in truth or output: undefined, not 0; a pothole reported but absent: F1 0
    assert row["bump_f1"] is None and row["rough_step_f1"] is None
    assert row["pothole_f1"] == 0.0 and row["event_f1"] == 0.5
    assert row["severity_r"] is None
