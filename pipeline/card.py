"""The model card: everything `pipeline score` needs to turn a video into the network's
inputs exactly as training did, saved as plain data inside each checkpoint.

Score rebuilds the estimator (method, motion config, calibration, quality guard), the
camera (intrinsics, mount), the inputs (step channels, classes) and the event rules from
the card alone; nothing falls back to a default silently.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from features.motion import MOTION_FIELDS_ADDED, Calibration, Intrinsics, MotionConfig, Mount
from features.quality import QualityConfig
from features.steps import STEP_HZ, STEP_SCHEMA_VERSION
from models.events import RULES_FIELDS_ADDED, EventRules
from pipeline import layout
from pipeline.config import ConfigError, from_dict, to_dict
from pipeline.io import InputError


@dataclasses.dataclass(frozen=True)
class TrainingData:
    """Which dataset a model learned from."""

    root: str
    identity: str  # layout.dataset_identity of the dataset
    n_drives: int
    n_train_steps: int
    fps: float  # median frame rate (Hz) of the training videos
    config: str  # JSON: what made the dataset and model (pipeline.bundle.recipe_record, or the dataset identity)


@dataclasses.dataclass(frozen=True)
class ModelCard:
    card_version: str
    roadvib_version: str
    inputs_from: str  # "camera", or "imu" for the IMU reference model
    method: str
    units: str  # of a_z: m/s^2, or px/s^2 for the paper's method
    step_schema: str  # features.steps.STEP_SCHEMA_VERSION the inputs were made with
    step_hz: float
    intrinsics: Intrinsics
    mount: Mount  # the training drives' median mount, used for videos of unknown mount
    motion: MotionConfig
    quality: QualityConfig
    calibration: dict[str, Any]  # features.motion.Calibration.to_dict()
    classes: tuple[str, ...]
    defects: tuple[str, ...]
    channels: tuple[str, ...]  # the step columns the network reads, in order
    log_channels: tuple[str, ...]
    rules: EventRules  # how per-step probabilities become events (score --threshold overrides one)
    imu_band_hz: tuple[float, float]  # Hz: the band the IMU reference's a_z is filtered to
    event_tolerance_s: float
    training_data: TrainingData

    def calibration_obj(self) -> Calibration:
        return Calibration.from_dict(self.calibration)

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: Any, where: Path | str) -> ModelCard:
        """The card, checked field by field; an InputError naming ``where`` if it is not valid."""
        if not isinstance(data, dict):
            raise InputError(f"{where}: no model card (made by an older roadvib?); retrain with `pipeline train`")
        try:
            card = _from_plain(data)
        except ConfigError as exc:
            raise InputError(f"{where}: invalid model card: {exc}") from None
        return card.check(where)

    def check(self, where: Path | str) -> ModelCard:
        if self.card_version != layout.MODEL.schema:
            raise InputError(f"{where}: model card {self.card_version}, this roadvib reads {layout.MODEL.schema}; "
                             "retrain with `pipeline train`")
        if self.step_schema != STEP_SCHEMA_VERSION or self.step_hz != STEP_HZ:
            raise InputError(f"{where}: trained on inputs {self.step_schema} at {self.step_hz:g} Hz, this roadvib "
                             f"computes {STEP_SCHEMA_VERSION} at {STEP_HZ:g} Hz; retrain with `pipeline train`")
        if tuple(self.classes) != layout.CLASSES or not set(self.defects) <= set(self.classes):
            raise InputError(f"{where}: classes {list(self.classes)} differ from {list(layout.CLASSES)}")
        try:
            cal = self.calibration_obj()
            gains = (*cal.gain_pitch, *cal.gain_heave, *cal.gain_wheelbase, cal.wheelbase_m)
            ok = (len(cal.bands) == len(cal.gain_pitch) == len(cal.gain_heave) == len(cal.gain_wheelbase) > 0
                  and all(math.isfinite(float(g)) for g in gains) and cal.wheelbase_m >= 0)
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"{where}: invalid model card: calibration needs bands, gain_pitch, gain_heave and "
                             "gain_wheelbase of one length, finite gains and wheelbase_m >= 0 (0: no wheelbase term)")
        if not self.channels or not set(self.log_channels) <= set(self.channels):
            raise InputError(f"{where}: invalid model card: it needs input channels, log_channels among them")
        return self


def with_added_motion(motion: dict) -> dict:
    """A plain motion table (a card's, or a features file's metadata) with every setting added
    after it was written (MOTION_FIELDS_ADDED) at the value it was computed with."""
    return {**MOTION_FIELDS_ADDED, **motion}


def with_added_rules(rules: dict) -> dict:
    """A plain rules table (a card's, or one evaluate recorded) with every rule added after it
    was written (models.events.RULES_FIELDS_ADDED) at the value it was judged with."""
    return {**RULES_FIELDS_ADDED, **rules}


def _from_plain(data: dict) -> ModelCard:
    data = json.loads(json.dumps(data))  # a private copy of plain values
    if isinstance(data.get("motion"), dict):
        data["motion"] = with_added_motion(data["motion"])
    if isinstance(data.get("rules"), dict):
        data["rules"] = with_added_rules(data["rules"])
    calibration = data.pop("calibration", None)
    if not isinstance(calibration, dict):
        raise ConfigError("calibration: missing or not a table")
    card = from_dict(_CardFields, data)
    return ModelCard(**{f.name: getattr(card, f.name) for f in dataclasses.fields(_CardFields)},
                     calibration=calibration)


def _fields_without_calibration() -> list:
    hints = {f.name: f.type for f in dataclasses.fields(ModelCard)}
    return [(name, hints[name]) for name in hints if name != "calibration"]


#: ModelCard's fields but calibration, for the typed loader (calibration holds ragged lists).
_CardFields = dataclasses.make_dataclass("_CardFields", _fields_without_calibration(), frozen=True,
                                         namespace={"__module__": __name__})
