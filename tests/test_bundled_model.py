"""The default model shipped in the package: built by its recipe, small, carded, and sane on
footage that is not from MuJoCo."""

import json

import cv2
import numpy as np
import pandas as pd
import pytest
from test_periodic_surface import MOUNT, K, footage

from models import checkpoint
from pipeline import layout
from pipeline.bundle import load_recipe
from pipeline.cli import main
from pipeline.config import to_dict
from pipeline.scoring import load_model
from sim.raytrace import paver_ground, prefilter_ladder

BUNDLED = layout.BUNDLED_MODEL_DIR


def test_the_bundled_model_is_the_recipes_and_ships_with_its_card():
    recipe = load_recipe(None)
    for a in (layout.MODEL, layout.IMU_MODEL, layout.METRICS, layout.BUNDLED_CARD):
        assert a.at(BUNDLED).is_file(), f"{a.at(BUNDLED)} missing: run `pipeline bundle`"
    size = sum(a.at(BUNDLED).stat().st_size for a in (layout.MODEL, layout.IMU_MODEL))
    assert size < 10e6, size
    model = load_model(None)  # what `score` without --model loads
    td = model.card.training_data
    made = json.loads(td.config)
    assert made["recipe"] == to_dict(recipe), "built from another recipe"
    assert td.n_drives >= 300
    _, _, imu = checkpoint.load(layout.IMU_MODEL.at(BUNDLED))
    assert imu["card"]["inputs_from"] == "imu"
    card = layout.BUNDLED_CARD.at(BUNDLED).read_text()
    assert made["recipe_hash"] in card and "## Under shift" in card and "## Known limits" in card


@pytest.fixture(scope="module")
def paver_video(tmp_path_factory):
    """10 s of ray-traced paver road at 15 m/s, 30 fps: a smooth ride (a gentle 2 Hz pitch and
    1.3 Hz heave), no defect, no MuJoCo."""
    frames, _, _ = footage(prefilter_ladder(paver_ground(np.random.default_rng(0)), K, MOUNT), 15.0, 30.0, 10.0)
    path = tmp_path_factory.mktemp("pavers") / "pavers.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (K.width, K.height))
    for f in frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    w.release()
    return path


def test_smooth_footage_not_from_mujoco_gets_no_defects(paver_video, tmp_path):
    """The window classifier of before flagged every window of non-MuJoCo footage; on a
    smooth ride the default model reports no bump or pothole and reads every step."""
    out = tmp_path / "scored"
    assert main(["-q", "score", str(paver_video), "--out", str(out)]) == 0
    events = pd.read_csv(layout.SCORE_EVENTS.at(out))
    steps = layout.SCORE_STEPS.read(out)
    assert not events.label.isin(layout.DEFECTS).any(), events
    assert (steps.label != layout.UNKNOWN).mean() > 0.95


def test_the_bundled_model_scores_a_generated_drive_without_model(featured_tiny, tmp_path):
    did = "drive_00002"
    video = layout.drive_dir(featured_tiny, did) / "video.mp4"
    out = tmp_path / "scored"
    assert main(["-q", "score", str(video), "--out", str(out)]) == 0
    events = pd.read_csv(layout.SCORE_EVENTS.at(out))
    assert tuple(events.columns) == layout.EVENT_COLUMNS
    steps = layout.SCORE_STEPS.read(out)
    assert len(steps) == int(float(pd.read_parquet(layout.DRIVES.at(featured_tiny)).set_index("drive_id")
                                   .loc[did].duration_s) * 20)
    probs = steps[[f"p_{c}" for c in layout.CLASSES]].to_numpy()
    np.testing.assert_allclose(probs[steps.usable.to_numpy()].sum(axis=1), 1.0, atol=1e-5)
