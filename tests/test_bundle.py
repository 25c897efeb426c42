"""The default model: its recipe, `pipeline bundle` from nothing, the card beside it, and
`score`/`evaluate` without --model."""

import json

import numpy as np
import pandas as pd
import pytest
from conftest import PRESETS

from models import checkpoint
from pipeline import layout
from pipeline.bundle import Recipe, build, load_recipe, write_card
from pipeline.cli import main
from pipeline.config import ConfigError
from pipeline.io import file_sha256

SMALL = """
[data]
drives = 3
seed = 4
duration_s = 8.0
scenario = "{scenario}"
[train]
epochs = 2
ensemble = 1
"""
SCENARIO = """
[drive]
vehicles = ["sedan"]
[camera]
width = 160
height = 120
""" + PRESETS


def test_the_recipe_is_checked(tmp_path, capsys):
    assert load_recipe(None) == Recipe()
    bad = tmp_path / "r.toml"
    bad.write_text("[data]\ndrives = 300\n[score]\nx = 1\n")
    with pytest.raises(ConfigError, match="score: unknown table; allowed: data, train"):
        load_recipe(bad)
    bad.write_text('[data]\nmethod = "sift"\n')
    with pytest.raises(ConfigError, match="data.method: unknown method 'sift'"):
        load_recipe(bad)
    bad.write_text("[train]\nkernel = 4\n")
    with pytest.raises(ConfigError, match="train.kernel: 4 must be odd"):
        load_recipe(bad)
    bad.write_text('[data]\nscenario = "nowhere.toml"\n')
    assert load_recipe(bad).data.scenario == str(tmp_path / "nowhere.toml")  # beside the recipe
    with pytest.raises(ConfigError, match="nowhere.toml: no such file"):
        build(tmp_path / "w", load_recipe(bad), 1, tmp_path / "i", quiet=True)
    assert not (tmp_path / "w").exists()
    bad.write_text("[data]\ndrives = 1\n")
    with pytest.raises(ConfigError, match="data.drives: 1 is outside"):
        load_recipe(bad)
    # `pipeline train --config` reads the same file's tables, refused before the data is read.
    capsys.readouterr()
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m"), "--config", str(bad)]) == 2
    assert "data.drives: 1 is outside" in capsys.readouterr().err


@pytest.fixture(scope="module")
def bundled(tmp_path_factory):
    root = tmp_path_factory.mktemp("bundle")
    (root / "scenario.toml").write_text(SCENARIO)
    (root / "recipe.toml").write_text(SMALL.format(scenario=root / "scenario.toml"))
    target = root / "installed"
    assert main(["-q", "bundle", "--config", str(root / "recipe.toml"), "--work", str(root / "work"),
                 "--install-to", str(target)]) == 0
    return root, target


