"""The model card: score rebuilds the estimator exactly as training had it."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import PRESETS

from pipeline import layout
from pipeline.card import ModelCard
from pipeline.cli import main
from pipeline.io import InputError

ONE_CAR = """
[drive]
duration_s = 6.0
vehicles = ["sedan"]
[camera]
width = 160
height = 120
""" + PRESETS
# Every [motion] and [windows] value off its default.
FEATURES = """
calibrate = true
[motion]
grid_step_px = 12
s_min = 0.08
s_max = 0.30
huber_px = 0.5
irls_passes = 4
margin_px = 12
[windows]
length_s = 1.5
hop_s = 0.75
trace_len = 32
"""
FAST = "[train]\nepochs = 2\nensemble = 1\n"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("card")
    for name, text in (("s.toml", ONE_CAR), ("f.toml", FEATURES), ("t.toml", FAST)):
        (root / name).write_text(text)
    data, model = root / "data", root / "model"
    assert main(["generate", "--out", str(data), "--drives", "3", "--seed", "5", "--config", str(root / "s.toml"),
                 "--workers", "2"]) == 0
    assert main(["features", "--data", str(data), "--config", str(root / "f.toml")]) == 0
    assert main(["train", "--data", str(data), "--out", str(model), "--config", str(root / "t.toml")]) == 0
    return data, model


def test_score_rebuilds_a_non_default_estimator_from_the_card(trained, tmp_path):
    data, model = trained
    card = ModelCard.from_dict(torch.load(model / "model.pt", weights_only=True)["card"], "model.pt")
    assert card.motion.grid_step_px == 12 and card.motion.s_max == 0.30
    test = pd.read_parquet(layout.DRIVES.at(data)).query("split == 'test'").drive_id.iloc[0]
    out = tmp_path / "scored"
    # The card's tilt and roll given, as the features stage used them (score would otherwise estimate them).
    assert main(["score", str(layout.drive_dir(data, test) / "video.mp4"), "--model", str(model),
                 "--out", str(out), "--tilt", repr(card.mount.tilt_deg), "--roll", repr(card.mount.roll_deg)]) == 0
    scored = pd.read_parquet(layout.SCORE_ACCEL.at(out))
    featured = layout.ACCEL.read(data, method="dis", drive_id=test)
    # The same video through the same settings: the same acceleration, sample for sample.
    np.testing.assert_allclose(scored.a_z, featured.a_z, rtol=1e-9, atol=1e-12)
    steps = pd.read_parquet(layout.SCORE_STEPS.at(out))
    assert np.allclose(np.diff(steps.t), 1 / card.step_hz) and len(steps) == int((len(scored) + 1) / 30 * card.step_hz)


def test_the_default_estimator_would_differ(trained, tmp_path):
    """The control for the test above: with the default motion settings the trace changes,
    so equality there really shows that score used the card's."""
    from features.extract import get_method, video_motion
    from features.motion import MotionConfig, acceleration

    data, model = trained
    card = ModelCard.from_dict(torch.load(model / "model.pt", weights_only=True)["card"], "model.pt")
    test = pd.read_parquet(layout.DRIVES.at(data)).query("split == 'test'").drive_id.iloc[0]
    motion, info, k = video_motion(layout.drive_dir(data, test) / "video.mp4", get_method("dis"),
                                   intrinsics=card.intrinsics, mount=card.mount, cfg=MotionConfig())
    default = acceleration(motion, info.fps, card.mount, card.calibration_obj(), fy=k.fy)
    featured = layout.ACCEL.read(data, method="dis", drive_id=test)
    assert np.max(np.abs(default.a_z - featured.a_z)) > 1e-3


def test_card_round_trip_and_refusals(trained, monkeypatch):
    _, model = trained
    payload = torch.load(model / "model.pt", weights_only=True)
    card = ModelCard.from_dict(payload["card"], "m")
    assert ModelCard.from_dict(json.loads(json.dumps(card.to_dict())), "m") == card
    assert card.training_data.identity == json.loads((model.parent / "data" / "meta" / "info.json").read_text())[
        "config_hash"] + "-5"
    older = json.loads(json.dumps(card.to_dict()))
    del older["motion"]["heave_prior_mps"]  # a card from before the heave prior: trained without it
    assert ModelCard.from_dict(older, "m").motion.heave_prior_mps == 0.0
    # Every setting added later reads as the value the card was trained at, not as today's default.
    from pipeline import card as card_module

    # as if each had been set otherwise before: a switch the opposite of today's default, a number
    # 0.7, a choice another than today's
    def other(name, value):
        now = getattr(card_module.MotionConfig(), name)
        if isinstance(value, bool):
            return not now
        if isinstance(value, str):
            field = next(f for f in dataclasses.fields(card_module.MotionConfig) if f.name == name)
            return next(c for c in field.metadata["choices"] if c != now)
        return 0.7

    old_values = {name: other(name, value) for name, value in card_module.MOTION_FIELDS_ADDED.items()}
    monkeypatch.setattr(card_module, "MOTION_FIELDS_ADDED", old_values)
    for name in old_values:
        older["motion"].pop(name, None)
    read = ModelCard.from_dict(older, "m").motion
    assert all(getattr(read, name) == value for name, value in old_values.items())
    monkeypatch.undo()
    # An event rule added later (the plateau time) reads as the older cards' peak step.
    older["rules"].pop("peak_level")
    assert ModelCard.from_dict(older, "m").rules.peak_level == 1.0 != card.rules.peak_level
    bad = json.loads(json.dumps(card.to_dict()))
    bad["motion"]["grid_step_px"] = -3
    with pytest.raises(InputError, match=r"m: invalid model card: motion.grid_step_px: -3 is outside"):
        ModelCard.from_dict(bad, "m")
    bad = json.loads(json.dumps(card.to_dict()))
    del bad["rules"]
    with pytest.raises(InputError, match="rules: missing required field"):
        ModelCard.from_dict(bad, "m")
    bad = json.loads(json.dumps(card.to_dict()))
    bad["rules"]["threshold"] = 2.0
    with pytest.raises(InputError, match=r"rules.threshold: 2 is outside"):
        ModelCard.from_dict(bad, "m")
    bad = json.loads(json.dumps(card.to_dict()))
    bad["step_schema"] = "steps/0"
    with pytest.raises(InputError, match="retrain"):
        ModelCard.from_dict(bad, "m")
    bad = json.loads(json.dumps(card.to_dict()))
    bad["calibration"]["gain_pitch"] = [1.0]
    with pytest.raises(InputError, match="calibration needs"):
        ModelCard.from_dict(bad, "m")
    with pytest.raises(InputError, match="no model card"):
        ModelCard.from_dict(None, "m")


def test_a_motion_table_without_a_later_setting_reads_its_old_value():
    """with_added_motion, which card reading and train's card both use: a table that lacks a
    setting added later gets the value it was computed with; one that has it keeps it."""
    from features.motion import MOTION_FIELDS_ADDED, MotionConfig
    from pipeline.card import with_added_motion
    from pipeline.config import from_dict

    old = from_dict(MotionConfig, with_added_motion({"grid_step_px": 8}))
    assert {name: getattr(old, name) for name in MOTION_FIELDS_ADDED} == MOTION_FIELDS_ADDED
    assert old.heave_prior_mps != MotionConfig().heave_prior_mps  # not today's default
    assert from_dict(MotionConfig, with_added_motion({"heave_prior_mps": 0.1})).heave_prior_mps == 0.1
