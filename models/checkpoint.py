"""Checkpoints: the state_dict plus plain metadata (label map, feature-schema version,
normalisation statistics, configs), loadable with ``torch.load(weights_only=True)``."""

from __future__ import annotations

import os
import tempfile
from dataclasses import asdict
from pathlib import Path

import torch

from models.data import CLASSES, Normaliser
from models.network import Ensemble, RoadNet
from models.train import TrainConfig

CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or made for another feature schema."""


def save(path: Path, model: RoadNet | Ensemble, norm: Normaliser, cfg: TrainConfig, feature_schema: str,
         extra: dict | None = None) -> None:
    """Write atomically. ``extra`` holds plain data (str, numbers, lists, dicts) only."""
    path = Path(path)
    payload = {
        "checkpoint_version": CHECKPOINT_VERSION,
        "state_dict": model.state_dict(),
        "classes": list(CLASSES),
        "feature_schema": feature_schema,
        "normaliser": norm.to_dict(),
        "train_config": asdict(cfg),
        "n_scalars": len(norm.scalars),
        "n_members": len(model.members) if isinstance(model, Ensemble) else 0,  # 0: a single RoadNet
        "extra": extra or {},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        torch.save(payload, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def load(path: Path, feature_schema: str | None = None) -> tuple[RoadNet | Ensemble, Normaliser, dict]:
    """Model, normaliser and the whole metadata dict; refuses another feature schema."""
    path = Path(path)
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except Exception as exc:  # torch raises several types for a corrupt file
        raise CheckpointError(f"{path}: not a readable roadvib checkpoint ({exc})") from None
    if not isinstance(payload, dict) or payload.get("checkpoint_version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: not a roadvib checkpoint of version {CHECKPOINT_VERSION}")
    if feature_schema is not None and payload["feature_schema"] != feature_schema:
        raise CheckpointError(
            f"{path}: trained on feature schema {payload['feature_schema']}, this roadvib computes "
            f"{feature_schema}; retrain with `pipeline train`")
    if tuple(payload["classes"]) != CLASSES:
        raise CheckpointError(f"{path}: classes {payload['classes']} differ from {list(CLASSES)}")
    cfg = payload["train_config"]
    norm = Normaliser(**payload["normaliser"])
    def member():
        return RoadNet(payload["n_scalars"], norm.n_channels, len(CLASSES), cfg["width"], cfg["dropout"])

    n = payload.get("n_members", 0)
    model = Ensemble([member() for _ in range(n)]) if n else member()
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return model, norm, payload
