"""bench_shift's suite is paired: one seed, and each scenario moves only its own factor."""

import dataclasses

import pytest

from pipeline.config import load_generate_config
from pipeline.generate import plan_drives

#: Per suite dataset, the drawn fields (dotted paths into a DrivePlan) it may move.
MOVES = {
    "in_distribution": set(),
    "faster": {"speed_mps", "draw.speed_mps"},
    "slower": {"speed_mps", "draw.speed_mps"},
    "unseen_vehicle": {"draw.vehicle"},
    "unseen_camera": {"draw.camera", "imaging.barrel", "imaging.k2_share"},  # a wide lens is the camera's
    "low_bitrate": {"imaging.crf"},
    "mostly_rough": set(),  # the road is drawn from the drive's own seed at generation, not in the plan
    "heavy_noise": {"imaging.noise_sigma"},
    "hood_overlay": {"imaging.hood", "imaging.hood_share", "imaging.stamp", "imaging.stamp_box"},
    "dense_traffic": set(),  # likewise the scene
    "flat_road": set(),  # the road, again
}


def differing(a, b, prefix: str = "") -> set[str]:
    """Dotted paths of the leaf fields where two dataclass trees differ."""
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        out = set()
        for f in dataclasses.fields(a):
            out |= differing(getattr(a, f.name), getattr(b, f.name), f"{prefix}{f.name}.")
        return out
    return set() if a == b else {prefix.rstrip(".")}


def covered(path: str, allowed: set[str]) -> bool:
    return any(path == p or path.startswith(p + ".") for p in allowed)


def test_every_suite_dataset_moves_only_its_own_factor(tmp_path, load_bench):
    """Drive i of each dataset, planned from the suite's one seed, equals drive i of
    in_distribution in every drawn field of its plan but those of its factor (and does move
    each of them). The road is drawn at generation from the drive's seed and its length, so
    a factor that changes the length (speed, the car, roughness) redraws its defects: the
    plan is what this checks."""
    bench = load_bench("bench_shift")
    assert set(MOVES) == set(bench.SUITE)
    plans = {}
    for name, (_, _, toml) in bench.SUITE.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(toml + bench.ALL_TO_TEST)
        plans[name] = plan_drives(load_generate_config(path), 12, 1000)
    for name, allowed in MOVES.items():
        moved = set().union(*(differing(p, b) for p, b in zip(plans[name], plans["in_distribution"], strict=True)))
        assert all(covered(m, allowed) for m in moved), (name, sorted(moved))
        assert all(any(covered(m, {a}) for m in moved) for a in allowed), (name, sorted(moved))


def test_paired_datasets_pool_drive_by_drive(load_bench):
    """Two datasets that are the same 30 drives one factor apart: their rows move together,
    so pooled they are 30 units, not 60, and the pooled F1's error is one dataset's (here the
    two score alike); taken as independent drives it would read about 1 / sqrt(2) of that.
    Another seed, or other drives, is not paired; each row's paired difference from
    in_distribution appears only where it holds the same drives."""
    import numpy as np

    bench = load_bench("bench_shift")
    ids = [f"drive_{i:05d}" for i in range(30)]
    one = np.array([[2, 0, 1]] * 15 + [[0, 1, 1]] * 15)
    counts = {"in_distribution": (one, 1000, ids), "faster": (one, 1000, ids), "slower": (one, 1000, ids)}
    rows = {n: {} for n in counts}
    pooled = bench.with_uncertainty(rows, counts)
    single = bench.f1_standard_error(one)
    assert pooled["paired"] and pooled["found"] == 60 and pooled["event_f1_se"] == pytest.approx(single)
    assert bench.f1_standard_error(np.vstack([one, one])) < 0.8 * single
    assert rows["faster"]["paired_delta"] == 0.0 and rows["faster"]["paired_delta_se"] == 0.0
    other_seed = {**counts, "slower": (one, 1001, ids)}
    rows = {n: {} for n in other_seed}
    assert not bench.with_uncertainty(rows, other_seed)["paired"] and "paired_delta" not in rows["slower"]


def test_a_dataset_without_defects_gives_false_alarms_but_no_f1(load_bench, capsys):
    """flat_road has nothing to find: it stays out of the pooled F1 and the worst shift, and
    its row prints without an F1 (its false events per hour are its figure)."""
    import numpy as np

    bench = load_bench("bench_shift")
    ids = [f"drive_{i:05d}" for i in range(4)]
    hits = np.array([[2, 0, 1]] * 4)
    counts = {"in_distribution": (hits, 1000, ids), "faster": (hits, 1000, ids),
              "flat_road": (np.array([[0, 3, 0]] * 4), 1000, ids)}
    row = {"moved": "m", "macro_f1": 0.5, "event_f1": 0.8, "bump_f1": 0.8, "pothole_f1": 0.8,
           "time_error_median_s": 0.1, "severity_mae_cm": 1.0, "severity_r": 0.5, "false_per_smooth_hour": 4.0,
           "unknown_share": 0.0}
    rows = {"in_distribution": dict(row), "faster": dict(row),
            "flat_road": {**row, "event_f1": None, "bump_f1": None, "pothole_f1": None, "false_per_smooth_hour": 90.0}}
    pooled = bench.with_uncertainty(rows, counts)
    assert pooled["datasets"] == ["faster"] and pooled["false"] == 0 and pooled["found"] == 8
    assert "event_f1_se" not in rows["flat_road"] and "paired_delta" not in rows["flat_road"]
    bench.print_table(rows, pooled)
    out = capsys.readouterr().out
    assert "worst shift: in_distribution" in out or "worst shift: faster" in out
    flat = next(line for line in out.splitlines() if line.strip().startswith("flat_road"))
    assert " 90 " in flat and "0.80" not in flat
