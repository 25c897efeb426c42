"""The model card: everything `pipeline score` needs to turn a video into the network's
inputs exactly as training did, saved as plain data inside each checkpoint.

Score rebuilds the estimator (method, motion and window configs, calibration, quality
guard), the camera (intrinsics, mount), the inputs (column names, classes) and the event
rules from the card alone; nothing falls back to a default silently.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from features.motion import Calibration, Intrinsics, MotionConfig, Mount
from features.quality import QualityConfig
from features.windows import FEATURE_SCHEMA_VERSION, WindowConfig
from models.data import Inputs
from pipeline import layout
from pipeline.config import ConfigError, from_dict, to_dict
from pipeline.io import InputError


@dataclasses.dataclass(frozen=True)
class TrainingData:
    """Which dataset a model learned from."""

    root: str
    identity: str  # layout.dataset_identity of the dataset
    n_drives: int
    n_train_windows: int
    fps: float  # median frame rate (Hz) of the training videos


@dataclasses.dataclass(frozen=True)
class ModelCard:
    card_version: str
    roadvib_version: str
    inputs_from: str  # "camera", or "imu" for the IMU reference model
    method: str
    units: str  # of a_z: m/s^2, or px/s^2 for the paper's method
    feature_schema: str
    intrinsics: Intrinsics
    mount: Mount  # the training drives' median mount, used for videos of unknown mount
    motion: MotionConfig
    windows: WindowConfig
    quality: QualityConfig
    calibration: dict[str, Any]  # features.motion.Calibration.to_dict()
    classes: tuple[str, ...]
    defects: tuple[str, ...]
    scalars: tuple[str, ...]
    log_scalars: tuple[str, ...]
    traces: tuple[tuple[str, ...], ...]
    min_event_windows: int
    event_tolerance_s: float
    training_data: TrainingData

    @property
    def model_inputs(self) -> Inputs:
        return Inputs(self.scalars, self.log_scalars, self.traces)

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
        if self.feature_schema != FEATURE_SCHEMA_VERSION:
            raise InputError(f"{where}: trained on feature schema {self.feature_schema}, this roadvib computes "
                             f"{FEATURE_SCHEMA_VERSION}; retrain with `pipeline train`")
        if tuple(self.classes) != layout.CLASSES or not set(self.defects) <= set(self.classes):
            raise InputError(f"{where}: classes {list(self.classes)} differ from {list(layout.CLASSES)}")
        try:
            cal = self.calibration_obj()
            ok = len(cal.bands) == len(cal.gain_pitch) == len(cal.gain_heave) and len(cal.bands) > 0
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"{where}: invalid model card: calibration needs bands, gain_pitch and gain_heave "
                             "of one length")
        try:
            self.model_inputs.check(set(self.scalars) | {c for t in self.traces for c in t})
        except ValueError as exc:
            raise InputError(f"{where}: invalid model card: {exc}") from None
        return self


def _from_plain(data: dict) -> ModelCard:
    data = json.loads(json.dumps(data))  # a private copy of plain values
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