def test_bundle_refuses_an_unwritable_target_before_any_work(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    assert main(["bundle", "--config", str(tmp_path / "none.toml"), "--work", str(tmp_path / "w")]) == 2
    recipe = tmp_path / "r.toml"
    recipe.write_text("[data]\ndrives = 3\n")
    capsys.readouterr()
    assert main(["bundle", "--config", str(recipe), "--work", str(tmp_path / "w"),
                 "--install-to", str(tmp_path / "afile" / "sub")]) == 2
    assert capsys.readouterr().err.startswith("error: --install-to: ")
    assert not (tmp_path / "w").exists()


def test_bundle_builds_and_installs_a_model_with_its_card(bundled):
    root, target = bundled
    for a in (layout.MODEL, layout.IMU_MODEL, layout.METRICS, layout.BUNDLED_CARD):
        assert a.at(target).is_file(), a.path
    assert file_sha256(layout.MODEL.at(target)) == file_sha256(layout.MODEL.at(root / "work" / "model"))
    _, _, payload = checkpoint.load(layout.MODEL.at(target))
    recipe = json.loads(payload["card"]["training_data"]["config"])
    assert recipe["recipe"]["data"]["drives"] == 3 and len(recipe["recipe_hash"]) == 16
    card = layout.BUNDLED_CARD.at(target).read_text()
    assert recipe["recipe_hash"] in card and "Not measured for this model file yet" in card
    assert "| camera |" in card and "| imu |" in card


def test_the_card_states_the_models_own_false_alarm_rate():
    from pipeline.bundle import false_alarm_limit

    (line,) = false_alarm_limit({"camera": {"false_events_per_smooth_hour": 57.6}})
    assert "the camera model reports 58 bumps or potholes per hour of smooth road" in line
    assert "(sd gate 0)" in line  # a card from before the gate: none
    (gated,) = false_alarm_limit({"camera": {"false_events_per_smooth_hour": 12.0, "rules": {"sd_gate": 4.0}}})
    assert "reports 12 bumps" in gated and "sd reaches 4 times the video's median" in gated
    assert false_alarm_limit({"camera": {"false_events_per_smooth_hour": None}}) == []  # no smooth road judged
    # With judge's count, the hours and the interval (metrics of models judged since), they are quoted.
    counted = {"false_events_per_smooth_hour": 19.35,
               "false_events": {"n": 4, "smooth_hours": 0.2067, "per_hour_95": [5.27, 49.5]}}
    (line,) = false_alarm_limit({"camera": counted})
    assert "reports 19 bumps or potholes per hour of smooth road that are not there (4 in 0.21 h; 95 % interval " \
           "5.3-49.5 per hour)" in line


def test_the_card_takes_shift_figures_of_this_model_only(bundled):
    _, target = bundled
    row = {"moved": "speed 31-35 m/s", "macro_f1": 0.5, "event_f1": 0.75, "bump_f1": 0.8, "pothole_f1": 0.7,
           "severity_error_cm": 1.2, "false_per_smooth_hour": 3.0, "unknown_share": 0.0}
    other = {"model_sha256": "0" * 64, "rows": {"faster": row}}
    assert "speed 31-35 m/s" not in write_card(target, other).read_text()
    this = {"model_sha256": file_sha256(layout.MODEL.at(target)), "rows": {"faster": row}}
    text = write_card(target, this).read_text()
    assert "| faster | speed 31-35 m/s | 0.50 | 0.75 | - |" in text
    # bench_shift's uncertainty: the F1's SE over drives, the paired difference, the pooled line.
    paired = {**row, "drives": 20, "duration_s": 20.0, "seed": 1000, "event_f1_se": 0.051,
              "paired_delta": -0.104, "paired_delta_se": 0.043}
    pooled = {"datasets": ["faster"], "paired": True, "found": 30, "false": 2, "missed": 10, "event_f1": 0.833,
              "event_f1_se": 0.04, "precision": 0.94, "recall": 0.75}
    text = write_card(target, {**this, "rows": {"faster": paired}, "pooled": pooled}).read_text()
    assert "| faster | speed 31-35 m/s | 0.50 | 0.75 ± 0.05 | -0.10 ± 0.04 | 0.80 |" in text
    assert "20 drives of 20 s, all drawn from seed 1000: drive i of a shift has the plan" in text
    assert ("Pooled over the 1 shifted datasets with defects: 30 defects found, 2 false, 10 missed; any-defect F1 "
            "0.83 ± 0.04") in text
    assert "holds no defect" not in text
    flat = {**row, "moved": "a flat road", "event_f1": None, "bump_f1": None, "pothole_f1": None,
            "false_per_smooth_hour": 18.1}
    text = write_card(target, {**this, "rows": {"faster": paired, "flat_road": flat}, "pooled": pooled}).read_text()
    assert "| flat_road | a flat road | 0.50 | - | - | - | - |" in text and "| 18.1 |" in text
    assert "flat_road holds no defect: its F1 is undefined (-)" in text


def test_detectability_judges_as_training_does_and_its_table_joins_the_card(bundled, load_bench):
    """bench_detectability's shares found per speed band are exactly what `pipeline train`
    judged on the same split (same sequences, rules and predictions); its table enters the
    card of this model file only."""
    root, target = bundled
    bench = load_bench("bench_detectability")
    metrics = json.loads(layout.METRICS.at(target).read_text())
    result = bench.measure(target, root / "work" / "data", metrics["evaluated_split"])
    for kind in ("camera", "imu"):
        assert result["found"][kind] == metrics[kind]["found_by_speed"]
        assert result["found_by_road"][kind] == metrics[kind]["found_by_road"]
    n_true = metrics["camera"]["n_true_events"]
    assert sum(r["n"] for r in result["rows"]) == n_true == len(result["peaks"]["imu_raw"])
    assert len(result["smooth_peaks"]["camera"]) == len(result["smooth_speed_mps"]) > 0
    assert result["own_dataset"]
    other = {**result, "model_sha256": "0" * 64}
    assert "Which defects it finds" not in write_card(target, None, other).read_text()
    mine = {**result, "model_sha256": file_sha256(layout.MODEL.at(target))}
    for elsewhere in ({"own_dataset": False}, {"split": "val"}):  # another dataset's drives, or not the test split
        assert "Which defects it finds" not in write_card(target, None, {**mine, **elsewhere}).read_text()
    text = write_card(target, None, {**result, "model_sha256": file_sha256(layout.MODEL.at(target))}).read_text()
    assert "Which defects it finds, by crossing speed and road" in text and "| pothole | 22-70 |" in text
    assert "| pothole | rough |" in text


def test_peak_near_takes_the_largest_magnitude_within_the_window(load_bench):
    bench = load_bench("bench_detectability")
    t = np.arange(0.0, 10.0, 0.05)
    x = np.where(np.abs(t - 3.0) < 1e-9, -4.0, 0.1) + np.where(np.abs(t - 6.0) < 1e-9, 2.0, 0.0)
    x[(t > 8.4) & (t < 8.6)] = np.nan
    got = bench.peak_near(t, x, np.array([3.4, 3.6, 6.0, 8.5]), half_s=0.45)
    np.testing.assert_allclose(got[:3], [4.0, 0.1, 2.1])
    assert got[3] == pytest.approx(0.1)  # NaN steps are skipped; the neighbours within 0.45 s remain


def test_auc_counts_the_pairs_a_crossing_wins_and_half_the_ties(load_bench):
    bench = load_bench("bench_detectability")
    assert bench.auc([3.0, 4.0], [1.0, 2.0]) == 1.0
    assert bench.auc([1.0, 2.0], [3.0, 4.0]) == 0.0
    assert bench.auc([2.0], [1.0, 2.0, 3.0, np.nan]) == pytest.approx(0.5)  # one win, one tie, one loss
    assert bench.auc([np.nan], [1.0]) is None


def test_quiet_times_keep_clear_of_every_step_that_is_not_smooth(load_bench):
    bench = load_bench("bench_detectability")
    t = np.arange(0.0, 20.0, 0.05)
    y = np.full(t.size, bench.SMOOTH)
    y[(t >= 8.0) & (t < 8.2)] = layout.CLASSES.index("pothole")
    got = bench.quiet_times(t, y, quiet_s=1.5, every_s=0.5)
    assert got.min() >= 1.5 - 1e-9 and got.max() <= t[-1] - 1.5 + 1e-9  # the whole span lies inside the drive
    assert not ((got > 8.0 - 1.5 - 1e-9) & (got < 8.15 + 1.5 + 1e-9)).any()
    assert np.allclose(np.diff(got[got < 6.0]), 0.5)
    assert (got > 10.0).any() and (got < 6.0).any()
    # A rear-axle crossing, smooth in the step labels, keeps the references as far away.
    rear = bench.quiet_times(t, y, avoid=np.array([14.0, np.nan]), quiet_s=1.5, every_s=0.5)
    assert not (np.abs(rear - 14.0) <= 1.5).any() and (rear > 16.0).any()
    np.testing.assert_allclose(rear[rear < 12.0], got[got < 12.0])


def test_score_without_model_uses_the_bundled_one(bundled, monkeypatch, tmp_path, capsys):
    root, target = bundled
    video = next((root / "work" / "data" / "drives").glob("*/video.mp4"))
    monkeypatch.setattr(layout, "BUNDLED_MODEL_DIR", target)
    out = tmp_path / "scored"
    assert main(["score", str(video), "--out", str(out)]) == 0
    assert str(layout.MODEL.at(target)) in capsys.readouterr().out
    assert layout.SCORE_STEPS.at(out).is_file()
    empty = tmp_path / "none"
    empty.mkdir()
    monkeypatch.setattr(layout, "BUNDLED_MODEL_DIR", empty)
    assert main(["score", str(video), "--out", str(tmp_path / "o2")]) == 2
    assert "this install has no bundled model; build it with `pipeline bundle`" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()


def test_the_threshold_decides_which_peaks_are_events(bundled, tmp_path, capsys):
    root, target = bundled
    video = next((root / "work" / "data" / "drives").glob("*/video.mp4"))
    counts = {}
    for th in ("0.01", "1.0"):
        out = tmp_path / th
        assert main(["-q", "score", str(video), "--model", str(target), "--out", str(out), "--threshold", th]) == 0
        ev = pd.read_csv(layout.SCORE_EVENTS.at(out))
        counts[th] = int(ev.label.isin(layout.DEFECTS).sum())
    # At 0.01 nearly any bump of p(defect) is an event; at 1.0 none can be.
    assert counts["1.0"] == 0 and counts["0.01"] >= 1, counts
    assert main(["score", str(video), "--model", str(target), "--out", str(tmp_path / "x"),
                 "--threshold", "1.5"]) == 2
    assert "--threshold: 1.5 is outside the allowed range [0.01, 1]" in capsys.readouterr().err
